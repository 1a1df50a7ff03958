"""Tests for robots.angles: the one function that wraps angles into (-pi, pi]."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st
from numpy.testing import assert_allclose, assert_array_equal

from robots.angles import wrap_angle

PI = math.pi


@pytest.mark.parametrize(
    ("angle_rad", "expected_rad"),
    [
        (0.0, 0.0),
        (PI, PI),
        (-PI, PI),
        (3.0 * PI, PI),
        (-3.0 * PI, PI),
        (2.0 * PI, 0.0),
        (-2.0 * PI, 0.0),
        (PI / 2.0, PI / 2.0),
        (-PI / 2.0, -PI / 2.0),
        (1.5 * PI, -0.5 * PI),
        (-1.5 * PI, 0.5 * PI),
        (2.5 * PI, 0.5 * PI),
        (math.radians(190.0), math.radians(-170.0)),
        (math.radians(-190.0), math.radians(170.0)),
    ],
)
def test_known_angles_wrap_to_their_representative_in_the_half_open_interval(
    angle_rad: float, expected_rad: float
) -> None:
    assert_allclose(wrap_angle(angle_rad), expected_rad, rtol=0.0, atol=1e-12)


def test_minus_pi_maps_to_plus_pi_exactly() -> None:
    assert float(wrap_angle(-PI)) == PI
    assert float(wrap_angle(PI)) == PI


@pytest.mark.parametrize("k", [-7, -5, -3, -1, 1, 3, 5, 7])
def test_small_odd_multiples_of_pi_map_to_plus_pi_exactly(k: int) -> None:
    assert float(wrap_angle(k * PI)) == PI


@pytest.mark.parametrize("k", [-100001, -1001, -101, 101, 1001, 100001])
def test_large_odd_multiples_of_pi_land_next_to_the_edge_inside_the_interval(k: int) -> None:
    # k * pi in floating point is not an exact odd multiple, so either side of the edge
    # is right; what matters is the direction and staying inside (-pi, pi].
    wrapped = float(wrap_angle(k * PI))
    assert -PI < wrapped <= PI
    assert abs(math.remainder(wrapped - PI, 2.0 * PI)) < 1e-9


@pytest.mark.parametrize("k", [-1000, -6, -2, 0, 2, 6, 1000])
def test_every_even_multiple_of_pi_maps_to_zero(k: int) -> None:
    assert_allclose(wrap_angle(k * PI), 0.0, rtol=0.0, atol=1e-9)


@pytest.mark.parametrize("turns", [-50, -3, -1, 0, 1, 2, 50])
@pytest.mark.parametrize("angle_rad", [-3.0, -1.0, -1e-9, 0.0, 1e-9, 0.5, 3.0])
def test_adding_whole_turns_does_not_change_the_wrapped_angle(turns: int, angle_rad: float) -> None:
    assert_allclose(
        wrap_angle(angle_rad + turns * 2.0 * PI), angle_rad, rtol=0.0, atol=1e-12 * (1 + abs(turns))
    )


@pytest.mark.parametrize(
    "angle_rad",
    [
        np.nextafter(PI, np.inf),
        np.nextafter(-PI, -np.inf),
        np.nextafter(-PI, 0.0),
        np.nextafter(3.0 * PI, np.inf),
    ],
    ids=["pi plus one ulp", "minus pi minus one ulp", "minus pi plus one ulp", "3 pi plus one ulp"],
)
def test_angles_one_ulp_from_the_edge_stay_inside_the_half_open_interval(angle_rad: float) -> None:
    # BUG (robots/angles.py, wrap_angle): pi - mod(pi - a, 2 pi) returns exactly -pi when
    # pi - a is a tiny negative number, because mod() then rounds up to 2 pi; the case
    # "pi plus one ulp" fails until that is fixed.
    wrapped = float(wrap_angle(angle_rad))
    assert -PI < wrapped <= PI
    assert_allclose(
        [math.cos(wrapped), math.sin(wrapped)],
        [math.cos(angle_rad), math.sin(angle_rad)],
        rtol=0.0,
        atol=1e-12,
    )


def test_arrays_wrap_element_wise_and_keep_their_shape() -> None:
    angles = np.array([[-PI, PI, 3.0 * PI], [2.0 * PI, -1.5 * PI, 0.25]])
    expected = np.array([[PI, PI, PI], [0.0, 0.5 * PI, 0.25]])
    wrapped = wrap_angle(angles)
    assert wrapped.shape == angles.shape
    assert wrapped.dtype == np.float64
    assert_allclose(wrapped, expected, rtol=0.0, atol=1e-12)


def test_wrapping_is_idempotent_on_arrays() -> None:
    angles = np.linspace(-40.0, 40.0, 1001)
    once = wrap_angle(angles)
    assert_array_equal(wrap_angle(once), once)


def test_lists_and_scalars_are_accepted() -> None:
    assert_allclose(wrap_angle([-PI, 0.0, 4.0 * PI]), [PI, 0.0, 0.0], rtol=0.0, atol=1e-12)
    assert wrap_angle(1.0).shape == ()


@given(st.floats(min_value=-1e4, max_value=1e4, allow_nan=False))
def test_any_angle_wraps_into_the_interval_and_keeps_its_direction(angle_rad: float) -> None:
    wrapped = float(wrap_angle(angle_rad))
    assert -PI < wrapped <= PI
    assert_allclose(
        [math.cos(wrapped), math.sin(wrapped)],
        [math.cos(angle_rad), math.sin(angle_rad)],
        rtol=0.0,
        atol=1e-11,
    )

"""Named shapes: slots in the leader frame and the leaders they re-wire."""

from __future__ import annotations

import math

import numpy as np
import pytest

from supervisor.live.shapes import SHAPES, shape_slots

FOLLOWERS = ["a", "b", "c", "d", "e"]


def _world_slots(shape: str, spacing: float) -> dict[str, np.ndarray]:
    """Slot positions in the root's frame, composing chains (all robots heading the same way,
    as they do once the shape is reached on a straight line)."""
    where = {"root": np.zeros(2)}
    for slot in shape_slots(shape, spacing, "root", FOLLOWERS):
        offset = slot.l_m * np.array([math.cos(slot.phi_rad), math.sin(slot.phi_rad)])
        where[slot.robot_id] = where[slot.leader] + offset
    return where


def test_a_line_puts_every_follower_abreast_of_the_leader_at_multiples_of_the_spacing() -> None:
    where = _world_slots("line", 0.4)
    ys = sorted(float(p[1]) for rid, p in where.items() if rid != "root")
    assert all(abs(p[0]) < 1e-12 for p in where.values())
    assert ys == pytest.approx([-0.8, -0.4, 0.4, 0.8, 1.2])


def test_a_column_is_single_file_each_robot_following_the_one_ahead() -> None:
    slots = shape_slots("column", 0.3, "root", FOLLOWERS)
    assert [s.leader for s in slots] == ["root", "a", "b", "c", "d"]
    where = _world_slots("column", 0.3)
    assert [round(float(where[r][0]), 12) for r in FOLLOWERS] == [-0.3, -0.6, -0.9, -1.2, -1.5]


def test_a_wedge_is_a_v_of_two_chains_opening_backwards() -> None:
    where = _world_slots("wedge", 0.3)
    left = [where[r] for r in ("a", "c", "e")]
    right = [where[r] for r in ("b", "d")]
    assert all(p[1] > 0 for p in left) and all(p[1] < 0 for p in right)
    for p in left + right:
        assert p[0] == pytest.approx(-abs(p[1]))  # on the 45-degree arms


def test_a_diamond_has_two_wings_and_a_tail_at_the_far_corner() -> None:
    where = _world_slots("diamond", 0.3)
    s = 0.3 / math.sqrt(2.0)
    np.testing.assert_allclose(where["a"], [-s, s], atol=1e-12)
    np.testing.assert_allclose(where["b"], [-s, -s], atol=1e-12)
    np.testing.assert_allclose(where["c"], [-2 * s, 0.0], atol=1e-12)
    np.testing.assert_allclose(where["d"], [-2 * s - 0.3, 0.0], atol=1e-12)


@pytest.mark.parametrize("shape", SHAPES)
def test_every_shape_is_a_tree_under_the_root(shape: str) -> None:
    slots = shape_slots(shape, 0.3, "root", FOLLOWERS)
    placed = {"root"}
    for slot in slots:
        assert slot.leader in placed  # follows the root or an earlier slot: no cycle
        placed.add(slot.robot_id)
    assert placed == {"root", *FOLLOWERS}


def test_an_unknown_shape_is_a_value_error_naming_the_choices() -> None:
    with pytest.raises(ValueError, match="line, column, wedge, diamond"):
        shape_slots("star", 0.3, "root", FOLLOWERS)

"""Angle wrapping: the one place angles are brought into (-pi, pi]."""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import ArrayLike, NDArray

__all__ = ["wrap_angle", "wrap_angle_float"]


def wrap_angle(angle_rad: ArrayLike) -> NDArray[np.float64]:
    """Wrap angles into the half-open interval (-pi, pi].

    Works element-wise on scalars or arrays of any shape; -pi maps to +pi so that
    every angle has exactly one representation.
    """
    a = np.asarray(angle_rad, dtype=np.float64)
    wrapped = np.pi - np.mod(np.pi - a, 2.0 * np.pi)
    # np.mod can round a tiny negative remainder up to exactly 2 pi, giving -pi.
    return np.where(wrapped <= -np.pi, wrapped + 2.0 * np.pi, wrapped)


def wrap_angle_float(angle_rad: float) -> float:
    """``wrap_angle`` of one plain float, for a single robot's per-tick step (the same
    arithmetic: Python's ``%`` is numpy's floor-mod; equal to it, tested)."""
    wrapped = math.pi - (math.pi - angle_rad) % math.tau
    return wrapped + math.tau if wrapped <= -math.pi else wrapped

"""Angle wrapping: the one place angles are brought into (-pi, pi]."""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

__all__ = ["wrap_angle"]


def wrap_angle(angle_rad: ArrayLike) -> NDArray[np.float64]:
    """Wrap angles into the half-open interval (-pi, pi].

    Works element-wise on scalars or arrays of any shape; -pi maps to +pi so that
    every angle has exactly one representation.
    """
    a = np.asarray(angle_rad, dtype=np.float64)
    wrapped = np.pi - np.mod(np.pi - a, 2.0 * np.pi)
    # np.mod can round a tiny negative remainder up to exactly 2 pi, giving -pi.
    return np.where(wrapped <= -np.pi, wrapped + 2.0 * np.pi, wrapped)

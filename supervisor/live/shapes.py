"""Named formation shapes: each follower's leader and (l*, phi*) for a given spacing.

Slots are positions of the followers' look-ahead points in their leader's body frame
(x ahead, y to the left). Shapes that are chains re-wire leaders so that each robot
keeps a short, constant distance to the one it follows.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

__all__ = ["SHAPES", "ShapeSlot", "shape_slots"]

SHAPES = ("line", "column", "wedge", "diamond")


@dataclass(frozen=True)
class ShapeSlot:
    """Where one follower goes: behind ``leader`` at distance ``l_m``, bearing ``phi_rad``."""

    robot_id: str
    leader: str
    l_m: float
    phi_rad: float


def shape_slots(
    shape: str, spacing_m: float, root: str, followers: Sequence[str]
) -> list[ShapeSlot]:
    """Slots for ``followers`` (in order) around fleet leader ``root``.

    * ``line``: abreast of the leader, alternating left and right, ``spacing_m`` apart;
      everyone follows the root.
    * ``column``: single file, each robot ``spacing_m`` behind the one before.
    * ``wedge``: a V opening backwards at 45 degrees; two chains, left and right.
    * ``diamond``: left and right wing at 135 degrees, a tail straight behind the root
      at the diamond's far corner; further robots trail the tail in single file.
    """
    s = spacing_m
    slots: list[ShapeSlot] = []
    if shape == "line":
        for i, rid in enumerate(followers):
            rank = i // 2 + 1
            side = 1.0 if i % 2 == 0 else -1.0
            slots.append(ShapeSlot(rid, root, rank * s, side * math.pi / 2))
    elif shape == "column":
        ahead = root
        for rid in followers:
            slots.append(ShapeSlot(rid, ahead, s, math.pi))
            ahead = rid
    elif shape == "wedge":
        ends = [root, root]
        for i, rid in enumerate(followers):
            side = i % 2
            phi = 3 * math.pi / 4 if side == 0 else -3 * math.pi / 4
            slots.append(ShapeSlot(rid, ends[side], s, phi))
            ends[side] = rid
    elif shape == "diamond":
        corners = [(3 * math.pi / 4, s), (-3 * math.pi / 4, s), (math.pi, s * math.sqrt(2.0))]
        ahead = root
        for i, rid in enumerate(followers):
            if i < 3:
                phi, dist = corners[i]
                slots.append(ShapeSlot(rid, root, dist, phi))
                if i == 2:
                    ahead = rid
            else:
                slots.append(ShapeSlot(rid, ahead, s, math.pi))
                ahead = rid
    else:
        raise ValueError(f"shape {shape!r}: expected one of {', '.join(SHAPES)}")
    return slots

"""The 130-D canonical state-action space (JoyAI-RA 0.5, Table "canonical state-action representation").

This module is the single source of truth for the layout. Every slot has a fixed physical meaning;
an embodiment writes only the slots it has and masks the rest (see `shared.core.embodiments`).

Conventions for every slot (adaptors convert to these before writing):
- lengths in metres, angles in radians, gripper as opening fraction in [0, 1] (0 closed, 1 open);
- ``*.ee_pose``: position (3) then axis-angle rotation (3). In states it is the pose of the end-effector
  E_t in the conditioning camera frame C_t; in action chunks it is the camera-frame chunk-relative pose
  ``(E_t)^-1 E_{t_i}`` (see `shared.core.geometry.to_chunk_relative`);
- ``*.fingertips``: five XYZ positions, ordered thumb, index, middle, ring, little, expressed in the
  wrist frame of the same hand (so they are independent of where the camera is).
"""

from __future__ import annotations

from types import MappingProxyType
from typing import Final

CANONICAL_DIM: Final = 130

_SIDE_LAYOUT: Final = (
    ("arm_joints", 7),
    ("ee_pose", 6),
    ("gripper", 1),
    ("fingertips", 15),
    ("hand_joints", 25),
)
_BODY_LAYOUT: Final = (
    ("base_velocity", 6),
    ("head", 4),
    ("waist", 4),
    ("reserved", 8),
)


def _build_slots() -> dict[str, tuple[int, int]]:
    slots: dict[str, tuple[int, int]] = {}
    start = 0
    for prefix, layout in (("left", _SIDE_LAYOUT), ("right", _SIDE_LAYOUT), ("body", _BODY_LAYOUT)):
        for name, dim in layout:
            slots[f"{prefix}.{name}"] = (start, start + dim)
            start += dim
    assert start == CANONICAL_DIM, start
    return slots


SLOTS: Final = MappingProxyType(_build_slots())
"""Slot name -> half-open index range ``(start, end)`` into the 130-D vector."""

FINGER_ORDER: Final = ("thumb", "index", "middle", "ring", "little")


def slot(name: str) -> slice:
    """The slice of canonical vectors that holds slot `name` (KeyError names the known slots)."""
    try:
        start, end = SLOTS[name]
    except KeyError:
        raise KeyError(f"unknown canonical slot {name!r}; known: {', '.join(SLOTS)}") from None
    return slice(start, end)


def slot_dim(name: str) -> int:
    start, end = SLOTS[name]
    return end - start

"""Embodiment adaptors Phi_e: native state/action sequences <-> the 130-D canonical space.

One registry, `EMBODIMENTS`. A native vector is the concatenation of its `NativeField`s in order;
each field fills the first `dim` entries of one canonical slot. States and actions share the layout
(a joint field holds joint positions in a state and joint targets in an action).

Native conventions (adaptors only move values; conversions happen before, at the source):
- joints in radians; gripper as opening fraction in [0, 1] (1 open);
- ``*.ee_pose`` fields: position (m) + axis-angle (rad) of the end-effector (or human wrist) in the
  camera frame of the same timestep (the head camera; see `shared.core.chunks` for the chunk-relative form
  that action chunks use in the canonical space);
- ``*.fingertips`` fields: thumb, index, middle, ring, little XYZ (m) in that hand's wrist frame.

A NaN in a native input means "not measured at this timestep" (e.g. a hand that left the view): the
canonical value there is 0 and its mask is 0. Unsupported slots are always 0 and masked.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from functools import cached_property
from types import MappingProxyType
from typing import Literal

import numpy as np
from numpy.typing import ArrayLike, NDArray

from shared.core.canonical import CANONICAL_DIM, SLOTS

FieldKind = Literal["joints", "pose", "gripper", "points"]


@dataclass(frozen=True)
class NativeField:
    """A contiguous block of the native vector, written to the start of one canonical slot."""

    slot: str
    dim: int
    kind: FieldKind

    def __post_init__(self) -> None:
        start, end = SLOTS[self.slot]
        if not 0 < self.dim <= end - start:
            raise ValueError(f"field of dim {self.dim} does not fit slot {self.slot} ({end - start})")


@dataclass(frozen=True)
class Embodiment:
    """An embodiment's native layout and its adaptor to and from the canonical space."""

    name: str
    fields: tuple[NativeField, ...]
    views: tuple[str, ...]
    """Camera views this embodiment provides (a subset of `shared.core.views.VIEW_ORDER`); others are zero images."""
    description: str

    @cached_property
    def native_dim(self) -> int:
        return sum(f.dim for f in self.fields)

    @cached_property
    def native_slices(self) -> Mapping[str, slice]:
        """Canonical slot name -> the slice of the native vector that feeds it."""
        out: dict[str, slice] = {}
        start = 0
        for f in self.fields:
            out[f.slot] = slice(start, start + f.dim)
            start += f.dim
        return MappingProxyType(out)

    @cached_property
    def canonical_index(self) -> NDArray[np.int64]:
        """(native_dim,) canonical index of every native dimension."""
        idx = [SLOTS[f.slot][0] + k for f in self.fields for k in range(f.dim)]
        return np.asarray(idx, dtype=np.int64)

    @cached_property
    def mask(self) -> NDArray[np.float32]:
        """(130,) 1 where this embodiment writes a value."""
        m = np.zeros(CANONICAL_DIM, dtype=np.float32)
        m[self.canonical_index] = 1.0
        m.flags.writeable = False
        return m

    def pose_slots(self) -> tuple[str, ...]:
        return tuple(f.slot for f in self.fields if f.kind == "pose")

    def _check_native(self, native: ArrayLike) -> NDArray[np.float64]:
        x = np.asarray(native, dtype=np.float64)
        if x.ndim != 2 or x.shape[1] != self.native_dim:
            raise ValueError(f"{self.name}: native sequence must be (H, {self.native_dim}), got {tuple(x.shape)}")
        return x

    def to_canonical(self, native: ArrayLike) -> tuple[NDArray[np.float32], NDArray[np.float32]]:
        """(H, d_e) native -> canonical (H, 130) and validity mask (H, 130), both float32."""
        x = self._check_native(native)
        measured = ~np.isnan(x)
        canon = np.zeros((len(x), CANONICAL_DIM), dtype=np.float32)
        mask = np.zeros((len(x), CANONICAL_DIM), dtype=np.float32)
        canon[:, self.canonical_index] = np.where(measured, x, 0.0)
        mask[:, self.canonical_index] = measured
        return canon, mask

    def from_canonical(self, canonical: ArrayLike) -> NDArray[np.float64]:
        """(H, 130) canonical -> (H, d_e) native, reading only this embodiment's slots."""
        c = np.asarray(canonical, dtype=np.float64)
        if c.ndim != 2 or c.shape[1] != CANONICAL_DIM:
            raise ValueError(f"canonical sequence must be (H, {CANONICAL_DIM}), got {tuple(c.shape)}")
        return c[:, self.canonical_index]

    def to_padded(self, native: ArrayLike) -> tuple[NDArray[np.float32], NDArray[np.float32]]:
        """The "no explicit alignment" ablation: native dims at [0, d_e), zero-padded to 130, no slots."""
        x = self._check_native(native)
        measured = ~np.isnan(x)
        out = np.zeros((len(x), CANONICAL_DIM), dtype=np.float32)
        mask = np.zeros_like(out)
        out[:, : self.native_dim] = np.where(measured, x, 0.0)
        mask[:, : self.native_dim] = measured
        return out, mask

    def from_padded(self, padded: ArrayLike) -> NDArray[np.float64]:
        return np.asarray(padded, dtype=np.float64)[:, : self.native_dim]


def _arm(side: str) -> tuple[NativeField, ...]:
    return (
        NativeField(f"{side}.arm_joints", 7, "joints"),
        NativeField(f"{side}.ee_pose", 6, "pose"),
        NativeField(f"{side}.gripper", 1, "gripper"),
    )


def _hand(side: str) -> tuple[NativeField, ...]:
    return (NativeField(f"{side}.ee_pose", 6, "pose"), NativeField(f"{side}.fingertips", 15, "points"))


EMBODIMENTS: Mapping[str, Embodiment] = MappingProxyType(
    {
        e.name: e
        for e in (
            Embodiment(
                "arm7",
                _arm("right"),
                ("head", "right"),
                "One 7-DoF arm with a parallel gripper; native [joints 7, ee_pose 6, gripper 1] "
                "written to the right block.",
            ),
            Embodiment(
                "biarm",
                _arm("left") + _arm("right"),
                ("head", "left", "right"),
                "Two 7-DoF arms with grippers; native [left joints 7, ee 6, gripper 1, right ... ].",
            ),
            Embodiment(
                "human",
                _hand("left") + _hand("right"),
                ("head",),
                "Human hands from pose estimates: per hand the wrist pose (6) and five fingertips "
                "(15, wrist frame); native [left wrist, left tips, right wrist, right tips].",
            ),
        )
    }
)


def get_embodiment(name: str) -> Embodiment:
    """The registered embodiment `name` (KeyError lists the known ones)."""
    try:
        return EMBODIMENTS[name]
    except KeyError:
        raise KeyError(f"unknown embodiment {name!r}; known: {', '.join(EMBODIMENTS)}") from None

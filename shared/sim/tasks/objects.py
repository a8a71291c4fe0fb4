"""Scene content built from primitives with `mujoco.MjSpec`: free objects and static fixtures.

Collision groups: everything here has contype = conaffinity = 1, so it collides with the table, with
the other objects and with the grippers' pads (contype 2, conaffinity 1), never with arm links.
"""

from __future__ import annotations

import math

import mujoco

from shared.sim.variation import ObjectLook, Placement

_BOX = mujoco.mjtGeom.mjGEOM_BOX
_CYL = mujoco.mjtGeom.mjGEOM_CYLINDER
OBJECT_DENSITY = 300.0  # kg/m^3, light wood
OBJECT_FRICTION = (1.0, 0.01, 0.001)


def yaw_quat(yaw: float) -> list[float]:
    return [math.cos(yaw / 2), 0.0, 0.0, math.sin(yaw / 2)]


def object_height(look: ObjectLook) -> float:
    return 2.0 * look.half_extents[2]


def add_free_object(spec: mujoco.MjSpec, name: str, look: ObjectLook, placement: Placement) -> None:
    """A free body resting on the table; box half extents (x, y, z) or cylinder (radius, _, half height)."""
    hx, hy, hz = look.half_extents
    body = spec.worldbody.add_body(name=name, pos=[placement.x, placement.y, hz], quat=yaw_quat(placement.yaw))
    body.add_freejoint(name=name)
    if look.shape == "box":
        geom_type, size = _BOX, [hx, hy, hz]
    elif look.shape == "cylinder":
        geom_type, size = _CYL, [hx, hz, 0.0]
    else:
        raise ValueError(f"object {name}: unknown shape {look.shape!r} (box, cylinder)")
    body.add_geom(
        name=name,
        type=geom_type,
        size=size,
        rgba=list(look.rgba),
        density=OBJECT_DENSITY,
        friction=list(OBJECT_FRICTION),
        condim=4,
    )


def _static_box(
    body: mujoco.MjsBody, name: str, center: tuple[float, float, float], half: tuple[float, float, float], rgba
) -> None:
    body.add_geom(name=name, type=_BOX, pos=list(center), size=list(half), rgba=list(rgba))


def add_bin(spec: mujoco.MjSpec, name: str, look: ObjectLook, placement: Placement, wall: float = 0.008) -> None:
    """An open box; `half_extents` = (inner half x, inner half y, wall height / 2)."""
    ix, iy, hh = look.half_extents
    body = spec.worldbody.add_body(name=name, pos=[placement.x, placement.y, 0.0], quat=yaw_quat(placement.yaw))
    rgba = look.rgba
    _static_box(body, f"{name}_floor", (0, 0, 0.003), (ix + wall, iy + wall, 0.003), rgba)
    for sx in (-1, 1):
        _static_box(body, f"{name}_wx{sx:+d}", (sx * (ix + wall / 2), 0, hh), (wall / 2, iy + wall, hh), rgba)
    for sy in (-1, 1):
        _static_box(body, f"{name}_wy{sy:+d}", (0, sy * (iy + wall / 2), hh), (ix, wall / 2, hh), rgba)


def add_mat(spec: mujoco.MjSpec, name: str, look: ObjectLook, placement: Placement) -> None:
    """A thin flat pad; `half_extents` = (half x, half y, half thickness)."""
    body = spec.worldbody.add_body(name=name, pos=[placement.x, placement.y, 0.0], quat=yaw_quat(placement.yaw))
    hx, hy, hz = look.half_extents
    _static_box(body, name, (0, 0, hz), (hx, hy, hz), look.rgba)


def add_hole_fixture(spec: mujoco.MjSpec, name: str, look: ObjectLook, placement: Placement, hole: float) -> None:
    """A square block with a square through-hole of half side `hole`; `half_extents` = outer half sizes."""
    ox, oy, hz = look.half_extents
    body = spec.worldbody.add_body(name=name, pos=[placement.x, placement.y, 0.0], quat=yaw_quat(placement.yaw))
    rgba = look.rgba
    # Four blocks around the hole, two long (along x) and two short.
    wy = (oy - hole) / 2
    for s in (-1, 1):
        _static_box(body, f"{name}_y{s:+d}", (0, s * (hole + wy), hz), (ox, wy, hz), rgba)
    wx = (ox - hole) / 2
    for s in (-1, 1):
        _static_box(body, f"{name}_x{s:+d}", (s * (hole + wx), 0, hz), (wx, hole, hz), rgba)

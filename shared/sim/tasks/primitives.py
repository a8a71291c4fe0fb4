"""Motion primitives shared by the tasks' expert plans: top-down grasps, picks and placements.

Tool frame convention (`assets/arm.xml`): +z is the approach direction, the fingers close along y.
`top_down(p, yaw)` points +z at the table with the tool x axis at angle `yaw` in the world xy plane,
so the fingers close along the horizontal direction perpendicular to `yaw`.
"""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np
from numpy.typing import NDArray

from shared.sim.physics import Sim
from shared.sim.plan import Hold, Move, Segment

F64 = NDArray[np.float64]

HOME_YAW = math.pi
"""Tool yaw of the home configuration; grasp yaws are chosen near it so the wrist never winds up."""
PAD_BELOW_TCP = 0.015
"""How far the finger pads reach below the tcp (m)."""
MIN_TCP_Z = 0.018
"""Lowest tcp height for a table grasp (pads 3 mm above the table)."""
APPROACH = 0.09
LIFT = 0.12
OPEN = 1.0
CLOSED = 0.0
CLOSE_STEPS = 4
RELEASE_STEPS = 3


def top_down(pos: F64 | tuple[float, float, float], yaw: float) -> F64:
    c, s = math.cos(yaw), math.sin(yaw)
    T = np.eye(4)
    T[:3, :3] = [[c, s, 0.0], [s, -c, 0.0], [0.0, 0.0, -1.0]]
    T[:3, 3] = pos
    return T


def nearest_yaw(yaw: float, symmetry: float, reference: float = HOME_YAW) -> float:
    """The angle equivalent to `yaw` modulo `symmetry` that is closest to `reference`."""
    k = round((reference - yaw) / symmetry)
    return yaw + k * symmetry


def tool_yaw(sim: Sim, side: str) -> float:
    R = sim.tcp(side)[:3, :3]
    return math.atan2(R[1, 0], R[0, 0])


def grasp_height(sim: Sim, body: str, half_height: float, depth: float = 0.022) -> float:
    """tcp height for a grasp `depth` below the object's top (object resting on whatever it is on)."""
    top = sim.body_pos(body)[2] + half_height
    return max(top - depth, MIN_TCP_Z)


def pick(
    body: str,
    half_height: float,
    symmetry: float,
    side: str,
    *,
    yaw_offset: float = 0.0,
    depth: float = 0.022,
    lift_to: float | None = None,
) -> list[Segment]:
    """Approach above `body`, descend, close, lift. The grasp yaw follows the body's yaw (+ offset)."""

    def grasp_yaw(sim: Sim) -> float:
        return nearest_yaw(sim.body_yaw(body) + yaw_offset, symmetry, tool_yaw(sim, side))

    def above(sim: Sim) -> F64:
        p = sim.body_pos(body)
        z = grasp_height(sim, body, half_height, depth) + APPROACH
        return top_down((p[0], p[1], z), grasp_yaw(sim))

    def at(sim: Sim) -> F64:
        p = sim.body_pos(body)
        return top_down((p[0], p[1], grasp_height(sim, body, half_height, depth)), grasp_yaw(sim))

    def up(sim: Sim) -> F64:
        T = sim.tcp(side)
        T[:3, 3] = T[:3, 3] + (0.0, 0.0, LIFT) if lift_to is None else (T[0, 3], T[1, 3], lift_to)
        return _level(T)

    return [
        Move(above, OPEN, speed=0.30),
        Move(at, OPEN, speed=0.12, precise=True),
        Hold(CLOSED, CLOSE_STEPS),
        Move(up, CLOSED, speed=0.20, precise=True),
    ]


def place(
    side: str,
    body: str,
    target_xy: Callable[[Sim], tuple[float, float]],
    surface_z: Callable[[Sim], float],
    *,
    target_yaw: Callable[[Sim], float] | None = None,
    clearance: float = 0.012,
    carry_z: float = 0.16,
    retreat: float = 0.08,
) -> list[Segment]:
    """Carry the held `body` above `target_xy`, lower it until its bottom is `clearance` above
    `surface_z`, release, retreat upwards."""

    def bottom_offset(sim: Sim) -> float:
        # Height of the tcp above the held object's lowest point, measured now.
        return sim.tcp(side)[2, 3] - _lowest_point(sim, body)

    def yaw(sim: Sim) -> float:
        return tool_yaw(sim, side) if target_yaw is None else target_yaw(sim)

    def over(sim: Sim) -> F64:
        x, y = target_xy(sim)
        z = max(carry_z, surface_z(sim) + clearance + bottom_offset(sim) + 0.05)
        return top_down((x, y, z), yaw(sim))

    def down(sim: Sim) -> F64:
        x, y = target_xy(sim)
        return top_down((x, y, surface_z(sim) + clearance + bottom_offset(sim)), yaw(sim))

    def away(sim: Sim) -> F64:
        T = _level(sim.tcp(side))
        T[2, 3] += retreat
        return T

    return [
        Move(over, CLOSED, speed=0.25),
        Move(down, CLOSED, speed=0.10, precise=True),
        Hold(OPEN, RELEASE_STEPS),
        Move(away, OPEN, speed=0.20, precise=True),
    ]


def _lowest_point(sim: Sim, body: str) -> float:
    """World z of the lowest point of `body`'s geoms (boxes and cylinders, from their size and pose)."""
    model, data = sim.model, sim.data
    bid = model.body(body).id
    low = math.inf
    for g in range(model.body_geomadr[bid], model.body_geomadr[bid] + model.body_geomnum[bid]):
        R = data.geom_xmat[g].reshape(3, 3)
        size = model.geom_size[g]
        if model.geom_type[g] == 6:  # box: sum of |R_z| * half sizes
            extent = float(np.abs(R[2]) @ size)
        else:  # cylinder: radius across, half height along its axis
            axis_z = abs(R[2, 2])
            extent = size[1] * axis_z + size[0] * math.sqrt(max(0.0, 1 - axis_z**2))
        low = min(low, data.geom_xpos[g][2] - extent)
    return low


def _level(T: F64) -> F64:
    """`T` with its tool axis turned back to straight down (keeping the yaw)."""
    yaw = math.atan2(T[1, 0], T[0, 0])
    return top_down(T[:3, 3].copy(), yaw)

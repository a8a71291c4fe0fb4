"""PnP-Easy for two arms: each arm puts the cube on its side into the shared bin in the middle.

Both arms pick at the same time; the left arm places first and the right arm waits above the bin until
the left gripper has left it. Seen: one cube on each side, the bin in the middle behind them. STG swaps
the cubes' sides and moves everything outside the seen boxes.
"""

from __future__ import annotations

import math
from types import MappingProxyType

import mujoco
import numpy as np

from shared.sim.physics import Sim
from shared.sim.plan import Move, Segment, Wait
from shared.sim.tasks.base import Sampled, Task
from shared.sim.tasks.layout import sample_layout
from shared.sim.tasks.objects import add_bin, add_free_object
from shared.sim.tasks.pick_place import LIFTED, CubeInBin, describe, in_footprint
from shared.sim.tasks.primitives import CLOSED, OPEN, pick, place, tool_yaw, top_down
from shared.sim.variation import ObjectFamily, Placement, Region, SplitSpec, Variation

MIN_SIDE_GAP = 0.15
"""Least lateral distance of a cube from the bin centre: the fingers must clear the bin's walls."""
WAIT_Z = 0.22
"""Height at which the second arm waits for the first to leave the bin."""


class CubesInBin(Task):
    CUBE = CubeInBin.CUBE
    BIN = ObjectFamily(
        "bin",
        (0.075, 0.075, 0.025),
        unseen_shapes=(),
        unseen_scales=(("large", 1.15, 1.2),),
        container=True,
        scale_z=False,
    )
    """Room for two cubes in opposite corners (never smaller than seen)."""
    SEEN = MappingProxyType(
        {
            "cube_a": Region((0.38, 0.46), (0.16, 0.20)),
            "cube_b": Region((0.38, 0.46), (-0.20, -0.16)),
            "bin": Region((0.48, 0.53), (-0.015, 0.015)),
        }
    )

    @property
    def objects(self) -> tuple[str, ...]:
        return ("cube_a", "cube_b")

    def sample(self, rng: np.random.Generator, split: SplitSpec, sides: tuple[str, ...]) -> Sampled:
        a = self.CUBE.sample(rng, split)
        b = self.CUBE.sample(rng, split, exclude_colours=(a.colour,))
        bin_ = self.BIN.sample(rng, split)
        pos = sample_layout(rng, split, self.SEEN, left_of=("cube_a", "cube_b"), min_dist=0.15, valid=_one_per_side)
        yaw = rng.uniform(-math.pi / 4, math.pi / 4, 2)
        return Sampled(
            objects={"cube_a": a, "cube_b": b, "bin": bin_},
            placements={
                "cube_a": Placement(*pos["cube_a"], yaw=float(yaw[0])),
                "cube_b": Placement(*pos["cube_b"], yaw=float(yaw[1])),
                "bin": Placement(*pos["bin"]),
            },
        )

    def build(self, spec: mujoco.MjSpec, variation: Variation) -> None:
        for name in self.objects:
            add_free_object(spec, name, variation.objects[name], variation.placements[name])
        add_bin(spec, "bin", variation.objects["bin"], variation.placements["bin"])
        self._looks = dict(variation.objects)
        # Subtasks name the cubes by the side they start on (the left one is placed first).
        self._by_side = tuple(sorted(self.objects, key=lambda n: -variation.placements[n].y))

    def instruction(self, variation: Variation) -> str:
        a, b, bin_ = (variation.objects[k] for k in ("cube_a", "cube_b", "bin"))
        names = [describe(c.size, c.colour, "cube" if c.shape == "box" else c.shape) for c in (a, b)]
        return f"put the {names[0]} and the {names[1]} in the {bin_.colour} bin"

    def _picked(self, sim: Sim, name: str) -> bool:
        return sim.grasped(name) and sim.body_pos(name)[2] > self._looks[name].half_extents[2] + LIFTED

    def _in_bin(self, sim: Sim, name: str) -> bool:
        ix, iy, wall_half = self._looks["bin"].half_extents
        p = sim.body_pos(name)
        inside = in_footprint(sim, p, "bin", ix, iy) and p[2] < 2 * wall_half + self._looks[name].half_extents[2]
        return inside and not sim.grasped(name)

    def conditions(self, sim: Sim) -> tuple[bool, ...]:
        left, right = self._by_side
        return self._picked(sim, left), self._picked(sim, right), self._in_bin(sim, left), self._in_bin(sim, right)

    def plan(self, sim: Sim, sides: tuple[str, ...]) -> dict[str, list[Segment]]:
        if set(sides) != {"left", "right"}:
            raise ValueError(f"cubes_in_bin needs a left and a right arm, got {sides}")
        # Each arm takes the cube on its side; the left arm places first.
        first, second = self._by_side
        ix, iy, _ = self._looks["bin"].half_extents

        def slot(sign: float):
            # Opposite corners: the left cube to the back left, the right one to the front right.
            def xy(s: Sim) -> tuple[float, float]:
                p = s.body_pos("bin")
                return float(p[0] + 0.5 * sign * ix), float(p[1] + 0.5 * sign * iy)

            return xy

        def floor(s: Sim) -> float:
            return 0.006

        def left_gone(s: Sim) -> bool:
            tcp = s.tcp("left")[:3, 3]
            return self._in_bin(s, first) and not in_footprint(s, tcp, "bin", ix + 0.03, iy + 0.03)

        def park_left(s: Sim) -> np.ndarray:
            # Out of the right arm's way: back towards the left arm's base.
            p = s.body_pos("bin")
            return top_down((p[0] - 0.12, p[1] + iy + 0.1, WAIT_Z), tool_yaw(s, "left"))

        def wait_pose(s: Sim) -> np.ndarray:
            p = s.body_pos("bin")
            return top_down((p[0] - 0.06, p[1] - iy - 0.08, WAIT_Z), tool_yaw(s, "right"))

        plan_left = pick(first, self._looks[first].half_extents[2], _symmetry(self._looks[first].shape), "left")
        plan_left += place("left", first, slot(1.0), floor, clearance=0.03, carry_z=0.17)
        plan_left.append(Move(park_left, OPEN, speed=0.3))
        plan_right = pick(second, self._looks[second].half_extents[2], _symmetry(self._looks[second].shape), "right")
        plan_right += [Move(wait_pose, CLOSED, speed=0.25), Wait(CLOSED, left_gone)]
        plan_right += place("right", second, slot(-1.0), floor, clearance=0.03, carry_z=0.17)
        return {"left": plan_left, "right": plan_right}


def _symmetry(shape: str) -> float:
    return math.pi / 2 if shape == "box" else math.pi


def _one_per_side(pos: dict[str, tuple[float, float]]) -> bool:
    """One cube on each side of the bin, so that each arm has its own."""
    ya, yb, ybin = pos["cube_a"][1], pos["cube_b"][1], pos["bin"][1]
    return (ya - ybin) * (yb - ybin) < 0 and min(abs(ya - ybin), abs(yb - ybin)) > MIN_SIDE_GAP

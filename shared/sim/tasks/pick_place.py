"""PnP-Easy: put a cube into an open bin; put a mouse-sized block onto a mat."""

from __future__ import annotations

import math
from types import MappingProxyType

import mujoco
import numpy as np

from shared.sim.physics import Sim
from shared.sim.plan import Segment
from shared.sim.tasks.base import Sampled, Task
from shared.sim.tasks.layout import sample_layout
from shared.sim.tasks.objects import add_bin, add_free_object, add_mat
from shared.sim.tasks.primitives import pick, place
from shared.sim.variation import ObjectFamily, Placement, Region, SplitSpec, Variation

LIFTED = 0.03
"""An object counts as picked up once its centre is this far above its resting height and it is held."""


def describe(look_size: str, colour: str, noun: str) -> str:
    """'red cube', or 'small red cube' outside the seen sizes."""
    return f"{look_size} {colour} {noun}" if look_size != "medium" else f"{colour} {noun}"


def in_footprint(sim: Sim, point: np.ndarray, body: str, half_x: float, half_y: float) -> bool:
    """Is `point` (world) within the rectangle +-half_x, +-half_y of `body`'s frame (in xy)?"""
    local = sim.in_body_frame(body, point)
    return abs(local[0]) <= half_x and abs(local[1]) <= half_y


class CubeInBin(Task):
    """Pick the cube and drop it into the bin. Seen: cube left of the bin (larger y)."""

    CUBE = ObjectFamily("cube", (0.028, 0.028, 0.028))
    BIN = ObjectFamily(
        "bin",
        (0.07, 0.07, 0.025),
        seen_shapes=("box",),
        unseen_shapes=(),
        unseen_scales=(("small", 0.86, 0.9), ("large", 1.15, 1.2)),
        container=True,
        scale_z=False,
    )
    SEEN = MappingProxyType({"cube": Region((0.38, 0.50), (0.04, 0.16)), "bin": Region((0.42, 0.50), (-0.14, -0.08))})

    @property
    def objects(self) -> tuple[str, ...]:
        return ("cube",)

    def sample(self, rng: np.random.Generator, split: SplitSpec, sides: tuple[str, ...]) -> Sampled:
        cube = self.CUBE.sample(rng, split)
        bin_ = self.BIN.sample(rng, split)
        pos = sample_layout(rng, split, self.SEEN, left_of=("cube", "bin"), min_dist=0.17)
        return Sampled(
            objects={"cube": cube, "bin": bin_},
            placements={
                "cube": Placement(*pos["cube"], yaw=float(rng.uniform(-math.pi / 4, math.pi / 4))),
                "bin": Placement(*pos["bin"]),
            },
        )

    def build(self, spec: mujoco.MjSpec, variation: Variation) -> None:
        add_free_object(spec, "cube", variation.objects["cube"], variation.placements["cube"])
        add_bin(spec, "bin", variation.objects["bin"], variation.placements["bin"])
        self._cube = variation.objects["cube"]
        self._bin = variation.objects["bin"]

    def instruction(self, variation: Variation) -> str:
        cube, bin_ = variation.objects["cube"], variation.objects["bin"]
        noun = "cube" if cube.shape == "box" else cube.shape
        return f"put the {describe(cube.size, cube.colour, noun)} in the {bin_.colour} bin"

    def conditions(self, sim: Sim) -> tuple[bool, ...]:
        p = sim.body_pos("cube")
        hz = self._cube.half_extents[2]
        held = sim.grasped("cube")
        picked = held and p[2] > hz + LIFTED
        ix, iy, wall_half = self._bin.half_extents
        inside = in_footprint(sim, p, "bin", ix, iy) and p[2] < 2 * wall_half + hz
        return picked, inside and not held

    def plan(self, sim: Sim, sides: tuple[str, ...]) -> dict[str, list[Segment]]:
        side = self.active_side(sim, sides)
        cube_hz = self._cube.half_extents[2]
        symmetry = math.pi / 2 if self._cube.shape == "box" else math.pi

        def bin_xy(s: Sim) -> tuple[float, float]:
            p = s.body_pos("bin")
            return float(p[0]), float(p[1])

        def bin_floor(s: Sim) -> float:
            return 0.006

        return {
            side: pick("cube", cube_hz, symmetry, side)
            + place(side, "cube", bin_xy, bin_floor, clearance=0.03, carry_z=0.17)
        }


class BlockOnMat(Task):
    """Pick the mouse-sized block and lay it on the mat. Seen: mat left of the block."""

    BLOCK = ObjectFamily("block", (0.034, 0.02, 0.017))
    MAT = ObjectFamily(
        "mat",
        (0.085, 0.065, 0.003),
        unseen_shapes=(),
        unseen_scales=(("small", 0.85, 0.9), ("large", 1.15, 1.2)),
        container=True,
        scale_z=False,
    )
    SEEN = MappingProxyType({"block": Region((0.38, 0.50), (-0.16, -0.04)), "mat": Region((0.42, 0.50), (0.06, 0.14))})

    @property
    def objects(self) -> tuple[str, ...]:
        return ("block",)

    def sample(self, rng: np.random.Generator, split: SplitSpec, sides: tuple[str, ...]) -> Sampled:
        block = self.BLOCK.sample(rng, split)
        mat = self.MAT.sample(rng, split)
        pos = sample_layout(rng, split, self.SEEN, left_of=("mat", "block"), min_dist=0.16)
        return Sampled(
            objects={"block": block, "mat": mat},
            placements={
                "block": Placement(*pos["block"], yaw=float(rng.uniform(-0.6, 0.6))),
                "mat": Placement(*pos["mat"], yaw=float(rng.uniform(-0.2, 0.2))),
            },
        )

    def build(self, spec: mujoco.MjSpec, variation: Variation) -> None:
        add_free_object(spec, "block", variation.objects["block"], variation.placements["block"])
        add_mat(spec, "mat", variation.objects["mat"], variation.placements["mat"])
        self._block = variation.objects["block"]
        self._mat = variation.objects["mat"]

    def instruction(self, variation: Variation) -> str:
        block, mat = variation.objects["block"], variation.objects["mat"]
        noun = "block" if block.shape == "box" else "round block"
        return f"place the {describe(block.size, block.colour, noun)} on the {mat.colour} mat"

    def conditions(self, sim: Sim) -> tuple[bool, ...]:
        p = sim.body_pos("block")
        hz = self._block.half_extents[2]
        held = sim.grasped("block")
        picked = held and p[2] > hz + LIFTED
        mx, my, mz = self._mat.half_extents
        resting = abs(p[2] - (2 * mz + hz)) < 0.01 and sim.tilt("block") < 0.3
        on = in_footprint(sim, p, "mat", mx, my) and resting
        return picked, on and not held

    def plan(self, sim: Sim, sides: tuple[str, ...]) -> dict[str, list[Segment]]:
        side = self.active_side(sim, sides)
        hz = self._block.half_extents[2]
        # Grasped across its narrow side: the tool x axis along the block's long (x) axis.
        symmetry = math.pi

        def mat_xy(s: Sim) -> tuple[float, float]:
            p = s.body_pos("mat")
            return float(p[0]), float(p[1])

        def mat_top(s: Sim) -> float:
            return 2 * self._mat.half_extents[2]

        return {side: pick("block", hz, symmetry, side, depth=0.02) + place(side, "block", mat_xy, mat_top)}

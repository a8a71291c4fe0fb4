"""PnP-Hard: insert a thin peg into a square hole with a few millimetres of clearance.

Seen: a 2 x 2 x 9 cm square peg and a 2.9 cm hole (4.5 mm clearance per side), so the peg's yaw must
match the hole's (modulo 90 degrees) as well as its position. OCAG adds round pegs and pegs 1.6 and
2.4 cm thick (2.5 mm clearance).
"""

from __future__ import annotations

import math
from types import MappingProxyType

import mujoco
import numpy as np

from shared.sim.physics import Sim
from shared.sim.plan import Hold, Move, Segment
from shared.sim.tasks.base import Sampled, Task
from shared.sim.tasks.layout import sample_layout
from shared.sim.tasks.objects import add_free_object, add_hole_fixture
from shared.sim.tasks.pick_place import LIFTED
from shared.sim.tasks.primitives import CLOSED, OPEN, RELEASE_STEPS, pick, tool_yaw, top_down
from shared.sim.variation import ObjectFamily, Placement, Region, SplitSpec, Variation

HOLE_HALF = 0.0145
ALIGN_XY = 0.006
ALIGN_HEIGHT = 0.04
ALIGN_YAW = 0.15
INSERTED_DEPTH = 0.025


def _wrap(angle: float, period: float) -> float:
    """`angle` wrapped into [-period/2, period/2)."""
    return (angle + period / 2) % period - period / 2


class PegInHole(Task):
    PEG = ObjectFamily(
        "peg",
        (0.01, 0.01, 0.045),
        unseen_scales=(("thin", 0.8, 0.82), ("thick", 1.18, 1.2)),
        scale_z=False,
    )
    FIXTURE = ObjectFamily(
        "fixture", (0.05, 0.05, 0.025), unseen_shapes=(), seen_scale=(1.0, 1.0), unseen_scales=(), container=True
    )
    SEEN = MappingProxyType(
        {"peg": Region((0.38, 0.48), (0.02, 0.14)), "fixture": Region((0.44, 0.50), (-0.14, -0.06))}
    )

    @property
    def objects(self) -> tuple[str, ...]:
        return ("peg",)

    def sample(self, rng: np.random.Generator, split: SplitSpec, sides: tuple[str, ...]) -> Sampled:
        peg = self.PEG.sample(rng, split)
        fixture = self.FIXTURE.sample(rng, split)
        pos = sample_layout(rng, split, self.SEEN, left_of=("peg", "fixture"), min_dist=0.15)
        return Sampled(
            objects={"peg": peg, "fixture": fixture},
            placements={
                "peg": Placement(*pos["peg"], yaw=float(rng.uniform(-math.pi / 4, math.pi / 4))),
                "fixture": Placement(*pos["fixture"], yaw=float(rng.uniform(-0.3, 0.3))),
            },
        )

    def build(self, spec: mujoco.MjSpec, variation: Variation) -> None:
        add_free_object(spec, "peg", variation.objects["peg"], variation.placements["peg"])
        add_hole_fixture(spec, "fixture", variation.objects["fixture"], variation.placements["fixture"], HOLE_HALF)
        self._peg = variation.objects["peg"]
        self._fixture = variation.objects["fixture"]

    def instruction(self, variation: Variation) -> str:
        peg, fixture = variation.objects["peg"], variation.objects["fixture"]
        kind = "square" if peg.shape == "box" else "round"
        size = "" if peg.size == "medium" else f"{peg.size} "
        return f"insert the {size}{peg.colour} {kind} peg into the hole of the {fixture.colour} block"

    # ---- state -----------------------------------------------------------------------------------

    def _top(self) -> float:
        return 2 * self._fixture.half_extents[2]

    def _peg_bottom(self, sim: Sim) -> float:
        return float(sim.body_pos("peg")[2] - self._peg.half_extents[2] * math.cos(sim.tilt("peg")))

    def _yaw_error(self, sim: Sim) -> float:
        if self._peg.shape != "box":
            return 0.0
        return _wrap(sim.body_yaw("fixture") - sim.body_yaw("peg"), math.pi / 2)

    def conditions(self, sim: Sim) -> tuple[bool, ...]:
        p = sim.body_pos("peg")
        held = sim.grasped("peg")
        picked = held and p[2] > self._peg.half_extents[2] + LIFTED
        xy_err = float(np.linalg.norm(p[:2] - sim.body_pos("fixture")[:2]))
        bottom = self._peg_bottom(sim)
        upright = sim.tilt("peg") < 0.12
        aligned = (
            xy_err < ALIGN_XY
            and self._top() <= bottom <= self._top() + ALIGN_HEIGHT
            and upright
            and abs(self._yaw_error(sim)) < ALIGN_YAW
        )
        inserted = xy_err < HOLE_HALF and bottom < self._top() - INSERTED_DEPTH
        return picked, aligned, inserted

    # ---- expert ----------------------------------------------------------------------------------

    def plan(self, sim: Sim, sides: tuple[str, ...]) -> dict[str, list[Segment]]:
        side = self.active_side(sim, sides)
        peg = self._peg
        symmetry = math.pi / 2 if peg.shape == "box" else math.pi
        top = self._top()
        carry = top + 0.06 + peg.half_extents[2]

        def over_hole(bottom_above_top: float):
            def target(s: Sim) -> np.ndarray:
                tcp = s.tcp(side)
                # Aim the peg (not the tool) at the hole: correct for where the peg sits in the grasp.
                offset = s.body_pos("peg")[:2] - tcp[:2, 3]
                hole = s.body_pos("fixture")[:2]
                tcp_above_bottom = tcp[2, 3] - self._peg_bottom(s)
                yaw = tool_yaw(s, side) + self._yaw_error(s)
                xy = hole - offset
                return top_down((xy[0], xy[1], top + bottom_above_top + tcp_above_bottom), yaw)

            return target

        def away(s: Sim) -> np.ndarray:
            T = s.tcp(side)
            return top_down((T[0, 3], T[1, 3], T[2, 3] + 0.08), tool_yaw(s, side))

        return {
            side: [
                *pick("peg", peg.half_extents[2], symmetry, side, depth=0.025, lift_to=carry),
                Move(over_hole(0.03), CLOSED, speed=0.2),
                Move(over_hole(0.012), CLOSED, speed=0.05, precise=True),
                Hold(CLOSED, 2),
                Move(over_hole(-0.035), CLOSED, speed=0.04, precise=True),
                Hold(OPEN, RELEASE_STEPS),
                Move(away, OPEN, speed=0.2, precise=True),
            ]
        }

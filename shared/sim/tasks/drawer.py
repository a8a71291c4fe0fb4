"""Long-horizon: open a drawer, pick an object, put it in the drawer, close the drawer.

The cabinet's front faces the robot (-x); its drawer slides out towards the robot on a slide joint
(`drawer`, 0 = closed, up to `TRAVEL_MAX`) and has a bar handle the gripper grasps from above with the
fingers closing along x. Seen: cabinet on the right (near the arm), object on the left.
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
from shared.sim.tasks.objects import add_free_object
from shared.sim.tasks.pick_place import LIFTED, describe
from shared.sim.tasks.primitives import CLOSE_STEPS, CLOSED, RELEASE_STEPS, pick, place, top_down
from shared.sim.variation import ObjectFamily, Placement, Region, SplitSpec, Variation

TRAVEL_MAX = 0.16
OPEN_TRAVEL = 0.14
"""How far the expert pulls the drawer."""
OPENED = 0.10
CLOSED_TRAVEL = 0.02
# Cabinet-frame geometry (m). The drawer interior spans these when the drawer is closed.
FRONT_EDGE = -0.11
INTERIOR_X = (-0.102, 0.088)
INTERIOR_Y = 0.108
FLOOR_TOP = 0.017
WALL_TOP = 0.081
HANDLE_X = -0.158
HANDLE_Z = 0.06
ITEM_CLEARANCE_Y = 0.2
"""Least lateral distance between the item and the cabinet centre (cabinet half width 0.13 + item)."""
HANDLE_GRIP = 0.5
"""Gripper opening while approaching the bar: wide enough for it, narrow enough to miss the drawer."""


def add_cabinet(spec: mujoco.MjSpec, look_rgba, placement: Placement) -> None:
    cab = spec.worldbody.add_body(name="cabinet", pos=[placement.x, placement.y, 0.0])
    box = mujoco.mjtGeom.mjGEOM_BOX
    rgba = list(look_rgba)
    cab.add_geom(name="cabinet_top", type=box, pos=[0, 0, 0.105], size=[0.11, 0.13, 0.006], rgba=rgba)
    for s in (-1, 1):
        cab.add_geom(
            name=f"cabinet_side{s:+d}", type=box, pos=[0, s * 0.124, 0.05], size=[0.11, 0.006, 0.05], rgba=rgba
        )
    cab.add_geom(name="cabinet_back", type=box, pos=[0.104, 0, 0.05], size=[0.006, 0.118, 0.05], rgba=rgba)
    drawer = cab.add_body(name="drawer")
    drawer.add_joint(
        name="drawer",
        type=mujoco.mjtJoint.mjJNT_SLIDE,
        axis=[-1, 0, 0],
        range=[0.0, TRAVEL_MAX],
        damping=8.0,
        frictionloss=0.5,
        armature=0.05,
    )
    tray = [0.86, 0.86, 0.84, 1.0]
    drawer.add_geom(name="drawer_floor", type=box, pos=[-0.007, 0, 0.013], size=[0.097, 0.112, 0.004], rgba=tray)
    drawer.add_geom(name="drawer_front", type=box, pos=[-0.108, 0, 0.045], size=[0.006, 0.117, 0.036], rgba=rgba)
    drawer.add_geom(name="drawer_back", type=box, pos=[0.092, 0, 0.045], size=[0.004, 0.112, 0.036], rgba=tray)
    for s in (-1, 1):
        drawer.add_geom(
            name=f"drawer_side{s:+d}", type=box, pos=[-0.007, s * 0.112, 0.045], size=[0.097, 0.004, 0.036], rgba=tray
        )
    metal = [0.55, 0.56, 0.6, 1.0]
    for s in (-1, 1):
        drawer.add_geom(
            name=f"handle_post{s:+d}", type=box, pos=[-0.134, s * 0.04, HANDLE_Z], size=[0.02, 0.005, 0.006], rgba=metal
        )
    drawer.add_geom(name="handle", type=box, pos=[HANDLE_X, 0, HANDLE_Z], size=[0.007, 0.05, 0.007], rgba=metal)


def _clear_of_drawer(pos: dict[str, tuple[float, float]]) -> bool:
    """The item must not stand where the cabinet is or where its drawer slides out."""
    return abs(pos["item"][1] - pos["cabinet"][1]) >= ITEM_CLEARANCE_Y


class DrawerStow(Task):
    ITEM = ObjectFamily("item", (0.022, 0.022, 0.022))
    CABINET = ObjectFamily(
        "cabinet", (0.11, 0.13, 0.055), unseen_shapes=(), seen_scale=(1.0, 1.0), unseen_scales=(), container=True
    )
    SEEN = MappingProxyType(
        {"item": Region((0.36, 0.46), (0.08, 0.16)), "cabinet": Region((0.55, 0.58), (-0.12, -0.08))}
    )
    BEYOND = MappingProxyType({"cabinet": Region((0.53, 0.59), (0.06, 0.12))})

    @property
    def objects(self) -> tuple[str, ...]:
        return ("item", "drawer")

    def sample(self, rng: np.random.Generator, split: SplitSpec, sides: tuple[str, ...]) -> Sampled:
        item = self.ITEM.sample(rng, split)
        cabinet = self.CABINET.sample(rng, split)
        pos = sample_layout(
            rng, split, self.SEEN, left_of=("item", "cabinet"), min_dist=0.2, beyond=self.BEYOND, valid=_clear_of_drawer
        )
        return Sampled(
            objects={"item": item, "cabinet": cabinet},
            placements={
                "item": Placement(*pos["item"], yaw=float(rng.uniform(-math.pi / 4, math.pi / 4))),
                "cabinet": Placement(*pos["cabinet"]),
            },
        )

    def build(self, spec: mujoco.MjSpec, variation: Variation) -> None:
        add_free_object(spec, "item", variation.objects["item"], variation.placements["item"])
        add_cabinet(spec, variation.objects["cabinet"].rgba, variation.placements["cabinet"])
        self._item = variation.objects["item"]

    def instruction(self, variation: Variation) -> str:
        item = variation.objects["item"]
        noun = "cube" if item.shape == "box" else item.shape
        return f"open the drawer, put the {describe(item.size, item.colour, noun)} inside and close the drawer"

    # ---- state -----------------------------------------------------------------------------------

    def _travel(self, sim: Sim) -> float:
        return sim.joint_qpos("drawer")

    def _in_drawer(self, sim: Sim) -> bool:
        local = sim.body_pos("item") - sim.body_pos("drawer")
        return (
            INTERIOR_X[0] <= local[0] <= INTERIOR_X[1]
            and abs(local[1]) <= INTERIOR_Y
            and local[2] < WALL_TOP + self._item.half_extents[2]
        )

    def conditions(self, sim: Sim) -> tuple[bool, ...]:
        travel = self._travel(sim)
        held = sim.grasped("item")
        picked = held and sim.body_pos("item")[2] > self._item.half_extents[2] + LIFTED
        inside = self._in_drawer(sim)
        return travel > OPENED, picked, inside and not held, inside and travel < CLOSED_TRAVEL

    # ---- expert ----------------------------------------------------------------------------------

    def _handle(self, sim: Sim) -> np.ndarray:
        return sim.body_pos("drawer") + np.array([HANDLE_X, 0.0, HANDLE_Z])

    def _move_drawer(self, side: str, to_travel: float) -> list[Segment]:
        yaw = math.pi / 2  # tool x along world y: the fingers close along x, around the bar

        def above(s: Sim) -> np.ndarray:
            return top_down(self._handle(s) + np.array([0.0, 0.0, 0.08]), yaw)

        def at(s: Sim) -> np.ndarray:
            return top_down(self._handle(s), yaw)

        def moved(s: Sim) -> np.ndarray:
            return top_down(self._handle(s) + np.array([self._travel(s) - to_travel, 0.0, 0.0]), yaw)

        def up(s: Sim) -> np.ndarray:
            T = s.tcp(side)
            return top_down(T[:3, 3] + (0.0, 0.0, 0.08), yaw)

        return [
            Move(above, HANDLE_GRIP, speed=0.3),
            Move(at, HANDLE_GRIP, speed=0.12, precise=True),
            Hold(CLOSED, CLOSE_STEPS),
            Move(moved, CLOSED, speed=0.1, precise=True),
            Hold(HANDLE_GRIP, RELEASE_STEPS),
            Move(up, HANDLE_GRIP, speed=0.2, precise=True),
        ]

    def plan(self, sim: Sim, sides: tuple[str, ...]) -> dict[str, list[Segment]]:
        side = sides[-1] if len(sides) == 1 else ("left" if sim.body_pos("cabinet")[1] > 0 else "right")
        symmetry = math.pi / 2 if self._item.shape == "box" else math.pi

        def drop_xy(s: Sim) -> tuple[float, float]:
            # Middle of the part of the drawer that sticks out of the cabinet.
            d = s.body_pos("drawer")
            cab_x = s.body_pos("cabinet")[0]
            x = 0.5 * ((d[0] + INTERIOR_X[0]) + (cab_x + FRONT_EDGE))
            return float(x), float(d[1])

        def floor(s: Sim) -> float:
            return FLOOR_TOP

        return {
            side: self._move_drawer(side, OPEN_TRAVEL)
            + pick("item", self._item.half_extents[2], symmetry, side)
            + place(side, "item", drop_xy, floor, clearance=0.01, carry_z=0.2)
            + self._move_drawer(side, 0.0)
        }

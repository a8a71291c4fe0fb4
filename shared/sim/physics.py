"""Named accessors on a compiled MuJoCo scene: what tasks, their plans and the stage detector read."""

from __future__ import annotations

import math

import mujoco
import numpy as np
from numpy.typing import NDArray

from shared.sim.poses import pose_matrix

F64 = NDArray[np.float64]


class Sim:
    """Named accessors on a compiled scene, so that subtask code reads like the condition it checks."""

    def __init__(self, model: mujoco.MjModel, data: mujoco.MjData) -> None:
        self.model = model
        self.data = data
        self._finger_geoms = {
            side: {model.geom(f"{side}/pad_a").id, model.geom(f"{side}/pad_b").id}
            for side in ("left", "right")
            if mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, f"{side}/pad_a") >= 0
        }
        self.sides = tuple(self._finger_geoms)
        self._body_ids: dict[str, int] = {}
        self._qpos_adrs: dict[str, int] = {}

    def _body(self, name: str) -> int:
        # Name lookups through MuJoCo's named accessors cost microseconds; ids are cached per scene.
        bid = self._body_ids.get(name)
        if bid is None:
            bid = self._body_ids[name] = self.model.body(name).id
        return bid

    def _qpos_adr(self, joint: str) -> int:
        adr = self._qpos_adrs.get(joint)
        if adr is None:
            adr = self._qpos_adrs[joint] = int(self.model.joint(joint).qposadr[0])
        return adr

    def body_pos(self, name: str) -> F64:
        return self.data.xpos[self._body(name)].copy()

    def in_body_frame(self, name: str, point: F64) -> F64:
        """World `point` (3,) in the frame of body `name`."""
        b = self._body(name)
        # (p - x) @ R is R^T (p - x); xmat is R row-major.
        return (point - self.data.xpos[b]) @ self.data.xmat[b].reshape(3, 3)

    def body_yaw(self, name: str) -> float:
        R = self.data.xmat[self._body(name)]
        return math.atan2(R[3], R[0])

    def tilt(self, name: str) -> float:
        """Angle (rad) between the body's z axis and the world's."""
        return math.acos(min(1.0, max(-1.0, float(self.data.xmat[self._body(name)][8]))))

    def tcp(self, side: str) -> F64:
        s = self.model.site(f"{side}/tcp").id
        return pose_matrix(self.data.site_xmat[s], self.data.site_xpos[s])

    def joint_qpos(self, name: str) -> float:
        return float(self.data.qpos[self._qpos_adr(name)])

    def gripper_opening(self, side: str) -> float:
        q = self.data.qpos[self._qpos_adr(f"{side}/finger_a")] + self.data.qpos[self._qpos_adr(f"{side}/finger_b")]
        return float(q / 0.09)

    def _touching(self, body: str) -> set[int]:
        """Ids of the geoms in contact with any geom of `body`."""
        n = self.data.ncon
        if n == 0:
            return set()
        pairs = self.data.contact.geom[:n]
        owner = self.model.geom_bodyid[pairs]
        bid = self._body(body)
        return set(pairs[:, 1][owner[:, 0] == bid].tolist()) | set(pairs[:, 0][owner[:, 1] == bid].tolist())

    def finger_contacts(self, body: str) -> set[str]:
        """Sides whose finger pads touch any geom of `body`."""
        touched = self._touching(body)
        return {side for side, pads in self._finger_geoms.items() if pads & touched}

    def grasped(self, body: str, side: str | None = None) -> bool:
        """Both pads of one hand (or of `side`) touch `body`."""
        touched = self._touching(body)
        sides = (side,) if side else tuple(self._finger_geoms)
        return any(self._finger_geoms[s] <= touched for s in sides)

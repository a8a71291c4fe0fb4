"""Differential inverse kinematics for one arm, with mink, on the arm's own kinematic model.

The solver holds a configuration of `assets/arm.xml` alone (base at the origin), so the scene's objects
never enter the QP, and one arm model serves every mounted arm: targets are given in the arm's base
frame. Each call warm-starts from the previous solution, which keeps successive solutions on one
branch of the redundant arm (smooth joint targets for the recorded actions); a light posture task
toward the home configuration fixes the null space. A soft elbow task pulls the elbow out to the side
of the arm (like a person's), out of the head camera's line of sight to the table; a last iteration
without it removes the small tool error that the trade-off leaves.
"""

from __future__ import annotations

from pathlib import Path

import mink
import mujoco
import numpy as np
from numpy.typing import NDArray

ARM_XML = Path(__file__).with_name("assets") / "arm.xml"
N_ARM_JOINTS = 7


class ArmIK:
    """Joint targets (7,) that put the arm's `tcp` site at a pose given in the arm's base frame."""

    def __init__(
        self,
        home: NDArray[np.float64],
        elbow: NDArray[np.float64],
        *,
        max_iters: int = 3,
        pos_tol: float = 5e-4,
        rot_tol: float = 5e-3,
        max_step: float = 0.3,
    ) -> None:
        self.model = mujoco.MjModel.from_xml_path(str(ARM_XML))
        self.config = mink.Configuration(self.model)
        self.max_iters = max_iters
        self.pos_tol = pos_tol
        self.rot_tol = rot_tol
        self.max_step = max_step
        self._frame = mink.FrameTask("tcp", "site", position_cost=1.0, orientation_cost=0.3, lm_damping=1e-4)
        self._elbow = mink.FrameTask("link4", "body", position_cost=0.05, orientation_cost=0.0)
        self._elbow.set_target(mink.SE3.from_translation(np.asarray(elbow, dtype=np.float64)))
        self._posture = mink.PostureTask(self.model, cost=1e-3)
        self._q_home = self._full(np.asarray(home, dtype=np.float64))
        self._posture.set_target(self._q_home)
        self._limits = [mink.ConfigurationLimit(self.model)]
        self._shaped = [self._frame, self._elbow, self._posture]
        self._exact = [self._frame, self._posture]
        self.reset(home)

    def _full(self, arm_q: NDArray[np.float64]) -> NDArray[np.float64]:
        q = np.zeros(self.model.nq)
        q[:N_ARM_JOINTS] = arm_q
        return q

    def reset(self, arm_q: NDArray[np.float64]) -> None:
        """Warm start from the measured joints (start of an episode)."""
        self.config.update(self._full(np.asarray(arm_q, dtype=np.float64)))

    def solve(self, target_base: NDArray[np.float64]) -> NDArray[np.float64]:
        """(4, 4) tcp target in the base frame -> (7,) joint targets (best effort if unreachable)."""
        self._frame.set_target(mink.SE3.from_matrix(np.asarray(target_base, dtype=np.float64)))
        for it in range(self.max_iters):
            err = self._frame.compute_error(self.config)
            if np.linalg.norm(err[:3]) < self.pos_tol and np.linalg.norm(err[3:]) < self.rot_tol:
                break
            tasks = self._shaped if it == 0 else self._exact
            # dt = 1: the QP step is the whole correction (a Gauss-Newton step on the pose error).
            dq = mink.solve_ik(self.config, tasks, 1.0, "daqp", damping=1e-4, limits=self._limits)
            # A far target (or a random action) must not make the arm jump: cap the joint step.
            biggest = np.abs(dq).max()
            if biggest > self.max_step:
                dq *= self.max_step / biggest
            self.config.integrate_inplace(dq, 1.0)
        return self.config.q[:N_ARM_JOINTS].copy()

    def tcp_pose(self) -> NDArray[np.float64]:
        """(4, 4) tcp pose of the current solution in the base frame."""
        return self.config.get_transform_frame_to_world("tcp", "site").as_matrix()

"""Differential inverse kinematics for one arm, with mink, on the arm's own kinematic model.

The solver holds a configuration of `assets/arm.xml` alone (base at the origin), so the scene's objects
never enter the QP, and one arm model serves every mounted arm: targets are given in the arm's base
frame. Each call warm-starts from the previous solution, which keeps successive solutions on one
branch of the redundant arm (smooth joint targets for the recorded actions).

One mink QP per call: the tool pose is an equality constraint (each step goes exactly to the linearised
target), and the objective, in the remaining null space, pulls the elbow out to the side of the arm
(like a person's, out of the head camera's line of sight to the table) plus a light posture term.
Joint limits are enforced by clamping after the step instead of QP inequalities, and the step is capped,
so a far or random target moves the arm gradually instead of making it jump. This is about 3x cheaper
than mink's default soft tasks with configuration limits over several iterations (measured 0.12 vs
0.44 ms per call), which is what keeps the env within its throughput budget
(`benchmarks/sim_throughput.py`).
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
        max_iters: int = 2,
        pos_tol: float = 2e-3,
        rot_tol: float = 2e-2,
        max_step: float = 0.3,
    ) -> None:
        self.model = mujoco.MjModel.from_xml_path(str(ARM_XML))
        self.config = mink.Configuration(self.model)
        self.max_iters = max_iters
        self.pos_tol = pos_tol
        self.rot_tol = rot_tol
        self.max_step = max_step
        self._frame = mink.FrameTask("tcp", "site", position_cost=1.0, orientation_cost=1.0, lm_damping=1e-4)
        self._elbow = mink.FrameTask("link4", "body", position_cost=0.05, orientation_cost=0.0)
        self._elbow.set_target(mink.SE3.from_translation(np.asarray(elbow, dtype=np.float64)))
        self._posture = mink.PostureTask(self.model, cost=1e-3)
        self._posture.set_target(self._full(np.asarray(home, dtype=np.float64)))
        self._lo = self.model.jnt_range[:, 0].copy()
        self._hi = self.model.jnt_range[:, 1].copy()
        self.reset(home)

    def _full(self, arm_q: NDArray[np.float64]) -> NDArray[np.float64]:
        q = np.zeros(self.model.nq)
        q[:N_ARM_JOINTS] = arm_q
        return q

    def reset(self, arm_q: NDArray[np.float64]) -> None:
        """Warm start from the measured joints (start of an episode)."""
        self.config.update(self._full(np.asarray(arm_q, dtype=np.float64)))

    def _step(self) -> NDArray[np.float64]:
        try:
            return mink.solve_ik(
                self.config,
                [self._elbow, self._posture],
                1.0,
                "daqp",
                damping=1e-4,
                limits=[],
                constraints=[self._frame],
            )
        except mink.NoSolutionFound:
            # Singular constraint (e.g. arm stretched out): fall back to the tool pose as a soft task.
            return mink.solve_ik(
                self.config, [self._frame, self._elbow, self._posture], 1.0, "daqp", damping=1e-3, limits=[]
            )

    def solve(self, target_base: NDArray[np.float64]) -> NDArray[np.float64]:
        """(4, 4) tcp target in the base frame -> (7,) joint targets (best effort if unreachable)."""
        self._frame.set_target(mink.SE3.from_matrix(np.asarray(target_base, dtype=np.float64)))
        for _ in range(self.max_iters):
            dq = self._step()
            biggest = np.abs(dq).max()
            if biggest > self.max_step:
                dq *= self.max_step / biggest
            q = self.config.q.copy()
            mujoco.mj_integratePos(self.model, q, dq, 1.0)
            self.config.update(np.clip(q, self._lo, self._hi))
            err = self._frame.compute_error(self.config)
            if np.linalg.norm(err[:3]) < self.pos_tol and np.linalg.norm(err[3:]) < self.rot_tol:
                break
        return self.config.q[:N_ARM_JOINTS].copy()

    def tcp_pose(self) -> NDArray[np.float64]:
        """(4, 4) tcp pose of the current solution in the base frame."""
        return self.config.get_transform_frame_to_world("tcp", "site").as_matrix()

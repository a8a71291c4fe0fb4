"""Differential inverse kinematics for one arm, on the arm's own kinematic model.

The solver holds a copy of `assets/arm.xml` alone (base at the origin), so the scene's objects never
enter it, and one arm model serves every mounted arm: targets are given in the arm's base frame. Each
call warm-starts from the previous solution, which keeps successive solutions on one branch of the
redundant arm (smooth joint targets for the recorded actions).

Each iteration solves one equality-constrained least-squares problem:

    min_dq  w_e^2 |J_e dq - e_e|^2 + w_p^2 |dq - (q_home - q)|^2 + lambda |dq|^2
    s.t.    J_t dq = e_t

the tool pose is a hard constraint (every step goes to the linearised target), and in its null space
the elbow is pulled out to the side of the arm (like a person's, out of the head camera's line of
sight to the table) with a light posture term. Joint limits are enforced by clamping after the step,
and the step is capped, so a far or random target moves the arm gradually instead of making it jump.

Two solvers: ``"kkt"`` (default) solves the KKT system of this problem with MuJoCo's Jacobians and
Cholesky factorisations (by the Schur complement of the constraint); ``"mink"`` states it with the
`mink` library (FrameTask as an equality constraint, elbow FrameTask and PostureTask as objectives) and
solves it as a QP. mink measures its errors as SE(3) logarithms rather than position and rotation
vectors, so the two agree exactly on the tool step and reach the same targets, while their null-space
(elbow) motions differ slightly (tests in tests/sim_env/test_sim_control.py). The default is the KKT
solve for speed: measured 0.07 vs 0.13 ms per call warm, and 0.25 vs 0.40 ms CPU per arm and step inside
the env loop (cold caches after rendering), which is the difference between meeting and missing the
env's 25% overhead budget over raw physics + rendering (`benchmarks/sim_throughput.py`; numbers in
docs/sim.md).
"""

from __future__ import annotations

import functools
from pathlib import Path
from typing import Literal

import mink
import mujoco
import numpy as np
from numpy.typing import NDArray

ARM_XML = Path(__file__).with_name("assets") / "arm.xml"
N_ARM_JOINTS = 7
Solver = Literal["kkt", "mink"]

ELBOW_WEIGHT = 0.05
POSTURE_WEIGHT = 1e-3
DAMPING = 1e-4
_CONSTRAINT_SLACK = 1e-9
"""Keeps the constraint's Schur complement invertible at singular configurations (the constraint then
yields a little)."""


@functools.cache
def _arm_spec_xml() -> str:
    spec = mujoco.MjSpec.from_file(str(ARM_XML))
    # The fingers do not move the tool frame: without them the problem has exactly the 7 arm joints.
    for name in ("finger_a", "finger_b"):
        spec.delete(spec.body(name))
    for act in list(spec.actuators):
        if act.name.startswith("finger"):
            spec.delete(act)
    spec.compile()
    return spec.to_xml()


def arm_kinematics_model() -> mujoco.MjModel:
    """`assets/arm.xml` without its fingers (nq = nv = 7), a fresh model per call."""
    return mujoco.MjModel.from_xml_string(_arm_spec_xml())


class ArmIK:
    """Joint targets (7,) that put the arm's `tcp` site at a pose given in the arm's base frame."""

    def __init__(
        self,
        home: NDArray[np.float64],
        elbow: NDArray[np.float64],
        *,
        solver: Solver = "kkt",
        max_iters: int = 2,
        pos_tol: float = 2e-3,
        rot_tol: float = 2e-2,
        max_step: float = 0.3,
        elbow_weight: float = ELBOW_WEIGHT,
        posture_weight: float = POSTURE_WEIGHT,
    ) -> None:
        if solver not in ("kkt", "mink"):
            raise ValueError(f"solver must be 'kkt' or 'mink', got {solver!r}")
        self.solver = solver
        self.model = arm_kinematics_model()
        self.data = mujoco.MjData(self.model)
        self.max_iters = max_iters
        self.pos_tol = pos_tol
        self.rot_tol = rot_tol
        self.max_step = max_step
        self.elbow_weight = elbow_weight
        self.posture_weight = posture_weight
        self._home = np.asarray(home, dtype=np.float64).copy()
        self._elbow_target = np.asarray(elbow, dtype=np.float64).copy()
        self._lo = self.model.jnt_range[:, 0].copy()
        self._hi = self.model.jnt_range[:, 1].copy()
        self._tcp = self.model.site("tcp").id
        self._elbow = self.model.body("link4").id
        # Row blocks of one (6, 7) array, so MuJoCo writes the tool Jacobian in place.
        self._jt = np.zeros((6, N_ARM_JOINTS))
        self._je = np.zeros((3, N_ARM_JOINTS))
        self._rhs = np.zeros((7, N_ARM_JOINTS))
        self._sol = np.zeros((7, N_ARM_JOINTS))
        self._quat = np.zeros(4)
        self._rot = np.zeros(3)
        self._target_pos = np.zeros(3)
        self._target_quat = np.array([1.0, 0.0, 0.0, 0.0])
        if solver == "mink":
            self._config = mink.Configuration(self.model)
            self._frame = mink.FrameTask("tcp", "site", position_cost=1.0, orientation_cost=1.0)
            self._elbow_task = mink.FrameTask("link4", "body", position_cost=elbow_weight, orientation_cost=0.0)
            self._elbow_task.set_target(mink.SE3.from_translation(self._elbow_target))
            self._posture = mink.PostureTask(self.model, cost=posture_weight)
            self._posture.set_target(self._home)
        self.reset(self._home)

    @property
    def q(self) -> NDArray[np.float64]:
        """(7,) the current solution."""
        return self.data.qpos.copy()

    def reset(self, arm_q: NDArray[np.float64]) -> None:
        """Warm start from the measured joints (start of an episode)."""
        self._set(np.asarray(arm_q, dtype=np.float64))

    def _set(self, arm_q: NDArray[np.float64]) -> None:
        self.data.qpos[:] = arm_q
        mujoco.mj_kinematics(self.model, self.data)
        mujoco.mj_comPos(self.model, self.data)
        if self.solver == "mink":
            self._config.update(self.data.qpos)

    def _tool_error(self) -> NDArray[np.float64]:
        """(6,) position error and world-frame rotation vector from the tool to its target."""
        d = self.data
        e = np.empty(6)
        e[:3] = self._target_pos - d.site_xpos[self._tcp]
        mujoco.mju_mat2Quat(self._quat, d.site_xmat[self._tcp])
        # subQuat gives the rotation from the current to the target orientation in the tool frame.
        mujoco.mju_subQuat(self._rot, self._target_quat, self._quat)
        e[3:] = d.site_xmat[self._tcp].reshape(3, 3) @ self._rot
        return e

    def _kkt_step(self) -> NDArray[np.float64]:
        """The KKT system's solution by its Schur complement: with A the (SPD) objective Hessian and b its
        gradient term, dq = A^-1 (b - J^T mu) where (J A^-1 J^T + slack) mu = J A^-1 b - e_t. Two small
        Cholesky solves in MuJoCo's C (`mju_cholFactor` / `mju_cholSolve`) instead of one LU solve of the
        13 x 13 system through numpy: the same dq to 1e-14, 20 us less per call in the env loop."""
        m, d, n = self.model, self.data, N_ARM_JOINTS
        J, Je = self._jt, self._je
        mujoco.mj_jacSite(m, d, J[:3], J[3:], self._tcp)
        mujoco.mj_jacBody(m, d, Je, None, self._elbow)
        w_e2, w_p2 = self.elbow_weight**2, self.posture_weight**2
        A = w_e2 * (Je.T @ Je)
        A.flat[:: n + 1] += w_p2 + DAMPING
        rhs, sol = self._rhs, self._sol  # rows: J's six, then b
        rhs[:6] = J
        rhs[6] = w_e2 * (Je.T @ (self._elbow_target - d.xpos[self._elbow])) + w_p2 * (self._home - d.qpos)
        mujoco.mju_cholFactor(A, 0.0)
        for i in range(7):
            mujoco.mju_cholSolve(sol[i], A, rhs[i])
        a_inv_jt, a_inv_b = sol[:6], sol[6]
        S = J @ a_inv_jt.T
        S.flat[:: 6 + 1] += _CONSTRAINT_SLACK  # its diagonal
        mujoco.mju_cholFactor(S, 0.0)
        mu = np.empty(6)
        mujoco.mju_cholSolve(mu, S, J @ a_inv_b - self._tool_error())
        return a_inv_b - mu @ a_inv_jt

    def _mink_step(self) -> NDArray[np.float64]:
        tasks = [self._elbow_task, self._posture]
        try:
            dq = mink.solve_ik(self._config, tasks, 1.0, "daqp", damping=DAMPING, limits=[], constraints=[self._frame])
        except mink.NoSolutionFound:
            # Singular constraint (e.g. arm stretched out): fall back to the tool pose as a soft task.
            dq = mink.solve_ik(self._config, [self._frame, *tasks], 1.0, "daqp", damping=1e-3, limits=[])
        return dq

    def solve(self, target_base: NDArray[np.float64]) -> NDArray[np.float64]:
        """(4, 4) tcp target in the base frame -> (7,) joint targets (best effort if unreachable)."""
        target = np.asarray(target_base, dtype=np.float64)
        quat = np.empty(4)
        mujoco.mju_mat2Quat(quat, np.ascontiguousarray(target[:3, :3]).ravel())
        return self.solve_pos_quat(target[:3, 3], quat)

    def solve_pos_quat(self, pos: NDArray[np.float64], quat: NDArray[np.float64]) -> NDArray[np.float64]:
        """`solve` of the target position (3,) and unit quaternion (4,, w first) in the base frame (the
        env's per-step path: no 4 x 4 matrices built and taken apart again)."""
        self._target_pos[:] = pos
        self._target_quat[:] = quat
        if self.solver == "mink":
            self._frame.set_target(mink.SE3(np.concatenate([self._target_quat, self._target_pos])))
        for _ in range(self.max_iters):
            dq = self._kkt_step() if self.solver == "kkt" else self._mink_step()
            biggest = np.abs(dq).max()
            if biggest > self.max_step:
                dq *= self.max_step / biggest
            # Hinge joints: the configuration is the joint vector, so integrating is adding.
            self._set(np.clip(self.data.qpos + dq, self._lo, self._hi))
            e = self._tool_error()
            if e[:3] @ e[:3] < self.pos_tol**2 and e[3:] @ e[3:] < self.rot_tol**2:
                break
        return self.q

    def tcp_pose(self) -> NDArray[np.float64]:
        """(4, 4) tcp pose of the current solution in the base frame."""
        T = np.eye(4)
        T[:3, :3] = self.data.site_xmat[self._tcp].reshape(3, 3)
        T[:3, 3] = self.data.site_xpos[self._tcp]
        return T

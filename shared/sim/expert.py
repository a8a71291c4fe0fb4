"""The scripted expert: a task's plan of tool-pose segments, played back with smooth timing and noise.

A plan is a list of `Segment`s per side. A `Move` goes from the current commanded tool pose to a
target (a world pose, or a function of the simulator state evaluated when the segment starts, so
grasps aim at where the object is then) along a minimum-jerk profile; a `Hold` keeps the pose for a
few steps while the gripper acts; a `Wait` holds until a condition on the state. Sides without a plan
hold their initial pose.

Noise (``noise`` in [0, 1], 0 = deterministic): on segments not marked ``precise`` (transit moves),
the end pose is displaced by N(0, (2 cm * noise)^2) per axis and N(0, (0.1 rad * noise)^2) in yaw,
the path wobbles by a smooth AR(1) offset of 1 cm * noise that vanishes at both ends, and the segment
speed is scaled by exp(N(0, (0.15 * noise)^2)). Precise segments (final approach, grasp, release)
stay exact, so the following segment corrects the transit error, as a human demonstrator would.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any, Protocol

import numpy as np
from numpy.typing import NDArray

from shared.core.geometry import axis_angle_to_matrix, matrix_to_axis_angle
from shared.sim.physics import Sim
from shared.sim.plan import Hold, Segment, Wait
from shared.sim.robots import BoundRobot, RobotSpec
from shared.sim.tasks.base import Task, TaskSpec

F64 = NDArray[np.float64]

_ANGULAR_SPEED = 1.5  # rad/s, average over a move
_WOBBLE_RHO = 0.85


def min_jerk(s: float) -> float:
    """Minimum-jerk time scaling: 0 -> 0, 1 -> 1, zero velocity and acceleration at both ends."""
    s = min(max(s, 0.0), 1.0)
    return s**3 * (10 - 15 * s + 6 * s * s)


def interpolate_pose(a: F64, b: F64, s: float) -> F64:
    """Pose between `a` (s=0) and `b` (s=1): linear position, geodesic rotation."""
    out = np.eye(4)
    out[:3, 3] = (1 - s) * a[:3, 3] + s * b[:3, 3]
    rel = matrix_to_axis_angle(a[:3, :3].T @ b[:3, :3])
    out[:3, :3] = a[:3, :3] @ axis_angle_to_matrix(s * rel)
    return out


def _yaw_rotation(angle: float) -> F64:
    c, s = math.cos(angle), math.sin(angle)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


class _Track:
    """Playback of one side's plan."""

    def __init__(self, segments: list[Segment], start: F64, rng: np.random.Generator, noise: float, dt: float):
        self.segments = list(segments)
        self.index = -1
        self.pose = start.copy()
        self.grip = 1.0
        self.rng = rng
        self.noise = noise
        self.dt = dt
        self._k = 0
        self._n = 0
        self._from = start
        self._to = start
        self._wobble = np.zeros(3)
        self._noisy = False

    @property
    def done(self) -> bool:
        return self.index >= len(self.segments)

    def _start_next(self, sim: Sim) -> None:
        self.index += 1
        self._k = 0
        if self.done:
            return
        seg = self.segments[self.index]
        self._from = self.pose.copy()
        self.grip = seg.grip
        if isinstance(seg, Hold | Wait):
            self._to = self._from
            self._n = seg.steps if isinstance(seg, Hold) else seg.max_steps
            self._noisy = False
            return
        target = seg.target(sim) if callable(seg.target) else np.asarray(seg.target, dtype=np.float64)
        target = np.array(target, dtype=np.float64)
        self._noisy = self.noise > 0 and not seg.precise
        speed = seg.speed
        if self._noisy:
            target[:3, 3] += self.rng.normal(0.0, 0.02 * self.noise, 3)
            target[:3, :3] = _yaw_rotation(self.rng.normal(0.0, 0.1 * self.noise)) @ target[:3, :3]
            speed *= math.exp(self.rng.normal(0.0, 0.15 * self.noise))
        self._to = target
        dist = float(np.linalg.norm(target[:3, 3] - self._from[:3, 3]))
        ang = float(np.linalg.norm(matrix_to_axis_angle(self._from[:3, :3].T @ target[:3, :3])))
        duration = max(dist / speed, ang / _ANGULAR_SPEED)
        self._n = max(seg.min_steps, math.ceil(duration / self.dt))
        self._wobble = np.zeros(3)

    def step(self, sim: Sim) -> tuple[F64, float]:
        seg = None if self.done else self.segments[self.index] if self.index >= 0 else None
        if isinstance(seg, Wait) and seg.until(sim):
            self._k = self._n
        while not self.done and self._k >= self._n:
            self._start_next(sim)
        if self.done:
            return self.pose, self.grip
        self._k += 1
        s = self._k / self._n
        pose = interpolate_pose(self._from, self._to, min_jerk(s))
        if self._noisy:
            self._wobble = _WOBBLE_RHO * self._wobble + math.sqrt(1 - _WOBBLE_RHO**2) * self.rng.normal(
                0.0, 0.01 * self.noise, 3
            )
            pose[:3, 3] += math.sin(math.pi * s) * self._wobble
        self.pose = pose
        return pose, self.grip


class ExpertHost(Protocol):
    """What the expert reads from its env (`shared.sim.env.TandemEnv` is one)."""

    sim: Sim
    bound_robot: BoundRobot
    task_impl: Task
    robot: RobotSpec
    task: TaskSpec
    control_dt: float
    episode: int


class Expert:
    """Scripted expert for one env: ``act(obs, info)`` gives the next native action.

    It re-plans when the env starts a new episode, reading the simulator directly (privileged state);
    `obs` and `info` are accepted for the policy-like call signature.
    """

    def __init__(self, env: ExpertHost, noise: float = 0.0, seed: int | None = None, start_segment: int = 0) -> None:
        if not 0.0 <= noise <= 1.0:
            raise ValueError(f"expert noise must be in [0, 1], got {noise}")
        if start_segment < 0:
            raise ValueError(f"expert start_segment must be >= 0, got {start_segment}")
        self.env = env
        # Plans start at this segment: resumes a task part-way (a takeover once some subtasks are done).
        self.start_segment = start_segment
        self.noise = noise
        self.rng = np.random.default_rng(seed)
        self._episode = -1
        self._tracks: dict[str, _Track] = {}
        self._hold: dict[str, tuple[F64, float]] = {}

    def _replan(self) -> None:
        env = self.env
        sim = env.sim
        ee = env.bound_robot.ee_world()
        plans = {s: segs[self.start_segment :] for s, segs in env.task_impl.plan(sim, env.robot.sides).items()}
        unknown = set(plans) - set(env.robot.sides)
        if unknown:
            raise ValueError(f"task {env.task.name} planned for sides {sorted(unknown)} the robot lacks")
        self._tracks = {s: _Track(plans[s], ee[s], self.rng, self.noise, env.control_dt) for s in plans}
        self._hold = {s: (ee[s], 1.0) for s in env.robot.sides if s not in plans}
        self._episode = env.episode

    @property
    def done(self) -> bool:
        """True once every side has played its whole plan."""
        return all(t.done for t in self._tracks.values())

    def act(self, obs: Mapping[str, Any] | None = None, info: Mapping[str, Any] | None = None) -> F64:
        if self._episode != self.env.episode:
            self._replan()
        targets = dict(self._hold)
        for side, track in self._tracks.items():
            targets[side] = track.step(self.env.sim)
        return self.env.bound_robot.action_from_targets(targets).astype(np.float32)

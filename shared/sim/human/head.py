"""The egocentric head camera: a person standing at the table who walks a little, bobs and turns.

`head_pose` is a pure function of the clip's `HeadMotion` and time; it returns the camera pose in the
world in MuJoCo's camera convention (x right, y up, looking along -z), which is also what the env
reports as ``info["cam_world"]["head"]``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

F64 = NDArray[np.float64]


@dataclass(frozen=True)
class HeadMotion:
    """One clip's head trajectory: a base stance, a slow walk, a bob and a turn (all seeded)."""

    stance: tuple[float, float, float] = (0.02, 0.0, 0.50)
    """Eye position (m, world) at t = 0; the table top is z = 0 and the robot mount the origin. The
    person stands close over the workspace, as egocentric manipulation videos are framed."""
    look_at: tuple[float, float, float] = (0.44, 0.0, 0.0)
    walk_velocity: tuple[float, float] = (0.0, 0.03)
    """Slow drift in the table plane (m/s)."""
    bob_amplitude: float = 0.012
    bob_hz: float = 1.8
    turn_amplitude: float = 0.12
    """Peak yaw of the gaze away from ``look_at`` (rad)."""
    turn_hz: float = 0.25
    phase: float = 0.0

    @staticmethod
    def sample(rng: np.random.Generator) -> HeadMotion:
        speed = rng.uniform(0.01, 0.05)
        heading = rng.uniform(-np.pi, np.pi)
        return HeadMotion(
            stance=(rng.uniform(-0.04, 0.08), rng.uniform(-0.08, 0.08), rng.uniform(0.44, 0.56)),
            look_at=(rng.uniform(0.40, 0.48), rng.uniform(-0.05, 0.05), 0.0),
            walk_velocity=(0.3 * speed * np.cos(heading), speed * np.sin(heading)),
            bob_amplitude=rng.uniform(0.006, 0.018),
            bob_hz=rng.uniform(1.5, 2.2),
            turn_amplitude=rng.uniform(0.05, 0.16),
            turn_hz=rng.uniform(0.15, 0.35),
            phase=rng.uniform(0.0, 2 * np.pi),
        )


def head_pose(motion: HeadMotion, t: float) -> F64:
    """(4, 4) world pose of the head camera at time ``t`` seconds."""
    eye = np.array(motion.stance, dtype=np.float64)
    eye[:2] += np.asarray(motion.walk_velocity) * t
    eye[2] += motion.bob_amplitude * np.sin(2 * np.pi * motion.bob_hz * t + motion.phase)
    target = np.array(motion.look_at, dtype=np.float64)
    yaw = motion.turn_amplitude * np.sin(2 * np.pi * motion.turn_hz * t + 0.5 * motion.phase)
    gaze = target - eye
    c, s = np.cos(yaw), np.sin(yaw)
    gaze[:2] = [c * gaze[0] - s * gaze[1], s * gaze[0] + c * gaze[1]]
    forward = gaze / np.linalg.norm(gaze)
    right = np.cross(forward, [0.0, 0.0, 1.0])
    right /= np.linalg.norm(right)
    up = np.cross(right, forward)
    T = np.eye(4)
    T[:3, :3] = np.stack([right, up, -forward], axis=1)
    T[:3, 3] = eye
    return T

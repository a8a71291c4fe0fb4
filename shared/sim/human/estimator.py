"""Simulated hand-pose recovery: true hand poses -> noisy estimates with a per-frame confidence.

Stands in for the paper's HaMeR / SLAM pipeline. Every clip gets a quality, drawn from the seed:
``good`` (mm-level noise, confidence around 0.9), ``unreliable`` (cm-level noise and a drifting bias,
confidence below 0.4) or ``missing`` (no pose at all: NaN, confidence 0). Within a clip a frame whose
wrist is outside the image is also missing. Curation routes clips on the confidence alone; the true
quality is recorded as ground truth for benchmarks.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal

import numpy as np
from numpy.typing import NDArray

from shared.core.geometry import axis_angle_to_matrix, matrix_to_pose6

F64 = NDArray[np.float64]
PoseQuality = Literal["good", "unreliable", "missing"]
HAND_DIM = 21  # wrist pose 6 + five fingertips 15


@dataclass(frozen=True)
class NoiseLevel:
    position: float
    """White noise std of the wrist position (m)."""
    rotation: float
    """White noise std of the wrist rotation (rad, per axis)."""
    fingertips: float
    """White noise std of each fingertip coordinate (m)."""
    bias: float
    """Stationary std of a slowly drifting wrist-position bias (AR(1), m)."""
    confidence: tuple[float, float]
    """Range of the clip's base confidence; frames jitter around it."""
    dropout: float = 0.0
    """Probability that a visible frame still has no estimate."""


@dataclass(frozen=True)
class EstimatorConfig:
    unreliable_fraction: float = 0.2
    missing_fraction: float = 0.1
    good: NoiseLevel = field(default_factory=lambda: NoiseLevel(0.004, 0.03, 0.003, 0.004, (0.82, 0.97), dropout=0.01))
    unreliable: NoiseLevel = field(
        default_factory=lambda: NoiseLevel(0.04, 0.35, 0.02, 0.04, (0.08, 0.40), dropout=0.15)
    )
    confidence_jitter: float = 0.03
    bias_correlation: float = 0.9

    def __post_init__(self) -> None:
        fractions = (self.unreliable_fraction, self.missing_fraction)
        if min(fractions) < 0 or sum(fractions) > 1:
            raise ValueError(f"unreliable and missing fractions must be >= 0 with sum <= 1, got {fractions}")


_ACTIVE: list[EstimatorConfig] = [EstimatorConfig()]


def configure(config: EstimatorConfig) -> EstimatorConfig:
    """Use ``config`` for every human episode reset from now on and return the previous config.

    Process-wide on purpose: the env builds the hand from the one registered ``human`` robot, so this is
    how a generator run (``--unreliable-fraction``, ``--missing-fraction``) reaches it.
    """
    previous = _ACTIVE[0]
    _ACTIVE[0] = config
    return previous


def active_config() -> EstimatorConfig:
    return _ACTIVE[0]


def draw_quality(config: EstimatorConfig, rng: np.random.Generator) -> PoseQuality:
    u = rng.random()
    if u < config.missing_fraction:
        return "missing"
    if u < config.missing_fraction + config.unreliable_fraction:
        return "unreliable"
    return "good"


class PoseEstimator:
    """Per-clip estimator state (the drifting bias); call `estimate` once per frame, in order."""

    def __init__(self, config: EstimatorConfig, quality: PoseQuality, rng: np.random.Generator):
        self.config, self.quality, self.rng = config, quality, rng
        self.level = config.unreliable if quality == "unreliable" else config.good
        self.base_confidence = rng.uniform(*self.level.confidence)
        self.bias = rng.normal(0.0, self.level.bias, 3)

    def estimate(self, wrist_cam: F64, tips_wrist: F64, visible: bool) -> tuple[F64, float]:
        """True wrist pose (4, 4) in the camera frame and fingertips (5, 3) in the wrist frame ->
        the estimated native hand block (21,) (NaN when missing) and its confidence."""
        lvl, rng = self.level, self.rng
        a = self.config.bias_correlation
        self.bias = a * self.bias + np.sqrt(1 - a * a) * rng.normal(0.0, lvl.bias, 3)
        # Draw every random number each frame, so the noise of frame t does not depend on visibility.
        white = rng.normal(0.0, lvl.position, 3)
        spin = rng.normal(0.0, lvl.rotation, 3)
        tip_noise = rng.normal(0.0, lvl.fingertips, (5, 3))
        jitter = rng.normal(0.0, self.config.confidence_jitter)
        dropped = rng.random() < lvl.dropout
        if self.quality == "missing" or not visible or dropped:
            return np.full(HAND_DIM, np.nan), 0.0
        est = np.array(wrist_cam, dtype=np.float64)
        est[:3, 3] += self.bias + white
        est[:3, :3] = est[:3, :3] @ axis_angle_to_matrix(spin)
        tips = np.asarray(tips_wrist, dtype=np.float64) + tip_noise
        confidence = float(np.clip(self.base_confidence + jitter, 0.0, 1.0))
        return np.concatenate([matrix_to_pose6(est), tips.ravel()]), confidence

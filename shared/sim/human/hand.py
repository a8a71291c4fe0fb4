"""Geometry of the floating right hand: wrist frame, fingertip layouts, grasp point, closure.

Wrist frame (the frame of the wrist body, and of the native ``right.ee_pose``): x along the fingers,
y towards the thumb, z out of the back of the hand (the palm faces -z). A palm-down hand with the
fingers pointing along world +x is the identity orientation. Fingertips are XYZ in this frame, in
`shared.core.canonical.FINGER_ORDER` (thumb, index, middle, ring, little).
"""

from __future__ import annotations

from typing import Final

import numpy as np
from numpy.typing import ArrayLike, NDArray

from shared.core.canonical import FINGER_ORDER

F64 = NDArray[np.float64]

OPEN_TIPS: Final = np.array(
    [
        [0.035, 0.060, -0.015],  # thumb, spread to the side
        [0.095, 0.030, -0.005],
        [0.105, 0.008, -0.005],
        [0.098, -0.014, -0.005],
        [0.082, -0.034, -0.008],
    ]
)
CLOSED_TIPS: Final = np.array(
    [
        [0.060, 0.024, -0.048],  # thumb opposes the fingers around the grasp point
        [0.072, -0.022, -0.046],
        [0.060, -0.026, -0.050],
        [0.048, -0.024, -0.048],
        [0.038, -0.020, -0.044],
    ]
)
GRASP_POINT: Final = np.array([0.060, 0.0, -0.048])
"""Where a grasped object's centre sits, in the wrist frame (between thumb and fingers, under the palm)."""

PALM_HALF_SIZE: Final = (0.045, 0.040, 0.012)
TIP_RADIUS: Final = 0.009
assert len(OPEN_TIPS) == len(CLOSED_TIPS) == len(FINGER_ORDER)


def fingertips(closure: float) -> F64:
    """(5, 3) fingertip positions for a closure in [0, 1] (0 open, 1 closed around the grasp point)."""
    c = float(np.clip(closure, 0.0, 1.0))
    return (1.0 - c) * OPEN_TIPS + c * CLOSED_TIPS


def closure_of(tips: ArrayLike) -> float:
    """Inverse of `fingertips` (least squares on the open->closed line); NaN tips -> NaN."""
    x = np.asarray(tips, dtype=np.float64).reshape(len(FINGER_ORDER), 3)
    d = CLOSED_TIPS - OPEN_TIPS
    return float(np.clip(np.sum((x - OPEN_TIPS) * d) / np.sum(d * d), 0.0, 1.0))

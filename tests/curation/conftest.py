"""Small synthetic episodes written with the real `EpisodeWriter`, for screen and pipeline tests.

A kinematic arm7 reaches a red cube with a minimum-jerk path, carries it to a bin and lets go; a
blue cube stands by as a distractor. Frames are drawn with numpy (table texture, cubes, bin, gripper
marker), so a test can damage exactly one thing and know what the screen should say.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np
import pytest
from numpy.typing import NDArray

from shared.recording import EpisodeMeta, EpisodeWriter, Outcome, Step

S = 32
DT = 0.05
VIEWS = ("head", "right")


@dataclass
class Synth:
    """A synthetic episode before writing; tests edit the arrays, then call `write`."""

    meta: EpisodeMeta
    state: NDArray[np.float64]
    action: NDArray[np.float64]
    images: dict[str, NDArray[np.uint8]]
    instruction: list[str]
    times: NDArray[np.int64]
    moved_object: str | None = "red_cube"
    confidence: NDArray[np.float64] | None = None
    omit_topics: tuple[str, ...] = ()
    camera_times: dict[str, NDArray[np.int64]] = field(default_factory=dict)

    @property
    def num_steps(self) -> int:
        return len(self.state)

    def write(self, path: Path) -> Path:
        with EpisodeWriter(path, self.meta, omit_topics=self.omit_topics) as w:
            for t in range(self.num_steps):
                w.write_step(
                    Step(
                        state=self.state[t],
                        action=self.action[t],
                        images={v: self.images[v][t] for v in self.meta.views},
                        instruction=self.instruction[t],
                        subtask=0,
                        subtask_label="reach",
                        progress=t / self.num_steps,
                        subtasks_done=(False,),
                        confidence=None if self.confidence is None else float(self.confidence[t]),
                    ),
                    time_ns=int(self.times[t]),
                )
            w.close(Outcome(task_score=100.0, success=True, moved_object=self.moved_object))
        return path


def _min_jerk(a: NDArray[np.float64], b: NDArray[np.float64], n: int) -> NDArray[np.float64]:
    s = np.linspace(0.0, 1.0, n)[:, None]
    return a + (b - a) * (10 * s**3 - 15 * s**4 + 6 * s**5)


def _draw(
    ee: NDArray[np.float64],
    red: NDArray[np.float64],
    blue: NDArray[np.float64],
    view: str,
    rng: np.random.Generator,
) -> NDArray[np.uint8]:
    """One frame: table plane (x, y in [0.3, 0.6] x [-0.25, 0.25]) seen from above or from the side."""
    yy, xx = np.mgrid[0:S, 0:S]
    base = 150 + 25 * np.sin(xx / 2.5) * np.cos(yy / 3.0) + rng.normal(0, 1.5, (S, S))
    img = np.stack([base * 0.9, base * 0.75, base * 0.55], axis=-1)

    def px(p: NDArray[np.float64]) -> tuple[int, int]:
        u = (p[1] + 0.25) / 0.5 if view == "head" else (p[0] - 0.3) / 0.3
        v = (p[0] - 0.3) / 0.3 if view == "head" else 1.0 - p[2] / 0.4
        return int(np.clip(v * (S - 1), 0, S - 1)), int(np.clip(u * (S - 1), 0, S - 1))

    bin_r, bin_c = px(np.array([0.55, 0.15, 0.0]))
    img[max(bin_r - 4, 0) : bin_r + 4, max(bin_c - 4, 0) : bin_c + 4] = (60, 60, 60)
    for pos, colour in ((blue, (30, 40, 200)), (red, (210, 30, 30))):
        r, c = px(pos)
        img[max(r - 2, 0) : r + 2, max(c - 2, 0) : c + 2] = colour
    r, c = px(ee)
    img[(yy - r) ** 2 + (xx - c) ** 2 <= 3] = (20, 20, 20)
    return np.clip(img, 0, 255).astype(np.uint8)


def make_synth(seed: int = 0, T: int = 60, task: str = "red_cube_in_bin", control: str = "scripted") -> Synth:
    rng = np.random.default_rng(seed)
    red = np.array([rng.uniform(0.35, 0.5), rng.uniform(-0.2, 0.0), 0.02])
    blue = np.array([rng.uniform(0.35, 0.5), rng.uniform(0.02, 0.1), 0.02])
    bin_pos = np.array([0.55, 0.15, 0.05])
    start = np.array([0.35, 0.0, 0.3])
    above_red, above_bin = red + np.array([0, 0, 0.02]), bin_pos + np.array([0, 0, 0.1])
    n1 = T // 3
    n2 = T // 3
    ee = np.concatenate(
        [
            _min_jerk(start, above_red, n1),
            _min_jerk(above_red, above_bin, n2),
            _min_jerk(above_bin, start, T - n1 - n2),
        ]
    )
    gripper = np.where((np.arange(T) >= n1) & (np.arange(T) < n1 + n2), 0.0, 1.0)
    joints = np.stack([np.sin(ee @ w) for w in rng.normal(0, 2, (7, 3))], axis=1)
    state = np.concatenate([joints, ee, np.zeros((T, 3)), gripper[:, None]], axis=1)
    action = np.concatenate([state[1:], state[-1:]])  # the controller reaches its target in one step
    red_path = np.where(((np.arange(T) >= n1) & (np.arange(T) < n1 + n2))[:, None], ee - [0, 0, 0.02], np.nan)
    red_path[:n1] = red
    red_path[n1 + n2 :] = bin_pos
    images = {v: np.stack([_draw(ee[t], red_path[t], blue, v, rng) for t in range(T)]) for v in VIEWS}
    meta = EpisodeMeta(
        source="arm7",
        embodiment="arm7",
        task=task,
        seed=seed,
        views=VIEWS,
        image_size=S,
        dt=DT,
        subtask_labels=("reach",),
        producer="tests.curation",
        info={"control_interface": control},
    )
    times = (np.arange(T) * DT * 1e9).astype(np.int64)
    return Synth(meta, state, action, images, ["put the red cube in the bin"] * T, times)


def make_human(seed: int, confidence: float, T: int = 60) -> Synth:
    """A human clip of the same scene: wrists instead of an arm, with per-frame pose confidence."""
    arm = make_synth(seed, T)
    wrist = np.concatenate([arm.state[:, 7:13], np.zeros((T, 15))], axis=1)
    other = np.full((T, 21), np.nan)  # the left hand is never seen
    state = np.concatenate([other, wrist], axis=1)
    action = np.concatenate([state[1:], state[-1:]])
    meta = arm.meta.model_copy(update={"source": "human", "embodiment": "human", "info": {"control_interface": "ego"}})
    return replace(arm, meta=meta, state=state, action=action, confidence=np.full(T, confidence))


@pytest.fixture
def synth() -> Callable[..., Synth]:
    return make_synth


@pytest.fixture
def human() -> Callable[..., Synth]:
    return make_human

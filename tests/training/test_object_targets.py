"""The object-offset targets: defined until the pick-up, pointing from the tool to the object."""

from __future__ import annotations

from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

from services.central_learner.training.object_targets import pick_object, pick_offset
from services.central_learner.training.samples import chunk_sample
from shared.recording import episode_files, read_episode
from shared.vlwa.action_space import ActionSpace


@pytest.fixture(scope="module")
def arm7_episode(episodes_dir: Path):
    return read_episode(episode_files(episodes_dir / "arm7")[0])


def test_offset_points_from_the_tool_to_the_object_until_the_pick_up(arm7_episode) -> None:
    ep = arm7_episode
    assert ep.meta.task == "cube_in_bin" and pick_object(ep) == "cube"
    picked = int(np.flatnonzero(ep.subtasks_done[:, 0])[0])
    offsets = [pick_offset(ep, t) for t in range(ep.num_steps)]
    assert all(o is None for o in offsets[picked:])
    before = np.stack([o for o in offsets[:picked] if o is not None])
    assert len(before) == picked
    # In the world frame, tool + offset is the cube's resting position at every step before the pick-up.
    cam = ep.cam_world["head"][:picked]
    tool = ep.ee_world["right"][:picked, :3, 3]
    world = tool + np.einsum("tij,tj->ti", cam[:, :3, :3], before)
    x, y = ep.meta.variation["placements"]["cube"][:2]
    np.testing.assert_allclose(world[:, :2], np.broadcast_to([x, y], (picked, 2)), atol=1e-5)
    # The expert starts far from the cube and ends the approach on it.
    assert np.linalg.norm(before[0]) > 0.1 and np.linalg.norm(before[-1]) < 0.03


def test_human_clips_have_no_offset(episodes_dir: Path) -> None:
    ep = read_episode(episode_files(episodes_dir / "human")[0])
    assert pick_offset(ep, 0) is None


def test_chunk_samples_carry_the_offset(arm7_episode) -> None:
    ep = arm7_episode
    s = chunk_sample(ActionSpace("canonical"), ep, 0, 6, 32)
    np.testing.assert_array_equal(s.object_offset, pick_offset(ep, 0))
    usable = np.ones(ep.num_steps, bool)
    usable[0] = False
    assert chunk_sample(ActionSpace("canonical"), ep, 0, 6, 32, usable=usable).object_offset is None


def _meta(labels: tuple[str, ...], attrs: dict) -> SimpleNamespace:
    return SimpleNamespace(meta=SimpleNamespace(subtask_labels=labels, object_attributes=attrs))


def test_pick_object_of_every_kind_of_label() -> None:
    box = {"category": "cube", "shape": "box"}
    assert pick_object(_meta(("pick up the red cube", "put it"), {"cube": box, "bin": {"category": "bin"}})) == "cube"
    item = {"category": "item", "shape": "cylinder"}
    labels = ("open the drawer", "pick up the object", "put the object in the drawer")
    assert pick_object(_meta(labels, {"item": item, "cabinet": {"category": "cabinet"}})) == "item"
    assert pick_object(_meta(("open the drawer", "close the drawer"), {"item": item})) is None
    two = {"cube_a": box, "cube_b": box}
    assert pick_object(_meta(("pick up the left cube",), two)) is None  # ambiguous: no target

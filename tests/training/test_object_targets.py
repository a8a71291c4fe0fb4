"""The object-offset targets: defined until the pick-up, pointing from the tool to the object."""

from __future__ import annotations

from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

from services.central_learner.training.object_targets import pick_object, subtask_object, target_offset
from services.central_learner.training.samples import chunk_sample
from shared.recording import episode_files, read_episode
from shared.vlwa.action_space import ActionSpace


@pytest.fixture(scope="module")
def arm7_episode(episodes_dir: Path):
    return read_episode(episode_files(episodes_dir / "arm7")[0])


def _world(ep, offsets: np.ndarray, steps: slice) -> np.ndarray:
    """tool + offset in the world frame: where the target object is, by the recorded poses."""
    cam = ep.cam_world["head"][steps]
    return ep.ee_world["right"][steps, :3, 3] + np.einsum("tij,tj->ti", cam[:, :3, :3], offsets)


def test_offset_points_from_the_tool_to_the_cube_then_to_the_bin(arm7_episode) -> None:
    ep = arm7_episode
    assert ep.meta.task == "cube_in_bin" and pick_object(ep) == "cube"
    assert [subtask_object(ep, k) for k in range(len(ep.meta.subtask_labels))] == ["cube", "bin"]
    picked = int(np.flatnonzero(ep.subtasks_done[:, 0])[0])
    # The episode ends at the step that completes the last subtask, so no recorded step may have it done.
    placed = int(np.append(np.flatnonzero(ep.subtasks_done[:, 1]), ep.num_steps)[0])
    offsets = [target_offset(ep, t) for t in range(ep.num_steps)]
    assert all(o is not None for o in offsets[:placed]) and all(o is None for o in offsets[placed:])
    before, after = np.stack(offsets[:picked]), np.stack(offsets[picked:placed])
    placements = ep.meta.variation["placements"]
    # In the world frame, tool + offset is the cube's resting position, then the bin's.
    np.testing.assert_allclose(
        _world(ep, before, slice(0, picked))[:, :2], np.broadcast_to(placements["cube"][:2], (picked, 2)), atol=1e-5
    )
    np.testing.assert_allclose(
        _world(ep, after, slice(picked, placed))[:, :2],
        np.broadcast_to(placements["bin"][:2], (placed - picked, 2)),
        atol=1e-5,
    )
    # The expert starts far from the cube and ends the approach on it.
    assert np.linalg.norm(before[0]) > 0.1 and np.linalg.norm(before[-1]) < 0.03


def test_human_clips_have_no_offset(episodes_dir: Path) -> None:
    ep = read_episode(episode_files(episodes_dir / "human")[0])
    assert target_offset(ep, 0) is None


def test_chunk_samples_carry_the_offset(arm7_episode) -> None:
    ep = arm7_episode
    s = chunk_sample(ActionSpace("canonical"), ep, 0, 6, 32)
    np.testing.assert_array_equal(s.object_offset, target_offset(ep, 0))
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


def test_subtask_object_names_the_destination_after_the_pick_up() -> None:
    peg = {"category": "peg", "shape": "box"}
    fixture = {"category": "fixture", "shape": "box"}
    ep = _meta(
        ("pick up the peg", "align the peg above the hole", "insert the peg into the hole"),
        {"peg": peg, "fixture": fixture},
    )
    assert [subtask_object(ep, k) for k in range(3)] == ["peg", "fixture", "fixture"]
    item, cabinet = {"category": "item", "shape": "box"}, {"category": "cabinet", "shape": "box"}
    labels = ("open the drawer", "pick up the object", "put the object in the drawer", "close the drawer")
    ep = _meta(labels, {"item": item, "cabinet": cabinet})
    assert [subtask_object(ep, k) for k in range(4)] == [None, "item", None, None]

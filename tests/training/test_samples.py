"""Sample builders: chunks aligned with the recording, masks, VQA answers against ground truth."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from services.central_learner.training.samples import chunk_sample, chunk_target, episode_samples, vqa_samples
from services.central_learner.training.vqa import (
    LOCATION_CELL,
    holding,
    holding_spans,
    location,
    object_noun,
    questions,
    relation,
)
from shared.core.canonical import slot
from shared.core.chunks import decanonicalize_chunk
from shared.core.embodiments import get_embodiment
from shared.recording import episode_files, read_episode
from shared.vlwa.action_space import ActionSpace

H = 6


@pytest.fixture(scope="module")
def arm7_episode(episodes_dir: Path):
    return read_episode(episode_files(episodes_dir / "arm7")[0])


def test_chunk_target_decodes_to_the_recorded_actions(arm7_episode) -> None:
    """The target at t, decoded against the state at t, gives back actions t..t+H-1 (fixed head camera)."""
    ep = arm7_episode
    emb = get_embodiment("arm7")
    for t in (0, 7, ep.num_steps - 3):
        target, mask = chunk_target(ActionSpace("canonical"), ep, t, H)
        native = decanonicalize_chunk(emb, target, ep.state[t])
        n = min(H, ep.num_steps - t)
        np.testing.assert_allclose(native[:n], ep.action[t : t + n], atol=1e-5)
        assert (mask[:n] == emb.mask).all()
        assert (mask[n:] == 0).all()  # past the end: repeated last action, masked


def test_chunk_target_is_relative_to_the_current_ee_pose(arm7_episode) -> None:
    """The first chunk step's ee target is a few cm from the current tool pose, which is ~1 m from the camera."""
    ep = arm7_episode
    target, _ = chunk_target(ActionSpace("canonical"), ep, 5, H)
    ee = target[0, slot("right.ee_pose")]
    assert np.linalg.norm(ee[:3]) < 0.1
    assert np.linalg.norm(ep.state[5, 7:10]) > 0.5
    np.testing.assert_allclose(target[:, slot("right.gripper")][:, 0], ep.action[5 : 5 + H, 13], atol=1e-6)


def test_padded_space_keeps_native_values(arm7_episode) -> None:
    ep = arm7_episode
    target, mask = chunk_target(ActionSpace("padded"), ep, 3, H)
    np.testing.assert_allclose(target[:, :14], ep.action[3 : 3 + H], atol=1e-6)
    assert mask[:, :14].all() and not mask[:, 14:].any()


def test_unusable_steps_are_masked_and_skipped(arm7_episode) -> None:
    ep = arm7_episode
    usable = np.ones(ep.num_steps, bool)
    usable[10:14] = False
    chunks, vqa = episode_samples(
        ActionSpace("canonical"), ep, usable, horizon=H, image_size=32, stride=1, vqa_per_episode=5,
        rng=np.random.default_rng(0),
    )  # fmt: skip
    assert len(chunks) == ep.num_steps - 4 and len(vqa) == 5
    s8 = chunk_sample(ActionSpace("canonical"), ep, 8, H, 32, usable=usable)
    assert s8.action_mask[:2].any(axis=1).all() and not s8.action_mask[2:6].any()
    assert s8.composite.shape == (32, 96, 3) and s8.present.tolist() == [True, False, True]


def test_vqa_answers_match_the_ground_truth(arm7_episode) -> None:
    ep = arm7_episode
    attrs = ep.meta.object_attributes
    place = ep.meta.variation["placements"]
    cube_colour = attrs["cube"]["colour"]
    qs = {q.question: q for q in questions(ep, 0)}
    assert qs["what colour is the cube?"].answer == cube_colour
    assert qs[f"which object is {cube_colour}?"].answer == "cube"
    expected = relation(tuple(place["cube"][:2]), tuple(place["bin"][:2]))
    assert qs["where is the cube relative to the bin?"].answer == expected == "left"  # seen split: cube left of bin
    assert qs["is the gripper holding the cube?"].answer == "no"
    x, y = (int(v) for v in qs["where is the bin on the table?"].answer.split()[1::2])
    assert x * LOCATION_CELL <= place["bin"][0] < (x + 1) * LOCATION_CELL
    assert y * LOCATION_CELL <= place["bin"][1] < (y + 1) * LOCATION_CELL
    assert qs["what is the next subtask?"].answer == "pick up the cube"
    # Holding: yes exactly between the pick-up and the put-down subtask.
    done = ep.subtasks_done
    answers = np.array([{q.question: q.answer for q in questions(ep, t)}["is the gripper holding the cube?"] == "yes"
                        for t in range(ep.num_steps)])  # fmt: skip
    np.testing.assert_array_equal(answers, done[:, 0] & ~done[:, 1])
    assert answers.any()
    # Relations are only asked while nothing has been picked up.
    late = [q.kind for q in questions(ep, int(np.flatnonzero(done[:, 0])[0]))]
    assert "relation" not in late and "location" not in late


def test_vqa_samples_carry_question_and_answer(arm7_episode) -> None:
    ep = arm7_episode
    items = list(vqa_samples(ep, np.ones(ep.num_steps, bool), 6, 32, np.random.default_rng(1)))
    assert len(items) == 6
    for s in items:
        assert s.answer and s.text.endswith("?") and s.action is None


def test_holding_spans_of_every_task() -> None:
    from shared.sim import TASKS

    spans = {name: holding_spans(spec.subtasks) for name, spec in TASKS.items()}
    assert spans["cube_in_bin"] == [("the cube", 0, 1)]
    assert spans["peg_in_hole"] == [("the peg", 0, 2)]
    assert spans["drawer_stow"] == [("the object", 1, 2)]
    assert spans["cubes_in_bin"] == [("the left cube", 0, 2), ("the right cube", 1, 3)]
    assert holding(np.array([True, False, False]), 0, 2) and not holding(np.array([True, True, True]), 0, 2)


@pytest.mark.parametrize(
    ("a", "b", "answer"),
    [((0.4, 0.1), (0.4, -0.1), "left"), ((0.4, -0.1), (0.4, 0.1), "right"),
     ((0.6, 0.0), (0.4, 0.05), "farther"), ((0.3, 0.0), (0.5, 0.05), "closer")],
)  # fmt: skip
def test_relation(a, b, answer) -> None:
    assert relation(a, b) == answer


@given(st.floats(-1.0, 1.0), st.floats(-1.0, 1.0))
def test_location_names_the_cell_that_holds_the_point(x: float, y: float) -> None:
    i, j = (int(v) for v in location(x, y).split()[1::2])
    assert i * LOCATION_CELL <= x + 1e-12 and x < (i + 1) * LOCATION_CELL + 1e-12
    assert j * LOCATION_CELL <= y + 1e-12 and y < (j + 1) * LOCATION_CELL + 1e-12


def test_object_nouns() -> None:
    assert object_noun("fixture", {"category": "fixture", "shape": "box"}) == "block"
    assert object_noun("item", {"category": "item", "shape": "cylinder"}) == "cylinder"
    assert object_noun("bin", {"category": "bin", "shape": "box"}) == "bin"

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

from shared.core import geometry as g
from shared.core.canonical import SLOTS
from shared.core.chunks import canonicalize_chunk, canonicalize_state, decanonicalize_chunk, decanonicalize_chunks
from shared.core.embodiments import get_embodiment


def _random_native(rng: np.random.Generator, emb_name: str, H: int) -> tuple[np.ndarray, np.ndarray]:
    emb = get_embodiment(emb_name)
    state = rng.normal(size=emb.native_dim)
    actions = rng.normal(size=(H, emb.native_dim))
    for slot in emb.pose_slots():
        sl = emb.native_slices[slot]
        state[sl][3:] = Rotation.random(random_state=rng).as_rotvec()
        actions[:, sl.start + 3 : sl.stop] = Rotation.random(H, random_state=rng).as_rotvec()
    return state, actions


@settings(max_examples=30, deadline=None)
@given(st.sampled_from(["arm7", "biarm", "human"]), st.integers(1, 10), st.integers(0, 2**31))
def test_fixed_camera_round_trip(emb_name: str, H: int, seed: int) -> None:
    """With a fixed camera, decanonicalize(canonicalize(chunk)) gives back the native chunk."""
    rng = np.random.default_rng(seed)
    emb = get_embodiment(emb_name)
    state, actions = _random_native(rng, emb_name, H)
    cam = g.make_pose(Rotation.random(random_state=rng).as_matrix(), rng.normal(size=3))
    canon, mask = canonicalize_chunk(emb, actions, state, cam, np.repeat(cam[None], H, 0))
    assert mask.sum(axis=1).tolist() == [emb.native_dim] * H
    back = decanonicalize_chunk(emb, canon, state)
    for slot, sl in emb.native_slices.items():
        if slot in emb.pose_slots():
            np.testing.assert_allclose(g.pose6_to_matrix(back[:, sl]), g.pose6_to_matrix(actions[:, sl]), atol=1e-4)
        else:
            np.testing.assert_allclose(back[:, sl], actions[:, sl], atol=1e-5)


@settings(max_examples=30, deadline=None)
@given(st.sampled_from(["arm7", "biarm", "human"]), st.integers(1, 5), st.integers(1, 8), st.integers(0, 2**31))
def test_batched_decanonicalize_is_the_per_chunk_one(emb_name: str, N: int, H: int, seed: int) -> None:
    rng = np.random.default_rng(seed)
    emb = get_embodiment(emb_name)
    states = np.stack([_random_native(rng, emb_name, H)[0] for _ in range(N)])
    canon = rng.normal(size=(N, H, 130))
    batched = decanonicalize_chunks(emb, canon, states)
    assert batched.shape == (N, H, emb.native_dim)
    for i in range(N):
        np.testing.assert_allclose(batched[i], decanonicalize_chunk(emb, canon[i], states[i]), atol=1e-12)


def test_batched_decanonicalize_names_the_bad_shape() -> None:
    emb = get_embodiment("arm7")
    with pytest.raises(ValueError, match="N, 14"):
        decanonicalize_chunks(emb, np.zeros((2, 4, 130)), np.zeros((3, 14)))


def test_ee_slot_is_relative_and_joints_absolute() -> None:
    emb = get_embodiment("arm7")
    state = np.zeros(14)
    state[7:10] = [0.4, 0.0, 0.3]
    actions = np.tile(state, (3, 1))
    actions[:, 7] += [0.01, 0.02, 0.03]  # move along x
    actions[:, :7] = 0.5
    cam = np.eye(4)
    canon, _ = canonicalize_chunk(emb, actions, state, cam, np.repeat(cam[None], 3, 0))
    ee = slice(*SLOTS["right.ee_pose"])
    np.testing.assert_allclose(canon[:, ee][:, 0], [0.01, 0.02, 0.03], atol=1e-6)
    np.testing.assert_allclose(canon[:, slice(*SLOTS["right.arm_joints"])], 0.5)
    state_canon, state_mask = canonicalize_state(emb, state)
    np.testing.assert_allclose(state_canon[ee][:3], [0.4, 0.0, 0.3], atol=1e-6)
    assert state_mask.sum() == 14


def test_missing_pose_is_masked_whole() -> None:
    emb = get_embodiment("human")
    rng = np.random.default_rng(1)
    state, actions = _random_native(rng, "human", 4)
    actions[2, 21 + 1] = np.nan  # one coordinate of the right wrist lost at step 2
    cam = np.eye(4)
    _, mask = canonicalize_chunk(emb, actions, state, cam, np.repeat(cam[None], 4, 0))
    right_ee = slice(*SLOTS["right.ee_pose"])
    assert mask[2, right_ee].sum() == 0
    assert mask[[0, 1, 3]][:, right_ee].all()

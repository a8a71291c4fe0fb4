import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from shared.core.canonical import CANONICAL_DIM, SLOTS
from shared.core.embodiments import EMBODIMENTS, get_embodiment

finite = st.floats(-10, 10, allow_nan=False, width=32)


@pytest.mark.parametrize("name", sorted(EMBODIMENTS))
@settings(max_examples=25, deadline=None)
@given(data=st.data())
def test_round_trip(name: str, data: st.DataObject) -> None:
    emb = EMBODIMENTS[name]
    horizon = data.draw(st.integers(1, 12))
    native = data.draw(arrays(np.float64, (horizon, emb.native_dim), elements=finite))
    canon, mask = emb.to_canonical(native)
    assert canon.shape == mask.shape == (horizon, CANONICAL_DIM)
    np.testing.assert_allclose(emb.from_canonical(canon), native.astype(np.float32), rtol=0, atol=0)
    # Unsupported dimensions are zero and masked.
    assert np.all(canon[:, mask[0] == 0] == 0)
    assert mask.sum(axis=1).tolist() == [emb.native_dim] * horizon


def test_arm7_writes_the_right_block() -> None:
    emb = get_embodiment("arm7")
    native = np.arange(1, 15, dtype=np.float64)[None]
    canon, mask = emb.to_canonical(native)
    s = SLOTS
    np.testing.assert_array_equal(canon[0, s["right.arm_joints"][0] : s["right.arm_joints"][1]], np.arange(1, 8))
    np.testing.assert_array_equal(canon[0, s["right.ee_pose"][0] : s["right.ee_pose"][1]], np.arange(8, 14))
    assert canon[0, s["right.gripper"][0]] == 14
    assert mask[0, : s["right.arm_joints"][0]].sum() == 0  # nothing on the left


def test_biarm_uses_both_sides_and_human_uses_tips() -> None:
    biarm = get_embodiment("biarm")
    assert biarm.mask[slice(*SLOTS["left.gripper"])].all() and biarm.mask[slice(*SLOTS["right.gripper"])].all()
    human = get_embodiment("human")
    for side in ("left", "right"):
        assert human.mask[slice(*SLOTS[f"{side}.fingertips"])].all()
        assert human.mask[slice(*SLOTS[f"{side}.ee_pose"])].all()
        assert not human.mask[slice(*SLOTS[f"{side}.arm_joints"])].any()


def test_nan_means_not_measured() -> None:
    human = get_embodiment("human")
    native = np.ones((3, human.native_dim))
    native[1, :21] = np.nan  # left hand lost in frame 1
    canon, mask = human.to_canonical(native)
    left = slice(*SLOTS["left.ee_pose"])
    assert mask[1, left].sum() == 0 and canon[1, left].sum() == 0
    assert mask[0, left].all() and mask[2, left].all()


def test_padded_ablation_has_no_slots() -> None:
    emb = get_embodiment("arm7")
    native = np.random.default_rng(0).normal(size=(4, emb.native_dim))
    padded, mask = emb.to_padded(native)
    assert mask[:, : emb.native_dim].all() and not mask[:, emb.native_dim :].any()
    np.testing.assert_allclose(emb.from_padded(padded), native.astype(np.float32))


def test_bad_shapes_are_named() -> None:
    with pytest.raises(ValueError, match=r"arm7.*\(H, 14\)"):
        get_embodiment("arm7").to_canonical(np.zeros((2, 13)))
    with pytest.raises(KeyError, match="known"):
        get_embodiment("quadruped")

from shared.core.canonical import CANONICAL_DIM, SLOTS, slot

# The paper's Table "Detailed layout of the 130-dimensional canonical state-action representation",
# transcribed independently of shared/core/canonical.py.
PAPER_TABLE = {
    "left.arm_joints": (0, 7),
    "left.ee_pose": (7, 13),
    "left.gripper": (13, 14),
    "left.fingertips": (14, 29),
    "left.hand_joints": (29, 54),
    "right.arm_joints": (54, 61),
    "right.ee_pose": (61, 67),
    "right.gripper": (67, 68),
    "right.fingertips": (68, 83),
    "right.hand_joints": (83, 108),
    "body.base_velocity": (108, 114),
    "body.head": (114, 118),
    "body.waist": (118, 122),
    "body.reserved": (122, 130),
}


def test_layout_equals_paper_table() -> None:
    assert CANONICAL_DIM == 130
    assert dict(SLOTS) == PAPER_TABLE
    assert list(SLOTS) == list(PAPER_TABLE)  # ordered by side and body, as in the table


def test_slots_tile_the_vector() -> None:
    covered = sorted(i for start, end in SLOTS.values() for i in range(start, end))
    assert covered == list(range(CANONICAL_DIM))


def test_slot_lookup_names_known_slots() -> None:
    assert slot("right.gripper") == slice(67, 68)
    try:
        slot("right.wheel")
    except KeyError as exc:
        assert "right.ee_pose" in str(exc)
    else:
        raise AssertionError("unknown slot accepted")

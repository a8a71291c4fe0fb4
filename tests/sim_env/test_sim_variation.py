"""Splits: seeded, and each one leaves the training distribution along its own axis only."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from shared.sim import TASKS
from shared.sim.expert import interpolate_pose, min_jerk
from shared.sim.tasks.base import draw_variation
from shared.sim.tasks.primitives import nearest_yaw, top_down
from shared.sim.variation import (
    HELD_OUT,
    NEAR_MARGIN,
    SEEN_COLOURS,
    SEEN_CONTAINER_COLOURS,
    SEEN_REGION,
    SPLITS,
    UNSEEN_COLOURS,
    UNSEEN_CONTAINER_COLOURS,
    WORKSPACE,
    Region,
    Variation,
    episode_rng,
    held_out_in,
    sample_look,
    sample_outside,
)

SIDES = ("right",)


def _sample(task: str, split: str, seed: int):
    impl = TASKS[task].factory()
    return impl, impl.sample(episode_rng(seed, split, task), SPLITS[split], SIDES)


@pytest.mark.parametrize("task", list(TASKS))
def test_seen_positions_are_in_their_boxes_and_stg_positions_are_outside(task: str) -> None:
    impl = TASKS[task].factory()
    for seed in range(40):
        _, seen = _sample(task, "seen", seed)
        _, stg = _sample(task, "stg", seed)
        for name, box in impl.SEEN.items():
            p, q = seen.placements[name], stg.placements[name]
            assert box.contains(p.x, p.y) and WORKSPACE.contains(p.x, p.y)
            if name in impl.objects:
                assert SEEN_REGION.contains(p.x, p.y)
            assert not box.contains(q.x, q.y), (task, name, seed)
            assert WORKSPACE.contains(q.x, q.y)
        a, b = list(impl.SEEN)[:2]
        # The seen spatial relation (first object left of the second) is reversed in stg.
        assert (seen.placements[a].y > seen.placements[b].y) != (stg.placements[a].y > stg.placements[b].y)


@pytest.mark.parametrize("task", list(TASKS))
def test_near_positions_lie_in_a_ring_around_their_boxes_and_keep_the_relation(task: str) -> None:
    impl = TASKS[task].factory()
    for seed in range(40):
        _, seen = _sample(task, "seen", seed)
        _, near = _sample(task, "near", seed)
        for name, box in impl.SEEN.items():
            q = near.placements[name]
            assert not box.contains(q.x, q.y), (task, name, seed)
            assert box.grown(NEAR_MARGIN + 1e-9, WORKSPACE).contains(q.x, q.y), (task, name, seed)
        a, b = list(impl.SEEN)[:2]
        # The seen spatial relation holds in near as well.
        assert (seen.placements[a].y > seen.placements[b].y) == (near.placements[a].y > near.placements[b].y)


@pytest.mark.parametrize("task", list(TASKS))
def test_ocag_uses_unseen_colours_and_seen_uses_seen_ones(task: str) -> None:
    shapes_or_sizes_changed = 0
    for seed in range(30):
        _, seen = _sample(task, "seen", seed)
        _, ocag = _sample(task, "ocag", seed)
        for name, look in seen.objects.items():
            assert look.colour in SEEN_COLOURS or look.colour in SEEN_CONTAINER_COLOURS
            assert look.size == "medium"
            unseen = ocag.objects[name]
            assert unseen.colour in UNSEEN_COLOURS or unseen.colour in UNSEEN_CONTAINER_COLOURS
            shapes_or_sizes_changed += unseen.size != "medium" or unseen.shape != look.shape
    assert shapes_or_sizes_changed > 10


def test_big_changes_table_and_light_only() -> None:
    for seed in range(30):
        seen = sample_look(episode_rng(seed, "seen", "t"), SPLITS["seen"])
        big = sample_look(episode_rng(seed, "big", "t"), SPLITS["big"])
        assert seen.table_texture == "flat" and 0.65 <= seen.light_diffuse[0] <= 0.75
        level = max(big.light_diffuse)
        assert level < 0.41 or level > 0.99
        tilt = math.degrees(math.acos(-big.light_dir[2]))
        assert tilt > 25.0
    # Objects keep seen colours under BIG.
    _, b = _sample("cube_in_bin", "big", 3)
    assert all(b.objects[k].colour in SEEN_COLOURS or b.objects[k].colour in SEEN_CONTAINER_COLOURS for k in b.objects)


def _variations(task: str, split: str, seeds: range) -> list[Variation]:
    impl = TASKS[task].factory()
    return [draw_variation(impl, SPLITS[split], seed, SIDES) for seed in seeds]


@pytest.mark.parametrize("task", list(TASKS))
def test_broad_shows_seen_and_unseen_values_but_never_a_held_out_one(task: str) -> None:
    broad = _variations(task, "broad", range(200))
    assert all(held_out_in(v) == () for v in broad)
    colours = {o.colour for v in broad for o in v.objects.values()}
    assert colours & set(SEEN_COLOURS) and colours & (set(UNSEEN_COLOURS) - set(HELD_OUT.colours))
    assert not colours & set(HELD_OUT.colours)
    looks = {v.look.table_texture for v in broad}
    assert "flat" in looks and "checker" in looks and not looks & set(HELD_OUT.textures)
    # Movable objects start inside and outside the seen region.
    starts = [(p.x, p.y) for v in broad for name, p in v.placements.items() if name in TASKS[task].factory().objects]
    inside = [SEEN_REGION.contains(*xy) for xy in starts]
    assert any(inside) and not all(inside)


@pytest.mark.parametrize("split", ["ocag", "big"])
def test_the_evaluation_splits_show_held_out_values_and_seen_never_does(split: str) -> None:
    held = [held_out_in(v) for task in TASKS for v in _variations(task, split, range(40))]
    assert 0.1 < sum(map(bool, held)) / len(held) < 0.9  # both halves of the split are reported
    assert not any(held_out_in(v) for task in TASKS for v in _variations(task, "seen", range(40)))


def test_variation_is_a_pure_function_of_seed_split_task() -> None:
    _, a = _sample("drawer_stow", "stg", 7)
    _, b = _sample("drawer_stow", "stg", 7)
    _, c = _sample("drawer_stow", "stg", 8)
    assert a == b and a != c


@given(st.integers(0, 10_000))
@settings(max_examples=50, deadline=None)
def test_sample_outside_never_lands_inside(seed: int) -> None:
    inner = Region((0.4, 0.5), (-0.1, 0.1))
    x, y = sample_outside(np.random.default_rng(seed), inner, WORKSPACE)
    assert not inner.contains(x, y) and WORKSPACE.contains(x, y)


@given(st.floats(0.0, 1.0), st.floats(0.0, 1.0))
def test_min_jerk_is_monotone_with_fixed_ends(a: float, b: float) -> None:
    assert min_jerk(0.0) == 0.0 and min_jerk(1.0) == 1.0
    lo, hi = sorted((a, b))
    assert min_jerk(lo) <= min_jerk(hi) + 1e-12


@given(st.floats(-math.pi, math.pi), st.floats(-math.pi, math.pi), st.floats(0.0, 1.0), st.floats(-0.5, 0.5))
def test_interpolate_pose_hits_the_ends_and_stays_a_rotation(y0: float, y1: float, s: float, dz: float) -> None:
    a, b = top_down((0.3, 0.0, 0.2), y0), top_down((0.5, 0.1, 0.2 + dz), y1)
    np.testing.assert_allclose(interpolate_pose(a, b, 0.0), a, atol=1e-9)
    np.testing.assert_allclose(interpolate_pose(a, b, 1.0), b, atol=1e-9)
    R = interpolate_pose(a, b, s)[:3, :3]
    np.testing.assert_allclose(R.T @ R, np.eye(3), atol=1e-9)
    assert np.linalg.det(R) == pytest.approx(1.0)


@given(st.floats(-10, 10), st.sampled_from([math.pi / 2, math.pi]), st.floats(-4, 4))
def test_nearest_yaw_is_equivalent_and_closest(yaw: float, symmetry: float, ref: float) -> None:
    out = nearest_yaw(yaw, symmetry, ref)
    k = (out - yaw) / symmetry
    assert abs(k - round(k)) < 1e-9
    assert abs(out - ref) <= symmetry / 2 + 1e-9

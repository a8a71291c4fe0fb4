"""Demonstrations recorded by the real simulator, cut into prior transitions."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from services.edge_actor.demos import decision_steps, demo_rows, recorded_phase
from services.edge_actor.gating import PhaseGate
from services.edge_actor.labels import ReferenceLabel
from shared.core.chunks import canonicalize_chunk
from shared.core.embodiments import get_embodiment
from shared.recording import read_episode
from shared.vlwa.residual import ResidualConfig


def test_scripted_demonstrations_go_through_the_rollout_phases_in_order(demo_dir: Path) -> None:
    for path in sorted(demo_dir.glob("*.mcap")):
        ep = read_episode(path, images=False)
        phases = [recorded_phase(ep, t) for t in range(ep.num_steps)]
        order = [p for i, p in enumerate(phases) if i == 0 or p != phases[i - 1]]
        assert order == ["approach", "grasp", "transport", "place"], path.name


def test_demo_rows_replay_the_recorded_chunks_and_earn_the_episode_progress(demo_dir: Path) -> None:
    cfg = ResidualConfig()
    path = sorted(demo_dir.glob("*.mcap"))[0]
    ep = read_episode(path, images=False)
    rng = np.random.default_rng(0)
    labels = {
        t: ReferenceLabel(rng.normal(size=(16, 130)).astype(np.float32), rng.normal(size=128).astype(np.float32), 0)
        for t in decision_steps(ep.num_steps, 8)
    }
    rows = demo_rows(ep, labels, cfg, PhaseGate.of(["grasp", "place"]), stride=8)
    assert len(rows) == len(labels) and [r.done for r in rows] == [False] * (len(rows) - 1) + [True]
    assert ep.success and sum(r.reward for r in rows) == pytest.approx(1.0)  # progress 0 -> 1 over the episode
    emb = get_embodiment("arm7")
    t = 8
    executed, _ = canonicalize_chunk(
        emb, ep.action[t : t + 8], ep.state[t], ep.cam_world["head"][t], ep.action_cam_world[t : t + 8]
    )
    np.testing.assert_allclose(rows[1].executed, executed[:, list(cfg.dims)], atol=1e-6)
    np.testing.assert_array_equal(rows[1].reference, labels[8].reference[:, list(cfg.dims)])
    np.testing.assert_array_equal(rows[0].next_embedding, labels[8].embedding)
    gated = [r.gated for r in rows]
    assert gated == [recorded_phase(ep, s) in ("grasp", "place") for s in decision_steps(ep.num_steps, 8)]
    assert any(gated) and not all(gated)

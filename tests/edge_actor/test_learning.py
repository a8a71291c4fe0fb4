"""Replay buffers, TD3 on a problem with a known answer, gating, and checkpoints that resume exactly."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest
import torch
from pydantic import ValidationError

from services.edge_actor.checkpoint import (
    CheckpointError,
    Snapshot,
    latest_checkpoint,
    load_checkpoint,
    save_checkpoint,
)
from services.edge_actor.refresh import Refresher
from services.edge_actor.replay import ReplayBuffer, Row
from services.edge_actor.td3 import TD3, TD3Config, to_batch
from shared.vlwa.residual import ResidualConfig, interpolation_matrix

CFG = ResidualConfig(embedding_dim=8, horizon=4, dims=(0, 1), knots=2, hidden=(64, 64), bound=0.05)
TARGET = np.array([[0.6, -0.4], [0.6, -0.4]]) * CFG.bound  # the best residual (both knots)


def bandit_row(rng: np.random.Generator, *, gated: bool = True, source: str = "online", i: int = 0) -> Row:
    """A one-decision episode whose reward peaks when the executed residual is TARGET."""
    H, D = CFG.horizon, len(CFG.dims)
    reference = rng.normal(scale=0.001, size=(H, D)).astype(np.float32)
    residual = rng.uniform(-CFG.bound, CFG.bound, size=(CFG.knots, D))
    executed = reference + interpolation_matrix(H, CFG.knots).numpy() @ residual
    reward = 1.0 - float(((residual - TARGET) ** 2).sum()) / CFG.bound**2
    # The observation barely varies: the reward depends on the action only.
    state = rng.normal(scale=0.01, size=130).astype(np.float32)
    embedding = rng.normal(scale=0.01, size=CFG.embedding_dim).astype(np.float32)
    return Row(
        state=state, embedding=embedding, reference=reference, executed=executed.astype(np.float32), reward=reward,
        done=True, next_state=state, next_embedding=embedding, next_reference=reference, gated=gated,
        next_gated=False, source=source, model_version=3, episode_id=f"ep-{i}", recording=f"rec-{i}.mcap",
        obs_step=0, next_obs_step=H,
    )  # fmt: skip


def filled(n: int, seed: int = 0, **kw: object) -> ReplayBuffer:
    rng = np.random.default_rng(seed)
    buf = ReplayBuffer(CFG, n, "online")
    for i in range(n):
        buf.add(bandit_row(rng, i=i, **kw))  # type: ignore[arg-type]
    return buf


def train(td3: TD3, buf: ReplayBuffer, updates: int, seed: int = 0) -> None:
    rng = np.random.default_rng(seed)
    for _ in range(updates):
        td3.update(to_batch(buf.sample(rng, td3.config.batch_size)), update_actor=True)


def actor_output(td3: TD3, buf: ReplayBuffer) -> np.ndarray:
    b = to_batch(buf.sample(np.random.default_rng(9), 64))
    with torch.no_grad():
        return td3.actor.act_low(b["reference"], b["embedding"], b["state"]).numpy()


def test_the_buffer_fits_executed_chunks_back_to_the_residual_that_made_them() -> None:
    rng = np.random.default_rng(0)
    row = bandit_row(rng)
    buf = ReplayBuffer(CFG, 4)
    buf.add(row)
    residual = np.linalg.lstsq(interpolation_matrix(4, 2).numpy(), row.executed - row.reference, rcond=None)[0]
    np.testing.assert_allclose(buf.column("action")[0], np.clip(residual, -CFG.bound, CFG.bound), atol=1e-6)


def test_ring_buffer_keeps_the_newest_rows_oldest_first() -> None:
    buf = filled(3)
    rng = np.random.default_rng(5)
    for i in range(3, 5):
        buf.add(bandit_row(rng, i=i))
    assert len(buf) == 3 and buf.added == 5
    assert buf.text("episode_id") == ["ep-2", "ep-3", "ep-4"]
    arrays, text = buf.arrays()
    back = ReplayBuffer.from_arrays(CFG, 10, arrays, text)
    assert back.text("episode_id") == ["ep-2", "ep-3", "ep-4"]
    np.testing.assert_array_equal(back.column("action"), buf.column("action"))
    assert back.keep(np.array([True, False, True])) == 1
    assert back.text("episode_id") == ["ep-2", "ep-4"]


def test_relabelling_recomputes_the_action_from_the_executed_chunk() -> None:
    buf = filled(2)
    executed = buf.column("executed")[0]
    new_ref = np.zeros((2, CFG.horizon, 2), np.float32)
    buf.relabel(
        np.array([0, 1]), reference=new_ref, embedding=np.zeros((2, 8), np.float32), next_reference=new_ref,
        next_embedding=np.zeros((2, 8), np.float32), model_version=4,
    )  # fmt: skip
    fit = np.linalg.lstsq(interpolation_matrix(4, 2).numpy(), executed, rcond=None)[0]
    np.testing.assert_allclose(buf.column("action")[0], np.clip(fit, -CFG.bound, CFG.bound), atol=1e-6)
    assert (buf.column("model_version") == 4).all()
    assert (buf.column("collected_version") == 3).all()  # who chose the actions does not change


def _aged_buffer() -> ReplayBuffer:
    """Rows of every source collected under VLWA v1, v2 and v3."""
    rng = np.random.default_rng(0)
    buf = ReplayBuffer(CFG, 16, "mixed")
    for i, (source, version) in enumerate((s, v) for v in (1, 2, 3) for s in ("online", "intervention", "demo")):
        buf.add(dataclasses.replace(bandit_row(rng, source=source, i=i), model_version=version))
    return buf


def test_the_staleness_bound_drops_only_old_rollout_rows() -> None:
    buf = _aged_buffer()
    sources, collected = np.asarray(buf.text("source")), buf.column("collected_version")
    stale = Refresher(None, "relabel", max_staleness=1).stale(sources, collected, 3)  # type: ignore[arg-type]
    assert [(s, int(v)) for s, v in zip(sources[stale], collected[stale], strict=True)] == [("online", 1)]
    assert Refresher(None, "relabel", max_staleness=0).stale(sources, collected, 3).sum() == 2  # type: ignore[arg-type]
    assert not Refresher(None, "relabel", max_staleness=None).stale(sources, collected, 9).any()  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="max_staleness"):
        Refresher(None, "relabel", max_staleness=-1)  # type: ignore[arg-type]


def test_a_refresh_reports_its_stale_rows_apart_from_the_unreadable_ones() -> None:
    buf = _aged_buffer()  # the rows' recordings do not exist: every row that is not stale is unreadable
    report = Refresher(None, "relabel", max_staleness=0).refresh([buf], version=3)  # type: ignore[arg-type]
    assert (report.stale, report.dropped, report.relabelled, len(buf)) == (2, 9, 0, 0)


def test_a_checkpoint_from_before_collected_version_loads_with_its_labels_version() -> None:
    arrays, text = filled(3).arrays()
    del arrays["collected_version"]
    back = ReplayBuffer.from_arrays(CFG, 3, arrays, text)
    assert (back.column("collected_version") == 3).all()


def test_td3_starts_at_zero_and_learns_the_best_residual() -> None:
    buf = filled(2000)
    td3 = TD3(CFG, TD3Config(batch_size=128, actor_l2=0.0, policy_delay=1, actor_lr=1e-3, critic_lr=1e-3))
    assert (actor_output(td3, buf) == 0).all()
    train(td3, buf, 600)
    out = actor_output(td3, buf)
    np.testing.assert_allclose(out.mean(0), TARGET, atol=0.2 * CFG.bound)


def test_the_rlpd_ensemble_learns_the_best_residual_too() -> None:
    buf = filled(2000)
    cfg = TD3Config(
        batch_size=128, actor_l2=0.0, policy_delay=1, actor_lr=1e-3, critic_lr=1e-3,
        critic_members=10, critic_subset=2, actor_q="mean",
    )  # fmt: skip
    td3 = TD3(CFG, cfg)
    assert len(td3.critic.members) == 10
    assert (actor_output(td3, buf) == 0).all()
    train(td3, buf, 600)
    np.testing.assert_allclose(actor_output(td3, buf).mean(0), TARGET, atol=0.2 * CFG.bound)


def test_a_target_subset_larger_than_the_ensemble_is_refused() -> None:
    with pytest.raises(ValidationError, match="critic_subset"):
        TD3Config(critic_members=2, critic_subset=3)


def test_the_actor_does_not_learn_outside_gated_phases() -> None:
    buf = filled(500, gated=False)
    td3 = TD3(CFG, TD3Config(batch_size=64, policy_delay=1))
    train(td3, buf, 50)
    assert td3.updates == 50
    assert (actor_output(td3, buf) == 0).all()  # the critic learned; the residual never left zero


def test_outside_gated_phases_a_moved_residual_is_pulled_back_to_zero() -> None:
    gated = filled(1000)
    td3 = TD3(CFG, TD3Config(batch_size=128, actor_l2=0.0, policy_delay=1, actor_lr=1e-3, critic_lr=1e-3))
    train(td3, gated, 300)
    moved = np.abs(actor_output(td3, gated)).mean()
    assert moved > 0.3 * CFG.bound
    train(td3, filled(1000, seed=1, gated=False), 300)
    assert np.abs(actor_output(td3, gated)).mean() < 0.3 * moved


def operator_rows(n: int, correction: np.ndarray) -> ReplayBuffer:
    """Intervention rows whose executed chunk is the reference plus `correction`, with no reward signal."""
    rng = np.random.default_rng(3)
    buf = ReplayBuffer(CFG, n, "prior")
    interp = interpolation_matrix(CFG.horizon, CFG.knots).numpy()
    for i in range(n):
        row = bandit_row(rng, source="intervention", i=i)
        buf.add(dataclasses.replace(row, executed=(row.reference + interp @ correction).astype(np.float32), reward=0.0))
    return buf


def test_intervention_bc_pulls_the_residual_to_the_operators_correction() -> None:
    correction = np.array([[0.5, 0.3], [0.5, 0.3]]) * CFG.bound
    buf = operator_rows(500, correction)
    assert buf.column("intervention").all()
    miss = {}
    for weight in (0.0, 10.0):
        td3 = TD3(CFG, TD3Config(batch_size=128, policy_delay=1, actor_lr=1e-3, intervention_bc=weight))
        train(td3, buf, 300)
        miss[weight] = np.abs(actor_output(td3, buf).mean(0) - correction).max()
    # The rewards say nothing here, so TD3 alone follows its critic's extrapolation; the pull finds the correction.
    assert miss[10.0] < 0.15 * CFG.bound < miss[0.0]


def test_a_checkpoint_resumes_networks_optimisers_and_buffers_exactly(tmp_path: Path) -> None:
    buf = filled(300)
    td3 = TD3(CFG, TD3Config(batch_size=64))
    train(td3, buf, 20)
    tensors, meta = td3.state_tensors()
    path = save_checkpoint(tmp_path, Snapshot(tensors, {"online": buf.arrays()}, {"td3": meta}))
    assert latest_checkpoint(tmp_path) == path
    snap = load_checkpoint(path, ("online",))
    td3b = TD3(CFG, TD3Config(batch_size=64), seed=123)
    td3b.load_state_tensors(snap.tensors, snap.state["td3"])
    bufb = ReplayBuffer.from_arrays(CFG, 300, *snap.buffers["online"])
    assert td3b.updates == 20
    np.testing.assert_array_equal(actor_output(td3, buf), actor_output(td3b, bufb))
    moments, moments_b = td3.critic_opt.state_dict()["state"], td3b.critic_opt.state_dict()["state"]
    assert moments.keys() == moments_b.keys()
    for k in moments:
        torch.testing.assert_close(moments[k]["exp_avg_sq"], moments_b[k]["exp_avg_sq"])
    # The same batch and noise give the same update: training continues where it stopped.
    batch = to_batch(buf.sample(np.random.default_rng(1), 64))
    for t in (td3, td3b):
        t._generator.manual_seed(7)
    assert td3.update(batch, update_actor=True) == td3b.update(batch, update_actor=True)


def test_checkpoint_falls_back_when_latest_is_gone_and_names_a_damaged_file(tmp_path: Path) -> None:
    td3 = TD3(CFG, TD3Config())
    tensors, meta = td3.state_tensors()
    snap = Snapshot(tensors, {"online": filled(4).arrays()}, {"td3": meta})
    first = save_checkpoint(tmp_path, snap)
    second = save_checkpoint(tmp_path, snap)
    (tmp_path / ".tmp-ckpt-9").mkdir()  # what a kill mid-write leaves
    (tmp_path / "LATEST").write_text("ckpt-77")
    assert latest_checkpoint(tmp_path) == second
    assert first.exists()  # two are kept
    (second / "td3.safetensors").write_bytes(b"garbage")
    with pytest.raises(CheckpointError, match="cannot be read"):
        load_checkpoint(second, ("online",))
    save_checkpoint(tmp_path, snap)
    assert not (tmp_path / ".tmp-ckpt-9").exists() and not first.exists()

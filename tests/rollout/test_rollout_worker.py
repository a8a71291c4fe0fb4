"""A rollout worker against a real inference service and Zenoh router, with the test as its edge actor."""

from __future__ import annotations

import os

os.environ.setdefault("MUJOCO_GL", "egl")

import itertools
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest
import torch
import zenoh

from services.sim_env.rollout.recorder import sidecar_path
from services.sim_env.rollout.transitions import DEFAULT_RESIDUAL_DIMS
from shared.core.canonical import slot
from shared.core.chunks import canonicalize_state
from shared.core.embodiments import get_embodiment
from shared.recording import partial_path, read_episode
from shared.runtime.processes import ServiceProcess
from shared.runtime.redis_server import RedisServer
from shared.sim.stages import PHASES
from shared.testing.stack import MANIFEST_KEY
from shared.vlwa.residual import ResidualActor, ResidualConfig, apply_residual, to_blob
from shared.weights.artifacts import ArtifactStore
from shared.weights.publisher import WeightPublisher
from shared.weights.registry import WeightRegistry
from shared.wire import keys, redis_client
from shared.wire.schemas.operator import Correction, EmergencyStop, Release, Resume, Takeover
from shared.wire.settings import RedisSettings
from shared.wire.transport import watch_presence
from tests.rollout.conftest import Edge, OperatorAPI, Stack, wait_until

pytestmark = pytest.mark.slow
MakeEdge = Callable[[zenoh.Session, str], Edge]
GRIPPER = slot("right.gripper").start


def assert_holds(edge: Edge, node: str, worker: ServiceProcess) -> float:
    """No env step across three heartbeats (after one more, for a chunk that was being cut short)."""
    beats = edge.beats(node)
    wait_until(lambda: edge.beats(node) >= beats + 2, 30, "two more heartbeats", worker)
    steps = edge.stats(node)["steps"]
    beats = edge.beats(node)
    wait_until(lambda: edge.beats(node) >= beats + 3, 30, "three more heartbeats", worker)
    assert edge.stats(node)["steps"] == steps
    return steps


def test_transitions_and_summaries_flow_to_the_edge(stack: Stack, make_edge: MakeEdge, tmp_path: Path) -> None:
    session = stack.session()
    edge = make_edge(session, "edge-flow")
    alive: list[tuple[str, str, bool]] = []
    watcher = watch_presence(session, lambda role, node, up: alive.append((role, node, up)))
    worker = stack.worker(tmp_path, "--max-steps", "20", "--episodes", "2", node_id="sim-flow", edge_id="edge-flow")
    wait_until(lambda: len(edge.episodes) == 2, 120, "two episode summaries", worker)
    wait_until(lambda: not worker.alive(), 30, "the worker exits after its episodes")
    assert worker.returncode == 0
    watcher.undeclare()

    assert ("sim_env", "sim-flow", True) in alive
    by_episode: dict[str, list] = {}
    for _, t in edge.transitions:
        by_episode.setdefault(t.episode_id, []).append(t)
    assert sorted(by_episode) == sorted(e.episode_id for e in edge.episodes)
    for summary in edge.episodes:
        ts = by_episode[summary.episode_id]
        # 20 steps in chunks of 8: decisions of 8, 8 and 4 steps; the last one ends the episode at the limit.
        assert [t.step for t in ts] == [0, 1, 2]
        assert [len(t.executed_action) for t in ts] == [8, 8, 4]
        assert [t.obs_ref.step for t in ts] == [0, 8, 16]
        assert [t.done for t in ts] == [False, False, True] and ts[-1].truncated
        for t, nxt in itertools.pairwise(ts):
            assert t.next_state is not None and t.next_embedding is not None and t.next_reference_action is not None
            np.testing.assert_array_equal(t.next_state, nxt.state)
            np.testing.assert_array_equal(t.next_reference_action, nxt.reference_action)
            assert t.next_phase == nxt.phase
        assert ts[-1].next_state is None and ts[-1].next_phase is None
        for t in ts:
            assert t.env_id == "sim-flow.0" and t.edge_id == "edge-flow" and t.task == "cube_in_bin"
            assert t.state.shape == (14,) and t.embedding.shape == (128,) and t.reference_action.shape == (16, 130)
            assert t.residual.shape == (4, len(DEFAULT_RESIDUAL_DIMS)) and not t.residual.any()  # no adapter yet
            assert not t.intervention and t.phase in PHASES and t.model_version == 0 and t.residual_version is None
            assert 0.0 <= t.progress <= 1.0 and t.reward >= 0.0
            # The policy's own chunk was executed: the canonical prefix of what it proposed.
            np.testing.assert_allclose(t.executed_action, t.reference_action[: len(t.executed_action)], atol=1e-6)
        assert summary.complete and summary.steps == 20 and summary.recording == ts[0].obs_ref.recording
        assert summary.success == (summary.task_score == 100.0)

        ep = read_episode(tmp_path / summary.recording, images=False)  # relative to the data_dir
        assert ep.complete and ep.num_steps == 20 and not ep.missing_channels and not ep.issues
        rl = ep.extras["rl"]
        assert rl["decision"].tolist() == [0] * 8 + [1] * 8 + [2] * 4
        np.testing.assert_allclose(rl["executed"][8:16], ts[1].executed_action, atol=1e-6)
        assert not rl["intervention"].any() and set(rl["phase"]) <= set(PHASES)
    stats = edge.stats("sim-flow")
    assert stats["episodes"] == 2 and stats["transitions"] == 6 and stats["decisions"] == 6
    assert stats["inference_adapter_unavailable"] >= 1  # asked for edge-flow's adapter, served without it


@pytest.mark.parametrize("execution", ["async", "rtc"])
def test_asking_ahead_keeps_the_env_moving_and_the_transitions_consistent(
    stack: Stack, make_edge: MakeEdge, tmp_path: Path, execution: str
) -> None:
    node, edge_id = f"sim-{execution}", f"edge-{execution}"
    edge = make_edge(stack.session(), edge_id)
    worker = stack.worker(
        tmp_path, "--max-steps", "40", "--episodes", "1", "--execution", execution, "--request-lead", "3",
        "--control-hz", "20", node_id=node, edge_id=edge_id,
    )  # fmt: skip
    wait_until(lambda: len(edge.episodes) == 1, 120, "the episode summary", worker)
    wait_until(lambda: not worker.alive(), 30, "the worker exits after its episode")
    assert worker.returncode == 0
    ts = [t for _, t in edge.transitions]
    lengths = [len(t.executed_action) for t in ts]
    # Paced at 20 Hz, each answer comes within the 3 * 50 ms the request leaves early (or a little later):
    # every decision runs at least K = 8 steps (more while its successor is late), and all 40 ran.
    assert sum(lengths) == 40 and all(n >= 8 for n in lengths[:-1]) and ts[-1].done
    assert [t.obs_ref.step for t in ts] == [sum(lengths[:i]) for i in range(len(ts))]
    for t, nxt in itertools.pairwise(ts):
        np.testing.assert_array_equal(t.next_state, nxt.state)
        np.testing.assert_array_equal(t.next_reference_action, nxt.reference_action)
    for t in ts:
        assert t.reference_action.shape == (16, 130) and not t.intervention
        # The reference chunk is rebased onto the decision's start and begins where execution began: the
        # executed rows are the policy's own (no adapter), whatever the delay was.
        np.testing.assert_allclose(t.executed_action, t.reference_action[: len(t.executed_action)], atol=1e-4)
    stats = edge.stats(node)
    assert stats["ahead_asked"] == len(ts) - 1 + stats.get("ahead_discarded", 0)  # the last one was for nothing
    assert stats["steps"] == 40 and stats.get("ahead_idle_waits", 0) == 0  # never waited for a chunk


def test_operator_takeover_corrections_release_and_estop(stack: Stack, make_edge: MakeEdge, tmp_path: Path) -> None:
    edge = make_edge(stack.session(), "edge-op")
    worker = stack.worker(tmp_path, "--max-steps", "2000", node_id="sim-op", edge_id="edge-op")
    env_id = "sim-op.0"
    wait_until(lambda: len(edge.transitions) >= 1, 90, "a first transition", worker)

    edge.send(env_id, Takeover(env_id=env_id, operator="alice"))
    wait_until(lambda: edge.stats("sim-op").get("takeover") == 1, 30, "the takeover is active", worker)
    # Under a takeover with no correction queued, the robot holds: no step across several heartbeats.
    assert_holds(edge, "sim-op", worker)

    n = len(edge.transitions)
    state = edge.transitions[-1][1].next_state
    assert state is not None
    hold_closed = np.asarray(state, dtype=np.float64).copy()
    hold_closed[13] = 0.0  # stay where it is, close the gripper
    edge.send(env_id, Correction(env_id=env_id, operator="alice", actions=[hold_closed.tolist()] * 3))
    wait_until(lambda: any(t.intervention for _, t in edge.transitions[n:]), 30, "an intervention transition", worker)
    corrected = next(t for _, t in edge.transitions[n:] if t.intervention)
    assert corrected.executed_action.shape == (3, 130)
    np.testing.assert_allclose(corrected.executed_action[:, GRIPPER], 0.0, atol=1e-6)
    assert not np.allclose(corrected.executed_action, corrected.reference_action[:3])
    assert not corrected.residual.any()
    # A canonical correction: chunk-relative ee poses (zeros: stay) and an absolute gripper (open).
    n = len(edge.transitions)
    stay_open = np.zeros(130)
    stay_open[GRIPPER] = 1.0
    edge.send(env_id, Correction(env_id=env_id, operator="alice", space="canonical", actions=[stay_open.tolist()] * 2))
    wait_until(lambda: any(t.intervention for _, t in edge.transitions[n:]), 30, "the canonical correction", worker)
    canonical = next(t for _, t in edge.transitions[n:] if t.intervention)
    np.testing.assert_allclose(canonical.executed_action, np.stack([stay_open] * 2), atol=1e-6)

    n = len(edge.transitions)
    edge.send(env_id, Release(env_id=env_id, operator="alice"))
    wait_until(lambda: len(edge.transitions) >= n + 2, 60, "policy transitions after the release", worker)
    assert not any(t.intervention for _, t in edge.transitions[n + 1 :])

    edge.send("all", EmergencyStop(operator="alice"))
    wait_until(lambda: edge.stats("sim-op").get("estopped") == 1, 30, "the emergency stop", worker)
    stopped = assert_holds(edge, "sim-op", worker)
    edge.send("all", Resume(operator="alice"))
    wait_until(lambda: edge.stats("sim-op").get("steps", 0) > stopped, 60, "motion after the resume", worker)
    assert edge.stats("sim-op").get("control_refused_bad_correction", 0) == 0

    worker.stop()
    assert worker.returncode == 0
    # Stopping the worker cut its episode short: incomplete, never a success.
    wait_until(lambda: any(not e.complete for e in edge.episodes), 30, "the cut-short summary")
    cut = next(e for e in edge.episodes if not e.complete)
    assert not cut.success and cut.interventions == 1 and cut.intervention_steps == 5
    ep = read_episode(tmp_path / cut.recording, images=False)
    assert ep.status == "incomplete" and ep.extras["rl"]["intervention"].sum() == 5
    assert ep.extras["rl"]["operator"].count("alice") == 5


@pytest.mark.parametrize("execution", ["sync", "rtc"])
def test_simulated_operator_takes_over_a_stalled_policy_and_releases(
    stack: Stack, make_edge: MakeEdge, operator_api: Callable[[Edge], OperatorAPI], tmp_path: Path, execution: str
) -> None:
    edge = make_edge(stack.session(), "edge-sim")
    api = operator_api(edge)
    worker = stack.worker(
        tmp_path, "--max-steps", "400", "--operator.enabled", "true", "--operator.api-url", api.url,
        "--operator.stall-decisions", "2", "--operator.stray-decisions", "0", "--operator.budget-steps", "80",
        "--takeover-penalty", "0.25", "--execution", execution, node_id="sim-sim", edge_id="edge-sim",
    )  # fmt: skip

    def released() -> bool:
        ts = [t for _, t in edge.transitions]
        first = next((i for i, t in enumerate(ts) if t.intervention), None)
        return first is not None and any(not t.intervention for t in ts[first:])

    wait_until(released, 180, "a takeover and a release", worker)
    ts = [t for _, t in edge.transitions]
    first = next(i for i, t in enumerate(ts) if t.intervention)
    segment = ts[first : next(i for i in range(first, len(ts)) if not ts[i].intervention)]
    # The random-init policy made no progress for two decisions, so the expert took over for up to 80
    # steps, until the pick was done, then handed back.
    assert all(not t.intervention for t in ts[:first]) and first >= 2
    # The policy's decision that the takeover followed carries the penalty (it made no progress), no other.
    assert ts[first - 1].reward == -0.25 and all(t.reward >= 0 for t in ts[: first - 1] + segment)
    assert sum(len(t.executed_action) for t in segment) <= 80
    assert segment[-1].progress >= 0.5 or sum(len(t.executed_action) for t in segment) == 80
    assert [c[0] for c in api.calls[:2]] == ["takeover", "release"]
    assert all(c[1]["operator"] == "sim-operator" and c[1]["env_id"] == "sim-sim.0" for c in api.calls)
    stats = edge.stats("sim-sim")
    assert stats.get("operator_takeovers", 0) >= 1 and stats.get("operator_api_failures", 0) == 0


def test_simulated_operator_hands_back_when_the_edge_knows_no_takeover(
    stack: Stack, make_edge: MakeEdge, operator_api: Callable[..., OperatorAPI], tmp_path: Path
) -> None:
    edge = make_edge(stack.session(), "edge-409")
    api = operator_api(edge, release_status=409)
    worker = stack.worker(
        tmp_path, "--max-steps", "400", "--operator.enabled", "true", "--operator.api-url", api.url,
        "--operator.stall-decisions", "2", "--operator.stray-decisions", "0", "--operator.budget-steps", "16",
        "--operator.cooldown-decisions", "100", node_id="sim-409", edge_id="edge-409",
    )  # fmt: skip

    def back_to_the_policy() -> bool:
        flags = [t.intervention for _, t in edge.transitions]
        return True in flags and False in flags[flags.index(True) :]

    wait_until(back_to_the_policy, 180, "policy transitions after the refused release", worker)
    assert [c[0] for c in api.calls[:2]] == ["takeover", "release"]
    wait_until(lambda: edge.stats("sim-409").get("control_release", 0) >= 1, 30, "the local release", worker)


def test_simulated_operator_never_takes_over_silently_without_the_edge_api(
    stack: Stack, make_edge: MakeEdge, tmp_path: Path
) -> None:
    edge = make_edge(stack.session(), "edge-noapi")
    worker = stack.worker(
        tmp_path, "--max-steps", "400", "--operator.enabled", "true", "--operator.api-url", "http://127.0.0.1:9",
        "--operator.stall-decisions", "1", "--operator.cooldown-decisions", "1",
        node_id="sim-noapi", edge_id="edge-noapi",
    )  # fmt: skip
    wait_until(lambda: edge.stats("sim-noapi").get("operator_api_failures", 0) >= 2, 120, "failed calls", worker)
    assert not any(t.intervention for _, t in edge.transitions)
    assert edge.stats("sim-noapi").get("operator_takeovers", 0) == 0


def test_a_worker_killed_mid_episode_leaves_an_incomplete_episode(
    stack: Stack, make_edge: MakeEdge, tmp_path: Path
) -> None:
    edge = make_edge(stack.session(), "edge-kill")
    worker = stack.worker(tmp_path, "--max-steps", "2000", node_id="sim-kill", edge_id="edge-kill")
    wait_until(lambda: len(edge.transitions) >= 2, 90, "two transitions", worker)
    killed = edge.transitions[-1][1].episode_id
    worker.kill()
    recording = tmp_path / "sim-kill" / f"{killed}.mcap"
    assert partial_path(recording).exists() and sidecar_path(recording).exists() and not recording.exists()

    again = stack.worker(tmp_path, "--max-steps", "16", "--episodes", "1", node_id="sim-kill", edge_id="edge-kill")
    wait_until(lambda: any(e.episode_id == killed for e in edge.episodes), 90, "the killed episode's summary", again)
    summary = next(e for e in edge.episodes if e.episode_id == killed)
    assert not summary.complete and not summary.success
    ep = read_episode(recording, images=False)
    assert ep.status == "incomplete" and not partial_path(recording).exists()
    wait_until(lambda: not again.alive(), 60, "the restarted worker's episode")
    fresh = [e for e in edge.episodes if e.episode_id != killed]
    assert len(fresh) == 1 and fresh[0].complete and fresh[0].episode_id != killed
    assert edge.stats("sim-kill").get("recovered_incomplete") == 1


def test_the_edges_adapter_shapes_the_executed_chunk_and_is_reported(
    stack: Stack, make_edge: MakeEdge, redis_server: RedisServer, tmp_path: Path
) -> None:
    session = stack.session()
    edge = make_edge(session, "edge-res")
    registry = WeightRegistry(redis_client.connect(RedisSettings(url=redis_server.url)), MANIFEST_KEY.encode())
    publisher = WeightPublisher(
        session, registry, ArtifactStore(tmp_path / "artifacts"), MANIFEST_KEY.encode(), name="edge-res",
        kind="residual", announce_key=keys.adapter("edge-res"), inline_max_bytes=8 << 20,
    )  # fmt: skip
    publisher.start()
    actor = ResidualActor(ResidualConfig(hidden=(32,), bound=0.04))
    torch.manual_seed(0)
    torch.nn.init.normal_(actor.head.weight, std=0.5)
    publisher.publish_blob(to_blob(actor))
    worker = stack.worker(
        tmp_path, "--max-steps", "2000", "--adapter-retry-s", "0.5", node_id="sim-res", edge_id="edge-res"
    )
    wait_until(lambda: any(t.residual_version == 1 for _, t in edge.transitions), 90, "a refined chunk", worker)
    publisher.close()
    t = next(t for _, t in edge.transitions if t.residual_version == 1)
    emb = get_embodiment("arm7")
    canon_state, _ = canonicalize_state(emb, t.state)
    refined, low = apply_residual(
        actor, t.reference_action[None], t.embedding[None], canon_state[None], emb.mask[None].copy()
    )
    # The executed chunk is the VLWA's plus the residual, and the reported residual is the adapter's output.
    np.testing.assert_allclose(t.executed_action, refined[0][: len(t.executed_action)], atol=1e-4)
    np.testing.assert_allclose(t.residual, low[0], atol=1e-4)
    assert 0 < np.abs(t.residual).max() <= 0.04 + 1e-6
    assert edge.stats("sim-res").get("inference_unavailable", 0) == 0

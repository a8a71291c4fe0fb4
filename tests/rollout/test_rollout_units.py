"""Pure parts of the rollout worker: residual recovery, rewards, stages and phases, control, transitions."""

from __future__ import annotations

import os
import threading
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer

os.environ.setdefault("MUJOCO_GL", "egl")

import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st
from pydantic import ValidationError

from services.sim_env.rollout.control import ControlState
from services.sim_env.rollout.operator import EdgeOperatorAPI, SimOperator, outside_workspace
from services.sim_env.rollout.reward import decision_reward
from services.sim_env.rollout.slot import episode_seed
from services.sim_env.rollout.transitions import (
    DEFAULT_RESIDUAL_DIMS,
    DecisionStart,
    TransitionQueue,
    knot_interpolation,
    knot_residual,
)
from services.sim_env.settings import OperatorSettings, SimSettings
from shared.sim import TASKS, make_env
from shared.sim.expert import Expert
from shared.sim.stages import PHASES, TASK_STAGES, current_phase, phase_of, resume_segment
from shared.vlwa.residual import ResidualActor, ResidualConfig, interpolation_matrix
from shared.wire.schemas.operator import Correction, EmergencyStop, Label, Pause, Release, Resume, Takeover
from shared.wire.schemas.transition import ObsRef, Transition

ARM = 14


# ---- residual ----------------------------------------------------------------------------------------


def test_defaults_match_the_residual_config() -> None:
    cfg = ResidualConfig()
    assert cfg.dims == DEFAULT_RESIDUAL_DIMS
    assert cfg.knots == 4  # the worker's --residual-knots default


@given(horizon=st.integers(2, 24), knots=st.integers(1, 6))
def test_knot_interpolation_is_the_adapters(horizon: int, knots: int) -> None:
    knots = min(knots, horizon)
    np.testing.assert_allclose(knot_interpolation(horizon, knots), interpolation_matrix(horizon, knots), atol=1e-6)


@settings(deadline=None, max_examples=25)
@given(seed=st.integers(0, 2**16), knots=st.integers(1, 5))
def test_knot_residual_recovers_what_the_adapter_added(seed: int, knots: int) -> None:
    cfg = ResidualConfig(knots=knots, bound=0.05)
    actor = ResidualActor(cfg)
    rng = np.random.default_rng(seed)
    low = torch.as_tensor(rng.uniform(-cfg.bound, cfg.bound, (1, knots, len(cfg.dims))), dtype=torch.float32)
    base = rng.normal(size=(cfg.horizon, 130)).astype(np.float32)
    refined = base + actor.expand(low)[0].numpy()
    np.testing.assert_allclose(knot_residual(refined, base, cfg.dims, knots), low[0].numpy(), atol=1e-5)


def test_knot_residual_of_an_unchanged_chunk_is_zero() -> None:
    base = np.random.default_rng(0).normal(size=(16, 130))
    assert np.abs(knot_residual(base, base, DEFAULT_RESIDUAL_DIMS, 4)).max() == 0.0


# ---- reward ------------------------------------------------------------------------------------------


def test_rewards() -> None:
    assert decision_reward("progress", [0.0, 0.5, 0.0], success=False) == 0.5
    assert decision_reward("progress", [0.0, 0.5], success=True) == 0.5
    assert decision_reward("sparse", [0.0, 0.5], success=False) == 0.0
    assert decision_reward("sparse", [0.5], success=True) == 1.0
    with pytest.raises(ValueError, match="reward mode"):
        decision_reward("dense", [], success=False)  # type: ignore[arg-type]


def test_episode_seeds_are_distinct() -> None:
    seeds = {episode_seed(b, e, n) for b in range(3) for e in range(4) for n in range(50)}
    assert len(seeds) == 3 * 4 * 50


# ---- stages ------------------------------------------------------------------------------------------


def test_replicas_get_distinct_ids_and_seeds_by_default(monkeypatch: pytest.MonkeyPatch) -> None:
    # Compose replicas share one environment: the hostname and a seed derived from the id tell them apart.
    monkeypatch.delenv("TANDEM_SIM_NODE_ID", raising=False)
    monkeypatch.delenv("TANDEM_SIM_SEED", raising=False)
    a = SimSettings()
    monkeypatch.setattr("socket.gethostname", lambda: "3f2a.c0ntainer")
    b = SimSettings()
    assert a.node_id.startswith("sim-") and b.node_id == "sim-3f2a-c0ntainer"  # no dot: env ids are <node>.<i>
    assert a.base_seed != b.base_seed and SimSettings(node_id="x", seed=7).base_seed == 7
    assert SimSettings(node_id=b.node_id).base_seed == b.base_seed  # stable across restarts


@pytest.mark.parametrize("task", sorted(TASK_STAGES))
def test_stages_match_the_tasks_expert_plan(task: str) -> None:
    spec = TASKS[task]
    stages = TASK_STAGES[task]
    assert len(stages) == len(spec.subtasks)
    env = make_env(spec.embodiments[0], task, image_size=16, seed=0)
    env.reset()
    plans = env.task_impl.plan(env.sim, env.robot.sides)
    assert sum(s.segments for s in stages) == max(len(p) for p in plans.values())
    assert current_phase(env) in PHASES
    assert resume_segment(env) == 0


def test_tasks_without_stages_are_refused_by_the_settings() -> None:
    missing = sorted(set(TASKS) - set(TASK_STAGES))
    for task in missing:
        with pytest.raises(ValidationError, match="rollout stages"):
            SimSettings(tasks=[task], embodiment=TASKS[task].embodiments[0])
    with pytest.raises(ValidationError, match="unknown task"):
        SimSettings(tasks=["juggling"])
    with pytest.raises(ValidationError, match="robots"):
        SimSettings(embodiment="human")


def test_phase_names() -> None:
    assert phase_of("pick", near=False) == "approach" and phase_of("pick", near=True) == "grasp"
    assert phase_of("carry", near=False) == "transport" and phase_of("carry", near=True) == "place"
    assert phase_of("articulate", near=True) == "manipulate" and phase_of(None, near=False) == "done"


def test_phases_follow_the_expert_through_a_pick_and_place() -> None:
    env = make_env("arm7", "cube_in_bin", image_size=16, seed=3)
    obs, info = env.reset()
    expert = env.make_expert()
    phases = [current_phase(env)]
    while True:
        obs, _, terminated, truncated, info = env.step(expert.act(obs, info))
        phases.append(current_phase(env))
        if terminated or truncated:
            break
    assert info["success"]
    order = [p for i, p in enumerate(phases) if i == 0 or phases[i - 1] != p]
    assert order == ["approach", "grasp", "transport", "place", "done"]


def test_an_expert_resumed_after_the_pick_places_without_letting_go() -> None:
    env = make_env("arm7", "cube_in_bin", image_size=16, seed=5)
    obs, info = env.reset()
    expert = env.make_expert()
    while not info["subtasks_done"][0]:
        obs, _, _, _, info = env.step(expert.act(obs, info))
    start = resume_segment(env)
    assert start == TASK_STAGES["cube_in_bin"][0].segments
    resumed = Expert(env, start_segment=start)
    while True:
        obs, _, terminated, truncated, info = env.step(resumed.act(obs, info))
        if info["subtask"] == 1 and not info["success"]:
            assert env.sim.grasped("cube") or env.sim.body_pos("cube")[2] < 0.1  # held until it is over the bin
        if terminated or truncated:
            break
    assert info["success"]


def test_workspace_box() -> None:
    inside = np.array([[0.45, 0.0, 0.2]])
    assert not outside_workspace(inside, margin=0.1, max_z=0.4)
    assert outside_workspace(np.array([[0.45, 0.0, 0.5]]), margin=0.1, max_z=0.4)
    assert outside_workspace(np.array([[0.45, 0.0, 0.2], [0.9, 0.0, 0.2]]), margin=0.1, max_z=0.4)
    assert not outside_workspace(np.array([[0.65, 0.3, 0.2]]), margin=0.1, max_z=0.4)


# ---- control -----------------------------------------------------------------------------------------


def test_control_semantics() -> None:
    c = ControlState("sim-0.0", ARM)
    assert c.apply(Correction(env_id="sim-0.0", actions=[[0.0] * ARM])) == "refused_correction_without_takeover"
    assert c.apply(Release(env_id="sim-0.0")) == "ignored_release_without_takeover"
    epoch = c.view().epoch
    assert c.apply(Takeover(env_id="sim-0.0", operator="alice")) == "takeover"
    assert c.view().takeover == "alice" and c.view().epoch == epoch + 1
    assert c.apply(Correction(env_id="sim-0.0", actions=[[0.0] * (ARM - 1)])) == "refused_bad_correction"
    assert c.apply(Correction(env_id="sim-0.0", actions=[[float("nan")] * ARM])) == "refused_bad_correction"
    assert c.apply(Correction(env_id="sim-0.0", actions=[[0.0] * ARM, [0.0]])) == "refused_bad_correction"
    assert c.apply(Correction(env_id="sim-0.0", space="canonical", actions=[[0.0] * 130] * 3)) == "correction"
    assert c.view().queued == 1
    assert c.apply(Label(episode_id="e", success=True)) == "ignored_label"
    assert c.apply(EmergencyStop()) == "estop" and c.view().halted
    assert c.apply(Pause()) == "pause"
    assert c.apply(Resume()) == "resume" and not c.view().halted
    popped = c.pop_correction()
    assert popped is not None and len(popped.actions) == 3 and c.pop_correction() is None
    assert c.apply(Release(env_id="sim-0.0")) == "release" and c.view().takeover is None
    assert c.counts["refused_bad_correction"] == 3


def test_wait_for_returns_when_a_command_lands() -> None:
    import threading

    c = ControlState("sim-0.0", ARM)
    t = threading.Timer(0.05, lambda: c.apply(EmergencyStop()))
    t.start()
    view = c.wait_for(lambda v: v.estopped, timeout_s=10.0)
    t.join()
    assert view.estopped
    assert not c.wait_for(lambda v: v.paused, timeout_s=0.01).paused


# ---- transitions -------------------------------------------------------------------------------------


def _transition(step: int, done: bool = False) -> Transition:
    z = np.zeros
    return Transition(
        edge_id="edge-0", env_id="sim-0.0", episode_id="ep", step=step, task="cube_in_bin", embodiment="arm7",
        obs_ref=ObsRef(recording="ep.mcap", step=8 * step), state=z(ARM, np.float32), embedding=z(4, np.float32),
        reference_action=z((16, 130), np.float32), executed_action=z((8, 130), np.float32),
        residual=z((4, 4), np.float32), intervention=False, reward=0.0, done=done, progress=0.0, subtask=0,
        phase="approach", model_version=0,
    )  # fmt: skip


def test_transition_queue_sends_each_transition_with_the_next_start() -> None:
    q = TransitionQueue()
    start = DecisionStart(np.ones(ARM, np.float32), np.ones(4, np.float32), np.ones((16, 130), np.float32), "grasp")
    assert q.complete(start) is None
    assert q.hold(_transition(0)) is None
    sent = q.complete(start)
    assert sent is not None and sent.step == 0 and sent.next_phase == "grasp"
    assert sent.next_state is not None and sent.next_state.sum() == ARM
    assert q.hold(_transition(1)) is None
    with pytest.raises(RuntimeError, match="pending"):
        q.hold(_transition(2))
    dropped = q.drop()
    assert dropped is not None and dropped.step == 1 and q.pending is None
    last = q.hold(_transition(2, done=True))
    assert last is not None and last.next_state is None and q.pending is None


@pytest.mark.parametrize("hold", ["subtask", "episode"])
def test_the_simulated_operator_holds_a_takeover_for_its_subtask_or_the_episode(hold: str) -> None:
    env = make_env("arm7", "cube_in_bin", image_size=16, seed=3)
    env.reset()
    api = EdgeOperatorAPI("http://127.0.0.1:9", None, timeout_s=0.1)  # begin/after_step never call it
    op = SimOperator(env, "sim-0.0", api, OperatorSettings(hold=hold, budget_steps=500))
    op.begin()
    while op.driving:
        *_, terminated, truncated, info = env.step(op.action())
        if op.after_step() or terminated or truncated:
            break
    assert op.release_due
    if hold == "subtask":  # released once the pick is done, with the carry left to the policy
        assert info["subtasks_done"][0] and not info["success"]
    else:
        assert info["success"]
    api.close()


@pytest.mark.parametrize(
    ("status", "outcome"), [(200, "released"), (409, "not_taken_over"), (404, "not_taken_over"), (503, "failed")]
)
def test_a_release_the_edge_cannot_hold_is_applied_here(status: int, outcome: str) -> None:
    """A restarted edge answers 404 for an env it has not seen since (the env, held under the takeover, sends
    it nothing until released): like 409, the edge holds no takeover, so the worker hands back itself."""

    class Edge(BaseHTTPRequestHandler):
        def do_POST(self) -> None:
            self.rfile.read(int(self.headers["content-length"]))
            self.send_response(status)
            self.send_header("content-length", "2")
            self.end_headers()
            self.wfile.write(b"{}")

        def log_message(self, *args: object) -> None:
            pass

    server = ThreadingHTTPServer(("127.0.0.1", 0), Edge)
    thread = threading.Thread(target=server.serve_forever, daemon=True)
    thread.start()
    api = EdgeOperatorAPI(f"http://127.0.0.1:{server.server_port}", "token", timeout_s=5)
    try:
        assert api.release("sim-0.0", "sim-operator") == outcome
    finally:
        api.close()
        server.shutdown()
        server.server_close()

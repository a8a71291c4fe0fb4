"""One environment of a rollout worker, run on its own thread: episodes of decisions.

Each decision: wait until the env may move (`_ready`: router reachable, not paused or stopped, and
under a takeover only with something to execute), observe, ``POST /act``, execute up to K steps of
the policy's chunk, of the simulated operator's expert, or of an operator's correction (`execute`),
record every step, and queue the decision's `Transition` until the next decision completes it (with
execution async or rtc, the next ``POST /act`` leaves while the chunk runs: `ahead.AskAhead`). At the
episode's end: the last transition, the recording closed, an `EpisodeSummary`. A stop (worker
shutdown) cuts the episode short: recorded as incomplete, summary ``complete=False, success=False``.
"""

from __future__ import annotations

import logging
import threading
import time
from collections import Counter
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import numpy as np

from services.sim_env.rollout.ahead import Answer, AskAhead, rebase
from services.sim_env.rollout.control import ControlState, ControlView
from services.sim_env.rollout.episode import EpisodeRun
from services.sim_env.rollout.execute import ChunkPlan, Decision, Mode, execute
from services.sim_env.rollout.link import Link
from services.sim_env.rollout.operator import EdgeOperatorAPI, ReleaseOutcome, SimOperator
from services.sim_env.rollout.pacing import Pace
from services.sim_env.rollout.policy import PolicyLink
from services.sim_env.rollout.recorder import EpisodeRecorder
from services.sim_env.rollout.transitions import DecisionStart
from services.sim_env.settings import SimSettings
from shared.recording import EpisodeMeta, Outcome
from shared.sim import make_env
from shared.sim.env import TandemEnv
from shared.sim.generate import present_views
from shared.sim.registration import env_id as gym_env_id
from shared.sim.stages import current_phase
from shared.wire import keys
from shared.wire.schemas.act import ActResponse
from shared.wire.schemas.operator import Release
from shared.wire.schemas.transition import EpisodeSummary, Transition

log = logging.getLogger(__name__)

PRODUCER = "services.sim_env.rollout"
_RELEASE_RETRY_S = 1.0


def episode_seed(base: int, env_index: int, n: int) -> int:
    """Variation seed of episode `n` of env `env_index` (distinct across envs, episodes and base seeds)."""
    return int(np.random.SeedSequence([base, env_index, n]).generate_state(1)[0] & 0x7FFFFFFF)


class EnvSlot:
    """Env `index` of a worker: owns its env, policy link, control state and simulated operator."""

    def __init__(self, index: int, settings: SimSettings, link: Link, stop: threading.Event, directory: Path) -> None:
        self.index = index
        self.cfg = settings
        self.env_id = f"{settings.node_id}.{index}"
        self.task = settings.tasks[index % len(settings.tasks)]
        self.link = link
        self.stop = stop
        self.directory = directory
        self.env: TandemEnv
        self.views: tuple[str, ...] = ()
        self.control: ControlState | None = None
        self.policy: PolicyLink | None = None
        self.operator: SimOperator | None = None
        self.ahead: AskAhead | None = None
        self.pace = Pace(settings.control_hz, stop)
        self.error: BaseException | None = None
        self._answer: tuple[tuple[str, int], ActResponse] | None = None
        self.versions: tuple[int, int | None] | None = None
        """(model, residual) versions of the last answer from the inference service."""
        self._lock = threading.Lock()
        self._stats: Counter[str] = Counter()
        self.ready = threading.Event()
        self.done = threading.Event()
        self.thread = threading.Thread(target=self._run, name=f"env-{self.env_id}", daemon=True)

    # ---- thread ------------------------------------------------------------------------------------

    def start(self) -> EnvSlot:
        self.thread.start()
        return self

    def _count(self, **deltas: float) -> None:
        with self._lock:
            self._stats.update(deltas)

    def stats(self) -> dict[str, float]:
        with self._lock:
            out = dict(self._stats)
        view = self.control.view() if self.control is not None else None
        if view is not None:
            out.update(estopped=float(view.estopped), paused=float(view.paused), takeover=float(bool(view.takeover)))
        return out

    def _setup(self) -> None:
        cfg = self.cfg
        # The env (and its GL context) is created and used on this thread only.
        self.env = make_env(cfg.embodiment, self.task, cfg.split, image_size=cfg.image_size, max_steps=cfg.max_steps)
        self.control = ControlState(self.env_id, self.env.embodiment.native_dim)
        self.policy = PolicyLink(
            cfg.inference_url, client_id=self.env_id, adapter=cfg.edge_id if cfg.use_residual else None,
            stop=self.stop, timeout_s=cfg.act_timeout_s, retry_for_s=cfg.act_retry_s,
            adapter_retry_s=cfg.adapter_retry_s, noise_scale=cfg.noise_scale,
        )  # fmt: skip
        if cfg.execution != "sync":
            self.ahead = AskAhead(self.policy, cfg.execution, self.env_id)
        if cfg.operator.enabled:
            token = cfg.secrets.operator_token
            api = EdgeOperatorAPI(
                cfg.operator.api_url, token.get_secret_value() if token else None, cfg.operator.http_timeout_s
            )
            self.operator = SimOperator(self.env, self.env_id, api, cfg.operator)
        # Episode numbers continue after those already recorded, so a restarted worker draws new seeds.
        self._n = sum(1 for _ in self.directory.glob(f"{self.env_id}-*.mcap"))

    def _run(self) -> None:
        try:
            self._setup()
            self.ready.set()
            while not self.stop.is_set() and (not self.cfg.episodes or self._stats["episodes"] < self.cfg.episodes):
                self._episode()
        except BaseException as exc:
            self.error = exc
            log.exception("%s failed; stopping the worker", self.env_id)
            self.stop.set()
        finally:
            self.ready.set()
            self.done.set()
            closables = (
                self.ahead,
                self.policy,
                self.operator.api if self.operator else None,
                getattr(self, "env", None),
            )
            for closable in closables:
                if closable is not None:
                    closable.close()

    # ---- episodes ----------------------------------------------------------------------------------

    def _episode(self) -> None:
        env, cfg = self.env, self.cfg
        seed = episode_seed(cfg.base_seed, self.index, self._n)
        _, info = env.reset(seed=seed)
        self.views = present_views(info)
        episode_id = f"{self.env_id}-{self._n:06d}-{seed:x}"
        self._n += 1
        started = datetime.now(UTC)
        recording = self.directory / f"{episode_id}.mcap"
        meta = EpisodeMeta(
            source=cfg.edge_id, embodiment=cfg.embodiment, task=self.task, split=cfg.split, seed=seed,
            views=self.views, image_size=cfg.image_size, dt=env.control_dt,
            env_id=gym_env_id(cfg.embodiment, self.task), subtask_labels=env.task.subtasks,
            variation=info["variation"], object_attributes=info["object_attributes"], producer=PRODUCER,
            info={"edge_id": cfg.edge_id, "env_id": self.env_id, "episode_id": episode_id, "node_id": cfg.node_id,
                  "chunk_steps": cfg.chunk_steps, "reward": cfg.reward},
        )  # fmt: skip
        ref = f"{cfg.node_id}/{recording.name}"
        provisional = self._summary(episode_id, seed, ref, started, steps=0, complete=False)
        run = EpisodeRun(episode_id, seed, EpisodeRecorder(recording, meta, provisional), started, ref)
        if self.operator is not None:
            self.operator.new_episode()
        end = "cut"
        try:
            while True:
                mode = self._ready(run)
                if mode is None:
                    break
                answer = self._answer_ahead(run, mode)
                response = answer.response if answer is not None else self._act(run)
                if response is None:
                    break
                start = self._start(run, response, mode != "policy", answer)
                plan = self._plan(run, response, answer) if mode == "policy" and self.ahead is not None else None
                decision = self._decide(run, mode, response, start, plan)
                if decision is not None and decision.end:
                    end = decision.end
                    break
        finally:
            self._finish(run, end)

    def _act(self, run: EpisodeRun) -> ActResponse | None:
        """The policy's answer for the current observation (asked once while the env does not move)."""
        env = self.env
        at = (run.episode_id, env.steps)
        if self._answer is not None and self._answer[0] == at:
            return self._answer[1]
        assert self.policy is not None
        response = self.policy.act(**self._request(run))
        if response is not None:
            self._answer = (at, response)
        return response

    def _request(self, run: EpisodeRun) -> dict[str, Any]:
        """The fields of a request for the observation now (with the head camera when asking ahead, whose
        world-frame answer a chunk taken over mid-way is executed from)."""
        env = self.env
        obs, info = env.last_obs, env.last_info
        assert obs is not None and info is not None
        fields: dict[str, Any] = {
            "embodiment": self.cfg.embodiment, "instruction": str(obs["instruction"]), "state": obs["state"],
            "views": {v: obs[v] for v in env.embodiment.views}, "episode_id": run.episode_id, "step": run.decisions,
        }  # fmt: skip
        if self.ahead is not None:
            fields["camera_world"] = np.asarray(info["cam_world"]["head"], dtype=np.float64)
        return fields

    def _answer_ahead(self, run: EpisodeRun, mode: Mode) -> Answer | None:
        """The answer asked for while the last chunk ran, if the policy goes on; a takeover makes it stale."""
        if self.ahead is None:
            return None
        if mode != "policy":
            self.ahead.discard()
            return None
        return self.ahead.take(self.env, run.episode_id)

    def _plan(self, run: EpisodeRun, response: ActResponse, answer: Answer | None) -> ChunkPlan:
        """The next policy decision when asking ahead: the answer from its delay on (`ChunkPlan`)."""
        assert self.ahead is not None and response.native_world is not None
        ahead = self.ahead
        delay = 0 if answer is None else min(answer.delay, len(response.native_world) - 1)
        rows = np.asarray(response.native_world, dtype=np.float64)[delay:]
        version = response.model_version
        return ChunkPlan(
            rows_world=rows,
            # the answer is the next decision's
            ask=lambda rest: ahead.send(
                self.env, run.episode_id, rest, version, {**self._request(run), "step": run.decisions + 1}
            ),
            arrived=ahead.arrived,
        )

    def _start(
        self, run: EpisodeRun, response: ActResponse, taken_over: bool, answer: Answer | None = None
    ) -> DecisionStart:
        """The decision's start; it completes the previous decision's transition, which goes out now.
        `taken_over`: an operator drives from here, so a previous decision of the policy's gets the
        takeover penalty. An `answer` asked for ahead is executed from its delay on: its reference chunk is
        rebased onto the state now and starts there (held at its last step to keep H rows)."""
        env = self.env
        reference = np.asarray(response.base_canonical or response.canonical, dtype=np.float32)
        state = np.asarray(env.last_obs["state"], dtype=np.float32)
        if answer is not None:
            cam = np.asarray(env.last_info["cam_world"]["head"], dtype=np.float64)
            rebased = rebase(env.embodiment, reference, answer.asked_state, state.astype(np.float64), cam)
            shift = min(answer.delay, len(rebased) - 1)
            reference = np.concatenate([rebased[shift:], np.repeat(rebased[-1:], shift, 0)])
        start = DecisionStart(
            state=state,
            embedding=np.asarray(response.embedding or [], dtype=np.float32),
            reference_action=reference,
            phase=current_phase(env),
        )
        previous = run.queue.complete(start)
        if previous is not None:
            if taken_over and not previous.intervention and self.cfg.takeover_penalty:
                previous = previous.model_copy(update={"reward": previous.reward - self.cfg.takeover_penalty})
            self._send(previous)
        return start

    def _send_pending(self, run: EpisodeRun, taken_over: bool = False) -> None:
        """Before holding the robot: the last transition need not wait for the hold to end."""
        if run.queue.pending is not None and (response := self._act(run)) is not None:
            self._start(run, response, taken_over)

    def _decide(
        self, run: EpisodeRun, mode: Mode, response: ActResponse, start: DecisionStart, plan: ChunkPlan | None
    ) -> Decision | None:
        decision = execute(self, run, mode, response, start, plan=plan)
        if decision is None:  # stopped before a single step: nothing happened, ask again
            return None
        t = decision.transition
        run.decisions += 1
        run.model_version, run.residual_version = t.model_version, t.residual_version
        self.versions = (t.model_version, t.residual_version)
        steps = len(t.executed_action)
        if t.intervention:
            run.interventions += int(not run.last_intervention)
            run.intervention_steps += steps
        run.last_intervention = t.intervention
        self._count(decisions=1, steps=steps, intervention_steps=steps if t.intervention else 0)
        if not t.intervention and self.operator is not None:
            self.operator.observe(t.progress)
        ready = run.queue.hold(t)
        if ready is not None:
            self._send(ready)
        return decision

    def _send(self, t: Transition) -> None:
        self.link.send(keys.transitions(self.cfg.edge_id, self.env_id), t)
        self._count(transitions=1)

    def _finish(self, run: EpisodeRun, end: str) -> None:
        info = self.env.last_info
        assert info is not None
        complete = end != "cut"
        success = complete and bool(info["success"])
        if not complete:
            run.queue.drop()
        if self.ahead is not None:
            self.ahead.discard()
        summary = self._summary(
            run.episode_id, run.seed, run.recording, run.started_at, steps=run.recorder.num_steps,
            complete=complete, success=success, task_score=float(info["task_score"]),
            interventions=run.interventions, intervention_steps=run.intervention_steps,
            model_version=run.model_version, residual_version=run.residual_version,
        )  # fmt: skip
        outcome = Outcome(
            task_score=float(info["task_score"]), success=success, moved_object=info["moved_object"],
            subtasks_done=tuple(bool(x) for x in info["subtasks_done"]),
        )  # fmt: skip
        run.recorder.close(summary, outcome)
        self.link.send(keys.episodes(self.cfg.edge_id, self.env_id), summary, until_heard=True)
        self._count(episodes=1, successes=int(success), incomplete=int(not complete), interventions=run.interventions)
        log.info(
            "%s: episode %s %s after %d steps (score %.0f, %d interventions)", self.env_id, run.episode_id,
            "succeeded" if success else ("failed" if complete else "was cut short"), summary.steps,
            summary.task_score, run.interventions,
        )  # fmt: skip
        self._release_own_takeover()

    def _summary(
        self, episode_id: str, seed: int, recording: str, started: datetime, *, steps: int, complete: bool,
        success: bool = False, task_score: float = 0.0, interventions: int = 0, intervention_steps: int = 0,
        model_version: int = 0, residual_version: int | None = None,
    ) -> EpisodeSummary:  # fmt: skip
        return EpisodeSummary(
            edge_id=self.cfg.edge_id, env_id=self.env_id, episode_id=episode_id, task=self.task,
            embodiment=self.cfg.embodiment, split=self.cfg.split, seed=seed, steps=steps,
            task_score=task_score, success=success, complete=complete, interventions=interventions,
            intervention_steps=intervention_steps, recording=recording, model_version=model_version,
            residual_version=residual_version, started_at=started, ended_at=datetime.now(UTC),
        )  # fmt: skip

    # ---- who may move the robot --------------------------------------------------------------------

    def _ready(self, run: EpisodeRun) -> Mode | None:
        """Block until the env may take a decision; returns how, or None once the worker stops."""
        assert self.control is not None
        op = self.operator
        last_release = 0.0
        while not self.stop.is_set():
            if not self.link.up():  # no route for an emergency stop: do not move
                self.stop.wait(0.1)
                continue
            view = self.control.view()
            if view.halted:
                self._send_pending(run)
                self.control.wait_for(lambda v: not v.halted, 0.5)
                continue
            if view.takeover is None:
                if op is not None and op.expert is not None:
                    op.end()  # released
                return self._maybe_take_over()
            if op is not None and view.takeover == op.name:
                if op.driving:
                    return "expert"
                # Our takeover, and its goal is met (or it outlived its episode): hand back through the edge.
                self._send_pending(run)
                if time.monotonic() - last_release > _RELEASE_RETRY_S:
                    last_release = time.monotonic()
                    self._hand_back(op)
                self.control.wait_for(lambda v, name=op.name: v.takeover != name, 0.5)
                continue
            if op is not None and op.expert is not None:
                op.end()  # a human operator took the env from the simulated one
            if view.queued:
                return "correction"
            # Under a takeover with nothing to execute, the robot holds its pose.
            self._send_pending(run, taken_over=True)
            self.control.wait_for(lambda v, seen=view: _changed(v, seen), 0.5)
        return None

    def _maybe_take_over(self) -> Mode:
        op = self.operator
        if op is None or (reason := op.reason()) is None:
            return "policy"
        assert self.control is not None
        if op.request_takeover(reason):
            view = self.control.wait_for(lambda v: v.takeover == op.name, self.cfg.operator.confirm_timeout_s)
            if view.takeover == op.name:
                op.begin()
                log.info("%s: %s took over (%s)", self.env_id, op.name, reason)
                return "expert"
            op.unconfirmed()
        return "policy"

    def _release_own_takeover(self) -> None:
        """An episode ended under the simulated operator's takeover: release it before the next one."""
        op, control = self.operator, self.control
        if op is None or control is None or control.view().takeover != op.name:
            return
        if self._hand_back(op) == "released":
            control.wait_for(lambda v: v.takeover != op.name, self.cfg.operator.confirm_timeout_s)
        op.end()

    def _hand_back(self, op: SimOperator) -> ReleaseOutcome:
        """Release through the edge. If the edge holds no takeover of this env (it restarted, say), no
        Release will come back: apply it here, which is what the edge believes already."""
        assert self.control is not None
        outcome = op.request_release()
        if outcome == "not_taken_over":
            log.warning("%s: the edge knows no takeover to release; handing back to the policy here", self.env_id)
            self.control.apply(Release(env_id=self.env_id, operator=op.name))
        return outcome

    def interrupted(self, mode: Mode) -> bool:
        """Must the chunk being executed stop before its next step?"""
        if self.stop.is_set() or not self.link.up():
            return True
        assert self.control is not None
        view = self.control.view()
        if view.halted:
            return True
        if mode == "policy":
            return view.takeover is not None
        if mode == "expert":
            return self.operator is None or view.takeover != self.operator.name
        return view.takeover is None


def _changed(v: ControlView, seen: ControlView) -> bool:
    return v.queued > 0 or v.takeover != seen.takeover or v.halted

"""The outer loop: fine-tune the VLWA on the aggregated dataset, evaluate, publish only if not worse.

A round starts when `every_successes` new successful episodes have been stored since the last round,
or `every_minutes` have passed with at least `min_new_episodes` new ones (or when an operator asks).
It then:

1. unpacks the current version (the base) from the artifact store;
2. draws a `TrainingSet` from the aggregated dataset and runs `finetune(base_dir, set, out_dir)` (the
   stage-3 objective; by default a torchrun DDP job, `finetune.FinetuneJob`);
3. stores the candidate and records it in the registry (status ``candidate``, its data summary);
4. runs `evaluate(dir, seeds)` on the held-out seeds, for the candidate and (once per version and seed
   set) for the base, and records the scores;
5. publishes the candidate if the gate lets it through, else rejects it with both scores in the reason:
   gate ``margin``, its success rate is at least the base's minus `margin`; gate ``tasks``
   (`shared.evaluation.gate`), it is better on the target tasks and not worse beyond noise on the others.

Which episodes a round has used is persisted (``outer_loop.json``: the arrival index trained through), so
every stored episode counts towards exactly one round's trigger, across restarts. A candidate left by a
round that a crash interrupted is rejected at the next start.
"""

from __future__ import annotations

import logging
import shutil
import threading
import time
from collections.abc import Sequence
from datetime import UTC, datetime
from pathlib import Path
from typing import Literal, Protocol

import redis
from pydantic import BaseModel, Field, ValidationError

from services.central_learner.dataset import AggregatedDataset, TrainingSet
from services.central_learner.intake import EpisodeStore, StoredEpisode
from services.central_learner.metrics import Metrics
from services.central_learner.settings import OuterLoopConfig
from shared.core.durable import write_atomically
from shared.evaluation.gate import judge
from shared.weights.artifacts import bundle as bundle_dir
from shared.weights.artifacts import unbundle
from shared.weights.publisher import WeightPublisher
from shared.weights.registry import RegistryError

log = logging.getLogger(__name__)

SCORES = "tandem:central:scores"
"""Redis hash: version -> `Scores` JSON (evaluation of every version the outer loop has evaluated)."""

ROUND_TAG = "outer-loop round"
"""Start of the notes of every candidate the outer loop records."""

Outcome = Literal["published", "rejected", "failed", "skipped"]
Trigger = Literal["successes", "time", "requested"]


class Finetune(Protocol):
    def __call__(self, base_dir: Path, training_set: TrainingSet, out_dir: Path) -> Path: ...


class Evaluate(Protocol):
    def __call__(self, policy_dir: Path, seeds: Sequence[int]) -> dict[str, float]: ...


class Scores(BaseModel):
    version: int
    seeds: list[int]
    scores: dict[str, float]
    at: datetime


class RoundReport(BaseModel):
    round: int
    trigger: Trigger
    outcome: Outcome
    started_at: datetime
    seconds: dict[str, float] = Field(default_factory=dict, description="phase -> seconds")
    base_version: int | None = None
    candidate_version: int | None = None
    candidate_scores: dict[str, float] = Field(default_factory=dict)
    base_scores: dict[str, float] = Field(default_factory=dict)
    samples: dict[str, int] = Field(default_factory=dict, description="training steps drawn per source")
    new_successes: int = 0
    new_episodes: int = 0
    reason: str = ""


class LoopState(BaseModel):
    trained_through: int = Field(0, description="arrival index of the last stored episode a round used")
    rounds: int = 0
    last_round_at: datetime | None = None
    history: list[RoundReport] = Field(default_factory=list, description="the last rounds, oldest first")


class LoopStatus(BaseModel):
    enabled: bool
    phase: str = Field(description="idle, or the phase of the round running now")
    new_successes: int
    new_episodes: int
    every_successes: int
    every_minutes: float | None
    margin: float
    rounds: int
    last_round_at: datetime | None
    history: list[RoundReport]


class ScoreBook:
    """Evaluation scores per version, in Redis (shown on the dashboard, reused as the baseline)."""

    def __init__(self, client: redis.Redis) -> None:
        self._redis = client

    def get(self, version: int) -> Scores | None:
        raw = self._redis.hget(SCORES, str(version))
        if raw is None:
            return None
        try:
            return Scores.model_validate_json(raw)
        except ValidationError:
            return None

    def put(self, version: int, seeds: Sequence[int], scores: dict[str, float]) -> Scores:
        entry = Scores(version=version, seeds=list(seeds), scores=scores, at=datetime.now(UTC))
        self._redis.hset(SCORES, str(version), entry.model_dump_json())
        return entry

    def all(self) -> dict[int, Scores]:
        out = {}
        for k, v in self._redis.hgetall(SCORES).items():
            try:
                out[int(k)] = Scores.model_validate_json(v)
            except (ValueError, ValidationError):
                continue
        return out


class OuterLoop:
    """Runs rounds on its own thread (see the module docstring)."""

    def __init__(
        self,
        publisher: WeightPublisher,
        store: EpisodeStore,
        dataset: AggregatedDataset,
        scores: ScoreBook,
        metrics: Metrics,
        *,
        config: OuterLoopConfig,
        finetune: Finetune,
        evaluate: Evaluate,
        seeds: Sequence[int],
        work_dir: Path,
        samples: int,
        seed: int = 0,
        history: int = 50,
        targets: Sequence[str] = (),
    ) -> None:
        self.publisher = publisher
        self.store = store
        self.dataset = dataset
        self.scores = scores
        self.metrics = metrics
        self.config = config
        self.finetune = finetune
        self.evaluate = evaluate
        self.seeds = list(seeds)
        self.targets = tuple(targets)
        """the tasks a round must lift (the tasks gate); the evaluation's other tasks are guarded"""
        self.work_dir = Path(work_dir)
        self.samples = samples
        self.seed = seed
        self._history = history
        self._state_path = self.work_dir / "outer_loop.json"
        self.state = self._load_state()
        self.phase = "idle"
        self._started = time.time()
        self._requested = threading.Event()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None

    # ----- lifecycle ------------------------------------------------------------------------------

    def start(self) -> OuterLoop:
        self._reject_interrupted()
        self._thread = threading.Thread(target=self._run, name="outer-loop", daemon=True)
        self._thread.start()
        return self

    def close(self, timeout_s: float = 30.0) -> None:
        self._stop.set()
        self._requested.set()
        if self._thread is not None:
            self._thread.join(timeout=timeout_s)

    def request_round(self) -> None:
        """Run a round as soon as the current one (if any) ends."""
        self._requested.set()

    # ----- triggers -------------------------------------------------------------------------------

    def _new(self) -> tuple[int, int]:
        new = [r for r in self.store.records() if r.index > self.state.trained_through]
        return sum(r.success for r in new), len(new)

    def due(self, now: float | None = None) -> Trigger | None:
        successes, episodes = self._new()
        if successes >= self.config.every_successes:
            return "successes"
        minutes = self.config.every_minutes
        if minutes is not None and episodes >= self.config.min_new_episodes:
            last = self.state.last_round_at.timestamp() if self.state.last_round_at else self._started
            if (now or time.time()) - last >= minutes * 60:
                return "time"
        return None

    def _run(self) -> None:
        while not self._stop.is_set():
            requested = self._requested.wait(self.config.check_interval_s)
            if self._stop.is_set():
                return
            trigger: Trigger | None = "requested" if requested else self.due() if self.config.enabled else None
            self._requested.clear()
            if trigger is not None:
                self.run_round(trigger)

    # ----- one round ------------------------------------------------------------------------------

    def run_round(self, trigger: Trigger = "requested") -> RoundReport:
        number = self.state.rounds + 1
        records = self.store.records()  # the round uses exactly these (later arrivals count for the next)
        new = [r for r in records if r.index > self.state.trained_through]
        report = RoundReport(
            round=number, trigger=trigger, outcome="failed", started_at=datetime.now(UTC),
            new_successes=sum(r.success for r in new), new_episodes=len(new),
        )  # fmt: skip
        try:
            self._round(report, records)
        except Exception as exc:
            log.exception("outer-loop round %d failed", number)
            report.outcome, report.reason = "failed", f"{type(exc).__name__}: {exc}"
            if report.candidate_version is not None:
                self._reject_quietly(report.candidate_version, f"round failed: {report.reason}")
        finally:
            self.phase = "idle"
            # The candidate lives on as a blob in the artifact store; its unpacked copy is not needed.
            shutil.rmtree(self._candidate_dir(number), ignore_errors=True)
        # The episodes this round saw are used, whatever the outcome (a failing update must not spin).
        if report.outcome != "skipped":
            self.state.trained_through = max([self.state.trained_through, *(r.index for r in records)])
        self.state.rounds = number
        self.state.last_round_at = datetime.now(UTC)
        self.state.history = [*self.state.history, report][-self._history :]
        self._save_state()
        self.metrics.rounds.labels(report.outcome).inc()
        log.info(
            "outer-loop round %d (%s): %s %s", number, trigger, report.outcome,
            report.reason or f"v{report.candidate_version}",
        )  # fmt: skip
        return report

    def _round(self, report: RoundReport, records: list[StoredEpisode]) -> None:
        registry, name = self.publisher.registry, self.publisher.name
        base = registry.current_manifest(name)
        if base is None:
            report.outcome, report.reason = "skipped", "no current version to fine-tune from"
            return
        report.base_version = base.version
        t = self._phase("unpack")
        base_dir = self._checkpoint(base.sha256)
        stored = [(r, self.store.path(r)) for r in records]
        training_set = self.dataset.training_set(stored, self.samples, seed=self.seed + report.round)
        report.samples = {s: sum(x.source == s for x in training_set.samples) for s in training_set.available}
        if not training_set.samples:
            report.outcome, report.reason = "skipped", "the aggregated dataset is empty"
            return
        report.seconds["unpack"] = time.monotonic() - t

        t = self._phase("finetune")
        out_dir = self._candidate_dir(report.round)
        shutil.rmtree(out_dir, ignore_errors=True)
        candidate_dir = self.finetune(base_dir, training_set, out_dir)
        report.seconds["finetune"] = time.monotonic() - t
        self.metrics.round_seconds.labels("finetune").observe(report.seconds["finetune"])

        t = self._phase("store")
        data = training_set.summary.model_copy(
            update={"notes": f"{ROUND_TAG} {report.round} ({report.trigger}): {training_set.summary.notes}"}
        )
        candidate = self.publisher.add_candidate(bundle_dir(candidate_dir), parent=base.version, data=data)
        report.candidate_version = candidate.version
        report.seconds["store"] = time.monotonic() - t

        t = self._phase("evaluate")
        scores = self.evaluate(candidate_dir, self.seeds)
        registry.record_metrics(name, candidate.version, scores)
        self.scores.put(candidate.version, self.seeds, scores)
        report.candidate_scores = scores
        report.base_scores = self._baseline(base.version, base_dir)
        report.seconds["evaluate"] = time.monotonic() - t
        self.metrics.round_seconds.labels("evaluate").observe(report.seconds["evaluate"])

        t = self._phase("publish")
        publish, why = self._gate(report.base_scores, scores, base.version)
        if publish:
            try:
                self.publisher.publish(candidate.version)
            except RegistryError as exc:  # e.g. an operator published a newer version meanwhile
                report.outcome, report.reason = "rejected", f"not publishable: {exc}"
                self._reject_quietly(candidate.version, report.reason)
                return
            report.outcome, report.reason = "published", why
        else:
            report.outcome, report.reason = "rejected", why
            self.publisher.reject(candidate.version, report.reason)
        report.seconds["publish"] = time.monotonic() - t

    def _gate(self, base: dict[str, float], candidate: dict[str, float], base_version: int) -> tuple[bool, str]:
        """(publish?, why) by the configured rule."""
        cfg = self.config
        if cfg.gate == "tasks":
            verdict = judge(base, candidate, self.targets, alpha=cfg.alpha, min_trials=cfg.min_trials)
            return verdict.publish, f"tasks gate against v{base_version} on seeds {self.seeds}: {verdict.reason}"
        ours, theirs = candidate["success_rate"], base["success_rate"]
        if ours >= theirs - cfg.margin:
            return True, ""
        why = (
            f"success rate {ours:.3f} < v{base_version}'s {theirs:.3f} - margin {cfg.margin:.3f} on seeds {self.seeds}"
        )
        return False, why

    def _candidate_dir(self, number: int) -> Path:
        return self.work_dir / "checkpoints" / f"candidate-{number}"

    def _phase(self, phase: str) -> float:
        self.phase = phase
        return time.monotonic()

    def _baseline(self, version: int, policy_dir: Path) -> dict[str, float]:
        known = self.scores.get(version)
        if known is not None and known.seeds == self.seeds:
            return known.scores
        return self.scores.put(version, self.seeds, self.evaluate(policy_dir, self.seeds)).scores

    def _checkpoint(self, sha256: str) -> Path:
        """The policy directory of a stored blob (unpacked once, named by its content hash)."""
        path = self.work_dir / "checkpoints" / sha256[:16]
        if path.is_dir():
            return path
        tmp = path.with_name(f".{path.name}.partial")
        shutil.rmtree(tmp, ignore_errors=True)
        unbundle(self.publisher.store.get(sha256), tmp)
        tmp.replace(path)
        return path

    def _reject_quietly(self, version: int, reason: str) -> None:
        try:
            self.publisher.reject(version, reason)
        except RegistryError as exc:
            log.warning("could not reject v%d: %s", version, exc)

    def _reject_interrupted(self) -> None:
        registry, name = self.publisher.registry, self.publisher.name
        for m in registry.versions(name):
            if m.status == "candidate" and m.data.notes.startswith(ROUND_TAG):
                self._reject_quietly(m.version, "interrupted: the central learner restarted during its round")

    # ----- state and status -----------------------------------------------------------------------

    def _load_state(self) -> LoopState:
        try:
            return LoopState.model_validate_json(self._state_path.read_bytes())
        except FileNotFoundError:
            return LoopState()
        except ValidationError as exc:
            raise RuntimeError(f"{self._state_path}: not an outer-loop state file: {exc}") from None

    def _save_state(self) -> None:
        write_atomically(self._state_path, self.state.model_dump_json().encode())

    def status(self) -> LoopStatus:
        successes, episodes = self._new()
        return LoopStatus(
            enabled=self.config.enabled, phase=self.phase, new_successes=successes, new_episodes=episodes,
            every_successes=self.config.every_successes, every_minutes=self.config.every_minutes,
            margin=self.config.margin, rounds=self.state.rounds, last_round_at=self.state.last_round_at,
            history=list(self.state.history),
        )  # fmt: skip

"""What is served (the model slot) and how one batch is run through it.

`ModelSlot` holds the served policy and the residual adapters as immutable records that are replaced,
never mutated. `run_batch` reads them once at its start, so a swap that lands mid-batch takes effect
from the next batch: a batch never mixes versions and every outcome names the version that produced it.
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from types import MappingProxyType
from typing import Literal

import numpy as np
import torch
from numpy.typing import NDArray

from shared.core.chunks import move_poses
from shared.core.embodiments import get_embodiment
from shared.vlwa import ActResult, PolicyRequest, VLWAPolicy
from shared.vlwa.inference import freeze_prefix
from shared.vlwa.residual import ResidualActor, apply_residual
from shared.wire.schemas.manifest import WeightManifest

log = logging.getLogger(__name__)

Source = Literal["random_init", "checkpoint", "announced"]


@dataclass(frozen=True)
class Served:
    """One loaded VLWA version."""

    policy: VLWAPolicy
    version: int
    source: Source
    loaded_at: float
    manifest: WeightManifest | None = None

    @property
    def image_size(self) -> int:
        return self.policy.config.vlm.vision.image_size


@dataclass(frozen=True)
class Adapter:
    """One loaded residual adapter version."""

    actor: ResidualActor
    version: int
    trained_against: int | None
    loaded_at: float


class AdapterMismatchError(ValueError):
    """A residual adapter that does not fit the served VLWA (other horizon or embedding size)."""


class NonFiniteOutputError(ValueError):
    """The policy produced NaN or inf for a request (inputs far outside any physical range do this)."""


def adapter_mismatch(adapter: Adapter, served: Served) -> str | None:
    """Why `adapter` cannot refine `served`'s chunks, or None if it can."""
    cfg, policy = adapter.actor.config, served.policy.config
    if cfg.horizon != policy.expert.horizon:
        return f"adapter horizon {cfg.horizon} != VLWA horizon {policy.expert.horizon}"
    if cfg.embedding_dim != policy.vlm.dim:
        return f"adapter embedding size {cfg.embedding_dim} != VLWA embedding size {policy.vlm.dim}"
    return None


class ModelSlot:
    """The served VLWA and the adapters by name; swaps replace whole records (readers need no lock)."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self.served: Served | None = None
        self.adapters: Mapping[str, Adapter] = MappingProxyType({})

    def serve(self, served: Served) -> Served | None:
        """Swap `served` in; returns what it replaced."""
        with self._lock:
            previous, self.served = self.served, served
        return previous

    def serve_if_empty(self, served: Served) -> bool:
        """Serve `served` unless a version is already served (the start-up policy never replaces weights)."""
        with self._lock:
            if self.served is not None:
                return False
            self.served = served
        return True

    def add_adapter(self, name: str, adapter: Adapter) -> None:
        with self._lock:
            self.adapters = MappingProxyType({**self.adapters, name: adapter})


@dataclass(frozen=True)
class Job:
    """A validated, decoded request, ready for the policy."""

    request: PolicyRequest
    mode: Literal["eval", "explore"] = "eval"
    seed: int | None = None
    noise_scale: float = 1.0
    adapter: str | None = None
    camera_world: NDArray[np.float64] | None = None


@dataclass(frozen=True)
class ServedChunk:
    native: NDArray[np.float64]
    native_world: NDArray[np.float64] | None
    canonical: NDArray[np.float32]
    base_canonical: NDArray[np.float32] | None
    embedding: NDArray[np.float32]
    version: int
    residual_version: int | None
    batch_id: int
    batch_size: int
    model_ms: float


def run_batch(
    served: Served, adapters: Mapping[str, Adapter], jobs: Sequence[Job], *, batch_id: int = 0
) -> list[ServedChunk | Exception]:
    """Run `jobs` as one batch on `served` (seeded jobs draw their own noise) and apply residuals.

    Failures are per job (an Exception in its place), so one bad request never fails its batch-mates."""
    batch_size = len(jobs)
    t0 = time.perf_counter()
    results = _act(served.policy, jobs)
    refined = _residuals(served, adapters, jobs, results)
    model_ms = (time.perf_counter() - t0) * 1000
    outcomes: list[ServedChunk | Exception] = []
    for job, result, ref in zip(jobs, results, refined, strict=True):
        if isinstance(result, Exception) or isinstance(ref, Exception):
            outcomes.append(result if isinstance(result, Exception) else ref)  # type: ignore[arg-type]
            continue
        try:
            out = _outcome(served, job, result, ref, batch_id=batch_id, batch_size=batch_size, model_ms=model_ms)
        except Exception as exc:
            log.exception("post-processing a chunk failed")
            out = exc
        outcomes.append(out)
    return outcomes


def _outcome(
    served: Served,
    job: Job,
    result: ActResult,
    ref: tuple[NDArray[np.float32], int] | None,
    *,
    batch_id: int,
    batch_size: int,
    model_ms: float,
) -> ServedChunk | Exception:
    emb = get_embodiment(job.request.embodiment)
    canonical, residual_version = (result.canonical, None) if ref is None else ref
    if ref is not None:  # the residual refines the (inpainted) chunk; the frozen prefix steps stay the previous chunk's
        native = freeze_prefix(served.policy.action_space.native(emb, canonical, job.request.state), job.request)
    else:
        native = result.native
    world = None if job.camera_world is None else move_poses(emb, native, job.camera_world)
    # Never hand a robot NaN: refuse the request instead (with the state named as the likely cause).
    if not all(np.isfinite(a).all() for a in (native, canonical) + (() if world is None else (world,))):
        return NonFiniteOutputError("the policy produced non-finite actions (state values out of range?)")
    return ServedChunk(
        native=native,
        native_world=world,
        canonical=canonical,
        base_canonical=None if ref is None else result.canonical,
        embedding=result.embedding,
        version=served.version,
        residual_version=residual_version,
        batch_id=batch_id,
        batch_size=batch_size,
        model_ms=model_ms,
    )


def _act(policy: VLWAPolicy, jobs: Sequence[Job]) -> list[ActResult | Exception]:
    results: list[ActResult | Exception | None] = [None] * len(jobs)
    # act_batch takes one noise generator and one noise scale per call: unseeded jobs share a call per
    # noise scale, a seeded job needs a call of its own.
    free: dict[float, list[int]] = {}
    for i, j in enumerate(jobs):
        if j.seed is None:
            free.setdefault(j.noise_scale, []).append(i)
    groups = [(idx, None, scale) for scale, idx in free.items()]
    groups += [([i], j.seed, j.noise_scale) for i, j in enumerate(jobs) if j.seed is not None]
    for idx, seed, scale in groups:
        generator = None if seed is None else torch.Generator().manual_seed(seed)
        try:
            out: list[ActResult | Exception] = list(
                policy.act_batch([jobs[i].request for i in idx], generator=generator, noise_scale=scale)
            )
        except Exception as exc:
            if len(idx) == 1:
                log.exception("policy failed on a request")
                out = [exc]
            else:
                # One bad request must not fail its batch-mates: retry them one by one to find it.
                out = [_act(policy, [jobs[i]])[0] for i in idx]
        for i, r in zip(idx, out, strict=True):
            results[i] = r
    return results  # type: ignore[return-value]


def _residuals(
    served: Served,
    adapters: Mapping[str, Adapter],
    jobs: Sequence[Job],
    results: Sequence[ActResult | Exception],
) -> list[tuple[NDArray[np.float32], int] | Exception | None]:
    """Per job: (refined canonical chunk, adapter version), an error, or None without a residual."""
    out: list[tuple[NDArray[np.float32], int] | Exception | None] = [None] * len(jobs)
    space = served.policy.action_space
    names = {j.adapter for j, r in zip(jobs, results, strict=True) if j.adapter and isinstance(r, ActResult)}
    for name in names:
        adapter = adapters[name]
        idx = [i for i, j in enumerate(jobs) if j.adapter == name and isinstance(results[i], ActResult)]
        problem = adapter_mismatch(adapter, served)
        if problem is not None:
            for i in idx:
                out[i] = AdapterMismatchError(f"residual adapter {name!r} v{adapter.version}: {problem}")
            continue
        rs: list[ActResult] = [results[i] for i in idx]  # type: ignore[misc]
        states = [space.state(get_embodiment(jobs[i].request.embodiment), jobs[i].request.state)[0] for i in idx]
        refined, _ = apply_residual(
            adapter.actor,
            np.stack([r.canonical for r in rs]),
            np.stack([r.embedding for r in rs]),
            np.stack(states),
            np.stack([r.mask for r in rs]),
            explore=np.array([jobs[i].mode == "explore" for i in idx]),
        )
        for k, i in enumerate(idx):
            out[i] = (refined[k], adapter.version)
    return out

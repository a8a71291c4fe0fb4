"""Asking ahead: an env's next `POST /act` leaves while its current chunk still runs (execution async or rtc).

The request leaves `request_lead` steps before the chunk's K-th step, with the observation of that moment;
the env keeps executing the chunk (past K if the answer is late, up to the chunk's end) and switches when the
answer is there. The steps it ran meanwhile are the delay d: the answer is executed from its index d on
(its steps 0..d-1 were already run from the old chunk). With ``rtc`` the request also carries the old
chunk's unexecuted rest and the delay estimate (`shared.core.realtime.DelayEstimate`, from the steps
consumed during earlier flights), so the inference service returns those first steps frozen and inpaints
the rest onto them; the edge's residual refines the inpainted chunk from the delay on (the service keeps the
frozen steps as the previous chunk had them, residual included). A stop, pause, takeover or the episode's
end discards the request in flight: its answer would be stale.

The chunk's targets are kept in the world frame (`native_world`, the request names its head camera), so a
chunk taken over mid-way is executed where it was meant to go whatever the camera did since.
"""

from __future__ import annotations

import logging
from collections import Counter
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from services.sim_env.rollout.policy import PolicyLink
from services.sim_env.rollout.transitions import canonical_of_native
from shared.core.chunks import decanonicalize_chunk, move_poses
from shared.core.embodiments import Embodiment
from shared.core.geometry import se3_inverse
from shared.core.realtime import DelayEstimate, Execution
from shared.sim.env import TandemEnv
from shared.wire.schemas.act import ActResponse

log = logging.getLogger(__name__)

F64 = NDArray[np.float64]


def rebase(emb: Embodiment, canonical: F64, asked: F64, now: F64, cam_world: F64) -> NDArray[np.float32]:
    """A canonical chunk relative to the state it was asked from -> relative to the state `now` (same camera)."""
    native = decanonicalize_chunk(emb, canonical, asked)
    return canonical_of_native(emb, native, now, cam_world, np.repeat(np.asarray(cam_world)[None], len(native), 0))


@dataclass(frozen=True)
class Answer:
    """An answer that arrived while the previous chunk ran."""

    response: ActResponse
    delay: int
    """env steps run since the request's observation: the answer is executed from this index"""
    asked_state: F64
    """the state the request carried (its canonical chunks are relative to it)"""


@dataclass
class _InFlight:
    future: Future[ActResponse | None]
    episode_id: str
    step: int
    state: F64


class AskAhead:
    """One env's request in flight (at most one), on a thread of its own."""

    def __init__(self, policy: PolicyLink, execution: Execution, env_id: str) -> None:
        self.policy = policy
        self.execution = execution
        self.estimate = DelayEstimate()
        self._pool = ThreadPoolExecutor(1, thread_name_prefix=f"ask-{env_id}")
        self._flight: _InFlight | None = None
        self.counts: Counter[str] = Counter()
        """asked, discarded (stale), idle_waits (the chunk ran out before its successor came)"""

    @property
    def in_flight(self) -> bool:
        return self._flight is not None

    def arrived(self) -> bool:
        return self._flight is not None and self._flight.future.done()

    def send(
        self, env: TandemEnv, episode_id: str, rest_world: F64, model_version: int, request: dict[str, Any]
    ) -> None:
        """Ask for the chunk after this one, from the observation now; `rest_world` is the running chunk's
        unexecuted rest (the RTC prefix), `request` the fields of a plain request."""
        if self._flight is not None:
            raise RuntimeError("a request is already in flight")
        info = env.last_info
        assert info is not None and env.last_obs is not None
        cam = np.asarray(info["cam_world"]["head"], dtype=np.float64)
        fields = {**request, "camera_world": cam}
        if self.execution == "rtc" and len(rest_world):
            prefix = move_poses(env.embodiment, rest_world, se3_inverse(cam))
            fields["rtc"] = {
                "actions": prefix.tolist(), "delay": min(self.estimate.steps, len(prefix)),
                "model_version": model_version,
            }  # fmt: skip
        state = np.asarray(env.last_obs["state"], dtype=np.float64)
        self._flight = _InFlight(self._pool.submit(self.policy.act, **fields), episode_id, env.steps, state)
        self.counts["asked"] += 1

    def take(self, env: TandemEnv, episode_id: str) -> Answer | None:
        """The answer in flight for this episode (waiting for it if it has not come: the chunk ran out),
        or None if none is in flight for it."""
        flight, self._flight = self._flight, None
        if flight is None:
            return None
        if flight.episode_id != episode_id:
            flight.future.cancel()
            self.counts["discarded"] += 1
            return None
        if not flight.future.done():
            self.counts["idle_waits"] += 1
        response = flight.future.result()
        if response is None:  # the worker is stopping
            return None
        delay = env.steps - flight.step
        self.estimate.observe(delay)
        return Answer(response, delay, flight.state)

    def discard(self) -> None:
        """Forget the request in flight (a stop, pause, takeover or episode end made it stale)."""
        if self._flight is not None:
            self._flight.future.cancel()
            self._flight = None
            self.counts["discarded"] += 1

    def close(self) -> None:
        self.discard()
        self._pool.shutdown(wait=True, cancel_futures=True)

"""The simulated operator: the task's scripted expert, attached to the robot like a teleoperation device.

It watches the policy after every decision it executes and takes over when the policy

- stalls: no task progress for `stall_decisions` consecutive decisions, or
- strays: a tool centre stays outside the workspace box (`WORKSPACE` grown by `stray_margin_m`, up to
  `stray_max_z_m`) for `stray_decisions` consecutive decisions.

A takeover goes through the edge actor's operator API (``POST /operator/takeover``, operator
``sim-operator``), so it is authenticated, audited and visible like a human's; the worker executes the
expert only once the edge's Takeover command has come back on the control key. The expert re-plans
from the current state, starting at the current subtask (`stages.resume_segment`), and drives until
that subtask is done (`hold="subtask"`) or the task succeeds (`hold="episode"`), or `budget_steps` env
steps are spent; then the operator releases through
``POST /operator/release``. If the API cannot be reached the operator does not take over (never
silently): it logs, counts ``api_failures`` and waits `cooldown_decisions` before trying again.
"""

from __future__ import annotations

import logging
from collections import Counter
from http import HTTPStatus
from typing import TYPE_CHECKING, Literal

import httpx
import numpy as np
from numpy.typing import NDArray
from pydantic import BaseModel

from services.sim_env.settings import OperatorSettings
from shared.sim.expert import Expert
from shared.sim.stages import resume_segment
from shared.sim.variation import WORKSPACE
from shared.wire.schemas.operator import Release, Takeover

if TYPE_CHECKING:
    from shared.sim.env import TandemEnv

log = logging.getLogger(__name__)

ReleaseOutcome = Literal["released", "not_taken_over", "failed"]


class EdgeOperatorAPI:
    """The edge actor's operator routes, as a client (bearer token on every call)."""

    def __init__(self, base_url: str, token: str | None, timeout_s: float) -> None:
        headers = {"authorization": f"Bearer {token}"} if token else {}
        self._http = httpx.Client(base_url=base_url.rstrip("/"), timeout=timeout_s, headers=headers)
        self.counts: Counter[str] = Counter()

    def _post(self, route: str, body: BaseModel) -> int | None:
        """The response status (None if the edge could not be reached); failures are logged and counted."""
        try:
            resp = self._http.post(route, json=body.model_dump(mode="json"))
        except httpx.HTTPError as exc:
            self.counts["api_failures"] += 1
            log.warning("operator API %s unreachable: %s", route, exc)
            return None
        if resp.status_code // 100 != 2:
            self.counts["api_failures"] += 1
            log.warning("operator API %s -> %d: %.200s", route, resp.status_code, resp.text)
        return resp.status_code

    def takeover(self, env_id: str, operator: str) -> bool:
        status = self._post("/operator/takeover", Takeover(env_id=env_id, operator=operator))
        return status is not None and status // 100 == 2

    def release(self, env_id: str, operator: str) -> ReleaseOutcome:
        """released; not_taken_over (the edge holds no takeover of this env: 409, or 404 from an edge that
        restarted and has not seen the env since, which it will not while the env waits for this); or failed."""
        status = self._post("/operator/release", Release(env_id=env_id, operator=operator))
        if status is not None and status // 100 == 2:
            return "released"
        return "not_taken_over" if status in (HTTPStatus.CONFLICT, HTTPStatus.NOT_FOUND) else "failed"

    def close(self) -> None:
        self._http.close()


def outside_workspace(points: NDArray[np.float64], margin: float, max_z: float) -> bool:
    """Is any of `points` (n, 3) outside the table workspace grown by `margin`, or above `max_z`?"""
    p = np.atleast_2d(points)
    out_x = (p[:, 0] < WORKSPACE.x[0] - margin) | (p[:, 0] > WORKSPACE.x[1] + margin)
    out_y = (p[:, 1] < WORKSPACE.y[0] - margin) | (p[:, 1] > WORKSPACE.y[1] + margin)
    return bool((out_x | out_y | (p[:, 2] > max_z)).any())


class SimOperator:
    """The simulated operator of one env (used from that env's thread only)."""

    def __init__(self, env: TandemEnv, env_id: str, api: EdgeOperatorAPI, settings: OperatorSettings) -> None:
        self.env = env
        self.env_id = env_id
        self.api = api
        self.cfg = settings
        self.name = settings.name
        self.expert: Expert | None = None
        self.counts: Counter[str] = Counter()
        self.new_episode()

    def new_episode(self) -> None:
        self.expert = None
        self._best_progress = 0.0
        self._stalled = 0
        self._strayed = 0
        self._cooldown = 0
        self._takeovers = 0
        self._release_due = False

    # ---- watching the policy -----------------------------------------------------------------------

    def observe(self, progress: float) -> None:
        """After each policy decision: update the stall and stray counters."""
        if progress > self._best_progress:
            self._best_progress = progress
            self._stalled = 0
        else:
            self._stalled += 1
        tools = np.stack([self.env.sim.tcp(s)[:3, 3] for s in self.env.sim.sides])
        strayed = outside_workspace(tools, self.cfg.stray_margin_m, self.cfg.stray_max_z_m)
        self._strayed = self._strayed + 1 if strayed else 0
        self._cooldown = max(0, self._cooldown - 1)

    def reason(self) -> str | None:
        """Why the operator would take over now ("stall", "stray"), or None."""
        if self._cooldown or self._takeovers >= self.cfg.max_per_episode:
            return None
        if self.cfg.stall_decisions and self._stalled >= self.cfg.stall_decisions:
            return "stall"
        if self.cfg.stray_decisions and self._strayed >= self.cfg.stray_decisions:
            return "stray"
        return None

    def request_takeover(self, reason: str) -> bool:
        """Ask the edge for a takeover; False (counted, logged by the API client) if it was not accepted."""
        self.counts[f"wanted_{reason}"] += 1
        if self.api.takeover(self.env_id, self.name):
            return True
        self._cooldown = self.cfg.cooldown_decisions
        return False

    def unconfirmed(self) -> None:
        """The edge accepted but its Takeover never reached this env: do not drive, try again later."""
        self.counts["unconfirmed"] += 1
        self._cooldown = self.cfg.cooldown_decisions
        log.warning("%s: the edge accepted a takeover that never arrived on the control key", self.env_id)

    # ---- driving -----------------------------------------------------------------------------------

    def begin(self) -> None:
        """The takeover is confirmed: start the expert from the current subtask."""
        info = self.env.last_info
        assert info is not None
        self.expert = Expert(self.env, start_segment=resume_segment(self.env))
        self._start_subtask = int(info["subtask"])
        self._steps = 0
        self._takeovers += 1
        self._release_due = False
        self.counts["takeovers"] += 1

    @property
    def driving(self) -> bool:
        return self.expert is not None and not self._release_due

    def action(self) -> NDArray[np.float32]:
        """The expert's next native action (call only while `driving`)."""
        assert self.expert is not None
        self._steps += 1
        return self.expert.act()

    def after_step(self) -> bool:
        """After each expert step: True once the takeover's goal is met (its subtask done or, holding the
        episode, the task; the budget spent; the plan over)."""
        info = self.env.last_info
        assert info is not None and self.expert is not None
        subtask_done = int(info["subtask"]) > self._start_subtask
        done = (
            info["success"]
            or (self.cfg.hold == "subtask" and subtask_done)
            or self._steps >= self.cfg.budget_steps
            or self.expert.done
        )
        self._release_due = self._release_due or bool(done)
        return self._release_due

    @property
    def release_due(self) -> bool:
        return self.expert is not None and self._release_due

    def request_release(self) -> ReleaseOutcome:
        return self.api.release(self.env_id, self.name)

    def end(self) -> None:
        """The takeover is over (released, or a human took the env): back to watching."""
        self.expert = None
        self._release_due = False
        self._stalled = 0
        self._strayed = 0
        self._cooldown = self.cfg.cooldown_decisions

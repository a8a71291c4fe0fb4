"""Transition intake over a real Zenoh router: typed, shape-checked, bad payloads dropped and counted."""

from __future__ import annotations

import os
from collections.abc import Callable
from datetime import UTC, datetime
from typing import Any

import numpy as np
import zenoh

from services.edge_actor.gating import PhaseGate
from services.edge_actor.intake import Intake
from services.edge_actor.replay import Row
from shared.core.chunks import canonicalize_state
from shared.core.embodiments import get_embodiment
from shared.vlwa.residual import ResidualConfig
from shared.wire import codec, keys
from shared.wire.schemas.heartbeat import Heartbeat
from shared.wire.schemas.transition import EpisodeSummary, Transition
from shared.wire.transport import publish

EDGE = "edge-0"


def test_transitions_arrive_as_rows_and_bad_payloads_are_dropped_and_counted(
    zenoh_client: Callable[[], zenoh.Session], transition: Callable[..., Transition], until: Callable[..., Any]
) -> None:
    got: list[tuple[Transition, Row]] = []
    summaries: list[EpisodeSummary] = []
    cfg = ResidualConfig()
    intake = Intake(
        zenoh_client(), EDGE, cfg, PhaseGate.of(["grasp"]), None,
        on_transition=lambda t, r: got.append((t, r)), on_summary=summaries.append,
    )  # fmt: skip
    pub = zenoh_client()
    key = keys.transitions(EDGE, "env-0")
    good = [
        transition(step=0, phase="grasp", next_phase="transport"),
        transition(step=1, phase="transport", intervention=True, done=True),
    ]
    pub.put(key, os.urandom(300))  # not msgpack
    publish(pub, key, Heartbeat(role="sim_env", node_id="x", sent_at=datetime.now(UTC)))  # wrong schema
    publish(pub, key, good[0].model_copy(update={"embedding": np.zeros(7, np.float32)}))  # wrong shape
    publish(pub, keys.transitions(EDGE, "env-9"), good[0])  # env_id does not match its key
    for t in good:
        publish(pub, key, t)
    until(lambda: len(got) == 2 and intake.dropped == 4, what="two rows and four drops")
    assert intake.transitions.counts["dropped_malformed"] == 2
    assert intake.rejected == {"dropped_shape": 1, "dropped_wrong_key": 1}
    (t0, r0), (_, r1) = got
    np.testing.assert_array_equal(r0.reference, t0.reference_action[:, list(cfg.dims)])
    assert (r0.gated, r0.next_gated, r0.done, r0.source) == (True, False, False, "online")
    assert (r1.gated, r1.next_gated, r1.done, r1.source) == (False, False, True, "intervention")
    assert r0.next_obs_step == t0.obs_ref.step + len(t0.executed_action)
    np.testing.assert_array_equal(r0.state, canonicalize_state(get_embodiment("arm7"), t0.state)[0])
    intake.close()


def test_summaries_on_the_episode_key_reach_the_callback(
    zenoh_client: Callable[[], zenoh.Session], summary: Callable[..., EpisodeSummary], until: Callable[..., Any]
) -> None:
    summaries: list[EpisodeSummary] = []
    intake = Intake(
        zenoh_client(), EDGE, ResidualConfig(), PhaseGate.of(["*"]), None,
        on_transition=lambda t, r: None, on_summary=summaries.append,
    )  # fmt: skip
    pub = zenoh_client()
    publish(pub, keys.episodes(EDGE, "env-0"), summary("ep-1", success=True))
    pub.put(keys.episodes(EDGE, "env-0"), codec.packb({"episode_id": "ep-2"}))  # incomplete summary
    until(lambda: summaries and intake.dropped == 1, what="one summary, one drop")
    assert summaries[0].episode_id == "ep-1"
    intake.close()

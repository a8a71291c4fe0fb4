"""A rollout worker rides out restarts of the inference service and of the Zenoh router by itself.

Each test prints the measured recovery time (``pytest -s``); the asserted bounds are the ones stated in
docs/rollouts.md, with room for a loaded machine.
"""

from __future__ import annotations

import itertools
import time
from collections.abc import Callable
from pathlib import Path

import pytest
import zenoh

from deploy.zenoh_router import start_router
from shared.testing.stack import start_inference
from shared.wire.schemas.transition import Transition
from tests.rollout.conftest import ROOT, Edge, Stack, wait_until

pytestmark = pytest.mark.slow
MakeEdge = Callable[[zenoh.Session, str], Edge]
INFERENCE_BOUND_S = 5.0
"""From the restarted service answering /readyz to the next transition at the edge."""
ROUTER_BOUND_S = 8.0
"""From the restarted router's process start to the next transition at the edge."""


def no_gaps(transitions: list[Transition]) -> None:
    """Decision indices run 0, 1, 2, ... in every episode: nothing was lost or sent twice."""
    by_episode: dict[str, list[int]] = {}
    for t in transitions:
        by_episode.setdefault(t.episode_id, []).append(t.step)
    for episode, steps in by_episode.items():
        assert steps == list(range(len(steps))), (episode, steps)


def test_the_worker_rides_out_an_inference_restart(own_stack: Stack, make_edge: MakeEdge, tmp_path: Path) -> None:
    edge = make_edge(own_stack.session(), "edge-inf")
    worker = own_stack.worker(tmp_path, "--max-steps", "2000", node_id="sim-inf", edge_id="edge-inf")
    wait_until(lambda: len(edge.transitions) >= 2, 90, "transitions", worker)

    own_stack.inference.kill()
    wait_until(lambda: edge.stats("sim-inf").get("inference_outages", 0) >= 1, 60, "the outage is noticed", worker)
    n = len(edge.transitions)
    restarted = time.monotonic()
    own_stack.inference = start_inference(own_stack.endpoint, own_stack.inference_port, own_stack.log_dir, ROOT)
    ready = time.monotonic()
    wait_until(lambda: len(edge.transitions) > n, 60, "a transition after the restart", worker)
    first = edge.transitions[n][0]
    print(
        f"\ninference restart: service ready {ready - restarted:.1f} s after its start; first transition "
        f"{first - ready:.2f} s after ready ({first - restarted:.1f} s after the restart)"
    )
    assert first - ready < INFERENCE_BOUND_S
    wait_until(lambda: len(edge.transitions) >= n + 3, 60, "more transitions", worker)
    assert worker.alive()
    no_gaps([t for _, t in edge.transitions])


def test_the_worker_rides_out_a_router_restart(own_stack: Stack, make_edge: MakeEdge, tmp_path: Path) -> None:
    session = own_stack.session()
    edge = make_edge(session, "edge-zr")
    worker = own_stack.worker(tmp_path, "--max-steps", "2000", node_id="sim-zr", edge_id="edge-zr")
    wait_until(lambda: len(edge.transitions) >= 2, 90, "transitions", worker)

    own_stack.router.kill()
    wait_until(lambda: not session.info.routers_zid(), 30, "the test's session notices the router is gone")
    n, beats = len(edge.transitions), edge.beats("sim-zr")
    restarted = time.monotonic()
    own_stack.router = start_router(own_stack.endpoint, own_stack.log_dir, ROOT)
    wait_until(lambda: len(edge.transitions) > n, 60, "a transition after the restart", worker)
    first = edge.transitions[n][0]
    print(f"\nrouter restart: first transition {first - restarted:.2f} s after the router process started")
    assert first - restarted < ROUTER_BOUND_S
    wait_until(lambda: edge.beats("sim-zr") > beats, 30, "heartbeats again", worker)
    wait_until(lambda: len(edge.transitions) >= n + 3, 60, "more transitions", worker)
    assert worker.alive()
    no_gaps([t for _, t in edge.transitions])
    steps = [t.obs_ref.step for _, t in edge.transitions if t.episode_id == edge.transitions[0][1].episode_id]
    assert all(b > a for a, b in itertools.pairwise(steps))

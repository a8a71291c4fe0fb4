"""Prometheus metrics of one central learner (its own registry, so several can share a process in tests)."""

from __future__ import annotations

from prometheus_client import REGISTRY, CollectorRegistry, Counter, Gauge, Histogram, generate_latest

_SYNC_BUCKETS = (0.05, 0.1, 0.2, 0.3, 0.5, 0.75, 1.0, 1.5, 2.0, 3.0, 5.0, 10.0, 30.0, 60.0, 300.0)
_ROUND_BUCKETS = (1, 2, 5, 10, 20, 30, 60, 120, 300, 600, 1800, 3600)


class Metrics:
    def __init__(self) -> None:
        self.registry = CollectorRegistry()
        r = self.registry
        self.episodes = Counter(
            "tandem_central_episodes", "forwarded stream entries handled, by outcome", ["outcome"], registry=r
        )
        self.dataset = Gauge("tandem_central_dataset_episodes", "stored episodes, by source", ["source"], registry=r)
        self.rounds = Counter(
            "tandem_central_rounds", "outer-loop rounds, by outcome (published, rejected, failed)", ["outcome"],
            registry=r,
        )  # fmt: skip
        self.round_seconds = Histogram(
            "tandem_central_round_seconds", "outer-loop round time, by phase", ["phase"], buckets=_ROUND_BUCKETS,
            registry=r,
        )  # fmt: skip
        self.current_version = Gauge("tandem_central_current_version", "the VLWA version announced now", registry=r)
        self.nodes = Gauge("tandem_central_nodes", "nodes seen, by role and state", ["role", "state"], registry=r)
        self.sync_seconds = Histogram(
            "tandem_central_sync_seconds", "announcement to a node's first heartbeat serving it, by role", ["role"],
            buckets=_SYNC_BUCKETS, registry=r,
        )  # fmt: skip

    def exposition(self) -> bytes:
        """This service's metrics, then the process-wide ones (Zenoh messages, weight bytes served, process)."""
        return generate_latest(self.registry) + generate_latest(REGISTRY)

"""Prometheus metrics of one inference app (its own registry, so several apps can share a process in tests)."""

from __future__ import annotations

from prometheus_client import REGISTRY, CollectorRegistry, Counter, Gauge, Histogram, generate_latest

_LATENCY_BUCKETS = (0.005, 0.01, 0.02, 0.03, 0.05, 0.075, 0.1, 0.15, 0.2, 0.3, 0.5, 0.75, 1.0, 2.0, 5.0)
_BATCH_BUCKETS = (1, 2, 4, 8, 12, 16, 24, 32, 48, 64, 128, 256, 512, 1024)


class Metrics:
    def __init__(self) -> None:
        self.registry = CollectorRegistry()
        r = self.registry
        self.latency = Histogram(
            "tandem_inference_act_seconds", "POST /act latency, body read to response", buckets=_LATENCY_BUCKETS,
            registry=r,
        )  # fmt: skip
        self.batch_size = Histogram(
            "tandem_inference_batch_size", "requests per policy batch", buckets=_BATCH_BUCKETS, registry=r
        )
        self.batch_seconds = Histogram(
            "tandem_inference_batch_seconds", "policy time per batch", buckets=_LATENCY_BUCKETS, registry=r
        )
        self.requests = Counter(
            "tandem_inference_requests", "answered POST /act requests, by mode", ["mode"], registry=r
        )
        self.errors = Counter("tandem_inference_errors", "POST /act errors, by kind", ["kind"], registry=r)
        self.served_version = Gauge("tandem_inference_served_version", "VLWA version being served", registry=r)
        self.swaps = Counter(
            "tandem_inference_swaps", "weight versions swapped in, by lineage kind", ["kind"], registry=r
        )
        self.weight_failures = Counter(
            "tandem_inference_weight_failures",
            "weight announcements not served, by kind and outcome",
            ["kind", "outcome"],
            registry=r,
        )

    def exposition(self) -> bytes:
        """This app's metrics, then the process-wide ones (Zenoh messages, weight sync, process)."""
        return generate_latest(self.registry) + generate_latest(REGISTRY)

"""Prometheus metrics of one edge actor (its own registry, so several can share a test process)."""

from __future__ import annotations

from prometheus_client import REGISTRY, CollectorRegistry, Counter, Gauge, Histogram, generate_latest


class Metrics:
    def __init__(self) -> None:
        self.registry = r = CollectorRegistry()
        self.transitions = Counter("tandem_edge_transitions", "transitions accepted, by source", ["source"], registry=r)
        self.dropped = Counter("tandem_edge_dropped", "transitions not stored, by reason", ["reason"], registry=r)
        self.rows = Gauge("tandem_edge_replay_rows", "rows in a replay buffer", ["buffer"], registry=r)
        self.updates = Counter("tandem_edge_updates", "gradient updates, by network", ["network"], registry=r)
        self.warmup_left = Gauge("tandem_edge_warmup_left", "critic-only updates before the actor resumes", registry=r)
        self.critic_loss = Gauge("tandem_edge_critic_loss", "critic loss of the last update", registry=r)
        self.q = Gauge("tandem_edge_q", "mean Q of the last batch", registry=r)
        self.residual_rms = Gauge("tandem_edge_residual_rms", "RMS residual of the last actor batch", registry=r)
        self.adapter_version = Gauge("tandem_edge_adapter_version", "last published adapter version", registry=r)
        self.trained_against = Gauge("tandem_edge_trained_against", "VLWA version the adapter trains on", registry=r)
        self.refreshes = Counter(
            "tandem_edge_refreshes", "replay refreshes after a VLWA change, by mode", ["mode"], registry=r
        )
        self.refresh_seconds = Histogram("tandem_edge_refresh_seconds", "time of one replay refresh", registry=r)
        self.episodes = Counter("tandem_edge_episodes", "episode summaries, by outcome", ["outcome"], registry=r)
        self.success_rate = Gauge("tandem_edge_success_rate", "success rate over the recent episodes", registry=r)
        self.intervention_rate = Gauge(
            "tandem_edge_intervention_rate", "share of recent episodes with an intervention", registry=r
        )
        self.forward_pending = Gauge("tandem_edge_forward_pending", "episodes waiting in the outbox", registry=r)
        self.operator = Counter(
            "tandem_edge_operator_commands", "operator requests, by kind and outcome", ["kind", "outcome"], registry=r
        )
        self.checkpoints = Counter("tandem_edge_checkpoints", "checkpoints written", registry=r)
        self.checkpoint_seconds = Histogram("tandem_edge_checkpoint_seconds", "time to write a checkpoint", registry=r)

    def exposition(self) -> bytes:
        """This edge's metrics, then the process-wide ones (Zenoh messages, weight sync, process)."""
        return generate_latest(self.registry) + generate_latest(REGISTRY)

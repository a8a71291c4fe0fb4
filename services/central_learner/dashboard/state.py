"""What the dashboard shows, in one JSON document (`GET /api/state`, and each server-sent event)."""

from __future__ import annotations

from datetime import datetime

from pydantic import BaseModel, Field

from services.central_learner.nodes import NodeView
from services.central_learner.outer_loop import LoopStatus
from services.central_learner.runtime import CentralRuntime
from shared.weights.registry import CurrentPointer
from shared.wire.schemas.manifest import DataSummary

MAX_VERSIONS = 50


class VersionRow(BaseModel):
    version: int
    status: str
    parent: int | None
    created_at: datetime
    size: int
    data: DataSummary
    scores: dict[str, float] = Field(description="evaluation on the held-out seeds (manifest or outer loop)")
    rejection: str | None = None


class DatasetCounts(BaseModel):
    post_training: int
    episodes: int
    successes: int
    with_interventions: int


class DashboardState(BaseModel):
    node_id: str
    current: CurrentPointer | None
    versions: list[VersionRow] = Field(description=f"the newest {MAX_VERSIONS}, newest first")
    nodes: NodeView
    outer_loop: LoopStatus
    dataset: DatasetCounts


def collect(runtime: CentralRuntime) -> DashboardState:
    """A consistent-enough snapshot (each part is read once; parts may be a few ms apart)."""
    pub, nodes, loop, episodes, dataset, scores = (
        runtime.publisher, runtime.nodes, runtime.outer_loop, runtime.episodes, runtime.dataset, runtime.scores,
    )  # fmt: skip
    assert pub is not None and nodes is not None and loop is not None, "collect() needs a started runtime"
    assert episodes is not None and dataset is not None and scores is not None, "collect() needs a started runtime"
    registry = pub.registry
    rejections = registry.rejections(pub.name)
    evaluated = scores.all()
    rows = [
        VersionRow(
            version=m.version,
            status=m.status,
            parent=m.parent,
            created_at=m.created_at,
            size=m.size,
            data=m.data,
            scores=m.metrics or (evaluated[m.version].scores if m.version in evaluated else {}),
            rejection=rejections[m.version].reason if m.version in rejections else None,
        )
        for m in reversed(registry.versions(pub.name)[-MAX_VERSIONS:])
    ]
    records = episodes.records()
    return DashboardState(
        node_id=runtime.settings.node_id,
        current=registry.current(pub.name),
        versions=rows,
        nodes=nodes.view(),
        outer_loop=loop.status(),
        dataset=DatasetCounts(
            post_training=len(dataset.post_training),
            episodes=len(records),
            successes=sum(r.success for r in records),
            with_interventions=sum(bool(r.segments) for r in records),
        ),
    )

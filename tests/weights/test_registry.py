"""The weight registry against a real redis-server: statuses, monotonic versions, sequences, durability."""

import pytest

from shared.runtime.redis_server import RedisServer
from shared.weights.artifacts import ArtifactStore
from shared.weights.registry import RegistryError, UnknownVersionError, WeightRegistry
from shared.wire.schemas.manifest import DataSummary
from shared.wire.signing import verify


def _candidate(
    registry: WeightRegistry,
    store: ArtifactStore,
    payload: bytes,
    *,
    parent: int | None = None,
    data: DataSummary | None = None,
    metrics: dict[str, float] | None = None,
) -> int:
    sha = store.put(payload)
    return registry.add_candidate(
        "vlwa", sha256=sha, size=len(payload), parent=parent, data=data, metrics=metrics
    ).version


def _statuses(registry: WeightRegistry) -> dict[int, str]:
    return {m.version: m.status for m in registry.versions("vlwa")}


def test_versions_statuses_and_sequences(registry: WeightRegistry, store: ArtifactStore, key: bytes) -> None:
    v1 = _candidate(registry, store, b"one", data=DataSummary(episodes=10, successes=4), metrics={"success": 0.4})
    v2 = _candidate(registry, store, b"two", parent=v1)
    assert (v1, v2) == (1, 2)
    assert registry.current("vlwa") is None
    _, p1 = registry.promote("vlwa", v1, "publish")
    _, p2 = registry.promote("vlwa", v2, "publish")
    assert (p1.sequence, p2.sequence) == (1, 2)
    assert _statuses(registry) == {1: "superseded", 2: "published"}
    back, p3 = registry.promote("vlwa", v1, "rollback")
    assert (back.version, back.status, p3.sequence, p3.reason) == (1, "published", 3, "rollback")
    assert _statuses(registry) == {1: "published", 2: "superseded"}
    assert registry.get("vlwa", 1).data.episodes == 10
    # Every stored manifest verifies, whatever its status changes were.
    for m in registry.versions("vlwa"):
        verify(m, key)
    assert registry.check("vlwa", store) == []
    assert registry.lineages() == ["vlwa"]


def test_rejected_candidates_keep_scores_and_reason(registry: WeightRegistry, store: ArtifactStore) -> None:
    v1 = _candidate(registry, store, b"one")
    registry.promote("vlwa", v1, "publish")
    v2 = _candidate(registry, store, b"two")
    registry.record_metrics("vlwa", v2, {"success": 0.1})
    rejected = registry.reject("vlwa", v2, "success 0.10 < current 0.40 - margin 0.05")
    assert rejected.status == "rejected" and rejected.metrics == {"success": 0.1}
    assert registry.rejections("vlwa")[v2].reason.startswith("success 0.10")
    with pytest.raises(RegistryError, match="only a candidate"):
        registry.promote("vlwa", v2, "publish")
    with pytest.raises(RegistryError, match="only candidates"):
        registry.record_metrics("vlwa", v2, {"x": 1.0})
    assert registry.current("vlwa").version == v1  # type: ignore[union-attr]


def test_refused_moves_change_nothing(registry: WeightRegistry, store: ArtifactStore) -> None:
    v1 = _candidate(registry, store, b"one")
    v2 = _candidate(registry, store, b"two")
    registry.promote("vlwa", v2, "publish")
    before = (registry.versions("vlwa"), registry.current("vlwa"))
    with pytest.raises(RegistryError, match="not newer"):
        registry.promote("vlwa", v1, "publish")  # publishing never moves backwards
    with pytest.raises(RegistryError, match="only a superseded"):
        registry.promote("vlwa", v1, "rollback")  # a candidate was never current
    with pytest.raises(RegistryError, match="only a superseded"):
        registry.promote("vlwa", v2, "rollback")  # already current
    with pytest.raises(UnknownVersionError):
        registry.promote("vlwa", 99, "publish")
    with pytest.raises(UnknownVersionError, match="parent 42"):
        _candidate(registry, store, b"three", parent=42)
    assert (registry.versions("vlwa"), registry.current("vlwa")) == before


def test_check_reports_a_missing_blob(registry: WeightRegistry, store: ArtifactStore) -> None:
    v1 = _candidate(registry, store, b"one")
    registry.promote("vlwa", v1, "publish")
    store.delete(registry.get("vlwa", v1).sha256)
    assert any("not in the store" in p for p in registry.check("vlwa", store))


def test_redis_restart_with_aof_loses_no_manifest(
    redis_server: RedisServer, registry: WeightRegistry, store: ArtifactStore
) -> None:
    for payload in (b"one", b"two", b"three"):
        registry.promote("vlwa", _candidate(registry, store, payload), "publish")
    before = (registry.versions("vlwa"), registry.current("vlwa"))
    redis_server.restart()  # SIGKILL, then start again from the AOF
    assert (registry.versions("vlwa"), registry.current("vlwa")) == before
    v4 = _candidate(registry, store, b"four")
    _, pointer = registry.promote("vlwa", v4, "publish")
    assert (v4, pointer.sequence) == (4, 4)
    assert registry.check("vlwa", store) == []

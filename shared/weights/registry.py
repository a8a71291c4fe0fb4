"""The weight registry: signed manifests, statuses, rejections and the current pointer, in Redis.

Per lineage ``<name>`` (e.g. ``vlwa``) the registry keeps, under ``tandem:weights:<name>:``:

- ``manifests``: hash version -> signed `WeightManifest` JSON;
- ``version``: the last version handed out (versions are monotonic integers, without gaps);
- ``sequence``: the last announcement sequence (grows with every publish and every rollback);
- ``current``: the `CurrentPointer` JSON (which version is current, under which sequence, and why);
- ``rejections``: hash version -> `Rejection` JSON (why a candidate was not published).

Every change is one optimistic Redis transaction (WATCH/MULTI/EXEC), so a central learner killed at any
point leaves either the old state or the new one, never a pointer to a half-recorded version. Statuses:
``candidate`` (recorded, blob stored, not announced), ``published`` (the current version: exactly one per
lineage), ``superseded`` (was current; a rollback target) and ``rejected``. Manifests are re-signed whenever
their status changes, so every stored manifest verifies.
"""

from __future__ import annotations

from collections.abc import Callable
from datetime import UTC, datetime
from typing import Literal, TypeVar

import redis
from pydantic import BaseModel, Field, ValidationError

from shared.weights.artifacts import ArtifactStore, BlobNotFoundError
from shared.wire.schemas.common import Id, Sha256
from shared.wire.schemas.manifest import DataSummary, WeightManifest
from shared.wire.signing import sign, verify

LINEAGES = "tandem:weights:lineages"

T = TypeVar("T")
M = TypeVar("M", bound=BaseModel)


class CurrentPointer(BaseModel):
    """Which version of a lineage is current, and the announcement sequence that made it so."""

    name: Id
    version: int = Field(ge=1)
    sequence: int = Field(ge=1)
    reason: Literal["publish", "rollback"]
    at: datetime


class Rejection(BaseModel):
    """Why a candidate was not published (its evaluation scores stay in the manifest's `metrics`)."""

    version: int = Field(ge=1)
    reason: str
    at: datetime


class RegistryError(ValueError):
    """A change the registry refuses (e.g. publishing a rejected version, or moving backwards by publish)."""


class UnknownVersionError(KeyError):
    """No manifest with this version in the lineage."""


class _Keys:
    def __init__(self, name: str) -> None:
        base = f"tandem:weights:{name}"
        self.manifests = f"{base}:manifests"
        self.version = f"{base}:version"
        self.sequence = f"{base}:sequence"
        self.current = f"{base}:current"
        self.rejections = f"{base}:rejections"


def _now() -> datetime:
    return datetime.now(UTC)


class WeightRegistry:
    """Manifests of every lineage, in Redis. `key` signs every manifest it stores."""

    def __init__(self, client: redis.Redis, key: bytes) -> None:
        if not key:
            raise ValueError("the registry signs manifests: set TANDEM_MANIFEST_KEY")
        self._redis = client
        self._key = key

    # Reads ----------------------------------------------------------------------------------------------

    def lineages(self) -> list[str]:
        return sorted(m.decode() for m in self._redis.smembers(LINEAGES))

    def get(self, name: str, version: int) -> WeightManifest:
        raw = self._redis.hget(_Keys(name).manifests, str(version))
        if raw is None:
            raise UnknownVersionError(f"{name} has no version {version}")
        return self._parse(WeightManifest, raw, f"{_Keys(name).manifests}[{version}]")

    def versions(self, name: str) -> list[WeightManifest]:
        """Every manifest of `name`, oldest first."""
        key = _Keys(name).manifests
        raw = self._redis.hgetall(key)
        return sorted(
            (self._parse(WeightManifest, v, f"{key}[{k.decode()}]") for k, v in raw.items()), key=lambda m: m.version
        )

    def current(self, name: str) -> CurrentPointer | None:
        raw = self._redis.get(_Keys(name).current)
        return None if raw is None else self._parse(CurrentPointer, raw, _Keys(name).current)

    def current_manifest(self, name: str) -> WeightManifest | None:
        pointer = self.current(name)
        return None if pointer is None else self.get(name, pointer.version)

    def rejections(self, name: str) -> dict[int, Rejection]:
        key = _Keys(name).rejections
        return {int(k): self._parse(Rejection, v, f"{key}[{k.decode()}]") for k, v in self._redis.hgetall(key).items()}

    # Changes --------------------------------------------------------------------------------------------

    def add_candidate(
        self,
        name: str,
        *,
        sha256: Sha256,
        size: int,
        kind: Literal["vlwa", "residual"] = "vlwa",
        parent: int | None = None,
        data: DataSummary | None = None,
        metrics: dict[str, float] | None = None,
        trained_against: int | None = None,
    ) -> WeightManifest:
        """Record a new version (status ``candidate``) whose blob is already in the artifact store."""
        k = _Keys(name)

        def txn(pipe: redis.client.Pipeline) -> WeightManifest:
            version = int(pipe.get(k.version) or 0) + 1
            if parent is not None and not pipe.hexists(k.manifests, str(parent)):
                raise UnknownVersionError(f"parent {parent} of the new {name} version does not exist")
            manifest = self._sign(
                WeightManifest(
                    kind=kind,
                    name=name,
                    version=version,
                    parent=parent,
                    sha256=sha256,
                    size=size,
                    created_at=_now(),
                    data=data or DataSummary(),
                    metrics=metrics or {},
                    status="candidate",
                    trained_against=trained_against,
                )
            )
            pipe.multi()
            pipe.set(k.version, version)
            pipe.hset(k.manifests, str(version), manifest.model_dump_json())
            pipe.sadd(LINEAGES, name)
            return manifest

        return self._transaction(txn, k.version)

    def record_metrics(self, name: str, version: int, metrics: dict[str, float]) -> WeightManifest:
        """Add evaluation scores to a candidate (before it is published or rejected)."""
        k = _Keys(name)

        def txn(pipe: redis.client.Pipeline) -> WeightManifest:
            manifest = self._get_in(pipe, name, version)
            if manifest.status != "candidate":
                raise RegistryError(f"{name} v{version} is {manifest.status}; only candidates take new metrics")
            updated = self._sign(manifest.model_copy(update={"metrics": {**manifest.metrics, **metrics}}))
            pipe.multi()
            pipe.hset(k.manifests, str(version), updated.model_dump_json())
            return updated

        return self._transaction(txn, k.manifests)

    def reject(self, name: str, version: int, reason: str) -> WeightManifest:
        """Mark a candidate ``rejected`` and record why (its scores stay in `metrics`)."""
        k = _Keys(name)

        def txn(pipe: redis.client.Pipeline) -> WeightManifest:
            manifest = self._get_in(pipe, name, version)
            if manifest.status != "candidate":
                raise RegistryError(f"{name} v{version} is {manifest.status}; only candidates can be rejected")
            updated = self._sign(manifest.model_copy(update={"status": "rejected"}))
            rejection = Rejection(version=version, reason=reason, at=_now())
            pipe.multi()
            pipe.hset(k.manifests, str(version), updated.model_dump_json())
            pipe.hset(k.rejections, str(version), rejection.model_dump_json())
            return updated

        return self._transaction(txn, k.manifests)

    def promote(
        self, name: str, version: int, reason: Literal["publish", "rollback"]
    ) -> tuple[WeightManifest, CurrentPointer]:
        """Make `version` current under a new sequence number.

        ``publish`` takes a candidate newer than the current version; ``rollback`` takes a superseded one.
        The previous current version becomes ``superseded``. Returns the new manifest and pointer.
        """
        k = _Keys(name)

        def txn(pipe: redis.client.Pipeline) -> tuple[WeightManifest, CurrentPointer]:
            manifest = self._get_in(pipe, name, version)
            raw_pointer = pipe.get(k.current)
            pointer = None if raw_pointer is None else self._parse(CurrentPointer, raw_pointer, k.current)
            if reason == "publish":
                if manifest.status != "candidate":
                    raise RegistryError(f"{name} v{version} is {manifest.status}; only a candidate can be published")
                if pointer is not None and version <= pointer.version:
                    raise RegistryError(
                        f"{name} v{version} is not newer than the current v{pointer.version}; use a rollback"
                    )
            elif manifest.status != "superseded":
                raise RegistryError(
                    f"{name} v{version} is {manifest.status}; only a superseded version can be rolled back to"
                )
            previous = None if pointer is None else self._get_in(pipe, name, pointer.version)
            sequence = int(pipe.get(k.sequence) or 0) + 1
            current = self._sign(manifest.model_copy(update={"status": "published"}))
            new_pointer = CurrentPointer(name=name, version=version, sequence=sequence, reason=reason, at=_now())
            pipe.multi()
            if previous is not None:
                old = self._sign(previous.model_copy(update={"status": "superseded"}))
                pipe.hset(k.manifests, str(old.version), old.model_dump_json())
            pipe.hset(k.manifests, str(version), current.model_dump_json())
            pipe.set(k.sequence, sequence)
            pipe.set(k.current, new_pointer.model_dump_json())
            return current, new_pointer

        return self._transaction(txn, k.manifests, k.current, k.sequence)

    # Consistency ----------------------------------------------------------------------------------------

    def check(self, name: str, store: ArtifactStore) -> list[str]:
        """Problems with a lineage's records (empty when consistent): every manifest verifies and has its
        blob in `store`, exactly the current version is ``published``, and the counters are ahead of use."""
        problems: list[str] = []
        manifests = self.versions(name)
        pointer = self.current(name)
        for m in manifests:
            try:
                verify(m, self._key)
            except ValueError as exc:
                problems.append(str(exc))
            try:
                if store.size(m.sha256) != m.size:
                    problems.append(f"{name} v{m.version}: stored blob size differs from the manifest's {m.size}")
            except BlobNotFoundError:
                if m.status != "rejected":
                    problems.append(f"{name} v{m.version} ({m.status}): blob {m.sha256} is not in the store")
        published = [m.version for m in manifests if m.status == "published"]
        expected = [] if pointer is None else [pointer.version]
        if published != expected:
            problems.append(f"{name}: published versions {published}, but the current pointer says {expected}")
        last_version = int(self._redis.get(_Keys(name).version) or 0)
        if manifests and manifests[-1].version > last_version:
            problems.append(f"{name}: version counter {last_version} is behind v{manifests[-1].version}")
        last_sequence = int(self._redis.get(_Keys(name).sequence) or 0)
        if pointer is not None and pointer.sequence > last_sequence:
            problems.append(f"{name}: sequence counter {last_sequence} is behind the pointer's {pointer.sequence}")
        return problems

    # Internals ------------------------------------------------------------------------------------------

    def _sign(self, manifest: WeightManifest) -> WeightManifest:
        return sign(manifest.model_copy(update={"signature": None}), self._key)

    def _get_in(self, pipe: redis.client.Pipeline, name: str, version: int) -> WeightManifest:
        raw = pipe.hget(_Keys(name).manifests, str(version))
        if raw is None:
            raise UnknownVersionError(f"{name} has no version {version}")
        return self._parse(WeightManifest, raw, f"{_Keys(name).manifests}[{version}]")

    def _transaction(self, fn: Callable[[redis.client.Pipeline], T], *watch: str) -> T:
        return self._redis.transaction(fn, *watch, value_from_callable=True)

    @staticmethod
    def _parse(model: type[M], raw: bytes, where: str) -> M:
        try:
            return model.model_validate_json(raw)
        except ValidationError as exc:
            raise RegistryError(f"redis key {where} does not hold a valid {model.__name__}: {exc}") from None

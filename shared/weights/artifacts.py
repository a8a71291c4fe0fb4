"""Content-addressed blob store on disk, and single-file bundles of checkpoint directories.

`ArtifactStore` keeps each blob at ``<root>/blobs/<sha[:2]>/<sha>``, named by the sha256 of its bytes. A write
goes to a temporary file under ``<root>/tmp/<writer>/``, is fsynced, then renamed into place (and the directory
fsynced), so a blob path either does not exist or holds the complete bytes: a writer killed mid-write leaves
only a temporary file, which the same writer removes at its next start (`clean_temp`). `get` verifies the
sha256 on every read; `read_range` does not (chunk servers rely on the receiver's end-to-end check).

The root may be a shared volume: readers on other machines see a blob only once its rename is durable.

`bundle` / `unbundle` pack a checkpoint directory (safetensors weights plus JSON config files) into one
safetensors blob without pickle: each ``.safetensors`` file travels as a uint8 tensor named by its relative
path, each ``.json`` file as text in the safetensors metadata (so the header alone shows the config).
"""

from __future__ import annotations

import hashlib
import json
import struct
from collections.abc import Iterator
from pathlib import Path, PurePosixPath

import numpy as np
import safetensors.numpy

from shared.core.durable import write_atomically

BUNDLE_FORMAT = "tandem.bundle/1"
_BUNDLE_SUFFIXES = (".safetensors", ".json")
_TENSOR_PREFIX = "file:"
_JSON_PREFIX = "json:"
_HASH_BLOCK = 8 << 20


class BlobNotFoundError(FileNotFoundError):
    """No blob with this sha256 in the store."""


class CorruptBlobError(ValueError):
    """A stored blob whose bytes no longer hash to its name."""


class BundleError(ValueError):
    """A directory that cannot be bundled, or bytes that are not a valid bundle."""


def _check_sha(sha256: str) -> str:
    if len(sha256) != 64 or any(c not in "0123456789abcdef" for c in sha256):
        raise ValueError(f"not a lowercase hex sha256: {sha256!r}")
    return sha256


class ArtifactStore:
    """Blobs on disk addressed by sha256. `writer` names this process's temporary directory."""

    def __init__(self, root: Path, *, writer: str = "local") -> None:
        if not writer or "/" in writer or writer.startswith("."):
            raise ValueError(f"writer must be a plain name, got {writer!r}")
        self.root = Path(root)
        self._tmp = self.root / "tmp" / writer

    def path(self, sha256: str) -> Path:
        sha = _check_sha(sha256)
        return self.root / "blobs" / sha[:2] / sha

    def has(self, sha256: str) -> bool:
        return self.path(sha256).is_file()

    def size(self, sha256: str) -> int:
        try:
            return self.path(sha256).stat().st_size
        except FileNotFoundError:
            raise BlobNotFoundError(f"no blob {sha256} in {self.root}") from None

    def put(self, data: bytes | memoryview) -> str:
        """Store `data` (durably) and return its sha256. Storing the same bytes twice is a no-op."""
        sha = hashlib.sha256(data).hexdigest()
        path = self.path(sha)
        # An existing path is complete (renames are atomic), unless the disk rotted: then rewrite it.
        if not (path.is_file() and path.stat().st_size == len(data) and self._hash_file(path) == sha):
            write_atomically(path, data, self._tmp)
        return sha

    def get(self, sha256: str) -> bytes:
        """The blob's bytes, verified against its name; `CorruptBlobError` if they do not match."""
        path = self.path(sha256)
        try:
            data = path.read_bytes()
        except FileNotFoundError:
            raise BlobNotFoundError(f"no blob {sha256} in {self.root}") from None
        actual = hashlib.sha256(data).hexdigest()
        if actual != sha256:
            raise CorruptBlobError(f"{path}: content hashes to {actual}, not {sha256}")
        return data

    def verify(self, sha256: str) -> None:
        """Raise `BlobNotFoundError` or `CorruptBlobError` unless the stored blob is intact."""
        path = self.path(sha256)
        if not path.is_file():
            raise BlobNotFoundError(f"no blob {sha256} in {self.root}")
        actual = self._hash_file(path)
        if actual != sha256:
            raise CorruptBlobError(f"{path}: content hashes to {actual}, not {sha256}")

    def read_range(self, sha256: str, offset: int, length: int) -> bytes:
        """Bytes ``[offset, offset + length)`` of a blob, unverified (the reader checks the whole blob)."""
        try:
            with self.path(sha256).open("rb") as f:
                f.seek(offset)
                return f.read(length)
        except FileNotFoundError:
            raise BlobNotFoundError(f"no blob {sha256} in {self.root}") from None

    def shas(self) -> Iterator[str]:
        blobs = self.root / "blobs"
        if blobs.is_dir():
            for path in sorted(blobs.glob("??/*")):
                yield path.name

    def delete(self, sha256: str) -> None:
        self.path(sha256).unlink(missing_ok=True)

    def clean_temp(self) -> int:
        """Remove this writer's leftover temporary files (from a crash mid-write). Returns how many."""
        if not self._tmp.is_dir():
            return 0
        removed = 0
        for part in self._tmp.glob("*.part"):
            part.unlink(missing_ok=True)
            removed += 1
        return removed

    @staticmethod
    def _hash_file(path: Path) -> str:
        h = hashlib.sha256()
        with path.open("rb") as f:
            while block := f.read(_HASH_BLOCK):
                h.update(block)
        return h.hexdigest()


def _bundle_path(rel: str) -> PurePosixPath:
    """A relative path inside a bundle: no absolute paths, no '..', so unbundling cannot escape its directory."""
    path = PurePosixPath(rel)
    if not rel or path.is_absolute() or any(part in ("", ".", "..") for part in rel.split("/")) or "\\" in rel:
        raise BundleError(f"unsafe path in bundle: {rel!r}")
    if path.suffix not in _BUNDLE_SUFFIXES:
        raise BundleError(f"{rel}: only {', '.join(_BUNDLE_SUFFIXES)} files can be bundled")
    return path


def bundle_files(files: dict[str, bytes]) -> bytes:
    """Pack ``{relative path: bytes}`` (safetensors and JSON files) into one safetensors blob."""
    if not files:
        raise BundleError("nothing to bundle")
    tensors: dict[str, np.ndarray] = {}
    index: list[dict[str, object]] = []
    metadata = {"format": BUNDLE_FORMAT}
    for rel in sorted(files):
        path, data = _bundle_path(rel), files[rel]
        if path.suffix == ".json":
            try:
                text = data.decode("utf-8")
                json.loads(text)
            except (UnicodeDecodeError, json.JSONDecodeError) as exc:
                raise BundleError(f"{rel}: not a UTF-8 JSON file: {exc}") from None
            metadata[_JSON_PREFIX + rel] = text
        else:
            tensors[_TENSOR_PREFIX + rel] = np.frombuffer(data, dtype=np.uint8)
        index.append({"path": rel, "size": len(data), "sha256": hashlib.sha256(data).hexdigest()})
    metadata["files"] = json.dumps(index, separators=(",", ":"))
    return safetensors.numpy.save(tensors, metadata=metadata)


def bundle(directory: Path) -> bytes:
    """Pack every file under `directory` (``.safetensors`` and ``.json`` only) into one safetensors blob."""
    directory = Path(directory)
    if not directory.is_dir():
        raise BundleError(f"{directory} is not a directory")
    files: dict[str, bytes] = {}
    for path in sorted(p for p in directory.rglob("*") if p.is_file()):
        rel = path.relative_to(directory).as_posix()
        _bundle_path(rel)
        files[rel] = path.read_bytes()
    return bundle_files(files)


def _bundle_header(blob: bytes) -> tuple[dict[str, object], dict[str, str], int]:
    """(tensor entries, metadata, offset of the data section) of a bundle's safetensors header."""
    # The safetensors layout: little-endian u64 header length, the JSON header, then the tensor bytes.
    if len(blob) < 8:
        raise BundleError(f"a {len(blob)}-byte blob is not a safetensors bundle")
    (n,) = struct.unpack("<Q", blob[:8])
    if n > len(blob) - 8:
        raise BundleError(f"safetensors header of {n} bytes overruns the {len(blob)}-byte blob")
    try:
        header = json.loads(bytes(blob[8 : 8 + n]))
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise BundleError(f"safetensors header is not JSON: {exc}") from None
    metadata = header.pop("__metadata__", None) if isinstance(header, dict) else None
    if not isinstance(metadata, dict) or metadata.get("format") != BUNDLE_FORMAT:
        raise BundleError(f"not a {BUNDLE_FORMAT} blob (metadata 'format' missing or different)")
    return header, metadata, 8 + n


def _tensor_bytes(blob: memoryview, entry: object, start: int, rel: str) -> bytes:
    if not isinstance(entry, dict) or entry.get("dtype") != "U8":
        raise BundleError(f"{rel}: not stored as a uint8 tensor")
    offsets = entry.get("data_offsets")
    if not (isinstance(offsets, list) and len(offsets) == 2 and all(isinstance(o, int) for o in offsets)):
        raise BundleError(f"{rel}: bad data_offsets {offsets!r}")
    begin, end = start + offsets[0], start + offsets[1]
    if not start <= begin <= end <= len(blob):
        raise BundleError(f"{rel}: data_offsets {offsets} outside the blob")
    return bytes(blob[begin:end])


def read_bundle(blob: bytes, *, check_files: bool = True) -> dict[str, bytes]:
    """Unpack a bundle in memory: ``{relative path: bytes}`` (one copy of each file).

    Each file's size is checked against the bundle's index, and its sha256 too unless `check_files` is
    False (for a blob already verified as a whole against a signed manifest, where it would hash twice).
    """
    header, metadata, start = _bundle_header(blob)
    view = memoryview(blob)
    try:
        index = json.loads(metadata["files"])
    except (KeyError, json.JSONDecodeError) as exc:
        raise BundleError(f"corrupt bundle index: {exc}") from None
    files: dict[str, bytes] = {}
    for entry in index:
        rel = str(entry["path"])
        if _bundle_path(rel).suffix == ".json":
            if _JSON_PREFIX + rel not in metadata:
                raise BundleError(f"bundle lists {rel} but does not hold it")
            data = metadata[_JSON_PREFIX + rel].encode("utf-8")
        else:
            if _TENSOR_PREFIX + rel not in header:
                raise BundleError(f"bundle lists {rel} but does not hold it")
            data = _tensor_bytes(view, header[_TENSOR_PREFIX + rel], start, rel)
        if len(data) != entry["size"] or (check_files and hashlib.sha256(data).hexdigest() != entry["sha256"]):
            raise BundleError(f"{rel}: contents do not match the bundle's index")
        files[rel] = data
    return files


def unbundle(blob: bytes, directory: Path) -> list[Path]:
    """Write a bundle's files under `directory` (each written atomically); returns their paths."""
    directory = Path(directory)
    written: list[Path] = []
    for rel, data in read_bundle(blob).items():
        path = directory / rel
        write_atomically(path, data, path.parent)
        written.append(path)
    return written

"""The content-addressed artifact store and checkpoint bundles."""

import hashlib
import json
from pathlib import Path

import numpy as np
import pytest
import safetensors
import safetensors.numpy
from hypothesis import given, settings
from hypothesis import strategies as st

from shared.weights.artifacts import (
    ArtifactStore,
    BlobNotFoundError,
    BundleError,
    CorruptBlobError,
    bundle,
    bundle_files,
    read_bundle,
    unbundle,
)


def test_put_get_is_content_addressed_and_verified(tmp_path: Path) -> None:
    store = ArtifactStore(tmp_path)
    data = b"weights" * 1000
    sha = store.put(data)
    assert sha == hashlib.sha256(data).hexdigest()
    assert store.path(sha) == tmp_path / "blobs" / sha[:2] / sha
    assert store.get(sha) == data and store.size(sha) == len(data)
    assert store.put(data) == sha  # idempotent
    assert list(store.shas()) == [sha]
    assert store.read_range(sha, 7, 7) == b"weights"
    missing = "0" * 64
    with pytest.raises(BlobNotFoundError, match=missing):
        store.get(missing)
    with pytest.raises(ValueError, match="sha256"):
        store.path("../../etc/passwd")


def test_corruption_is_detected_on_read_and_repaired_by_put(tmp_path: Path) -> None:
    store = ArtifactStore(tmp_path)
    data = bytes(range(256)) * 64
    sha = store.put(data)
    path = store.path(sha)
    path.write_bytes(b"\xff" + data[1:])  # one flipped byte on disk
    with pytest.raises(CorruptBlobError, match=str(path)):
        store.get(sha)
    with pytest.raises(CorruptBlobError):
        store.verify(sha)
    store.put(data)
    store.verify(sha)


def test_what_a_killed_writer_leaves_is_invisible_and_cleaned(tmp_path: Path) -> None:
    store = ArtifactStore(tmp_path, writer="central-0")
    # SIGKILL mid-write leaves a temp file only: no blob path exists, and only the same writer removes it.
    tmp_dir = tmp_path / "tmp" / "central-0"
    tmp_dir.mkdir(parents=True)
    (tmp_dir / "abc.part").write_bytes(b"half a blob")
    (tmp_path / "tmp" / "other").mkdir()
    (tmp_path / "tmp" / "other" / "def.part").write_bytes(b"someone else's")
    assert list(store.shas()) == []
    assert store.clean_temp() == 1
    assert not (tmp_dir / "abc.part").exists() and (tmp_path / "tmp" / "other" / "def.part").exists()
    with pytest.raises(ValueError, match="writer"):
        ArtifactStore(tmp_path, writer="../x")


def _checkpoint_dir(root: Path) -> Path:
    root.mkdir()
    (root / "policy").mkdir()
    tensors = {"w": np.arange(12, dtype=np.float32).reshape(3, 4), "b": np.zeros(4, np.int64)}
    (root / "policy" / "model.safetensors").write_bytes(safetensors.numpy.save(tensors, metadata={"k": "v"}))
    (root / "policy" / "config.json").write_text(json.dumps({"hidden": 64, "name": "vlwa-é"}))
    (root / "manifest.json").write_text("{}")
    return root


def test_bundle_round_trips_a_checkpoint_directory(tmp_path: Path) -> None:
    src = _checkpoint_dir(tmp_path / "ckpt")
    blob = bundle(src)
    files = read_bundle(blob)
    assert set(files) == {"manifest.json", "policy/config.json", "policy/model.safetensors"}
    for rel, data in files.items():
        assert data == (src / rel).read_bytes()
    out = tmp_path / "out"
    written = unbundle(blob, out)
    assert sorted(p.relative_to(out).as_posix() for p in written) == sorted(files)
    loaded = safetensors.numpy.load((out / "policy" / "model.safetensors").read_bytes())
    np.testing.assert_array_equal(loaded["w"], np.arange(12, dtype=np.float32).reshape(3, 4))
    # The bundle is itself a safetensors file whose header shows the JSON config without loading tensors.
    (tmp_path / "bundle.safetensors").write_bytes(blob)
    with safetensors.safe_open(str(tmp_path / "bundle.safetensors"), "np") as f:
        meta = f.metadata()
    assert json.loads(meta["json:policy/config.json"])["hidden"] == 64


def test_bundle_refuses_unsafe_or_foreign_files(tmp_path: Path) -> None:
    src = _checkpoint_dir(tmp_path / "ckpt")
    (src / "optimizer.pt").write_bytes(b"pickle!")
    with pytest.raises(BundleError, match=r"optimizer\.pt"):
        bundle(src)
    with pytest.raises(BundleError, match="unsafe path"):
        bundle_files({"../escape.json": b"{}"})
    with pytest.raises(BundleError, match="unsafe path"):
        bundle_files({"/abs.json": b"{}"})
    with pytest.raises(BundleError, match=r"bad\.json"):
        bundle_files({"bad.json": b"{not json"})
    with pytest.raises(BundleError, match=r"not a tandem\.bundle"):
        read_bundle(safetensors.numpy.save({"w": np.zeros(2, np.float32)}))
    with pytest.raises(BundleError):
        read_bundle(b"\x01\x02")


def test_bundle_detects_tampered_contents() -> None:
    blob = bytearray(bundle_files({"m.safetensors": b"\x07" * 64, "c.json": b"[]"}))
    blob[-1] ^= 0xFF  # the last byte is tensor data
    with pytest.raises(BundleError, match=r"m\.safetensors"):
        read_bundle(bytes(blob))


_names = st.from_regex(r"[a-z][a-z0-9_]{0,8}(/[a-z][a-z0-9_]{0,8}){0,2}", fullmatch=True)


@settings(max_examples=40, deadline=None)
@given(
    tensors=st.dictionaries(_names.map(lambda n: n + ".safetensors"), st.binary(max_size=300), max_size=4),
    configs=st.dictionaries(
        _names.map(lambda n: n + ".json"),
        st.recursive(st.none() | st.integers() | st.text(max_size=10), lambda c: st.lists(c, max_size=3)),
        max_size=3,
    ),
)
def test_bundle_files_round_trip_property(tensors: dict[str, bytes], configs: dict[str, object]) -> None:
    files = {**tensors, **{k: json.dumps(v).encode() for k, v in configs.items()}}
    if not files:
        return
    assert read_bundle(bundle_files(files)) == files

"""Durable writes: the old file or the whole new one, never a partial file or a stray temporary."""

from __future__ import annotations

from pathlib import Path

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from shared.core.durable import write_atomically


@settings(max_examples=30, deadline=None)
@given(old=st.binary(max_size=2048), new=st.binary(max_size=2048))
def test_a_write_replaces_the_whole_file(tmp_path_factory: pytest.TempPathFactory, old: bytes, new: bytes) -> None:
    root = tmp_path_factory.mktemp("durable")
    path = root / "sub" / "blob.bin"
    write_atomically(path, old)
    write_atomically(path, new, tmp_dir=root / "tmp")
    assert path.read_bytes() == new
    assert sorted(p.name for p in root.rglob("*") if p.is_file()) == ["blob.bin"]


def test_a_failed_write_keeps_the_old_file_and_leaves_no_temporary(tmp_path: Path) -> None:
    path = tmp_path / "state.json"
    write_atomically(path, b"old")
    with pytest.raises(TypeError):
        write_atomically(path, "not bytes")  # type: ignore[arg-type]
    assert path.read_bytes() == b"old" and [p.name for p in tmp_path.iterdir()] == ["state.json"]

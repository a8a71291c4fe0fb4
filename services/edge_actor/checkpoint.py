"""Edge checkpoints: replay buffers, the actor-critic (with Adam moments) and the loop's counters, on disk.

Layout under ``<data_dir>/checkpoints``: ``ckpt-<n>/`` holds ``td3.safetensors`` (every network and
optimiser tensor), ``replay-<buffer>.safetensors`` (numeric columns, oldest row first),
``replay-<buffer>.json`` (text columns) and ``state.json`` (counters, versions, optimiser groups);
``LATEST`` names the newest complete one. A checkpoint is written into a temporary directory, fsynced,
renamed into place, and only then named by ``LATEST`` (itself replaced atomically), so a process killed
at any moment leaves the previous checkpoint intact. No pickle: safetensors and JSON only.
"""

from __future__ import annotations

import json
import logging
import shutil
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import safetensors.numpy
import safetensors.torch
from numpy.typing import NDArray
from torch import Tensor

from shared.core.durable import fsync_dir, write_synced

log = logging.getLogger(__name__)

LATEST = "LATEST"
FORMAT = 1


class CheckpointError(ValueError):
    """A checkpoint directory that cannot be read back."""


@dataclass(frozen=True)
class Snapshot:
    tensors: dict[str, Tensor]
    """the actor-critic (`TD3.state_tensors`)"""
    buffers: dict[str, tuple[dict[str, NDArray[Any]], dict[str, list[str]]]]
    """buffer name -> (numeric columns, text columns), oldest row first"""
    state: dict[str, Any]
    """JSON-able counters and metadata"""


def _number(path: Path) -> int:
    try:
        return int(path.name.removeprefix("ckpt-"))
    except ValueError:
        return -1


def save_checkpoint(root: Path, snap: Snapshot, *, keep: int = 2) -> Path:
    """Write `snap` as the newest checkpoint under `root`; keeps the newest `keep` of them."""
    root.mkdir(parents=True, exist_ok=True)
    existing = sorted((p for p in root.glob("ckpt-*") if _number(p) >= 0), key=_number)
    n = _number(existing[-1]) + 1 if existing else 1
    for stale in root.glob(".tmp-ckpt-*"):  # left by a process killed mid-write
        shutil.rmtree(stale, ignore_errors=True)
    tmp = root / f".tmp-ckpt-{n}"
    tmp.mkdir()
    write_synced(tmp / "td3.safetensors", safetensors.torch.save(snap.tensors))
    for name, (arrays, text) in snap.buffers.items():
        write_synced(tmp / f"replay-{name}.safetensors", safetensors.numpy.save(arrays))
        write_synced(tmp / f"replay-{name}.json", json.dumps(text).encode())
    write_synced(tmp / "state.json", json.dumps({"format": FORMAT, **snap.state}, sort_keys=True).encode())
    fsync_dir(tmp)
    final = root / f"ckpt-{n}"
    tmp.rename(final)
    pointer = root / f".{LATEST}.tmp"
    write_synced(pointer, final.name.encode())
    pointer.replace(root / LATEST)
    fsync_dir(root)
    for old in existing[: max(0, len(existing) + 1 - keep)]:
        shutil.rmtree(old, ignore_errors=True)
    return final


def latest_checkpoint(root: Path) -> Path | None:
    """The directory ``LATEST`` names, else the highest-numbered complete one, else None."""
    pointer = root / LATEST
    if pointer.is_file():
        named = root / pointer.read_text().strip()
        if named.is_dir():
            return named
        log.warning("%s names %s, which is missing; using the newest checkpoint instead", pointer, named.name)
    candidates = sorted((p for p in root.glob("ckpt-*") if _number(p) >= 0), key=_number)
    return candidates[-1] if candidates else None


def load_checkpoint(path: Path, buffers: tuple[str, ...]) -> Snapshot:
    """Read a checkpoint directory (raises `CheckpointError` naming the file that is missing or damaged)."""
    try:
        state = json.loads((path / "state.json").read_text())
        if state.get("format") != FORMAT:
            raise CheckpointError(f"{path / 'state.json'}: format {state.get('format')}, expected {FORMAT}")
        tensors = safetensors.torch.load((path / "td3.safetensors").read_bytes())
        data = {}
        for name in buffers:
            arrays = safetensors.numpy.load((path / f"replay-{name}.safetensors").read_bytes())
            text = json.loads((path / f"replay-{name}.json").read_text())
            data[name] = ({k: np.asarray(v) for k, v in arrays.items()}, text)
    except (OSError, ValueError, safetensors.SafetensorError) as exc:
        if isinstance(exc, CheckpointError):
            raise
        raise CheckpointError(f"checkpoint {path} cannot be read: {type(exc).__name__}: {exc}") from None
    state.pop("format")
    return Snapshot(tensors, data, state)

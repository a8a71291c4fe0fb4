"""Checkpoint files: weights as safetensors plus a JSON manifest, for every VLWA component.

A checkpoint is a directory with `weights.safetensors` and `manifest.json`. The manifest always
holds `format`, `kind` (what was saved: "policy", "lam", "frame_ae", "wm", ...), `weights_sha256`
and whatever the caller adds (config, normalisation, version, metrics, data summary, file names of
tokenizers saved beside it). No pickle anywhere.
"""

from __future__ import annotations

import hashlib
import json
from pathlib import Path
from typing import Any

from safetensors.torch import load, load_file, save_file
from torch import Tensor, nn

from shared.vlwa.config import FrameAEConfig, LAMConfig, WMConfig, from_dict, to_dict
from shared.vlwa.frame_ae import FrameAutoencoder
from shared.vlwa.lam import LatentActionModel
from shared.vlwa.wm import LACWM

FORMAT = "tandem.vlwa.checkpoint/1"
WEIGHTS = "weights.safetensors"
MANIFEST = "manifest.json"


def save_checkpoint(directory: Path, kind: str, module: nn.Module, manifest: dict[str, Any]) -> Path:
    """Write module's state dict and the manifest (plus format, kind, weights hash) into `directory`."""
    directory = Path(directory)
    directory.mkdir(parents=True, exist_ok=True)
    tensors = {k: v.detach().contiguous() for k, v in module.state_dict().items()}
    save_file(tensors, str(directory / WEIGHTS))
    full = {"format": FORMAT, "kind": kind, "weights_sha256": sha256_file(directory / WEIGHTS), **manifest}
    (directory / MANIFEST).write_text(json.dumps(full, indent=1, sort_keys=True))
    return directory


def read_manifest(directory: Path, kind: str) -> dict[str, Any]:
    path = Path(directory) / MANIFEST
    if not path.is_file():
        raise FileNotFoundError(f"no checkpoint manifest at {path}")
    return parse_manifest(path.read_text(), kind, str(path))


def parse_manifest(text: str | bytes, kind: str, where: str) -> dict[str, Any]:
    """A manifest's JSON, checked for the format and the `kind` of checkpoint (`where` names it in errors)."""
    manifest = json.loads(text)
    if not isinstance(manifest, dict) or manifest.get("format") != FORMAT:
        got = manifest.get("format") if isinstance(manifest, dict) else type(manifest).__name__
        raise ValueError(f"{where}: format {got!r}, expected {FORMAT!r}")
    if manifest.get("kind") != kind:
        raise ValueError(f"{where}: holds a {manifest.get('kind')!r} checkpoint, expected {kind!r}")
    return manifest


def weights_from_bytes(data: bytes, manifest: dict[str, Any], where: str) -> dict[str, Tensor]:
    """The weights of a checkpoint held in memory, after checking them against the manifest's hash."""
    digest = hashlib.sha256(data).hexdigest()
    if digest != manifest["weights_sha256"]:
        raise ValueError(f"{where}: sha256 {digest} does not match the manifest's {manifest['weights_sha256']}")
    return load(data)


def load_weights(directory: Path, manifest: dict[str, Any]) -> dict[str, Tensor]:
    """The weights of a checkpoint, after checking them against the manifest's hash."""
    path = Path(directory) / WEIGHTS
    if not path.is_file():
        raise FileNotFoundError(f"no weights at {path}")
    digest = sha256_file(path)
    if digest != manifest["weights_sha256"]:
        raise ValueError(f"{path}: sha256 {digest} does not match the manifest's {manifest['weights_sha256']}")
    return load_file(str(path))


def sha256_file(path: Path) -> str:
    h = hashlib.sha256()
    with Path(path).open("rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


COMPONENTS: dict[str, tuple[type[nn.Module], type]] = {
    "lam": (LatentActionModel, LAMConfig),
    "frame_ae": (FrameAutoencoder, FrameAEConfig),
    "wm": (LACWM, WMConfig),
}


def save_component(directory: Path, kind: str, module: nn.Module, extra: dict[str, Any] | None = None) -> Path:
    """Save a stage-1 component ("lam", "frame_ae", "wm") with its config (and e.g. metrics in `extra`)."""
    if kind not in COMPONENTS:
        raise ValueError(f"unknown component kind {kind!r}; known: {sorted(COMPONENTS)}")
    return save_checkpoint(directory, kind, module, {"config": to_dict(module.config), **(extra or {})})


def load_component(directory: Path, kind: str) -> tuple[nn.Module, dict[str, Any]]:
    """Inverse of `save_component`: the module (in eval mode) and its manifest."""
    cls, config_cls = COMPONENTS[kind]
    manifest = read_manifest(directory, kind)
    module = cls(from_dict(config_cls, manifest["config"]))
    module.load_state_dict(load_weights(directory, manifest))
    return module.eval(), manifest

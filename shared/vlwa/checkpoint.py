"""Checkpoint files: weights as safetensors plus a JSON manifest, for every VLWA component.

A checkpoint is a directory with `weights.safetensors` and `manifest.json`. The manifest always
holds `format`, `kind` (what was saved: "policy", "lam", "frame_ae", "wm", ...), `weights_sha256`
and whatever the caller adds (config, normalisation, version, metrics, data summary, file names of
tokenizers saved beside it). No pickle anywhere.

Stage-1 components: `save_component` / `load_component`. The policy: `save_policy` / `load_policy`
(a directory) and `policy_from_files` (a checkpoint held in memory); its directory adds the
tokenizers as JSON and a manifest with config, normalisation, version, parent version, data summary.
"""

from __future__ import annotations

import hashlib
import json
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from safetensors.torch import load, load_file, save_file
from torch import Tensor, nn

from shared.vlwa.config import FrameAEConfig, LAMConfig, PolicyConfig, WMConfig, from_dict, to_dict
from shared.vlwa.fast import FASTTokenizer
from shared.vlwa.frame_ae import FrameAutoencoder
from shared.vlwa.lam import LatentActionModel
from shared.vlwa.networks import PolicyModel
from shared.vlwa.normalization import Normalizer
from shared.vlwa.policy_io import PolicyInfo
from shared.vlwa.text import TextTokenizer
from shared.vlwa.wm import LACWM

FORMAT = "tandem.vlwa.checkpoint/1"
WEIGHTS = "weights.safetensors"
MANIFEST = "manifest.json"
TEXT_TOKENIZER_FILE = "text_tokenizer.json"
FAST_TOKENIZER_FILE = "fast_tokenizer.json"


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


@dataclass(frozen=True)
class PolicyCheckpoint:
    """What a policy checkpoint holds: everything a `VLWAPolicy` is made of."""

    config: PolicyConfig
    model: PolicyModel
    text_tokenizer: TextTokenizer
    normalizer: Normalizer
    fast_tokenizer: FASTTokenizer | None
    info: PolicyInfo


def save_policy(directory: Path, policy: PolicyCheckpoint) -> Path:
    """Write the policy's tokenizers, weights and manifest into `directory`."""
    directory = Path(directory)
    directory.mkdir(parents=True, exist_ok=True)
    policy.text_tokenizer.save(directory / TEXT_TOKENIZER_FILE)
    if policy.fast_tokenizer is not None:
        policy.fast_tokenizer.save(directory / FAST_TOKENIZER_FILE)
    manifest = {
        "config": to_dict(policy.config),
        "normalizer": policy.normalizer.to_dict(),
        "version": policy.info.version,
        "parent_version": policy.info.parent_version,
        "data_summary": dict(policy.info.data_summary),
        "text_tokenizer": TEXT_TOKENIZER_FILE,
        "fast_tokenizer": FAST_TOKENIZER_FILE if policy.fast_tokenizer is not None else None,
    }
    return save_checkpoint(directory, "policy", policy.model, manifest)


def load_policy(directory: Path) -> PolicyCheckpoint:
    """The policy saved in `directory` (by `save_policy`)."""
    directory = Path(directory)
    manifest = read_manifest(directory, "policy")
    fast = manifest["fast_tokenizer"]
    return _assemble_policy(
        manifest,
        load_weights(directory, manifest),
        (directory / manifest["text_tokenizer"]).read_text(),
        None if fast is None else (directory / fast).read_text(),
    )


def policy_networks(files: Mapping[str, bytes]) -> PolicyModel:
    """Untrained networks of the architecture of a policy checkpoint in memory, for `policy_from_files`."""
    manifest = parse_manifest(_checkpoint_file(files, MANIFEST), "policy", "checkpoint in memory")
    return PolicyModel(from_dict(PolicyConfig, manifest["config"]))


def policy_from_files(files: Mapping[str, bytes], *, networks: PolicyModel | None = None) -> PolicyCheckpoint:
    """The policy of a checkpoint held in memory, {file name: bytes}; `networks` (from `policy_networks`)
    receive the weights instead of fresh ones."""
    where = "checkpoint in memory"
    manifest = parse_manifest(_checkpoint_file(files, MANIFEST), "policy", where)
    fast = manifest["fast_tokenizer"]
    return _assemble_policy(
        manifest,
        weights_from_bytes(_checkpoint_file(files, WEIGHTS), manifest, where),
        _checkpoint_file(files, manifest["text_tokenizer"]).decode(),
        None if fast is None else _checkpoint_file(files, fast).decode(),
        networks,
    )


def _assemble_policy(
    manifest: dict[str, Any],
    weights: dict[str, Tensor],
    text_json: str,
    fast_json: str | None,
    networks: PolicyModel | None = None,
) -> PolicyCheckpoint:
    config = from_dict(PolicyConfig, manifest["config"])
    model = PolicyModel(config) if networks is None else networks
    model.load_state_dict(weights)  # strict: networks of another architecture fail here
    fast = None if fast_json is None else FASTTokenizer.from_json(config.fast, fast_json)
    info = PolicyInfo(manifest["version"], manifest["parent_version"], manifest["data_summary"])
    normalizer = Normalizer.from_dict(manifest["normalizer"])
    return PolicyCheckpoint(config, model, TextTokenizer.from_json(text_json), normalizer, fast, info)


def _checkpoint_file(files: Mapping[str, bytes], name: str) -> bytes:
    if name not in files:
        raise ValueError(f"checkpoint in memory: no {name} (has {sorted(files)})")
    return files[name]

"""Stage-1 component checkpoints: safetensors + manifest round trip, integrity check."""

from __future__ import annotations

import json

import pytest
import torch

from shared.vlwa.checkpoint import load_component, save_component
from shared.vlwa.config import FrameAEConfig, LAMConfig, WMConfig
from shared.vlwa.frame_ae import FrameAutoencoder
from shared.vlwa.lam import LatentActionModel
from shared.vlwa.wm import LACWM


@pytest.mark.parametrize(
    ("kind", "module"),
    [
        ("lam", lambda: LatentActionModel(LAMConfig(z_dim=8))),
        ("frame_ae", lambda: FrameAutoencoder(FrameAEConfig())),
        ("wm", lambda: LACWM(WMConfig(latent_conditioning=False))),
    ],
)
def test_round_trip(tmp_path, kind: str, module) -> None:
    torch.manual_seed(0)
    m = module()
    save_component(tmp_path, kind, m, {"metrics": {"loss": 0.5}})
    again, manifest = load_component(tmp_path, kind)
    assert again.config == m.config and manifest["metrics"] == {"loss": 0.5}
    for (k, a), (k2, b) in zip(m.state_dict().items(), again.state_dict().items(), strict=True):
        assert k == k2 and torch.equal(a, b)


def test_wrong_kind_and_tampered_weights_fail(tmp_path) -> None:
    save_component(tmp_path, "frame_ae", FrameAutoencoder(FrameAEConfig()))
    with pytest.raises(ValueError, match="frame_ae"):
        load_component(tmp_path, "lam")
    weights = tmp_path / "weights.safetensors"
    data = bytearray(weights.read_bytes())
    data[-1] ^= 0xFF
    weights.write_bytes(bytes(data))
    with pytest.raises(ValueError, match="sha256"):
        load_component(tmp_path, "frame_ae")
    manifest = json.loads((tmp_path / "manifest.json").read_text())
    assert manifest["format"].startswith("tandem.vlwa")
    with pytest.raises(FileNotFoundError, match="manifest"):
        load_component(tmp_path / "nothing", "frame_ae")

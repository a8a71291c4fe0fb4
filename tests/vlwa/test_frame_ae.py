"""Frame autoencoder: shapes, loss, latent standardisation."""

from __future__ import annotations

import torch

from shared.vlwa.config import FrameAEConfig
from shared.vlwa.frame_ae import FrameAutoencoder


def test_shapes_loss_and_standardisation() -> None:
    torch.manual_seed(0)
    ae = FrameAutoencoder(FrameAEConfig())
    images = torch.randint(0, 256, (4, 64, 192, 3), dtype=torch.uint8)
    present = torch.tensor([[True, False, True]] * 4)
    z = ae.encode(images)
    assert z.shape == (4, 3, 8, 4, 4)
    assert ae.decode(z).shape == (4, 3, 3, 64, 64)
    loss, terms = ae.loss(images, present)
    assert torch.isfinite(loss) and set(terms) == {"l1", "ssim"}
    loss.backward()
    ae.fit_latent_stats(images, present)
    with torch.no_grad():
        zs = ae.encode(images)[present]
    flat = zs.transpose(0, 1).flatten(1)
    assert torch.allclose(flat.mean(1), torch.zeros(8), atol=1e-4)
    assert torch.allclose(flat.std(1), torch.ones(8), atol=1e-3)

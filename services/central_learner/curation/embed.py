"""Episode video embeddings for similarity search (paper: "compact episode representations").

The paper uses a V-JEPA 2 encoder with a Q-Former; we train our own small one on the corpus being
curated (no downloaded weights): a convolutional denoising autoencoder on single multi-view frames
(views side by side, `shared.core.views.composite`, downsampled). Frame latents are standardised by the
training-set mean and spread (so the scene every episode shares does not dominate the cosine
similarity), and an episode's embedding is [first frame, last frame, mean over its frames]: the
scene as it was set up, what the episode left behind, and what happened in between, pooled so that
the same demonstration played a little faster or slower still looks the same.
The stage-1 latent action model's encoder can replace it behind `embed_episodes`.
"""

from __future__ import annotations

import json
from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
import torch
from numpy.typing import NDArray
from safetensors import safe_open
from safetensors.torch import load_file, save_file
from torch import nn
from tqdm import tqdm

from services.central_learner.curation.digest import episode_frames, frame_indices
from shared.recording import Episode

U8 = NDArray[np.uint8]


@dataclass(frozen=True)
class EncoderConfig:
    frames_per_clip: int = 16
    """Frames per episode that the embedding pools over (evenly spaced over the valid steps)."""
    latent_channels: int = 8
    """Channels of the per-frame latent map (H/8 x W/8 of the downsampled frame)."""
    downsample: int = 2
    """Frames are average-pooled by this factor before encoding (cost falls with its square)."""
    train_frames_per_episode: int = 24
    """Frames each episode contributes to the autoencoder's training set."""
    steps: int = 300
    batch_size: int = 64
    lr: float = 3e-3
    noise: float = 0.05
    """Std of the Gaussian pixel noise the autoencoder learns to remove (pixels in [0, 1])."""
    threads: int = 1
    """Torch CPU threads. The model is so small that one thread beats two that wait on each other
    (six times faster on a busy two-core machine)."""
    seed: int = 0


class AutoEncoder(nn.Module):
    """Frames (B, 3, H, W) in [0, 1] -> spatial latents (B, C, H/8, W/8) -> reconstructions.

    The bottleneck is a small feature map rather than a vector: it keeps *where* things are, which is
    what tells two scenes of one task apart (a cube a few centimetres further left)."""

    def __init__(self, latent_channels: int, height: int, width: int) -> None:
        super().__init__()
        if height % 8 or width % 8:
            raise ValueError(f"encoder input {height}x{width} must be a multiple of 8")
        self.encoder = nn.Sequential(
            nn.Conv2d(3, 16, 4, 2, 1), nn.GELU(),
            nn.Conv2d(16, 32, 4, 2, 1), nn.GELU(),
            nn.Conv2d(32, latent_channels, 4, 2, 1),
        )  # fmt: skip
        self.decoder = nn.Sequential(
            nn.ConvTranspose2d(latent_channels, 32, 4, 2, 1), nn.GELU(),
            nn.ConvTranspose2d(32, 16, 4, 2, 1), nn.GELU(),
            nn.ConvTranspose2d(16, 3, 4, 2, 1),
        )  # fmt: skip

    def forward(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        z = self.encoder(x)
        return z, self.decoder(z)


def _to_tensor(frames: U8, downsample: int) -> torch.Tensor:
    x = torch.from_numpy(np.ascontiguousarray(frames)).permute(0, 3, 1, 2).float().div_(255.0)
    return torch.nn.functional.avg_pool2d(x, downsample) if downsample > 1 else x


class VideoEncoder:
    """A trained frame autoencoder plus the latent statistics used to standardise embeddings."""

    def __init__(
        self,
        model: AutoEncoder,
        config: EncoderConfig,
        frame_shape: tuple[int, int],
        mean: NDArray[np.float32] | float,
        std: NDArray[np.float32] | float,
    ) -> None:
        self.model = model.eval()
        self.config = config
        self.frame_shape = frame_shape
        self.mean = np.asarray(mean, np.float32)
        self.std = np.asarray(std, np.float32)

    def frame_latents(self, frames: U8, batch_size: int = 256) -> NDArray[np.float32]:
        """(N, S, 3S, 3) uint8 -> (N, latent_dim) raw latents."""
        if tuple(frames.shape[1:3]) != self.frame_shape:
            raise ValueError(f"frames must be {self.frame_shape}, got {frames.shape[1:3]}")
        out = []
        with torch.no_grad(), _torch_threads(self.config.threads):
            for i in range(0, len(frames), batch_size):
                x = _to_tensor(frames[i : i + batch_size], self.config.downsample)
                out.append(self.model.encoder(x).flatten(1).numpy())
        return np.concatenate(out) if out else np.zeros((0, self.latent_dim), np.float32)

    @property
    def latent_dim(self) -> int:
        """Entries of one frame's flattened latent map."""
        h, w = (n // self.config.downsample // 8 for n in self.frame_shape)
        return self.config.latent_channels * h * w

    def embed_clips(self, clips: Sequence[U8]) -> NDArray[np.float32]:
        """Composite frames of each episode in time order, (K_i, S, 3S, 3) with K_i >= 1 ->
        (N, 3 * latent_dim): standardised latents of the first and last frame and their mean over
        ``frames_per_clip`` evenly spaced frames."""
        k = self.config.frames_per_clip
        picked = []
        for i, clip in enumerate(clips):
            if len(clip) == 0:
                raise ValueError(f"clip {i} has no frames")
            picked.append(clip[frame_indices(np.ones(len(clip), bool), k)])
        if not picked:
            return np.zeros((0, 3 * self.latent_dim), np.float32)
        z = (self.frame_latents(np.concatenate(picked)) - self.mean) / self.std
        z = z.reshape(len(picked), k, self.latent_dim)
        return np.concatenate([z[:, 0], z[:, -1], z.mean(axis=1)], axis=1)

    def save(self, path: Path) -> None:
        state = {k: v.contiguous() for k, v in self.model.state_dict().items()}
        meta = {
            "config": json.dumps(asdict(self.config)),
            "frame_shape": json.dumps(list(self.frame_shape)),
            "mean": json.dumps(self.mean.tolist()),
            "std": json.dumps(self.std.tolist()),
        }
        path.parent.mkdir(parents=True, exist_ok=True)
        save_file(state, str(path), metadata=meta)

    @classmethod
    def load(cls, path: Path) -> VideoEncoder:
        with safe_open(str(path), framework="pt") as f:
            meta = f.metadata()
        if meta is None or "config" not in meta:
            raise ValueError(f"{path}: not a curation video encoder (no config in the safetensors metadata)")
        config = EncoderConfig(**json.loads(meta["config"]))
        height, width = json.loads(meta["frame_shape"])
        model = AutoEncoder(config.latent_channels, height // config.downsample, width // config.downsample)
        model.load_state_dict(load_file(str(path)))
        return cls(model, config, (height, width), json.loads(meta["mean"]), json.loads(meta["std"]))


@contextmanager
def _torch_threads(n: int) -> Iterator[None]:
    before = torch.get_num_threads()
    torch.set_num_threads(n)
    try:
        yield
    finally:
        torch.set_num_threads(before)


def train_encoder(frames: U8, config: EncoderConfig, progress: bool = True) -> VideoEncoder:
    """Train the denoising autoencoder on (N, S, 3S, 3) uint8 frames; deterministic given the seed."""
    if len(frames) == 0:
        raise ValueError("no frames to train the video encoder on")
    with _torch_threads(config.threads):
        return _train(frames, config, progress)


def _train(frames: U8, config: EncoderConfig, progress: bool) -> VideoEncoder:
    torch.manual_seed(config.seed)
    rng = np.random.default_rng(config.seed)
    model = AutoEncoder(
        config.latent_channels, frames.shape[1] // config.downsample, frames.shape[2] // config.downsample
    )
    opt = torch.optim.AdamW(model.parameters(), lr=config.lr, weight_decay=1e-4)
    sched = torch.optim.lr_scheduler.CosineAnnealingLR(opt, config.steps)
    model.train()
    bar = tqdm(range(config.steps), desc="train video encoder", disable=not progress, leave=False)
    for _ in bar:
        x = _to_tensor(frames[rng.integers(0, len(frames), config.batch_size)], config.downsample)
        noisy = x + config.noise * torch.randn_like(x)
        _, recon = model(noisy)
        loss = torch.nn.functional.mse_loss(recon, x)
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()
        sched.step()
        bar.set_postfix(loss=f"{loss.item():.4f}")
    encoder = VideoEncoder(model, config, (frames.shape[1], frames.shape[2]), 0.0, 1.0)
    z = encoder.frame_latents(frames)
    # Per-dimension standardisation; the floor keeps a dead latent from exploding.
    std = np.maximum(z.std(axis=0), 1e-3 * max(float(z.std()), 1e-6))
    return VideoEncoder(model, config, encoder.frame_shape, z.mean(axis=0), std)


def fit_encoder(clips: Sequence[U8], config: EncoderConfig = EncoderConfig(), progress: bool = True) -> VideoEncoder:
    """Train a video encoder on (up to ``train_frames_per_episode``) frames of every clip."""
    n = config.train_frames_per_episode
    frames = [c[frame_indices(np.ones(len(c), bool), min(n, len(c)))] for c in clips if len(c)]
    return train_encoder(np.concatenate(frames), config, progress=progress)


def embed_episodes(
    episodes: Sequence[Episode],
    valid: Sequence[NDArray[np.bool_]] | None = None,
    encoder: VideoEncoder | None = None,
    config: EncoderConfig = EncoderConfig(),
    progress: bool = True,
) -> NDArray[np.float32]:
    """(N, D) episode embeddings. ``valid`` (per episode, (T,) bool) keeps invalid frames out of both
    training and embedding. Without an ``encoder`` one is trained on these episodes first."""
    masks = list(valid) if valid is not None else [np.ones(e.num_steps, bool) for e in episodes]
    if len(masks) != len(episodes):
        raise ValueError(f"{len(masks)} validity masks for {len(episodes)} episodes")
    count = max(config.train_frames_per_episode, config.frames_per_clip)
    clips = [episode_frames(e, frame_indices(m, count)) for e, m in zip(episodes, masks, strict=True)]
    if encoder is None:
        encoder = fit_encoder(clips, config, progress=progress)
    return encoder.embed_clips(clips)

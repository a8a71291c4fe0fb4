"""Can the policy's vision encoder learn where the object is? A supervised regression probe.

The encoder of `shared.vlwa.observation` (optionally with spatial-softmax keypoints), a learned-query
attention over its tokens and an MLP regress the pick object's table position (x, y) from the views of
recorded arm7 episodes (every other step of the first 20), trained on all but the last `--held-out`
episodes of each task and scored on those. It prints the mean error on training frames and held-out
episodes every 200 steps. docs/results/training_probes_v5.md: 1.75 cm held out after 1000 steps, 0.84
cm with 16 keypoints, while a stage-3 policy trained on the same episodes missed by 7 cm.

    .venv/bin/python benchmarks/localisation_probe.py --dirs data/medium/arm7 data/noisy/arm7 [--keypoints 16]
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np
import torch
from torch import nn

from services.central_learner.training.object_targets import pick_object
from shared.recording import episode_files, read_episode
from shared.vlwa.config import VisionConfig
from shared.vlwa.observation import VisionEncoder, observation_arrays

TASKS = ("cube_in_bin", "block_on_mat")


def parse_args() -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--dirs", type=Path, nargs="+", required=True, help="directories of arm7 episodes")
    p.add_argument("--keypoints", type=int, default=0)
    p.add_argument("--steps", type=int, default=1000)
    p.add_argument("--held-out", type=int, default=20, help="last episodes per task kept for scoring")
    return p.parse_args()


def frames(paths: list[Path], size: int) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    images, present, targets = [], [], []
    for path in paths:
        ep = read_episode(path)
        key = pick_object(ep)
        if ep.meta.image_size != size or key is None:
            continue
        xy = np.asarray(ep.meta.variation["placements"][key][:2], np.float32)
        for t in range(0, min(20, ep.num_steps), 2):
            c, pr = observation_arrays({v: ep.images[v][t] for v in ep.meta.views}, size)
            images.append(c)
            present.append(pr)
            targets.append(xy)
    return torch.from_numpy(np.stack(images)), torch.from_numpy(np.stack(present)), torch.from_numpy(np.stack(targets))


class Probe(nn.Module):
    def __init__(self, config: VisionConfig) -> None:
        super().__init__()
        self.encoder = VisionEncoder(config)
        self.query = nn.Parameter(torch.randn(1, 1, config.dim) * 0.02)
        self.attn = nn.MultiheadAttention(config.dim, 4, batch_first=True)
        self.head = nn.Sequential(nn.Linear(config.dim, config.dim), nn.GELU(), nn.Linear(config.dim, 2))

    def forward(self, images: torch.Tensor, present: torch.Tensor) -> torch.Tensor:
        tokens, valid = self.encoder(images, present)
        pooled, _ = self.attn(self.query.expand(len(images), -1, -1), tokens, tokens, key_padding_mask=~valid)
        return self.head(pooled[:, 0])


def main() -> None:
    a = parse_args()
    torch.set_num_threads(1)
    torch.manual_seed(0)
    config = VisionConfig(keypoints=a.keypoints)
    train, test = [], []
    for task in TASKS:
        paths = sorted(p for d in a.dirs for p in episode_files(d) if f"-{task}-" in p.name)
        train += paths[: -a.held_out]
        test += paths[-a.held_out :]
    x, p, y = frames(train, config.image_size)
    xt, pt, yt = frames(test, config.image_size)
    mu, sd = y.mean(0), y.std(0)
    print(f"{len(x)} training frames, {len(xt)} held-out frames; target sd {(sd * 100).tolist()} cm")
    model = Probe(config)
    opt = torch.optim.AdamW(model.parameters(), 1e-3)
    start = time.perf_counter()
    for step in range(a.steps + 1):
        idx = torch.randint(0, len(x), (32,))
        loss = ((model(x[idx], p[idx]) - (y[idx] - mu) / sd) ** 2).mean()
        opt.zero_grad()
        loss.backward()
        opt.step()
        if step % 200 == 0:
            model.eval()
            with torch.no_grad():
                held = ((model(xt, pt) * sd + mu - yt).norm(dim=1) * 100).numpy()
                seen = ((model(x[:400], p[:400]) * sd + mu - y[:400]).norm(dim=1) * 100).numpy()
            model.train()
            print(
                f"step {step:5d}  training frames {seen.mean():.2f} cm  held-out mean {held.mean():.2f} "
                f"median {np.median(held):.2f} cm  ({time.perf_counter() - start:.0f} s)",
                flush=True,
            )


if __name__ == "__main__":
    main()

"""How well do the residual's inputs say where the object is? Readout probes beyond the training region.

The edge's residual sees the VLWA's embedding (the mean of U_t), the canonical state and the reference
chunk. On a split outside the post-training region it can only correct the base's reach if those inputs
tell it where the current subtask's object is. This fits readouts of that target
(`object_targets.target_offset`: object minus tool in the head-camera frame) on every 3rd step of
recorded episodes, from the embedding, the state's first 16 canonical values (the right arm's ee pose),
the reference chunk at the residual's dimensions, and their combinations:

- ridge fitted on `--fit` episodes (the post-training region), scored on `--probe` episodes;
- ridge and an MLP (the residual's widths, 256-256) fitted on the first `--probe-train` `--probe`
  episodes and scored on the rest: what an edge could learn from data in the new region itself;
- the same from the spatial-softmax keypoints (if the vision encoder has them), from the object head's
  attention-pooled vector and its offset (if the policy has the head), and an attention readout over the
  U_t tokens themselves (a learned query, the object head's shape): what a pooling of the residual's
  own, instead of the mean, could tell.

docs/results/training_probes_v12.md (the stage-3 base `runs/s3_seed0`, `near` cube_in_bin, targets 17 cm
long on average): fitted on `seen`, every input misses by 4.2-5.7 cm there (the state alone 7.9 cm);
fitted on 20 `near` episodes the best readout (MLP on the object head's pooled vector + state) misses by
2.7 cm, the residual's own inputs by 2.9 cm, the state alone by 4.2 cm. training_probes_v7.md had the
first rows, on another base.

    .venv/bin/python -m services.sim_env.generate --source arm7 --task cube_in_bin --split seen \\
        --episodes 30 --noise 0.3 --seed 98 --out /tmp/probe/seen
    .venv/bin/python -m services.sim_env.generate --source arm7 --task cube_in_bin --split near \\
        --episodes 30 --noise 0.3 --seed 99 --out /tmp/probe/near
    .venv/bin/python benchmarks/residual_input_probe.py --checkpoint runs/s3_seed0/stage3/policy \\
        --fit /tmp/probe/seen --probe /tmp/probe/near
"""

from __future__ import annotations

import argparse
from collections.abc import Callable
from pathlib import Path

import numpy as np
import torch
from numpy.typing import NDArray
from object_steps import target_steps
from torch import Tensor, nn

from shared.embodiments import get_embodiment
from shared.residual import ResidualConfig
from shared.vlwa import ActRequest, VLWAPolicy
from shared.vlwa.object_head import OFFSET_SCALE
from shared.vlwa.observation import SpatialSoftmax

F64 = NDArray[np.float64]
STATE_DIMS = 16  # right.ee_pose (9) and the slots after it that arm7 fills: what localises the tool


def features(policy: VLWAPolicy, directory: Path, stride: int) -> dict[str, F64]:
    """Per usable step: embedding, keypoints (if any), reference chunk at the residual's dims, state, target,
    episode index, and the U_t tokens with their validity (for the attention readout)."""
    captured: dict[str, Tensor] = {}
    hooks = [
        m.register_forward_hook(lambda _m, _i, out: captured.__setitem__("kp", out.detach()))
        for m in policy.model.modules()
        if isinstance(m, SpatialSoftmax)
    ]
    dims = list(ResidualConfig().dims)
    head = policy.model.object_head
    names = ("embedding", "keypoints", "reference", "head_pooled", "head_offset", "state", "target", "episode")
    names += ("tokens", "valid")
    rows: dict[str, list[NDArray]] = {k: [] for k in names}
    for e, ep, t, target, U, valid in target_steps(policy, directory, stride):
        rows["embedding"].append(policy._pool(U, valid)[0].numpy())
        rows["keypoints"].append(captured["kp"].flatten().numpy() if "kp" in captured else np.zeros(0))
        request = ActRequest({v: ep.images[v][t] for v in get_embodiment(ep.meta.embodiment).views},
                             ep.language, ep.state[t], ep.meta.embodiment)  # fmt: skip
        # The reference chunk the residual would see here (fixed noise: the probe is deterministic).
        chunk = policy.act_batch([request], generator=torch.Generator().manual_seed(t))[0].canonical
        rows["reference"].append(chunk[:, dims].ravel())
        # The object head's attention-pooled vector (before its MLP) and its offset: a pooling of U_t that
        # stage 3 trained to localise, where the embedding is a plain mean.
        if head is not None:
            with torch.no_grad():
                pooled, _ = head.attn(head.query, U, U, key_padding_mask=~valid, need_weights=False)
                rows["head_pooled"].append(pooled[0, 0].numpy())
                rows["head_offset"].append(head(U, valid)[0].numpy())
        else:
            rows["head_pooled"].append(np.zeros(0))
            rows["head_offset"].append(np.zeros(0))
        rows["state"].append(np.asarray(ep.state[t][:STATE_DIMS]))
        rows["target"].append(target)
        rows["episode"].append(np.array(e))
        rows["tokens"].append(U[0].numpy())
        rows["valid"].append(valid[0].numpy())
    for hook in hooks:
        hook.remove()
    if not rows["target"]:
        raise SystemExit(f"{directory}: no step with an object target")
    return {k: np.stack(v).astype(bool if k == "valid" else np.float64) for k, v in rows.items()}


def ridge(X: F64, Y: F64, lam: float) -> Callable[[F64], F64]:
    """Standardised ridge regression (dual form, fine for wide X); returns the predictor."""
    mu, sd = X.mean(0), X.std(0) + 1e-6
    Z = np.c_[(X - mu) / sd, np.ones(len(X))]
    W = Z.T @ np.linalg.solve(Z @ Z.T + lam * len(X) * np.eye(len(X)), Y)
    return lambda X2: np.c_[(X2 - mu) / sd, np.ones(len(X2))] @ W


def mlp(X: F64, Y: F64, steps: int, seed: int) -> Callable[[F64], F64]:
    """A 256-256 MLP (the residual actor's widths) fitted with Adam on standardised inputs."""
    torch.manual_seed(seed)
    mu, sd = X.mean(0), X.std(0) + 1e-6
    x, y = torch.tensor((X - mu) / sd, dtype=torch.float32), torch.tensor(Y, dtype=torch.float32)
    net = nn.Sequential(nn.Linear(X.shape[1], 256), nn.ReLU(), nn.Linear(256, 256), nn.ReLU(), nn.Linear(256, 3))
    opt = torch.optim.Adam(net.parameters(), 1e-3, weight_decay=1e-4)
    for _ in range(steps):
        idx = torch.randint(0, len(x), (64,))
        loss = (net(x[idx]) - y[idx]).square().mean()
        opt.zero_grad()
        loss.backward()
        opt.step()
    net.eval()
    return lambda X2: net(torch.tensor((X2 - mu) / sd, dtype=torch.float32)).detach().numpy().astype(np.float64)


def error_cm(predict: Callable[[F64], F64], X: F64, Y: F64) -> float:
    return float(np.linalg.norm(predict(X) - Y, axis=1).mean() * 100)


def attention_readout(tokens: F64, valid: NDArray, Y: F64, steps: int, seed: int) -> Callable[[F64, NDArray], F64]:
    """A learned query attending over the U_t tokens plus an MLP (the object head's shape), fitted with Adam:
    what an input of the residual's own over the token grid, instead of their mean, could tell."""
    torch.manual_seed(seed)
    dim = tokens.shape[-1]
    query = nn.Parameter(torch.randn(1, 1, dim) * 0.02)
    attn = nn.MultiheadAttention(dim, 4, batch_first=True)
    head = nn.Sequential(nn.LayerNorm(dim), nn.Linear(dim, 256), nn.ReLU(), nn.Linear(256, 3))
    params = [query, *attn.parameters(), *head.parameters()]
    opt = torch.optim.Adam(params, 1e-3, weight_decay=1e-4)
    x, m = torch.tensor(tokens, dtype=torch.float32), torch.tensor(valid)
    y = torch.tensor(Y, dtype=torch.float32) / OFFSET_SCALE  # the object head's units

    def forward(xb: Tensor, mb: Tensor) -> Tensor:
        pooled, _ = attn(query.expand(len(xb), -1, -1), xb, xb, key_padding_mask=~mb, need_weights=False)
        return head(pooled[:, 0])

    for _ in range(steps):
        idx = torch.randint(0, len(x), (64,))
        loss = (forward(x[idx], m[idx]) - y[idx]).square().mean()
        opt.zero_grad()
        loss.backward()
        opt.step()

    def predict(t2: F64, v2: NDArray) -> F64:
        with torch.no_grad():
            out = forward(torch.tensor(t2, dtype=torch.float32), torch.tensor(v2)) * OFFSET_SCALE
        return out.numpy().astype(np.float64)

    return predict


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--checkpoint", type=Path, required=True)
    p.add_argument("--fit", type=Path, required=True, help="episodes of the post-training region")
    p.add_argument("--probe", type=Path, required=True, help="episodes of the region the residual works in")
    p.add_argument("--probe-train", type=int, default=20, help="first N --probe episodes fit the in-region readouts")
    p.add_argument("--stride", type=int, default=3)
    p.add_argument("--lam", type=float, default=0.01, help="ridge strength (times the number of rows)")
    p.add_argument("--mlp-steps", type=int, default=3000)
    a = p.parse_args()
    torch.set_num_threads(1)
    policy = VLWAPolicy.load(a.checkpoint)
    fit, probe = features(policy, a.fit, a.stride), features(policy, a.probe, a.stride)
    inside = probe["episode"] < a.probe_train
    if inside.all() or not inside.any():
        raise SystemExit(f"--probe-train {a.probe_train} leaves no episodes on one side of the split")
    length = np.linalg.norm(probe["target"], axis=1).mean() * 100
    print(f"{len(fit['target'])} fit rows, {len(probe['target'])} probe rows; |target| {length:.1f} cm on average")
    inputs = {
        "embedding + state": ("embedding", "state"),
        "state alone": ("state",),
        "reference + state": ("reference", "state"),
        "all residual inputs": ("embedding", "reference", "state"),
    }
    if fit["keypoints"].shape[1]:
        inputs["keypoints + state"] = ("keypoints", "state")
    if fit["head_pooled"].shape[1]:
        inputs["object head pooled + state"] = ("head_pooled", "state")
        inputs["object head offset"] = ("head_offset",)
    header = ("ridge fit->fit", "ridge fit->probe", "ridge in probe", "MLP in probe")
    print(f"{'inputs':28s} " + " ".join(f"{h:>17s}" for h in header))
    Y_fit, Y_probe = fit["target"], probe["target"]
    for name, cols in inputs.items():
        X_fit = np.concatenate([fit[c] for c in cols], axis=1)
        X_probe = np.concatenate([probe[c] for c in cols], axis=1)
        f = ridge(X_fit, Y_fit, a.lam)
        g = ridge(X_probe[inside], Y_probe[inside], a.lam)
        h = mlp(X_probe[inside], Y_probe[inside], a.mlp_steps, seed=0)
        print(
            f"{name:28s} {error_cm(f, X_fit, Y_fit):14.2f} cm {error_cm(f, X_probe, Y_probe):14.2f} cm "
            f"{error_cm(g, X_probe[~inside], Y_probe[~inside]):14.2f} cm "
            f"{error_cm(h, X_probe[~inside], Y_probe[~inside]):14.2f} cm"
        )
    # The token grid itself (no ridge: a readout over a set). fit->probe and in-probe, like the columns above.
    a_fit = attention_readout(fit["tokens"], fit["valid"], Y_fit, a.mlp_steps, seed=0)
    a_in = attention_readout(probe["tokens"][inside], probe["valid"][inside], Y_probe[inside], a.mlp_steps, seed=0)

    def err(predict: Callable[[F64, NDArray], F64], d: dict[str, F64], sel: NDArray) -> float:
        return float(np.linalg.norm(predict(d["tokens"][sel], d["valid"][sel]) - d["target"][sel], axis=1).mean() * 100)

    fit_all, probe_all = np.ones(len(Y_fit), bool), np.ones(len(Y_probe), bool)
    print(
        f"{'U_t tokens (attn)':28s} {err(a_fit, fit, fit_all):14.2f} cm {err(a_fit, probe, probe_all):14.2f} cm "
        f"{'-':>17s} {err(a_in, probe, ~inside):14.2f} cm   (attention readout in place of ridge / MLP)"
    )


if __name__ == "__main__":
    main()

"""VLWA policy forward latency (one chunk, 10 Euler steps) at batch 1 and 16, against a FLOP estimate.

Prints, in one run: the machine's measured matmul throughput (GFLOP/s, a large square matmul and
one of the expert's own small shapes), the floating-point work of one chunk counted by
`torch.utils.flop_counter` (matmuls, convolutions, attention), the latency that work would take at
the measured throughput, and the measured latency (median and 10th/90th percentile) of
`VLWAPolicy.act_batch`, plus a per-stage breakdown at batch 1 and 16. Target: batch-1 chunk <= 15 ms.

    .venv/bin/python benchmarks/policy_forward.py [--threads N] [--repeats 50]

Runs a randomly initialised policy of the default architecture: latency does not depend on the
weights' values.
"""

from __future__ import annotations

import argparse
import os
import time
from collections.abc import Callable

import numpy as np
import torch
from torch.utils.flop_counter import FlopCounterMode

from shared.core.embodiments import get_embodiment
from shared.vlwa import PolicyConfig, PolicyRequest, VLWAPolicy

TARGET_MS = 15.0


def timed(fn: Callable[[], object], repeats: int, warmup: int = 5) -> np.ndarray:
    for _ in range(warmup):
        fn()
    out = np.empty(repeats)
    for i in range(repeats):
        t = time.perf_counter()
        fn()
        out[i] = time.perf_counter() - t
    return out * 1e3


def matmul_gflops(m: int, k: int, n: int, repeats: int) -> float:
    a, b = torch.randn(m, k), torch.randn(k, n)
    ms = timed(lambda: a @ b, repeats * 4, warmup=10)
    return 2 * m * k * n / (np.median(ms) * 1e-3) / 1e9


def requests(batch: int, seed: int = 0) -> list[PolicyRequest]:
    rng = np.random.default_rng(seed)
    names = ("arm7", "biarm", "human")
    out = []
    for i in range(batch):
        emb = get_embodiment(names[i % 3] if batch > 1 else "arm7")
        views = {v: rng.integers(0, 256, (64, 64, 3), dtype=np.uint8) for v in emb.views}
        out.append(
            PolicyRequest(
                views, "pick up the red cube and place it in the bin", rng.normal(size=emb.native_dim) * 0.1, emb.name
            )
        )
    return out


def count_flops(policy: VLWAPolicy, reqs: list[PolicyRequest]) -> int:
    with FlopCounterMode(display=False) as counter:
        policy.act_batch(reqs)
    return counter.get_total_flops()


def stage_times(policy: VLWAPolicy, reqs: list[PolicyRequest], repeats: int) -> dict[str, float]:
    """Median ms of each stage of one batch of chunks (inputs, VLM, LAC-WM features, context, Euler loop)."""
    m = policy.model
    with torch.inference_mode():
        obs = policy._views(reqs)
        state, state_mask = policy._states([r.embodiment for r in reqs], [r.state for r in reqs])
        U, U_valid = m.vlm(obs)
        D, D_valid = policy._wm_features(obs)
        offset = m.object_token(U, U_valid)
        ctx = m.expert.context(U, U_valid, state=state, state_mask=state_mask, D=D, D_valid=D_valid, offset=offset)
        noise = torch.randn(len(reqs), policy.config.expert.horizon, 130)
        stages = {
            "inputs (composite, tokens, state)": lambda: (
                policy._views(reqs),
                policy._states([r.embodiment for r in reqs], [r.state for r in reqs]),
            ),
            "VLM -> U_t": lambda: m.vlm(obs),
            "LAC-WM features -> D_t": lambda: policy._wm_features(obs),
            "expert context K/V (and the object head, with object_token)": lambda: m.expert.context(
                U, U_valid, state=state, state_mask=state_mask, D=D, D_valid=D_valid, offset=m.object_token(U, U_valid)
            ),
            f"expert {policy.config.expert.flow_steps} Euler steps": lambda: m.expert.sample(ctx, noise),
        }
        return {name: float(np.median(timed(fn, repeats))) for name, fn in stages.items()}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--threads", type=int, default=None, help="torch threads (default: torch's choice)")
    parser.add_argument("--repeats", type=int, default=50)
    args = parser.parse_args()
    if args.threads:
        torch.set_num_threads(args.threads)
    policy = VLWAPolicy.random_init(PolicyConfig())
    n_params = {k: sum(p.numel() for p in v.parameters()) for k, v in policy.model.named_children()}
    print(
        f"torch {torch.__version__}, threads {torch.get_num_threads()}, cpus {os.cpu_count()}, "
        f"load average {os.getloadavg()[0]:.2f}"
    )
    print(
        "parameters: "
        + ", ".join(f"{k} {v / 1e6:.2f} M" for k, v in n_params.items())
        + f", total {sum(n_params.values()) / 1e6:.2f} M"
    )
    big = matmul_gflops(1024, 1024, 1024, args.repeats)
    d, H = policy.config.expert.dim, policy.config.expert.horizon
    small = matmul_gflops(H, d, 3 * d, args.repeats)
    print(
        f"matmul throughput: {big:.1f} GFLOP/s (1024^3), {small:.1f} GFLOP/s ({H}x{d} @ {d}x{3 * d}, an expert shape)"
    )
    columns = ("batch", "GFLOP", "est@1024^3 ms", "est@small ms", "median ms", "p10", "p90", "ms/sample")
    print(" ".join(f"{c:>13}" for c in columns))
    for batch in (1, 16):
        reqs = requests(batch)
        flops = count_flops(policy, reqs)
        ms = timed(lambda reqs=reqs: policy.act_batch(reqs), args.repeats if batch == 1 else max(10, args.repeats // 4))
        med = float(np.median(ms))
        row = (
            batch,
            flops / 1e9,
            flops / big / 1e6,
            flops / small / 1e6,
            med,
            *np.percentile(ms, [10, 90]),
            med / batch,
        )
        print(f"{row[0]:>13d} " + " ".join(f"{v:>13.3f}" for v in row[1:]))
        if batch == 1:
            b1 = med
    for batch in (1, 16):
        stages = stage_times(policy, requests(batch), args.repeats if batch == 1 else max(10, args.repeats // 4))
        print(f"batch-{batch} stages (median ms): " + ", ".join(f"{k} {v:.2f}" for k, v in stages.items()))
    print(f"target: batch-1 chunk <= {TARGET_MS} ms -> {'met' if b1 <= TARGET_MS else 'NOT met'} ({b1:.2f} ms)")


if __name__ == "__main__":
    main()

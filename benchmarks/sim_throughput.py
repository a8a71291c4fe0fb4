"""Simulation throughput: TandemEnv control steps per second against the floor of raw physics + rendering.

For each env, one expert episode is recorded (native actions and the controls they produced). Then the
same episode is replayed twice in lock step (env step k, then floor step k, so that both see the same
load on a shared machine):

- env: ``env.step(action)`` for every recorded action (IK, substeps, renders, subtask checks, obs/info);
- floor: the same compiled model from the same initial state, ``data.ctrl = recorded controls``,
  ``mj_step`` x the same substeps and the same multi-view RGB + depth render, nothing else.

Overhead = env time / floor time - 1 (target <= 25%), from wall time and from process CPU time: the
median over rounds of every step's time, averaged over the episode's steps.
For reference it also times ``mujoco.Renderer`` doing the same views (RGB and depth, one camera at a
time) and the expert's own cost (what data generation pays on top of the env).

    python benchmarks/sim_throughput.py [--rounds 5] [--envs arm7:cube_in_bin biarm:cube_in_bin ...]
"""

from __future__ import annotations

import os

os.environ.setdefault("MUJOCO_GL", "egl")

import argparse
import time

import mujoco
import numpy as np

from shared.sim import make_env
from shared.sim.env import TandemEnv

DEFAULT_ENVS = (
    "arm7:cube_in_bin",
    "arm7:block_on_mat",
    "arm7:peg_in_hole",
    "arm7:drawer_stow",
    "biarm:cube_in_bin",
    "biarm:cubes_in_bin",
)


def record(env: TandemEnv, seed: int) -> tuple[list[np.ndarray], list[np.ndarray], float]:
    """One expert episode: actions, the controls after each step, and the expert's time per step."""
    expert = env.make_expert()
    obs, info = env.reset(options={"variation_seed": seed})
    actions, ctrls, expert_time = [], [], 0.0
    while True:
        t = time.perf_counter()
        a = expert.act(obs, info)
        expert_time += time.perf_counter() - t
        obs, _, terminated, truncated, info = env.step(a)
        actions.append(a)
        ctrls.append(env.data.ctrl.copy())
        if terminated or truncated:
            break
    return actions, ctrls, expert_time / len(actions)


def time_lockstep(env: TandemEnv, seed: int, actions: list[np.ndarray], ctrls: list[np.ndarray]) -> np.ndarray:
    """Env step k, then floor step k, for every k (both see the same machine load). The floor renders
    its own copy of the simulation with the env's renderer (same GL context, same cameras and sizes).

    Returns (4, steps) seconds: env wall, floor wall, env cpu, floor cpu of every step; cpu is this
    process's CPU time (renderer threads included), which a busy shared machine disturbs less than wall time.
    """
    env.reset(options={"variation_seed": seed})
    model = env.model
    data = mujoco.MjData(model)
    mujoco.mj_copyData(data, model, env.data)
    renderer = env._renderer
    out = np.empty((4, len(actions)))
    for k, (a, c) in enumerate(zip(actions, ctrls, strict=True)):
        w0, c0 = time.perf_counter(), time.process_time()
        env.step(a)
        w1, c1 = time.perf_counter(), time.process_time()
        data.ctrl[:] = c
        mujoco.mj_step(model, data, env.n_substeps)
        renderer.render(data)
        w2, c2 = time.perf_counter(), time.process_time()
        out[:, k] = (w1 - w0, w2 - w1, c1 - c0, c2 - c1)
    return out


def time_reference_renderer(env: TandemEnv, cams: list[int], n: int = 50) -> float:
    """mujoco.Renderer: RGB then depth, one update_scene per camera and modality."""
    r = mujoco.Renderer(env.model, env.image_size, env.image_size)
    t = time.perf_counter()
    for _ in range(n):
        for c in cams:
            r.update_scene(env.data, c)
            r.render()
            r.enable_depth_rendering()
            r.update_scene(env.data, c)
            r.render()
            r.disable_depth_rendering()
    elapsed = (time.perf_counter() - t) / n
    r.close()
    return elapsed


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--envs", nargs="+", default=list(DEFAULT_ENVS), help="embodiment:task pairs")
    parser.add_argument("--rounds", type=int, default=9)
    parser.add_argument("--image-size", type=int, default=64)
    parser.add_argument("--seed", type=int, default=0, help="variation seed of the timed episode")
    args = parser.parse_args()

    header = (
        f"{'env':<20} {'views':>5} {'substeps':>8} {'steps':>5} {'env steps/s':>11} {'floor steps/s':>13} "
        f"{'overhead':>8} {'cpu overhead':>12} {'expert ms':>9} {'mj.Renderer ms':>14} {'our render ms':>13}"
    )
    print(header)
    print("-" * len(header))
    for spec in args.envs:
        emb, task = spec.split(":")
        env = make_env(emb, task, image_size=args.image_size)
        actions, ctrls, expert_s = record(env, args.seed)
        cams = [env._cam_ids[v] for v in env._present]
        rounds = np.stack([time_lockstep(env, args.seed, actions, ctrls) for _ in range(args.rounds)])
        # Per step, the median over rounds (a stall of the shared host hits one round's step, not the
        # median), then the mean over the episode's steps (steps differ: contacts, grasps).
        e, f, ec, fc = np.median(rounds, axis=0).mean(axis=1)
        env.reset(options={"variation_seed": args.seed})
        ref = time_reference_renderer(env, cams)
        t = time.perf_counter()
        for _ in range(50):
            env._renderer.render(env.data)
        ours = (time.perf_counter() - t) / 50
        print(
            f"{spec:<20} {len(cams):>5} {env.n_substeps:>8} {len(actions):>5} {1 / e:>11.1f} {1 / f:>13.1f} "
            f"{100 * (e / f - 1):>7.1f}% {100 * (ec / fc - 1):>11.1f}% {1e3 * expert_s:>9.2f} {1e3 * ref:>14.2f} "
            f"{1e3 * ours:>13.2f}"
        )
        env.close()
    print(
        f"\n{args.image_size}x{args.image_size} views; per-step medians of {args.rounds} alternating rounds; "
        f"the arm7 'left' view is a zero image and is not rendered."
    )


if __name__ == "__main__":
    main()

"""How far the object-offset head's prediction is from the truth, per directory of recorded episodes.

For every 6th step of each episode that has a target (`object_targets.target_offset`: the current
subtask's object minus the tool, head-camera frame), it prints the mean and median distance between
the policy's `ObjectHead` prediction and the target. docs/results/training_probes_v6.md: 2.26 cm on
12 `seen` expert episodes, 4.67 cm on 12 `near` ones (the inner loop's region).

    .venv/bin/python -m services.sim_env.generate --source arm7 --task cube_in_bin --split near \\
        --episodes 12 --noise 0.0 --seed 99 --out /tmp/near
    .venv/bin/python benchmarks/object_head_error.py --checkpoint runs/objkp/stage3/policy --dirs /tmp/near
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
import torch
from object_steps import target_steps

from shared.vlwa import VLWAPolicy


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--checkpoint", type=Path, required=True, help="a policy trained with lambda_object > 0")
    p.add_argument("--dirs", type=Path, nargs="+", required=True)
    p.add_argument("--stride", type=int, default=6)
    a = p.parse_args()
    torch.set_num_threads(1)
    policy = VLWAPolicy.load(a.checkpoint)
    head = policy.model.object_head
    if head is None:
        raise SystemExit(f"{a.checkpoint}: this policy has no object-offset head (lambda_object = 0)")
    for d in a.dirs:
        errors, lengths = [], []
        for _, _, _, target, U, valid in target_steps(policy, d, a.stride):
            with torch.no_grad():
                predicted = head(U, valid)[0].numpy()
            errors.append(float(np.linalg.norm(predicted - target)))
            lengths.append(float(np.linalg.norm(target)))
        if not errors:
            print(f"{d}: no step with an object target")
            continue
        e = np.array(errors) * 100
        print(f"{d}: {len(e)} steps, error mean {e.mean():.2f} cm, median {np.median(e):.2f} cm; "
              f"|target| mean {np.mean(lengths) * 100:.1f} cm")  # fmt: skip


if __name__ == "__main__":
    main()

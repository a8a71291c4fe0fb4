"""The outer loop's one fine-tune path: `update.run_update` as a torchrun job; only rank 0 writes the candidate.

    python -m torch.distributed.run --standalone --nproc-per-node 2 -m services.central_learner.finetune --job job.json

`FinetuneJob` (the outer loop's `finetune`) writes the job file, runs torchrun, waits, and checks the
ranks' reports. DDP is its launch option: ``nproc`` 1 is one rank without a process group, more are
DistributedDataParallel ranks. Each rank joins the process group (gloo on CPU, NCCL on GPUs, one GPU per local
rank), loads the base checkpoint, runs `update.run_update` on its shard of the training set and writes
``rank-<r>.json`` (weights digest, losses). Only rank 0 saves the candidate checkpoint; the central
learner registers, evaluates and publishes it (so only rank 0's weights are ever published). The digests
must agree: ranks that end with different weights fail the update.

On several machines the same module runs under torchrun with ``--nnodes`` and a rendezvous endpoint
instead of ``--standalone`` (see docs/scaling.md); the data files must then be on a shared volume.
"""

from __future__ import annotations

import argparse
import logging
import os
import shutil
import subprocess
import sys
import time
from datetime import timedelta
from pathlib import Path

import torch
import torch.distributed as dist
from pydantic import BaseModel

from services.central_learner.dataset import TrainingSet
from services.central_learner.settings import FinetuneConfig
from services.central_learner.update import run_update
from shared.runtime.service import configure_logging
from shared.vlwa import PolicyInfo, VLWAPolicy

log = logging.getLogger(__name__)

_SECRET_VARIABLES = ("TANDEM_MANIFEST_KEY", "TANDEM_ADMIN_TOKEN", "TANDEM_OPERATOR_TOKEN", "TANDEM_SECRETS_FILE")


class UpdateJob(BaseModel):
    base_dir: Path
    out_dir: Path
    training_set: TrainingSet
    config: FinetuneConfig


class RankReport(BaseModel):
    rank: int
    world_size: int
    backend: str
    digest: str
    losses: list[float]
    samples: int
    seconds: float


class UpdateError(RuntimeError):
    """A fine-tuning job that failed, timed out or whose ranks disagree."""


def _backend(choice: str) -> str:
    if choice == "auto":
        return "nccl" if torch.cuda.is_available() else "gloo"
    return choice


def run_rank(job: UpdateJob, reports: Path) -> RankReport:
    """One rank's part of the update (the process group comes from torchrun's environment)."""
    rank, world = int(os.environ.get("RANK", "0")), int(os.environ.get("WORLD_SIZE", "1"))
    backend = _backend(job.config.backend)
    device = torch.device("cpu")
    if backend == "nccl":
        device = torch.device("cuda", int(os.environ.get("LOCAL_RANK", "0")))
        torch.cuda.set_device(device)
    if world > 1:
        dist.init_process_group(backend, timeout=timedelta(seconds=job.config.timeout_s))
    t0 = time.monotonic()
    try:
        policy = VLWAPolicy.load(job.base_dir)
        result = run_update(policy, job.training_set.samples, job.config, rank=rank, world_size=world, device=device)
        if rank == 0:
            policy.model.cpu()
            policy.info = PolicyInfo(job.out_dir.name, policy.info.version, job.training_set.summary.model_dump())
            tmp = job.out_dir.with_name(f".{job.out_dir.name}.partial")
            shutil.rmtree(tmp, ignore_errors=True)
            policy.save(tmp)
            tmp.replace(job.out_dir)  # the candidate appears whole or not at all
        report = RankReport(
            rank=rank, world_size=world, backend=backend, digest=result.digest, losses=result.losses,
            samples=len(job.training_set.samples[rank::world]), seconds=time.monotonic() - t0,
        )  # fmt: skip
        (reports / f"rank-{rank}.json").write_text(report.model_dump_json())
        if world > 1:
            dist.barrier()
        return report
    finally:
        if world > 1:
            dist.destroy_process_group()


class FinetuneJob:
    """`finetune(base_dir, training_set, out_dir) -> out_dir` as a torchrun job of `config.nproc` ranks."""

    def __init__(self, config: FinetuneConfig) -> None:
        self.config = config
        self.last_reports: list[RankReport] = []

    def __call__(self, base_dir: Path, training_set: TrainingSet, out_dir: Path) -> Path:
        work = out_dir.with_name(f"{out_dir.name}.job")
        shutil.rmtree(work, ignore_errors=True)
        work.mkdir(parents=True)
        job_path = work / "job.json"
        job = UpdateJob(base_dir=base_dir, out_dir=out_dir, training_set=training_set, config=self.config)
        job_path.write_text(job.model_dump_json())
        cmd = [
            sys.executable, "-m", "torch.distributed.run", "--standalone", f"--nproc-per-node={self.config.nproc}",
            "-m", "services.central_learner.finetune", "--job", str(job_path), "--reports", str(work),
        ]  # fmt: skip
        log_path = work / "update.log"
        # The ranks need no credentials: keep them out of their environment (and of anything they log).
        env = {k: v for k, v in os.environ.items() if k not in _SECRET_VARIABLES}
        with log_path.open("wb") as out:
            try:
                proc = subprocess.run(
                    cmd, check=False, stdout=out, stderr=subprocess.STDOUT, timeout=self.config.timeout_s, env=env
                )
            except subprocess.TimeoutExpired:
                raise UpdateError(f"update timed out after {self.config.timeout_s} s (log {log_path})") from None
        if proc.returncode != 0:
            tail = "\n".join(log_path.read_text(errors="replace").splitlines()[-30:])
            raise UpdateError(f"update exited with {proc.returncode} (log {log_path}):\n{tail}")
        self.last_reports = reports = [
            RankReport.model_validate_json((work / f"rank-{r}.json").read_bytes()) for r in range(self.config.nproc)
        ]
        if len({r.digest for r in reports}) != 1:
            raise UpdateError(f"ranks ended with different weights: {[r.digest[:12] for r in reports]}")
        if not out_dir.is_dir():
            raise UpdateError(f"rank 0 wrote no candidate at {out_dir}")
        return out_dir


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--job", type=Path, required=True, help="UpdateJob JSON")
    parser.add_argument("--reports", type=Path, required=True, help="directory for rank-<r>.json")
    args = parser.parse_args(argv)
    configure_logging(os.environ.get("TANDEM_CENTRAL_LOG_LEVEL", "INFO"))
    torch.set_num_threads(int(os.environ.get("OMP_NUM_THREADS", "1")))
    job = UpdateJob.model_validate_json(args.job.read_bytes())
    report = run_rank(job, args.reports)
    log.info(
        "rank %d/%d (%s): loss %.4f -> %.4f, %.1f s, weights %s",
        report.rank, report.world_size, report.backend, report.losses[0], report.losses[-1], report.seconds,
        report.digest[:12],
    )  # fmt: skip


if __name__ == "__main__":
    main()

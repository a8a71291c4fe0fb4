"""The data a fresh deployment starts from: a bootstrap dataset and a starter VLWA.

``python -m deploy.bootstrap --data DIR [--profile quick|full]`` runs the training recipe
``configs/<profile>.yaml`` (``services.central_learner.train data`` then ``all``) with ``<data>/bootstrap``
as the working directory, so the recipe's relative paths (episodes, run directory) land under the
data root. It then publishes what the services read, under the names `deploy.topology` gives them:

    <data>/checkpoints/starter          the stage-3 policy (copied whole, then renamed into place)
    <data>/datasets/post_training       link to the recipe's arm7 demonstrations (edge prior, central mix)

Each step is skipped when its result exists, so `make up` and `docker compose up` pay for it once.
Training resumes from its own checkpoints if the bootstrap was interrupted.
"""

from __future__ import annotations

import argparse
import logging
import os
import shutil
import subprocess
import sys
from pathlib import Path

import yaml

log = logging.getLogger("tandem.bootstrap")
PROFILES = ("quick", "full", "fit_more")
"""configs/<profile>.yaml: quick (3 CPU-minutes, `make up`), full, fit_more (the RL experiment's base)"""


class BootstrapError(RuntimeError):
    pass


def starter_dir(data: Path) -> Path:
    return data / "checkpoints" / "starter"


def post_training_dir(data: Path) -> Path:
    return data / "datasets" / "post_training"


def _recipe(profile: str, configs: Path) -> tuple[Path, dict]:
    path = (configs / f"{profile}.yaml").resolve()
    if not path.is_file():
        raise BootstrapError(f"no recipe {path} (profiles: {', '.join(PROFILES)})")
    return path, yaml.safe_load(path.read_text())


def _train(command: str, recipe: Path, work: Path, progress: bool) -> None:
    args = [sys.executable, "-m", "services.central_learner.train", command, "--config", str(recipe)]
    if not progress:
        args.append("--no-progress")
    log.info("bootstrap: %s (in %s)", " ".join(args[1:]), work)
    env = {**os.environ, "MUJOCO_GL": os.environ.get("MUJOCO_GL", "egl")}
    done = subprocess.run(args, cwd=work, env=env, check=False)
    if done.returncode != 0:
        raise BootstrapError(f"`train {command} --config {recipe}` failed with exit code {done.returncode}")


def _demonstrations(spec: dict, work: Path) -> Path:
    """The output directory of the recipe's first arm7 generate job (the target robot's demonstrations)."""
    for job in spec.get("data", {}).get("generate", []):
        if job.get("source") == "arm7":
            return (work / job["out"]).resolve()
    raise BootstrapError("the recipe generates no arm7 demonstrations (data.generate has no source: arm7 job)")


def run(data: Path, profile: str = "quick", configs: Path = Path("configs"), progress: bool = True) -> Path:
    """Make the starter checkpoint and the post-training link if missing; returns the starter's directory."""
    data = data.resolve()
    recipe, spec = _recipe(profile, configs)
    work = data / "bootstrap"
    work.mkdir(parents=True, exist_ok=True)
    starter = starter_dir(data)
    if (starter / "manifest.json").is_file():
        log.info("bootstrap: starter VLWA present at %s", starter)
    else:
        _train("data", recipe, work, progress)
        _train("all", recipe, work, progress)
        trained = (work / spec.get("run_dir", f"runs/{profile}") / "stage3" / "policy").resolve()
        if not (trained / "manifest.json").is_file():
            raise BootstrapError(f"training finished but left no policy at {trained}")
        # Copy next to the target, then rename: a reader never sees a half-copied checkpoint.
        partial = starter.with_name(starter.name + ".partial")
        shutil.rmtree(partial, ignore_errors=True)
        shutil.copytree(trained, partial)
        partial.rename(starter)
        log.info("bootstrap: starter VLWA (%s) at %s", profile, starter)
    link = post_training_dir(data)
    if not link.exists():
        demos = _demonstrations(spec, work)
        if not demos.is_dir():
            _train("data", recipe, work, progress)
        link.parent.mkdir(parents=True, exist_ok=True)
        link.symlink_to(os.path.relpath(demos, link.parent), target_is_directory=True)
        log.info("bootstrap: post-training demonstrations %s -> %s", link, demos)
    return starter


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--data", type=Path, required=True, help="the deployment's data root")
    parser.add_argument("--profile", choices=PROFILES, default="quick", help="training recipe for the starter")
    parser.add_argument("--configs", type=Path, default=Path("configs"), help="folder of the recipes")
    parser.add_argument("--no-progress", action="store_true", help="hide the progress bars")
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(levelname)s %(name)s: %(message)s")
    try:
        run(args.data, args.profile, args.configs, not args.no_progress)
    except BootstrapError as exc:
        print(f"bootstrap failed: {exc}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())

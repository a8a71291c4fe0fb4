"""Build Tandem's images on a machine that reaches no image registry (local stand-ins).

python -m deploy.images             # base (once), build inputs, then the images of deploy/compose.local.yaml
python -m deploy.images --rebuild   # make the Debian base again too

`compose.yaml` builds on the public `python:3.11-slim` and pulls `redis` and `eclipse/zenoh`. Where none of
those can be pulled (behind a proxy, air-gapped), this makes the same images from Debian packages:

1. `tandem-base:bookworm`: a minimal Debian with Python, EGL (headless MuJoCo) and redis-server, made by
   `mmdebstrap` and `docker import` (about 40 s);
2. the build inputs in `deploy/build-inputs/` (ignored by git): the host's CA bundle, so pip reaches the
   package index through a TLS-intercepting proxy, and the CPU torch wheel when the host has one;
3. `docker-compose -f compose.yaml -f deploy/compose.local.yaml build`: `tandem:latest` on that base (which
   also runs the Zenoh router) and `tandem-redis:bookworm`.
"""

from __future__ import annotations

import argparse
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

from deploy.compose import BASE_IMAGE, COMPOSE_FILE, LOCAL_OVERRIDE, ROOT, TORCH_WHEEL_DIR

BUILD_INPUTS = ROOT / "deploy" / "build-inputs"
CA_BUNDLE = Path("/etc/ssl/certs/ca-certificates.crt")
TORCH_WHEEL = "torch-2.13.0+cpu-*.whl"  # the version the Dockerfile pins
HOST_WHEEL_DIRS = (Path("/opt/wheels"),)
# What the services need from Debian: Python, EGL for MuJoCo's headless rendering, redis-server for the
# Redis stand-in, and CA certificates for pip.
PACKAGES = (
    "python3,python3-venv,ca-certificates,libegl1,libgl1,libgles2,libglvnd0,libegl-mesa0,libgl1-mesa-dri,redis-server"
)


def _image_exists(tag: str) -> bool:
    return subprocess.run(["docker", "image", "inspect", tag], check=False, capture_output=True).returncode == 0


def make_base(tag: str = BASE_IMAGE, suite: str = "bookworm") -> None:
    """Debian minbase with PACKAGES, imported as `tag`."""
    if shutil.which("mmdebstrap") is None:
        raise SystemExit("mmdebstrap not found: apt-get install mmdebstrap")
    with tempfile.TemporaryDirectory() as tmp:
        tar = Path(tmp) / "base.tar"
        print(f"images: mmdebstrap {suite} -> {tar}", flush=True)
        subprocess.run(["mmdebstrap", "--variant=minbase", f"--include={PACKAGES}", suite, str(tar)], check=True)
        subprocess.run(["docker", "import", "--change", "ENV LANG=C.UTF-8", str(tar), tag], check=True)
    print(f"images: {tag} imported", flush=True)


def stage_build_inputs() -> None:
    """Copy the host's CA bundle and torch wheel into the (ignored) build-inputs folder."""
    wheels = BUILD_INPUTS / TORCH_WHEEL_DIR
    wheels.mkdir(parents=True, exist_ok=True)
    if CA_BUNDLE.is_file():
        shutil.copyfile(CA_BUNDLE, BUILD_INPUTS / CA_BUNDLE.name)
    found = [w for d in HOST_WHEEL_DIRS if d.is_dir() for w in d.glob(TORCH_WHEEL)]
    for wheel in found:
        if not (wheels / wheel.name).exists():
            shutil.copyfile(wheel, wheels / wheel.name)
    if not found and not any(wheels.glob(TORCH_WHEEL)):
        # The override's build installs torch with --find-links; without a wheel pip takes it from the index.
        print(f"images: no {TORCH_WHEEL} on this host; pip will download torch", flush=True)


def build(rebuild_base: bool = False) -> None:
    if rebuild_base or not _image_exists(BASE_IMAGE):
        make_base()
    stage_build_inputs()
    subprocess.run(
        ["docker-compose", "-f", str(COMPOSE_FILE), "-f", str(LOCAL_OVERRIDE), "build"], check=True, cwd=ROOT
    )


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--rebuild", action="store_true", help="make the Debian base image again")
    args = parser.parse_args(argv)
    build(rebuild_base=args.rebuild)
    return 0


if __name__ == "__main__":
    sys.exit(main())

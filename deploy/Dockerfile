# One image for every Tandem service (CPU PyTorch). Built by `docker compose build`.
FROM python:3.11-slim

# EGL (Mesa) for headless MuJoCo rendering.
RUN apt-get update \
    && apt-get install -y --no-install-recommends libegl1 libgl1 libgles2 libglvnd0 libegl-mesa0 \
    && rm -rf /var/lib/apt/lists/*

ENV MUJOCO_GL=egl PYTHONUNBUFFERED=1 PIP_NO_CACHE_DIR=1
WORKDIR /app

# The CPU build of the pinned torch first, so pip never pulls the multi-GB CUDA build.
RUN pip install torch==2.13.0 --index-url https://download.pytorch.org/whl/cpu

COPY pyproject.toml README.md ./
COPY shared ./shared
COPY services ./services
COPY deploy ./deploy
COPY configs ./configs
RUN pip install .

# Nothing runs as root inside the container.
RUN useradd --create-home --uid 10001 tandem && mkdir -p /data && chown tandem /data
USER tandem

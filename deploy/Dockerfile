# One image for every Tandem service (CPU PyTorch). `docker compose build` builds it on the public
# python:3.11-slim; `python -m deploy.images` builds it on a Debian base made here with mmdebstrap,
# for machines that reach no image registry (README, "Docker").
ARG BASE=python:3.11-slim

# The build stage installs into a virtual environment that the runtime stage copies, so the build
# inputs (a CA bundle, local wheels) never end up in a layer of the image.
FROM ${BASE} AS build
# deploy/build-inputs/ is empty in git (ignored): deploy.images puts the host's CA bundle there (TLS
# through a proxy) and the CPU torch wheel.
COPY deploy/build-inputs/ /tmp/build-inputs/
RUN if [ -f /tmp/build-inputs/ca-certificates.crt ]; then \
        cp /tmp/build-inputs/ca-certificates.crt /etc/ssl/certs/ca-certificates.crt; fi
ENV PIP_NO_CACHE_DIR=1 PIP_DISABLE_PIP_VERSION_CHECK=1 PIP_CERT=/etc/ssl/certs/ca-certificates.crt
RUN python3 -m venv /opt/venv
# The CPU build of the pinned torch first, so pip never pulls the multi-GB CUDA build.
ARG TORCH_PIP_ARGS="--index-url https://download.pytorch.org/whl/cpu"
RUN /opt/venv/bin/pip install ${TORCH_PIP_ARGS} torch==2.13.0
WORKDIR /app
# The dependencies before the code, so a code change rebuilds only the last layers.
COPY pyproject.toml README.md ./
RUN /opt/venv/bin/python -c "import tomllib; print('\n'.join(tomllib.load(open('pyproject.toml', 'rb'))['project']['dependencies']))" \
        > /tmp/requirements.txt \
    && /opt/venv/bin/pip install -r /tmp/requirements.txt
COPY shared ./shared
COPY services ./services
COPY deploy ./deploy
COPY configs ./configs
RUN rm -rf deploy/build-inputs && /opt/venv/bin/pip install --no-deps .

FROM ${BASE}
# EGL (Mesa) for headless MuJoCo rendering, unless the base already has it (the mmdebstrap base does).
RUN dpkg -s libegl1 libgl1 libgles2 libglvnd0 libegl-mesa0 >/dev/null 2>&1 \
    || (apt-get update \
        && apt-get install -y --no-install-recommends libegl1 libgl1 libgles2 libglvnd0 libegl-mesa0 \
        && rm -rf /var/lib/apt/lists/*)
ENV MUJOCO_GL=egl PYTHONUNBUFFERED=1 PATH=/opt/venv/bin:$PATH
COPY --from=build /opt/venv /opt/venv
WORKDIR /app
COPY --from=build /app /app

# Nothing runs as root inside the container. /data (datasets, checkpoints, state), /state and /site (a
# site's or the central learner's own state, deploy/compose.sites.yaml) are named volumes' mount points:
# a new volume takes its directory's owner.
RUN useradd --create-home --uid 10001 tandem && mkdir -p /data /state /site && chown tandem /data /state /site
USER tandem

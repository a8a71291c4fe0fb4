"""`python -m services.central_learner.weights_service`: the weight registry, publisher and admin API alone.

The weights half of the central learner, runnable on its own (tests, benchmarks, a deployment without the
outer loop). Same settings as the central learner (``TANDEM_CENTRAL_*``, ``TANDEM_ZENOH_*``,
``TANDEM_REDIS_URL``; ``TANDEM_MANIFEST_KEY`` and ``TANDEM_ADMIN_TOKEN`` from the environment or the secrets
file). Serves ``/admin/weights`` and ``/healthz`` on ``TANDEM_CENTRAL_HOST:PORT``.
"""

from __future__ import annotations

import logging

import uvicorn

from services.central_learner.admin_api import create_app
from services.central_learner.settings import CentralSettings
from shared.runtime.service import configure_logging, load_settings
from shared.weights.artifacts import ArtifactStore
from shared.weights.publisher import WeightPublisher
from shared.weights.registry import WeightRegistry
from shared.wire import redis_client
from shared.wire.transport import open_session

log = logging.getLogger(__name__)


def main(argv: list[str] | None = None) -> None:
    settings = load_settings(CentralSettings, "python -m services.central_learner.weights_service", argv)
    configure_logging(settings.log_level)
    secret = settings.secrets.manifest_key
    if secret is None or not secret.get_secret_value():
        raise SystemExit("TANDEM_MANIFEST_KEY is not set: the weights service signs every manifest")
    key = secret.get_secret_value().encode()
    session = open_session(settings.zenoh)
    try:
        publisher = WeightPublisher(
            session,
            WeightRegistry(redis_client.connect(settings.redis), key),
            ArtifactStore(settings.artifact_root, writer=settings.node_id),
            key,
            chunk_size=settings.weights_chunk_bytes,
            inline_max_bytes=settings.weights_inline_max_bytes,
        )
        publisher.start()
        app = create_app(publisher, settings.secrets.admin_token, max_upload_bytes=settings.max_upload_bytes)
        uvicorn.run(app, host=settings.host, port=settings.port, log_level=settings.log_level.lower())
        publisher.close()
    finally:
        session.close()


if __name__ == "__main__":
    main()

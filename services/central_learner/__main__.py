"""`python -m services.central_learner`: settings from TANDEM_* variables or flags (see --help)."""

import uvicorn

from services.central_learner.app import create_app
from services.central_learner.settings import CentralSettings
from shared.runtime.service import configure_logging, load_settings


def main() -> None:
    settings = load_settings(CentralSettings, "python -m services.central_learner")
    configure_logging(settings.log_level)
    uvicorn.run(
        create_app(settings),
        host=settings.host,
        port=settings.port,
        log_level=settings.log_level.lower(),
        access_log=False,
        # The dashboard's event streams never end by themselves; do not wait long for them at shutdown.
        timeout_graceful_shutdown=3,
    )


if __name__ == "__main__":
    main()

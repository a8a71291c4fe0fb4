"""`python -m services.inference`: settings from TANDEM_* variables or flags (see --help)."""

from __future__ import annotations

import uvicorn

from services.inference.settings import InferenceSettings
from shared.runtime.service import configure_logging, load_settings


def main(argv: list[str] | None = None) -> None:
    settings = load_settings(InferenceSettings, "python -m services.inference", argv)
    configure_logging(settings.log_level)
    secret = settings.secrets.manifest_key
    if secret is None or not secret.get_secret_value():
        raise SystemExit("TANDEM_MANIFEST_KEY is not set: the inference service verifies every weight manifest")
    from services.inference.app import create_app  # torch and the policy load only when serving, not for --help

    uvicorn.run(
        create_app(settings),
        host=settings.host,
        port=settings.port,
        log_level=settings.log_level.lower(),
        access_log=settings.access_log,
    )


if __name__ == "__main__":
    main()

"""`python -m services.edge_actor`: settings from TANDEM_* variables or flags (see --help)."""

from __future__ import annotations

import uvicorn

from services.edge_actor.settings import EdgeSettings
from shared.runtime.service import configure_logging, load_settings


def main(argv: list[str] | None = None) -> None:
    settings = load_settings(EdgeSettings, "python -m services.edge_actor", argv)
    configure_logging(settings.log_level)
    from services.edge_actor.app import create_app  # torch loads only when serving, not for --help

    try:
        app = create_app(settings)
    except RuntimeError as exc:
        raise SystemExit(f"services.edge_actor: {exc}") from None
    uvicorn.run(app, host=settings.host, port=settings.port, log_level=settings.log_level.lower(), access_log=False)


if __name__ == "__main__":
    main()

"""`python -m services.edge_actor`: settings from TANDEM_* variables or flags (see --help)."""

from services.edge_actor.settings import EdgeSettings
from shared.service import configure_logging, load_settings


def main() -> None:
    settings = load_settings(EdgeSettings, "python -m services.edge_actor")
    configure_logging(settings.log_level)
    raise SystemExit("services.edge_actor: the service loop is not implemented yet (issue #8)")


if __name__ == "__main__":
    main()

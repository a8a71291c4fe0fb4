"""`python -m services.central_learner`: settings from TANDEM_* variables or flags (see --help)."""

from services.central_learner.settings import CentralSettings
from shared.service import configure_logging, load_settings


def main() -> None:
    settings = load_settings(CentralSettings, "python -m services.central_learner")
    configure_logging(settings.log_level)
    raise SystemExit("services.central_learner: the service loop is not implemented yet (issue #9)")


if __name__ == "__main__":
    main()

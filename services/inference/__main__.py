"""`python -m services.inference`: settings from TANDEM_* variables or flags (see --help)."""

from services.inference.settings import InferenceSettings
from shared.service import configure_logging, load_settings


def main() -> None:
    settings = load_settings(InferenceSettings, "python -m services.inference")
    configure_logging(settings.log_level)
    raise SystemExit("services.inference: the service loop is not implemented yet (issue #7)")


if __name__ == "__main__":
    main()

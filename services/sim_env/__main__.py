"""`python -m services.sim_env`: settings from TANDEM_* variables or flags (see --help)."""

from services.sim_env.settings import SimSettings
from shared.service import configure_logging, load_settings


def main() -> None:
    settings = load_settings(SimSettings, "python -m services.sim_env")
    configure_logging(settings.log_level)
    raise SystemExit("services.sim_env: the service loop is not implemented yet (issue #8)")


if __name__ == "__main__":
    main()

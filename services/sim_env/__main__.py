"""`python -m services.sim_env`: settings from TANDEM_* variables or flags (see --help)."""

from __future__ import annotations

import logging
import signal

from services.sim_env.settings import SimSettings
from shared.runtime.service import configure_logging, load_settings


def main(argv: list[str] | None = None) -> None:
    settings = load_settings(SimSettings, "python -m services.sim_env", argv)
    configure_logging(settings.log_level)
    logging.getLogger("httpx").setLevel(logging.WARNING)  # one line per POST /act otherwise
    from services.sim_env.rollout.worker import RolloutWorker  # MuJoCo and the envs load only to run, not for --help

    worker = RolloutWorker(settings)
    signal.signal(signal.SIGTERM, lambda *_: worker.stop.set())
    signal.signal(signal.SIGINT, lambda *_: worker.stop.set())
    raise SystemExit(worker.run())


if __name__ == "__main__":
    main()

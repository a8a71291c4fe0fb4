"""What every service entry point does the same way: settings from CLI + TANDEM_* env, logging."""

from __future__ import annotations

import logging
import sys
from typing import TypeVar

from pydantic_settings import BaseSettings, CliApp, CliSettingsSource

S = TypeVar("S", bound=BaseSettings)


def load_settings(cls: type[S], prog: str, argv: list[str] | None = None) -> S:
    """Settings from `TANDEM_*` environment variables, overridden by command-line flags (`--help` lists both)."""
    source = CliSettingsSource(
        cls,
        cli_prog_name=prog,
        cli_kebab_case=True,
        cli_show_env_vars=True,
        cli_use_class_docs_for_groups=True,
    )
    return CliApp.run(cls, cli_args=sys.argv[1:] if argv is None else argv, cli_settings_source=source)


def configure_logging(level: str = "INFO") -> None:
    logging.basicConfig(
        level=level.upper(),
        format="%(asctime)s %(levelname)s %(name)s: %(message)s",
        stream=sys.stderr,
        force=True,
    )
    # One line per HTTP request drowns a service's own log (the edge calls /act many times a second).
    logging.getLogger("httpx").setLevel(max(logging.WARNING, logging.getLogger().level))

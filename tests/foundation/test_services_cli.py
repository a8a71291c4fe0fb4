"""Every service is `python -m services.<name>` with --help, configured from TANDEM_* variables."""

import subprocess
import sys

import pytest

from services.central_learner.settings import CentralSettings
from services.edge_actor.settings import EdgeSettings
from services.inference.settings import InferenceSettings
from services.sim_env.settings import SimSettings

SERVICES = {
    "inference": "TANDEM_INFERENCE_PORT",
    "edge_actor": "TANDEM_EDGE_PORT",
    "central_learner": "TANDEM_CENTRAL_PORT",
    "sim_env": "TANDEM_SIM_INFERENCE_URL",
}


@pytest.mark.parametrize(("name", "env_var"), sorted(SERVICES.items()))
def test_help_lists_settings_and_their_variables(name: str, env_var: str) -> None:
    out = subprocess.run(
        [sys.executable, "-m", f"services.{name}", "--help"], check=False, capture_output=True, text=True, timeout=60
    )
    assert out.returncode == 0, out.stderr
    assert f"python -m services.{name}" in out.stdout
    assert env_var in out.stdout
    assert "TANDEM_ZENOH_" in out.stdout  # the shared Zenoh block documents its own variables
    assert "token" not in out.stdout.lower()  # secrets never on the command line


def test_settings_come_from_the_environment(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("TANDEM_INFERENCE_PORT", "8123")
    monkeypatch.setenv("TANDEM_ZENOH_CONNECT", '["tcp/10.0.0.1:7447"]')
    monkeypatch.setenv("TANDEM_REDIS_URL", "redis://10.0.0.2:6379/1")
    monkeypatch.setenv("TANDEM_OPERATOR_TOKEN", "s3cret")
    inf = InferenceSettings()
    assert inf.port == 8123 and inf.zenoh.connect == ["tcp/10.0.0.1:7447"]
    edge = EdgeSettings()
    assert edge.redis.url == "redis://10.0.0.2:6379/1"
    assert edge.secrets.operator_token is not None
    assert edge.secrets.operator_token.get_secret_value() == "s3cret"
    assert "s3cret" not in repr(edge) and "s3cret" not in edge.model_dump_json()
    assert CentralSettings().zenoh.connect == ["tcp/10.0.0.1:7447"]
    assert SimSettings().zenoh.mode == "client"


def test_secrets_file(tmp_path, monkeypatch: pytest.MonkeyPatch) -> None:
    secrets = tmp_path / "secrets.env"
    secrets.write_text("TANDEM_ADMIN_TOKEN=from-file\n")
    monkeypatch.setenv("TANDEM_SECRETS_FILE", str(secrets))
    monkeypatch.delenv("TANDEM_ADMIN_TOKEN", raising=False)
    token = CentralSettings().secrets.admin_token
    assert token is not None and token.get_secret_value() == "from-file"
    monkeypatch.setenv("TANDEM_SECRETS_FILE", str(tmp_path / "missing.env"))
    with pytest.raises(FileNotFoundError, match=r"missing\.env"):
        CentralSettings()

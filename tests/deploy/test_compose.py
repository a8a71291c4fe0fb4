"""compose.yaml, checked statically (no Docker engine here): it parses, is generated from the same
topology the local launcher starts, names modules that exist, and sets only variables the settings read."""

import importlib.util
from pathlib import Path

import yaml

from deploy import compose
from deploy.topology import COMPOSE_NETWORK, env_vars_of, local_network, services

ROOT = Path(__file__).resolve().parents[2]


def _doc() -> dict:
    return yaml.safe_load((ROOT / "compose.yaml").read_text())


def test_compose_file_is_generated_from_the_topology() -> None:
    assert compose.main(["--check"]) == 0, "compose.yaml is stale: python -m deploy.compose --write"
    assert _doc() == compose.compose()


def test_every_command_names_an_existing_module() -> None:
    for name, svc in _doc()["services"].items():
        command = svc.get("command", [])
        if command[:2] == ["python", "-m"]:
            assert importlib.util.find_spec(command[2]) is not None, f"{name}: no module {command[2]}"


def test_environment_matches_the_settings_classes() -> None:
    doc = _doc()
    for svc in services(COMPOSE_NETWORK):
        env = doc["services"][svc.name]["environment"]
        readable = env_vars_of(svc.settings) | {"TANDEM_SECRETS_FILE"}
        unknown = sorted(set(env) - readable)
        assert not unknown, f"{svc.name} sets variables its settings never read: {unknown}"
        svc.settings.model_validate({})  # and the defaults themselves are valid


def test_local_launcher_runs_the_same_services_with_the_same_commands(tmp_path: Path) -> None:
    doc = _doc()
    local = services(local_network(tmp_path))
    python_services = {n for n, s in doc["services"].items() if s.get("command", [])[:2] == ["python", "-m"]}
    assert {s.name for s in local} == python_services - {"bootstrap"}
    for svc in local:
        spec = doc["services"][svc.name]
        assert spec["command"] == ["python", "-m", svc.module]
        assert set(spec["environment"]) - {"TANDEM_SECRETS_FILE"} == set(svc.env)
        assert spec.get("deploy", {}).get("replicas", 1) == svc.replicas


def test_infrastructure_and_dependencies() -> None:
    doc = _doc()
    assert "--appendonly" in doc["services"]["redis"]["command"]
    assert doc["services"]["zenoh"]["image"].startswith("eclipse/zenoh")
    assert (ROOT / "deploy" / "zenoh" / "router.json5").exists()
    for svc in services(COMPOSE_NETWORK):
        spec = doc["services"][svc.name]
        for dep in svc.depends_on:
            assert spec["depends_on"][dep]["condition"] == "service_healthy"
            assert "healthcheck" in doc["services"][dep]
        if svc.port is not None:
            assert f"{svc.port}:{svc.port}" in spec["ports"]
    assert (ROOT / "deploy" / "Dockerfile").exists() and (ROOT / ".dockerignore").exists()

"""The compose files, checked statically: they parse, are generated from the same topology the local launcher
starts, name modules that exist, set only variables the settings read, publish on 127.0.0.1 only, and lay the
two sites out as docs/scaling.md describes. tests/deploy/test_compose_stack.py runs them."""

import importlib.util
from pathlib import Path

import yaml

from deploy import compose
from deploy.topology import COMPOSE_NETWORK, env_vars_of, local_network, services

ROOT = Path(__file__).resolve().parents[2]


def _doc() -> dict:
    return yaml.safe_load((ROOT / "compose.yaml").read_text())


def test_compose_files_are_generated_from_the_topology() -> None:
    assert compose.main(["--check"]) == 0, "a compose file is stale: python -m deploy.compose --write"
    for path, doc in compose.documents().items():
        assert yaml.safe_load(path.read_text()) == doc, path


def test_ports_are_published_on_loopback_only() -> None:
    for path, doc in compose.documents().items():
        for name, svc in doc["services"].items():
            for port in svc.get("ports", []):
                assert port.startswith("127.0.0.1:"), f"{path.name}: {name} publishes {port} beyond this host"


def test_no_service_runs_as_root() -> None:
    dockerfile = (ROOT / "deploy" / "Dockerfile").read_text()
    assert dockerfile.rstrip().splitlines()[-1].startswith("USER ")  # the Tandem image's processes
    assert "USER redis" in (ROOT / "deploy" / "redis.Dockerfile").read_text()
    for path in (compose.COMPOSE_FILE, compose.SITES_FILE):
        for name, svc in yaml.safe_load(path.read_text())["services"].items():
            assert svc["image"] == compose.IMAGE or svc.get("user") not in (None, "root", "0"), f"{name} as root"


def test_the_local_override_swaps_every_public_image_for_a_stand_in() -> None:
    for base, override in (
        (compose.COMPOSE_FILE, compose.LOCAL_OVERRIDE),
        (compose.SITES_FILE, compose.SITES_LOCAL_OVERRIDE),
    ):
        services = yaml.safe_load(base.read_text())["services"]
        swapped = yaml.safe_load(override.read_text())["services"]
        public = {n for n, s in services.items() if s["image"] in (compose.ZENOH_IMAGE, compose.REDIS_IMAGE)}
        assert public and {n for n in swapped if "image" in swapped[n]} == public
        for spec in swapped.values():
            if "build" in spec:
                assert spec["build"]["args"]["BASE"] == compose.BASE_IMAGE


def test_two_sites_meet_only_through_their_routers_and_the_central_redis() -> None:
    doc = yaml.safe_load(compose.SITES_FILE.read_text())
    services = doc["services"]
    for site in compose.SITES:
        local = f"site-{site}"
        router = services[f"zenoh-{site}"]
        assert router["networks"] == ["wan", local] and "tcp/zenoh:7447" in router["command"]
        for role in ("inference", "edge-actor", "sim-env"):
            svc = services[f"{role}-{site}"]
            assert (
                local in svc["networks"] and svc["environment"]["TANDEM_ZENOH_CONNECT"] == f'["tcp/zenoh-{site}:7447"]'
            )
            assert "tandem-data:/data:ro" in svc["volumes"] and f"{local}-data:/site" in svc["volumes"]
            # only the edge leaves the site (for the central Redis): cutting `wan` cuts the site off
            assert ("wan" in svc["networks"]) == (role == "edge-actor")
        assert services[f"edge-actor-{site}"]["environment"]["TANDEM_EDGE_NODE_ID"] == f"edge-{site}"
        assert services[f"sim-env-{site}"]["environment"]["TANDEM_SIM_EDGE_ID"] == f"edge-{site}"
    assert services["central-learner"]["networks"] == ["wan"]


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
            assert f"127.0.0.1:{svc.port}:{svc.port}" in spec["ports"]
    assert (ROOT / "deploy" / "Dockerfile").exists() and (ROOT / ".dockerignore").exists()

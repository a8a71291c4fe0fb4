"""The one description of a Tandem deployment: which services run, with which command and settings.

`compose.yaml` is generated from it (`python -m deploy.compose`) and the local launcher behind
`make up` (`deploy.local`) starts the same services with the same commands; only the network
(`Network`: host names, bind address, data root) differs between the two.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path

from pydantic_settings import BaseSettings

from services.central_learner.settings import CentralSettings
from services.edge_actor.settings import EdgeSettings
from services.inference.settings import InferenceSettings
from services.sim_env.settings import SimSettings

EDGE_ID = "edge-0"
SIM_REPLICAS = 2


@dataclass(frozen=True)
class Ports:
    """The ports a deployment listens on (compose publishes these; `make up --port-offset N` shifts them)."""

    zenoh: int = 7447
    inference: int = 8000
    edge: int = 8100
    central: int = 8200
    redis: int = 6390
    """the local launcher's private redis-server (not 6379: a system one may own that)"""

    def shifted(self, offset: int) -> Ports:
        return Ports(*(getattr(self, f) + offset for f in ("zenoh", "inference", "edge", "central", "redis")))

    def all(self) -> tuple[int, ...]:
        return (self.zenoh, self.inference, self.edge, self.central, self.redis)


@dataclass(frozen=True)
class Network:
    """Where things are: service host names, the address services bind to, and the data root."""

    zenoh: str
    redis_url: str
    host_of: Mapping[str, str]
    bind: str
    data: Path
    """Root of datasets, checkpoints and service state (a volume in compose, `var/` locally)."""
    ports: Ports = field(default_factory=Ports)
    site: str | None = None
    """A site of a multi-site fleet: names its edge and inference node and keeps their state under `state`."""
    state: Path | None = None
    """Root of the site's own service state (default: `data`); datasets and checkpoints stay under `data`."""
    sim_replicas: int = SIM_REPLICAS
    forward_redis_url: str | None = None
    """The central Redis the edge forwards episodes to, when `redis_url` is the site's own."""

    @property
    def edge_id(self) -> str:
        return EDGE_ID if self.site is None else f"edge-{self.site}"

    @property
    def state_root(self) -> Path:
        return self.data if self.state is None else self.state

    def url(self, service: str, port: int) -> str:
        return f"http://{self.host_of[service]}:{port}"


@dataclass(frozen=True)
class Service:
    """A Tandem Python service: `python -m <module> <args>` configured by TANDEM_* variables."""

    name: str
    module: str
    settings: type[BaseSettings]
    env: Mapping[str, str]
    port: int | None = None
    health: str | None = None
    """HTTP path that answers 200 once the service is ready"""
    depends_on: tuple[str, ...] = ()
    replicas: int = 1
    replica_env: tuple[Mapping[str, str], ...] = field(default_factory=tuple)
    """Per-replica overrides for the local launcher (compose replicas tell themselves apart by hostname)."""


def _zenoh_env(net: Network) -> dict[str, str]:
    return {"TANDEM_ZENOH_MODE": "client", "TANDEM_ZENOH_CONNECT": f'["tcp/{net.zenoh}:{net.ports.zenoh}"]'}


def services(net: Network) -> tuple[Service, ...]:
    """The Python services of a deployment, in start order."""
    data, state = net.data, net.state_root
    zenoh = _zenoh_env(net)
    redis = {"TANDEM_REDIS_URL": net.redis_url}
    ports = net.ports
    inference_url = net.url("inference", ports.inference)
    return (
        Service(
            name="central-learner",
            module="services.central_learner",
            settings=CentralSettings,
            env={
                **zenoh,
                **redis,
                "TANDEM_CENTRAL_HOST": net.bind,
                "TANDEM_CENTRAL_PORT": str(ports.central),
                "TANDEM_CENTRAL_DATA_DIR": str(state / "central"),
                "TANDEM_CENTRAL_INITIAL_CHECKPOINT": str(data / "checkpoints" / "starter"),
                "TANDEM_CENTRAL_POST_TRAINING_DIR": str(data / "datasets" / "post_training"),
            },
            port=ports.central,
            health="/readyz",
        ),
        Service(
            name="inference",
            module="services.inference",
            settings=InferenceSettings,
            env={
                **zenoh,
                **({} if net.site is None else {"TANDEM_INFERENCE_NODE_ID": f"inference-{net.site}"}),
                "TANDEM_INFERENCE_HOST": net.bind,
                "TANDEM_INFERENCE_PORT": str(ports.inference),
                "TANDEM_INFERENCE_PUBLIC_URL": inference_url,
            },
            port=ports.inference,
            health="/readyz",
            depends_on=("central-learner",),
        ),
        Service(
            name="edge-actor",
            module="services.edge_actor",
            settings=EdgeSettings,
            env={
                **zenoh,
                **redis,
                "TANDEM_EDGE_NODE_ID": net.edge_id,
                "TANDEM_EDGE_HOST": net.bind,
                "TANDEM_EDGE_PORT": str(ports.edge),
                "TANDEM_EDGE_PUBLIC_URL": net.url("edge-actor", ports.edge),
                "TANDEM_EDGE_INFERENCE_URL": inference_url,
                "TANDEM_EDGE_DATA_DIR": str(state / "edge"),
                "TANDEM_EDGE_DEMOS_DIR": str(data / "datasets" / "post_training"),
                "TANDEM_EDGE_RECORDINGS_DIR": str(state / "sim"),
                **({} if net.forward_redis_url is None else {"TANDEM_EDGE_FORWARD_REDIS_URL": net.forward_redis_url}),
            },
            port=ports.edge,
            health="/readyz",
            depends_on=("inference",),
        ),
        Service(
            name="sim-env",
            module="services.sim_env",
            settings=SimSettings,
            env={
                **zenoh,
                "TANDEM_SIM_EDGE_ID": net.edge_id,
                "TANDEM_SIM_INFERENCE_URL": inference_url,
                "TANDEM_SIM_DATA_DIR": str(state / "sim"),
                "TANDEM_SIM_TASKS": '["cube_in_bin"]',
                "TANDEM_SIM_SPLIT": "stg",
                "TANDEM_SIM_NUM_ENVS": "2",
                "TANDEM_SIM_OPERATOR_ENABLED": "true",
                "TANDEM_SIM_OPERATOR_API_URL": net.url("edge-actor", ports.edge),
            },
            depends_on=("edge-actor",),
            replicas=net.sim_replicas,
            # Seeds derive from the node id; compose replicas default to sim-<hostname>.
            replica_env=tuple({"TANDEM_SIM_NODE_ID": f"sim-{i}"} for i in range(net.sim_replicas)),
        ),
    )


COMPOSE_NETWORK = Network(
    zenoh="zenoh",
    redis_url="redis://redis:6379/0",
    host_of={"central-learner": "central-learner", "inference": "inference", "edge-actor": "edge-actor"},
    bind="0.0.0.0",
    data=Path("/data"),
)


def local_network(data: Path, ports: Ports | None = None) -> Network:
    ports = ports or Ports()
    return Network(
        zenoh="127.0.0.1",
        redis_url=f"redis://127.0.0.1:{ports.redis}/0",
        host_of={"central-learner": "127.0.0.1", "inference": "127.0.0.1", "edge-actor": "127.0.0.1"},
        bind="127.0.0.1",
        data=data,
        ports=ports,
    )


def env_vars_of(settings: type[BaseSettings]) -> set[str]:
    """Every TANDEM_* variable `settings` reads: its own fields under its prefix, and the variables of
    nested settings blocks (which read their own prefix, e.g. TANDEM_ZENOH_*)."""
    prefix = str(settings.model_config.get("env_prefix", ""))
    names: set[str] = set()
    for name, info in settings.model_fields.items():
        names.add(f"{prefix}{name}".upper())
        nested = info.annotation
        if isinstance(nested, type) and issubclass(nested, BaseSettings):
            names |= env_vars_of(nested)
    return names

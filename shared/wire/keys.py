"""Every Zenoh key expression Tandem uses, in one place.

Ids inside keys are `shared.wire.schemas.common.Id` strings (no '/', '*', '$' or '?'), so a key built here
is always a literal key. Patterns (with '*' / '**') are for subscribers and queryables.
"""

from __future__ import annotations

ROOT = "tandem"

# Weights: the central learner announces the current VLWA; nodes fetch blobs from its queryable.
WEIGHTS_ANNOUNCE = f"{ROOT}/weights/announce"
WEIGHTS_BLOB_ALL = f"{ROOT}/weights/blob/**"

# Residual adapters: each edge actor announces its adapter versions (small, inline).
ADAPTERS_ALL = f"{ROOT}/adapters/*"

# Inner loop: rollout workers -> their edge actor.
TRANSITIONS_ALL = f"{ROOT}/transitions/**"
EPISODES_ALL = f"{ROOT}/episodes/**"

# Operator commands: edge actor -> rollout workers.
CONTROL_ALL = f"{ROOT}/control/**"

# Presence: liveliness tokens ("alive") and heartbeats ("what I serve").
ALIVE_ALL = f"{ROOT}/alive/**"
HEARTBEAT_ALL = f"{ROOT}/heartbeat/**"


def weights_blob(sha256: str, chunk: int) -> str:
    """Chunk `chunk` of the blob with content hash `sha256`."""
    return f"{ROOT}/weights/blob/{sha256}/{chunk}"


def adapter(name: str) -> str:
    return f"{ROOT}/adapters/{name}"


def transitions(edge_id: str, env_id: str) -> str:
    return f"{ROOT}/transitions/{edge_id}/{env_id}"


def transitions_of_edge(edge_id: str) -> str:
    return f"{ROOT}/transitions/{edge_id}/*"


def episodes(edge_id: str, env_id: str) -> str:
    return f"{ROOT}/episodes/{edge_id}/{env_id}"


def episodes_of_edge(edge_id: str) -> str:
    return f"{ROOT}/episodes/{edge_id}/*"


def control(edge_id: str, env_id: str) -> str:
    return f"{ROOT}/control/{edge_id}/{env_id}"


def control_of_edge(edge_id: str) -> str:
    return f"{ROOT}/control/{edge_id}/*"


def alive(role: str, node_id: str) -> str:
    return f"{ROOT}/alive/{role}/{node_id}"


def heartbeat(role: str, node_id: str) -> str:
    return f"{ROOT}/heartbeat/{role}/{node_id}"


def split_node_key(key: str) -> tuple[str, str]:
    """'tandem/alive/<role>/<node>' or 'tandem/heartbeat/<role>/<node>' -> (role, node)."""
    parts = str(key).split("/")
    if len(parts) != 4 or parts[0] != ROOT:
        raise ValueError(f"not a node key: {key!r}")
    return parts[2], parts[3]

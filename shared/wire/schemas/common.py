"""Field types shared by the wire models."""

from __future__ import annotations

from typing import Annotated, Literal

from pydantic import Field

Id = Annotated[str, Field(min_length=1, max_length=128, pattern=r"^[A-Za-z0-9_.:\-]+$")]
"""Node, env, episode and adapter ids: safe inside Zenoh key expressions, Redis keys and file names."""

Role = Literal["inference", "edge_actor", "sim_env", "central_learner"]
Sha256 = Annotated[str, Field(pattern=r"^[0-9a-f]{64}$")]

"""Gating to critical stages: the residual acts and learns only in configured task phases.

The paper updates the residual "only at critical stages" (near grasp and placement); the rollout
worker labels every transition with its task phase (`Transition.phase`). A gate of ``{"*"}`` opens for
every phase.
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass

ALL = "*"


@dataclass(frozen=True)
class PhaseGate:
    phases: frozenset[str]

    @classmethod
    def of(cls, phases: Iterable[str]) -> PhaseGate:
        gate = frozenset(p.strip() for p in phases if p.strip())
        if not gate:
            raise ValueError("gate_phases: name at least one phase (or '*' for every phase)")
        return cls(gate)

    @property
    def everywhere(self) -> bool:
        return ALL in self.phases

    def active(self, phase: str | None) -> bool:
        """Whether the residual acts (and its actor learns) in `phase` (None: no phase, e.g. after the end)."""
        return phase is not None and (self.everywhere or phase in self.phases)

"""TD3 for the residual actor, in the residual's low-dimensional space.

Why TD3 and not SAC: the adapter must start *exactly* at the base policy and the inference service
applies it as one deterministic forward pass (`shared.vlwa.residual.apply_residual`). TD3's actor is that
deterministic function, so a zero last layer is the base policy; SAC's actor is a distribution whose
entropy bonus pushes it away from zero (in a bounded box, toward uniform residuals), and what is
served would be either a sample (not the base) or a mean the critic never scored. TD3 also has fewer
coupled knobs (no temperature), which matters when the critic restarts warm-up after every VLWA sync.
Exploration comes from the VLWA's own sampling noise, the optional explore-mode noise of the adapter
(`ResidualConfig.explore_std`), the demonstrations and the operator's interventions.

The lines follow the paper's description and TD3 (Fujimoto et al. 2018): twin critics with LayerNorm
(as RLPD uses for high update-to-data ratios), target policy smoothing, delayed actor updates. RLPD's
ensemble is a switch (`critic_members` 10, `critic_subset` 2, `actor_q` "mean"): the target is the
minimum over a random pair of members, less pessimistic than the minimum over all ten and less
over-optimistic than one pair as the online buffer grows. Two details of this setting:

- Only the first K steps of a chunk execute, so every action that enters a critic is first mapped
  through `executed_projector` (what of the knots those K steps express); the critic never scores
  knots nobody executed, and the actor gets no gradient for them (the L2 term keeps them at zero).
- The actor loss is -Q plus `actor_l2` times the squared residual (in units of the bound) on gated
  rows, so the residual leaves zero only where the critic says it pays; on rows outside the gated
  phases it is only `ungated_l2` times the squared residual. The inference service applies an adapter
  to every request that names it, so this is what keeps the residual at zero outside the critical
  stages (exactly zero while nothing else moved it; a worker that executes `base_canonical` outside
  the gated phases, see the edge's ``GET /gating``, makes the gate exact). (TD3+BC's
  normalisation by mean |Q| is not used: with sparse task rewards Q is near zero early on, and the
  normalised gradient then drives the tanh into saturation.)
- `intervention_bc` (default 0) adds a behaviour-cloning pull toward the operator's executed
  correction on gated intervention rows, as HG-DAgger does with interventions: the critic still
  decides everywhere else, and the actor still maximises Q on those rows too.
"""

from __future__ import annotations

import copy
from typing import Any, Literal

import numpy as np
import torch
from numpy.typing import NDArray
from pydantic import BaseModel, ConfigDict, Field, model_validator
from torch import Tensor, nn

from shared.vlwa.residual import ResidualActor, ResidualConfig, executed_projector


class TD3Config(BaseModel):
    """Hyperparameters of the residual actor-critic."""

    model_config = ConfigDict(frozen=True, extra="forbid")

    gamma: float = Field(0.9, gt=0.0, lt=1.0, description="discount per decision (one executed chunk)")
    tau: float = Field(0.005, gt=0.0, le=1.0, description="Polyak rate of the target networks")
    actor_lr: float = Field(3e-4, gt=0.0, description="actor learning rate (Adam)")
    critic_lr: float = Field(3e-4, gt=0.0, description="critic learning rate (Adam)")
    batch_size: int = Field(256, ge=2, description="rows per gradient update")
    prior_fraction: float = Field(
        0.5, ge=0.0, le=1.0, description="RLPD: share of each batch drawn from demonstrations and interventions"
    )
    utd_ratio: float = Field(2.0, gt=0.0, le=64.0, description="gradient updates per new rollout transition")
    policy_delay: int = Field(2, ge=1, description="critic updates per actor update")
    target_noise: float = Field(0.2, ge=0.0, description="target policy smoothing std, as a fraction of the bound")
    target_noise_clip: float = Field(0.5, ge=0.0, description="clip of that noise, as a fraction of the bound")
    actor_l2: float = Field(0.1, ge=0.0, description="weight of the squared residual (in bounds) in the actor loss")
    ungated_l2: float = Field(
        1.0, ge=0.0, description="weight of the squared residual on rows outside the gated phases (pulls it to zero)"
    )
    intervention_bc: float = Field(
        0.0,
        ge=0.0,
        description="weight of the squared distance (in bounds) between the actor's executed residual and the "
        "operator's, on gated intervention rows (0: pure TD3)",
    )
    critic_hidden: tuple[int, ...] = Field((256, 256), description="critic hidden widths")
    critic_members: int = Field(2, ge=2, le=32, description="critics in the ensemble (TD3: 2; RLPD: 10)")
    critic_subset: int = Field(
        2, ge=1, description="the target is the minimum over this many members drawn at random per update (RLPD: 2)"
    )
    actor_q: Literal["first", "mean"] = Field(
        "first", description="the Q the actor maximises: the first member's (TD3) or the ensemble mean (RLPD)"
    )
    warmup_updates: int = Field(
        300, ge=0, description="critic-only updates at start and after every VLWA refresh, before the actor moves"
    )
    learning_starts: int = Field(64, ge=1, description="rows (both buffers) needed before the first update")
    grad_clip: float = Field(10.0, gt=0.0, description="gradient norm clip")
    reward_scale: float = Field(1.0, gt=0.0, description="rewards are multiplied by this")

    @model_validator(mode="after")
    def _subset_fits(self) -> TD3Config:
        if self.critic_subset > self.critic_members:
            raise ValueError(f"critic_subset ({self.critic_subset}) exceeds critic_members ({self.critic_members})")
        return self


class Critic(nn.Module):
    """An ensemble of Q(observation, executed low-dim action in bounds), LayerNorm hidden layers (RLPD)."""

    def __init__(self, obs_dim: int, action_dim: int, hidden: tuple[int, ...], members: int = 2) -> None:
        super().__init__()

        def mlp() -> nn.Sequential:
            layers: list[nn.Module] = []
            width = obs_dim + action_dim
            for h in hidden:
                layers += [nn.Linear(width, h), nn.LayerNorm(h), nn.ReLU()]
                width = h
            return nn.Sequential(*layers, nn.Linear(width, 1))

        self.members = nn.ModuleList(mlp() for _ in range(members))

    def forward(self, obs: Tensor, action: Tensor) -> Tensor:
        """(members, B): every member's Q."""
        x = torch.cat([obs, action.flatten(1)], dim=1)
        return torch.stack([q(x).squeeze(-1) for q in self.members])


def _soft_update(target: nn.Module, source: nn.Module, tau: float) -> None:
    with torch.no_grad():
        for t, s in zip(target.parameters(), source.parameters(), strict=True):
            t.lerp_(s, tau)


Batch = dict[str, Tensor]


def to_batch(rows: dict[str, NDArray[Any]]) -> Batch:
    """Numpy replay columns -> float/bool/int tensors."""
    return {k: torch.from_numpy(np.ascontiguousarray(v)) for k, v in rows.items()}


class TD3:
    """The actor (a `ResidualActor`, what gets published), the critic ensemble, their targets and optimisers."""

    def __init__(self, residual: ResidualConfig, config: TD3Config, seed: int = 0) -> None:
        torch.manual_seed(seed)
        self.config = config
        self.actor = ResidualActor(residual)
        D = len(residual.dims)
        self.critic = Critic(residual.input_dim, residual.knots * D, config.critic_hidden, config.critic_members)
        self.actor_target = copy.deepcopy(self.actor)
        self.critic_target = copy.deepcopy(self.critic)
        self.actor_target.requires_grad_(False)
        self.critic_target.requires_grad_(False)
        self.actor_opt = torch.optim.Adam(self.actor.parameters(), lr=config.actor_lr)
        self.critic_opt = torch.optim.Adam(self.critic.parameters(), lr=config.critic_lr)
        # projectors[k]: knots -> what the first k executed steps express (k = 0 unused).
        P = [np.eye(residual.knots)] + [executed_projector(residual.horizon, residual.knots, k) for k in
                                        range(1, residual.horizon + 1)]  # fmt: skip
        self.projectors = torch.tensor(np.stack(P), dtype=torch.float32)
        self.updates = 0
        self.actor_updates = 0
        self._generator = torch.Generator().manual_seed(seed)

    # ----- inputs --------------------------------------------------------------------------------

    def set_input_stats(self, state: NDArray, embedding: NDArray, reference: NDArray) -> None:
        """Standardise the observation by the mean and std of these rows (once, before training)."""
        with torch.no_grad():
            x = torch.cat(
                [torch.as_tensor(embedding), torch.as_tensor(state), torch.as_tensor(reference).flatten(1)], dim=1
            ).float()
            for actor in (self.actor, self.actor_target):
                actor.set_input_stats(x.mean(0), x.std(0) if len(x) > 1 else torch.ones(x.shape[1]))

    def _executed(self, low: Tensor, steps: Tensor) -> Tensor:
        """(B, knots, D) -> the part the first `steps` executed steps express."""
        return self.projectors[steps.long()] @ low

    # ----- one update ----------------------------------------------------------------------------

    def update(self, b: Batch, *, update_actor: bool) -> dict[str, float]:
        """One critic step (and, every `policy_delay` steps when `update_actor`, one actor step)."""
        cfg, bound = self.config, self.actor.bounds  # (D,): every residual is compared in units of its bound
        obs = self.actor.inputs(b["reference"], b["embedding"], b["state"])
        next_obs = self.actor.inputs(b["next_reference"], b["next_embedding"], b["next_state"])
        with torch.no_grad():
            next_low = self.actor_target.act_low(b["next_reference"], b["next_embedding"], b["next_state"])
            noise = torch.randn(next_low.shape, generator=self._generator) * (cfg.target_noise * bound)
            noise = noise.clamp(-cfg.target_noise_clip * bound, cfg.target_noise_clip * bound)
            next_low = (next_low + noise).clamp(-bound, bound)
            # Where the residual does not act next, the system executes the base chunk: action zero.
            next_low = self._executed(next_low, b["steps"]) * b["next_gated"].float()[:, None, None]
            q_next = self.critic_target(next_obs, next_low / bound)
            if cfg.critic_subset < cfg.critic_members:  # RLPD / REDQ: pessimism over a random subset
                pick = torch.randperm(cfg.critic_members, generator=self._generator)[: cfg.critic_subset]
                q_next = q_next[pick]
            not_done = 1.0 - b["done"].float()
            target = cfg.reward_scale * b["reward"] + cfg.gamma * not_done * q_next.min(dim=0).values
        q = self.critic(obs, b["action"] / bound)
        critic_loss = nn.functional.mse_loss(q, target.expand_as(q), reduction="none").mean(dim=1).sum()
        self.critic_opt.zero_grad(set_to_none=True)
        critic_loss.backward()
        nn.utils.clip_grad_norm_(self.critic.parameters(), cfg.grad_clip)
        self.critic_opt.step()
        _soft_update(self.critic_target, self.critic, cfg.tau)
        self.updates += 1
        out = {"critic_loss": critic_loss.item(), "q": q[0].detach().mean().item(), "target": target.mean().item()}

        gated = b["gated"].float()
        if update_actor and self.updates % cfg.policy_delay == 0:
            low = self.actor.act_low(b["reference"], b["embedding"], b["state"])
            x = torch.cat([obs.detach(), (self._executed(low, b["steps"]) / bound).flatten(1)], 1)
            members = self.critic.members[:1] if cfg.actor_q == "first" else self.critic.members
            q_actor = torch.stack([m(x).squeeze(-1) for m in members]).mean(dim=0)
            l2 = ((low / bound) ** 2).mean(dim=(1, 2))
            # Gated rows: maximise Q (near zero). Other rows: only the pull to zero, since the inference service
            # applies the adapter in every phase and it must not act where it does not learn.
            per_row = gated * (-q_actor + cfg.actor_l2 * l2) + (1.0 - gated) * cfg.ungated_l2 * l2
            if cfg.intervention_bc:
                # The operator's correction as a target where one exists: within a small episode budget the
                # critic's gradient alone moves the residual slowly, an intervention says where to go.
                miss = ((self._executed(low, b["steps"]) - b["action"]) / bound).square().mean(dim=(1, 2))
                per_row = per_row + cfg.intervention_bc * gated * b["intervention"].float() * miss
            actor_loss = per_row.mean()
            self.actor_opt.zero_grad(set_to_none=True)
            actor_loss.backward()
            nn.utils.clip_grad_norm_(self.actor.parameters(), cfg.grad_clip)
            self.actor_opt.step()
            _soft_update(self.actor_target, self.actor, cfg.tau)
            self.actor_updates += 1
            out |= {"actor_loss": actor_loss.item(), "residual_rms": low.detach().square().mean().sqrt().item()}
        return out

    # ----- checkpoints ---------------------------------------------------------------------------

    def state_tensors(self) -> tuple[dict[str, Tensor], dict[str, Any]]:
        """Every tensor (networks and Adam moments) and the JSON rest (counters, optimiser groups)."""
        tensors: dict[str, Tensor] = {}
        for name, module in self._modules().items():
            tensors |= {f"{name}.{k}": v.detach().clone().contiguous() for k, v in module.state_dict().items()}
        meta: dict[str, Any] = {"updates": self.updates, "actor_updates": self.actor_updates, "optimizers": {}}
        for name, opt in self._optimizers().items():
            state = opt.state_dict()
            for idx, moments in state["state"].items():
                for k, v in moments.items():
                    tensors[f"opt.{name}.{idx}.{k}"] = torch.as_tensor(v).clone().contiguous()
            meta["optimizers"][name] = state["param_groups"]
        return tensors, meta

    def load_state_tensors(self, tensors: dict[str, Tensor], meta: dict[str, Any]) -> None:
        for name, module in self._modules().items():
            prefix = f"{name}."
            module.load_state_dict({k[len(prefix) :]: v for k, v in tensors.items() if k.startswith(prefix)})
        for name, opt in self._optimizers().items():
            prefix = f"opt.{name}."
            state: dict[int, dict[str, Tensor]] = {}
            for k, v in tensors.items():
                if k.startswith(prefix):
                    idx, moment = k[len(prefix) :].split(".", 1)
                    state.setdefault(int(idx), {})[moment] = v
            opt.load_state_dict({"state": state, "param_groups": meta["optimizers"][name]})
        self.updates = int(meta["updates"])
        self.actor_updates = int(meta["actor_updates"])

    def _modules(self) -> dict[str, nn.Module]:
        return {
            "actor": self.actor,
            "actor_target": self.actor_target,
            "critic": self.critic,
            "critic_target": self.critic_target,
        }

    def _optimizers(self) -> dict[str, torch.optim.Optimizer]:
        return {"actor": self.actor_opt, "critic": self.critic_opt}

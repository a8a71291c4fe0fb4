"""`PolicyModel`: the policy's networks (VLM, optional frozen LAC-WM, action expert, object-offset head)."""

from __future__ import annotations

import torch
from torch import Tensor, nn

from shared.vlwa.config import PolicyConfig
from shared.vlwa.expert import ActionExpert
from shared.vlwa.object_head import OFFSET_SCALE, ObjectHead
from shared.vlwa.vlm import VLM
from shared.vlwa.wm import LACWM


class PolicyModel(nn.Module):
    """The networks: VLM, optional frozen LAC-WM, action expert."""

    def __init__(self, config: PolicyConfig) -> None:
        super().__init__()
        self.vlm = VLM(config.vlm)
        self.wm = LACWM(config.wm) if config.wm is not None else None
        self.expert = ActionExpert(config.expert, config.vlm.dim, config.wm.dim if config.wm else None)
        self.object_head = ObjectHead(config.vlm.dim, config.vlm.heads) if config.lambda_object > 0 else None
        if self.wm is not None:
            self.wm.requires_grad_(False)

    def object_token(self, U: Tensor, U_valid: Tensor) -> Tensor | None:
        """The expert's object-token input: the head's offset in units of OFFSET_SCALE, detached (the
        flow-matching loss trains the expert to read it, not the head to bend it), or None without one."""
        if not self.expert.config.object_token or self.object_head is None:
            return None
        return self.object_head(U, U_valid).detach() / OFFSET_SCALE

    def trainable_parameters(self) -> list[nn.Parameter]:
        """The VLM, the action expert and the object-offset head (the LAC-WM stays frozen)."""
        head = self.object_head
        return [*self.vlm.parameters(), *self.expert.parameters(), *(head.parameters() if head else ())]

    def train(self, mode: bool = True) -> PolicyModel:
        super().train(mode)
        if self.wm is not None:
            self.wm.eval()  # frozen in stages 2-3
        return self


def fresh_networks(config: PolicyConfig, wm: LACWM | None = None, seed: int = 0) -> PolicyModel:
    """Fresh VLM and expert (seeded); the LAC-WM's weights come from the trained `wm` when given."""
    torch.manual_seed(seed)
    model = PolicyModel(config)
    if wm is not None:
        if model.wm is None:
            raise ValueError("policy: a world model was given but config.wm is None")
        if wm.config != config.wm:
            raise ValueError("policy: the world model's config differs from config.wm")
        model.wm.load_state_dict(wm.state_dict())
    return model

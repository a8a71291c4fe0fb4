"""`VLWAPolicy`: the VLWA model behind one API for inference, the edge, evaluation and the trainers.

Its methods are thin; the work is in one module per concept: `inputs` (the one place that normalises;
`prepare`: raw `TrainSample`s -> `PolicyBatch`), `inference` (`act_batch`, `embedding`, `answer`),
`losses` (`loss`, the stage-2/3 objective) and `checkpoint` (`save`, `load`, `from_files`).

The LAC-WM inside is frozen (stage 1 trains it, stages 2-3 never update it); `trainable_parameters`
returns the VLM and the action expert. `PolicyConfig.wm = None` is the "no world model" ablation
and `PolicyConfig.action_space = "padded"` the "no explicit alignment" one.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np
import torch
from numpy.typing import NDArray
from torch import Tensor, nn

from shared.core.embodiments import EMBODIMENTS
from shared.vlwa import inference, inputs
from shared.vlwa.action_space import ActionSpace
from shared.vlwa.checkpoint import PolicyCheckpoint, load_policy, policy_from_files, policy_networks, save_policy
from shared.vlwa.config import PolicyConfig
from shared.vlwa.fast import FASTTokenizer
from shared.vlwa.losses import policy_loss
from shared.vlwa.networks import PolicyModel, fresh_networks
from shared.vlwa.normalization import Normalizer
from shared.vlwa.observation import Observation
from shared.vlwa.policy_io import ActResult, PolicyBatch, PolicyInfo, PolicyRequest, TrainSample
from shared.vlwa.text import SEED_CORPUS, TextTokenizer
from shared.vlwa.wm import LACWM

__all__ = ["PolicyInfo", "PolicyModel", "VLWAPolicy"]


class VLWAPolicy:
    def __init__(
        self,
        config: PolicyConfig,
        model: PolicyModel,
        text_tokenizer: TextTokenizer,
        normalizer: Normalizer,
        *,
        fast_tokenizer: FASTTokenizer | None = None,
        info: PolicyInfo | None = None,
    ) -> None:
        inputs.check_vocabularies(config, text_tokenizer, fast_tokenizer)
        self.config = config
        self.model = model.eval()
        self.text_tokenizer = text_tokenizer
        self.normalizer = normalizer
        self.fast_tokenizer = fast_tokenizer
        self.info = info or PolicyInfo()
        self.action_space = ActionSpace(config.action_space)

    # ----- construction -------------------------------------------------------------------------

    @classmethod
    def build(
        cls,
        config: PolicyConfig,
        text_tokenizer: TextTokenizer,
        normalizer: Normalizer,
        *,
        fast_tokenizer: FASTTokenizer | None = None,
        wm: LACWM | None = None,
        seed: int = 0,
        info: PolicyInfo | None = None,
    ) -> VLWAPolicy:
        """Fresh VLM and expert (seeded); the LAC-WM's weights come from the trained `wm` when given."""
        model = fresh_networks(config, wm, seed)
        return cls(config, model, text_tokenizer, normalizer, fast_tokenizer=fast_tokenizer, info=info)

    @classmethod
    def random_init(cls, config: PolicyConfig | None = None, seed: int = 0, version: str = "random-init") -> VLWAPolicy:
        """An untrained policy of the full architecture (what inference serves until weights exist)."""
        config = config or PolicyConfig()
        tok = TextTokenizer.train(SEED_CORPUS, config.vlm.text.vocab_size)
        return cls.build(config, tok, Normalizer.identity(EMBODIMENTS), seed=seed, info=PolicyInfo(version))

    # ----- inputs (the stages of `act_batch`, for profiling) ------------------------------------

    def _states(self, embodiments: Sequence[str], states: Sequence[NDArray]) -> tuple[Tensor, Tensor]:
        return inputs.state_tensors(self, embodiments, states)

    def _views(self, requests: Sequence[PolicyRequest]) -> Observation:
        return inputs.request_observation(self, requests)

    def _wm_features(self, obs: Observation) -> tuple[Tensor | None, Tensor | None]:
        return inputs.wm_features(self.model, obs)

    # ----- inference ----------------------------------------------------------------------------

    def act_batch(
        self,
        requests: Sequence[PolicyRequest],
        *,
        generator: torch.Generator | None = None,
        steps: int | None = None,
        noise_scale: float = 1.0,
    ) -> list[ActResult]:
        """One chunk per request; see `inference.act_batch`."""
        return inference.act_batch(self, requests, generator=generator, steps=steps, noise_scale=noise_scale)

    def act(
        self,
        views: Mapping[str, NDArray | None],
        instruction: str,
        state: NDArray,
        embodiment: str,
        *,
        generator: torch.Generator | None = None,
        steps: int | None = None,
        noise_scale: float = 1.0,
    ) -> ActResult:
        request = PolicyRequest(views, instruction, state, embodiment)
        return self.act_batch([request], generator=generator, steps=steps, noise_scale=noise_scale)[0]

    def embedding(
        self, views: Mapping[str, NDArray | None], instruction: str, state: NDArray, embodiment: str
    ) -> NDArray[np.float32]:
        """(d,) visual/semantic embedding for the edge's residual policy; see `inference.embedding`."""
        return inference.embedding(self, views, instruction, state, embodiment)

    def answer(self, composite: NDArray[np.uint8], present: NDArray[np.bool_], question: str) -> str:
        """Greedy VQA answer (for evaluating the VQA head)."""
        return inference.answer(self, composite, present, question)

    # ----- training -----------------------------------------------------------------------------

    def trainable_parameters(self) -> list[nn.Parameter]:
        return self.model.trainable_parameters()

    def prepare(self, samples: Sequence[TrainSample]) -> PolicyBatch:
        """Raw samples -> normalised tensors (do it once per dataset and index the batch per step)."""
        return inputs.prepare(self, samples)

    def precompute_wm_features(self, batch: PolicyBatch, chunk: int = 256) -> PolicyBatch:
        """The frozen D_t of every sample, computed once (stages 2-3 then never run the LAC-WM)."""
        return inputs.precompute_wm_features(self.model, batch, chunk)

    def loss(self, batch: PolicyBatch, generator: torch.Generator | None = None) -> tuple[Tensor, dict[str, float]]:
        """Stage-2/3 objective, each term on the samples that have its supervision; see `losses.policy_loss`."""
        return policy_loss(self.model, self.config, batch, generator)

    # ----- checkpoints --------------------------------------------------------------------------

    def save(self, directory: Path) -> Path:
        parts = PolicyCheckpoint(
            self.config, self.model, self.text_tokenizer, self.normalizer, self.fast_tokenizer, self.info
        )
        return save_policy(directory, parts)

    @classmethod
    def load(cls, directory: Path) -> VLWAPolicy:
        """The policy saved in `directory` (by `save`)."""
        return cls._from_checkpoint(load_policy(directory))

    @staticmethod
    def networks_for(files: Mapping[str, bytes]) -> PolicyModel:
        """Untrained networks of the architecture of a checkpoint in memory, for `from_files(networks=...)`."""
        return policy_networks(files)

    @classmethod
    def from_files(cls, files: Mapping[str, bytes], *, networks: PolicyModel | None = None) -> VLWAPolicy:
        """The policy of a checkpoint held in memory, {file name: bytes} (what `shared.weights.artifacts.read_bundle`
        gives for a bundled checkpoint directory). `networks` (from `networks_for`) lets a caller build the
        networks, the costly part, at a moment of its choosing (the inference service: between two batches)."""
        return cls._from_checkpoint(policy_from_files(files, networks=networks))

    @classmethod
    def _from_checkpoint(cls, c: PolicyCheckpoint) -> VLWAPolicy:
        return cls(c.config, c.model, c.text_tokenizer, c.normalizer, fast_tokenizer=c.fast_tokenizer, info=c.info)

"""`VLWAPolicy`: the VLWA model behind one API for inference, the edge, evaluation and the trainers.

Everything between raw inputs and the network happens here and only here: the composite and view
mask, tokenisation, the action representation (`ActionSpace`), and the per-embodiment quantile
normalisation (in on states and targets, out on predicted chunks). Trainers hand over raw
`TrainSample`s (`prepare`) and call `loss`; the inference service and the edge call `act_batch` /
`act` / `embedding`.

The LAC-WM inside is frozen (stage 1 trains it, stages 2-3 never update it); `trainable_parameters`
returns the VLM and the action expert. `PolicyConfig.wm = None` is the "no world model" ablation
and `PolicyConfig.action_space = "padded"` the "no explicit alignment" one.

Checkpoints: a directory with weights.safetensors, manifest.json (config, normalisation, version,
parent version, data summary) and the tokenizers as JSON (`save` / `load`).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, cast

import numpy as np
import torch
from numpy.typing import NDArray
from torch import Tensor, nn

from shared.core.canonical import CANONICAL_DIM
from shared.core.embodiments import EMBODIMENTS, get_embodiment
from shared.vlwa.action_space import ActionSpace
from shared.vlwa.checkpoint import (
    MANIFEST,
    WEIGHTS,
    load_weights,
    parse_manifest,
    read_manifest,
    save_checkpoint,
    weights_from_bytes,
)
from shared.vlwa.config import PolicyConfig, from_dict, to_dict
from shared.vlwa.expert import ActionExpert
from shared.vlwa.fast import FASTTokenizer
from shared.vlwa.normalization import Normalizer
from shared.vlwa.object_head import OFFSET_SCALE, ObjectHead
from shared.vlwa.observation import Observation, observation_arrays, stack_observations
from shared.vlwa.policy_io import ActRequest, ActResult, PolicyBatch, TrainSample
from shared.vlwa.text import PAD_ID, SEED_CORPUS, TextTokenizer
from shared.vlwa.vlm import VLM
from shared.vlwa.wm import LACWM

TEXT_TOKENIZER_FILE = "text_tokenizer.json"
FAST_TOKENIZER_FILE = "fast_tokenizer.json"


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

    def train(self, mode: bool = True) -> PolicyModel:
        super().train(mode)
        if self.wm is not None:
            self.wm.eval()  # frozen in stages 2-3
        return self


@dataclass(frozen=True)
class PolicyInfo:
    version: str = "unversioned"
    parent_version: str | None = None
    data_summary: Mapping[str, Any] = field(default_factory=dict)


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
        limits = [("vlm.text", config.vlm.text.vocab_size), ("vlm.vqa", config.vlm.vqa.vocab_size)]
        if config.wm is not None:
            limits.append(("wm.text", config.wm.text.vocab_size))
        for name, size in limits:
            if text_tokenizer.vocab_size > size:
                raise ValueError(f"policy: text tokenizer has {text_tokenizer.vocab_size} tokens > {name} {size}")
        if fast_tokenizer is not None and fast_tokenizer.vocab_size > config.vlm.fast.vocab_size:
            raise ValueError(
                f"policy: FAST tokenizer has {fast_tokenizer.vocab_size} tokens "
                f"> vlm.fast.vocab_size {config.vlm.fast.vocab_size}"
            )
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
        torch.manual_seed(seed)
        model = PolicyModel(config)
        if wm is not None:
            if model.wm is None:
                raise ValueError("policy: a world model was given but config.wm is None")
            if wm.config != config.wm:
                raise ValueError("policy: the world model's config differs from config.wm")
            model.wm.load_state_dict(wm.state_dict())
        return cls(config, model, text_tokenizer, normalizer, fast_tokenizer=fast_tokenizer, info=info)

    @classmethod
    def random_init(cls, config: PolicyConfig | None = None, seed: int = 0, version: str = "random-init") -> VLWAPolicy:
        """An untrained policy of the full architecture (what inference serves until weights exist)."""
        config = config or PolicyConfig()
        tok = TextTokenizer.train(SEED_CORPUS, config.vlm.text.vocab_size)
        return cls.build(config, tok, Normalizer.identity(EMBODIMENTS), seed=seed, info=PolicyInfo(version))

    # ----- inputs (the one place that normalises) ----------------------------------------------

    def _states(self, embodiments: Sequence[str], states: Sequence[NDArray]) -> tuple[Tensor, Tensor]:
        vecs, masks = [], []
        for name, s in zip(embodiments, states, strict=True):
            vec, mask = self.action_space.state(get_embodiment(name), s)
            vecs.append(self.normalizer.normalize_state(name, vec, mask))
            masks.append(mask)
        return torch.from_numpy(np.stack(vecs)), torch.from_numpy(np.stack(masks))

    def _observation(
        self, composites: Sequence[NDArray], present: Sequence[NDArray], texts: Sequence[str]
    ) -> Observation:
        images, pres = stack_observations(composites, present, self.config.vlm.vision.image_size)
        ids, valid = self.text_tokenizer.batch(texts, self.config.vlm.text.max_len)
        return Observation(images, pres, ids, valid)

    def _views(self, requests: Sequence[ActRequest]) -> Observation:
        obs = [observation_arrays(r.views, self.config.vlm.vision.image_size) for r in requests]
        # Trimmed text: padding costs work but changes nothing (training batches keep the fixed length).
        texts = [r.instruction for r in requests]
        return self._observation([o[0] for o in obs], [o[1] for o in obs], texts).trim_text()

    def _wm_features(self, obs: Observation) -> tuple[Tensor | None, Tensor | None]:
        """D_t from the frozen LAC-WM, or (None, None) without a world model."""
        wm = self.model.wm
        if wm is None:
            return None, None
        with torch.no_grad():
            return wm.features(obs.truncate_text(wm.config.text.max_len))

    @staticmethod
    def _pool(U: Tensor, valid: Tensor) -> Tensor:
        w = valid.to(U.dtype)[..., None]
        return (U * w).sum(1) / w.sum(1).clamp_min(1.0)

    # ----- inference ----------------------------------------------------------------------------

    @torch.inference_mode()
    def act_batch(
        self,
        requests: Sequence[ActRequest],
        *,
        generator: torch.Generator | None = None,
        steps: int | None = None,
        noise_scale: float = 1.0,
    ) -> list[ActResult]:
        """One chunk per request (embodiments may differ). Noise is drawn per request, in order, from
        `generator`, so act_batch([a, b]) matches act(a) then act(b) with the same generator.

        `noise_scale` multiplies the starting noise: 1 samples the learned distribution, below 1 narrows
        it toward the flow's image of the prior's mean (0: one deterministic chunk per input)."""
        if not 0.0 <= noise_scale <= 1.0:
            raise ValueError(f"noise_scale must lie in [0, 1], got {noise_scale}")
        if not requests:
            return []
        obs = self._views(requests)
        state, state_mask = self._states([r.embodiment for r in requests], [r.state for r in requests])
        U, U_valid = self.model.vlm(obs)
        D, D_valid = self._wm_features(obs)
        ctx = self.model.expert.context(
            U, U_valid, state=state, state_mask=state_mask, D=D, D_valid=D_valid,
            offset=self.model.object_token(U, U_valid),
        )  # fmt: skip
        H = self.config.expert.horizon
        noise = torch.stack([torch.randn(H, CANONICAL_DIM, generator=generator) for _ in requests]) * noise_scale
        chunks = self.model.expert.sample(ctx, noise, steps).numpy()
        embeddings = self._pool(U, U_valid).numpy()
        results: list[ActResult | None] = [None] * len(requests)
        # Native conversion per embodiment, all its chunks at once (one batched pose conversion).
        for name in dict.fromkeys(r.embodiment for r in requests):
            idx = [i for i, r in enumerate(requests) if r.embodiment == name]
            emb = get_embodiment(name)
            mask = self.action_space.mask(emb)
            canonical = self.normalizer.denormalize_action(name, chunks[idx]) * mask
            native = self.action_space.native_batch(emb, canonical, np.stack([requests[i].state for i in idx]))
            for j, i in enumerate(idx):
                results[i] = ActResult(native[j], canonical[j], mask, embeddings[i].copy(), self.info.version)
        return cast(list[ActResult], results)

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
        request = ActRequest(views, instruction, state, embodiment)
        return self.act_batch([request], generator=generator, steps=steps, noise_scale=noise_scale)[0]

    @torch.inference_mode()
    def embedding(
        self, views: Mapping[str, NDArray | None], instruction: str, state: NDArray, embodiment: str
    ) -> NDArray[np.float32]:
        """(d,) visual/semantic embedding for the edge's residual policy: the mean of the valid U_t tokens.

        It depends on the views and the instruction; `state` and `embodiment` are checked (so a bad
        request fails here as it would in `act`) but the residual policy takes the state separately.
        """
        self.action_space.state(get_embodiment(embodiment), state)
        U, U_valid = self.model.vlm(self._views([ActRequest(views, instruction, state, embodiment)]))
        return self._pool(U, U_valid)[0].numpy()

    # ----- training -----------------------------------------------------------------------------

    def trainable_parameters(self) -> list[nn.Parameter]:
        head = self.model.object_head
        return [*self.model.vlm.parameters(), *self.model.expert.parameters(), *(head.parameters() if head else ())]

    def prepare(self, samples: Sequence[TrainSample]) -> PolicyBatch:
        """Raw samples -> normalised tensors (do it once per dataset and index the batch per step)."""
        H = self.config.expert.horizon
        obs = self._observation([s.composite for s in samples], [s.present for s in samples], [s.text for s in samples])
        state, state_mask = self._states([s.embodiment for s in samples], [s.state for s in samples])
        B = len(samples)
        action = np.zeros((B, H, CANONICAL_DIM), np.float32)
        action_mask = np.zeros_like(action)
        has_action = np.zeros(B, bool)
        has_fast = np.zeros(B, bool)
        fast_len = self.config.vlm.fast.max_len
        fast_ids = np.full((B, fast_len), PAD_ID, np.int64)
        for i, s in enumerate(samples):
            if s.action is None:
                continue
            if (
                s.action_mask is None
                or np.shape(s.action) != (H, CANONICAL_DIM)
                or np.shape(s.action_mask) != (H, CANONICAL_DIM)
            ):
                raise ValueError(f"sample {i}: action and action_mask must both be ({H}, {CANONICAL_DIM})")
            action[i] = self.normalizer.normalize_action(s.embodiment, np.nan_to_num(s.action), s.action_mask)
            action_mask[i] = s.action_mask
            has_action[i] = True
            static = self.action_space.mask(get_embodiment(s.embodiment)).astype(bool)
            # FAST supervises whole chunks only: a chunk with unmeasured steps would teach zeros.
            if self.fast_tokenizer is not None and (action_mask[i][:, static] == 1).all():
                seq = self.fast_tokenizer.encode(action[i][:, static])[:fast_len]
                fast_ids[i, : len(seq)] = seq
                has_fast[i] = True
        ans_len = self.config.vlm.vqa.max_len
        has_vqa = np.array([s.answer is not None for s in samples])
        answer_ids, answer_valid = self.text_tokenizer.answer_batch([s.answer or "" for s in samples], ans_len)
        fast_t = torch.from_numpy(fast_ids)
        has_object = np.array([s.object_offset is not None for s in samples], bool)
        offsets = np.zeros((B, 3), np.float32)
        for i, s in enumerate(samples):
            if s.object_offset is not None:
                if np.shape(s.object_offset) != (3,):
                    raise ValueError(f"sample {i}: object_offset must be (3,), got {np.shape(s.object_offset)}")
                offsets[i] = s.object_offset
        return PolicyBatch(
            obs=obs,
            state=state,
            state_mask=state_mask,
            action=torch.from_numpy(action),
            action_mask=torch.from_numpy(action_mask),
            has_action=torch.from_numpy(has_action),
            fast_ids=fast_t,
            fast_valid=fast_t != PAD_ID,
            has_fast=torch.from_numpy(has_fast),
            answer_ids=answer_ids,
            answer_valid=answer_valid & torch.from_numpy(has_vqa)[:, None],
            has_vqa=torch.from_numpy(has_vqa),
            object_offset=torch.from_numpy(offsets),
            has_object=torch.from_numpy(has_object),
        )

    @torch.no_grad()
    def precompute_wm_features(self, batch: PolicyBatch, chunk: int = 256) -> PolicyBatch:
        """The frozen D_t of every sample, computed once (stages 2-3 then never run the LAC-WM)."""
        wm = self.model.wm
        if wm is None:
            return batch
        feats, valids = [], []
        for start in range(0, len(batch), chunk):
            f, v = self._wm_features(batch.obs[start : start + chunk])
            feats.append(f)
            valids.append(v)
        return dataclasses.replace(batch, wm_features=torch.cat(feats), wm_valid=torch.cat(valids))

    def loss(self, batch: PolicyBatch, generator: torch.Generator | None = None) -> tuple[Tensor, dict[str, float]]:
        """Stage-2/3 objective: l_FM L_FM + l_FAST L_FAST + l_VQA L_VQA (+ l_object L_object with the
        object-offset head), each on the samples that have its supervision."""
        cfg = self.config
        vlm = self.model.vlm
        total = torch.zeros(())
        terms: dict[str, float] = {}
        U, U_valid = vlm(batch.obs)
        if bool(batch.has_action.any()):
            rows = batch.has_action.nonzero()[:, 0]
            sub = batch[rows]
            if sub.wm_features is not None:
                D, D_valid = sub.wm_features, sub.wm_valid
            else:
                D, D_valid = self._wm_features(sub.obs)
            drop = cfg.expert.wm_drop
            if D_valid is not None and drop > 0 and self.model.training:
                D_valid = D_valid & (torch.rand(len(rows), generator=generator) >= drop)[:, None]
            ctx = self.model.expert.context(
                U[rows], U_valid[rows], state=sub.state, state_mask=sub.state_mask, D=D, D_valid=D_valid,
                offset=self.model.object_token(U[rows], U_valid[rows]),
            )  # fmt: skip
            fm = self.model.expert.loss(ctx, sub.action, sub.action_mask, generator)
            total = total + cfg.lambda_fm * fm
            terms["fm"] = fm.item()
        if bool(batch.has_fast.any()):
            rows = batch.has_fast.nonzero()[:, 0]
            memory, memory_valid = vlm.fast_memory(U[rows], U_valid[rows], batch.state[rows], batch.state_mask[rows])
            fast = vlm.fast.loss(memory, memory_valid, batch.fast_ids[rows], batch.fast_valid[rows])
            total = total + cfg.lambda_fast * fast
            terms["fast"] = fast.item()
        if bool(batch.has_vqa.any()):
            rows = batch.has_vqa.nonzero()[:, 0]
            vqa = vlm.vqa.loss(U[rows], U_valid[rows], batch.answer_ids[rows], batch.answer_valid[rows])
            total = total + cfg.lambda_vqa * vqa
            terms["vqa"] = vqa.item()
        head = self.model.object_head
        if head is not None and bool(batch.has_object.any()):
            rows = batch.has_object.nonzero()[:, 0]
            obj = head.loss(U[rows], U_valid[rows], batch.object_offset[rows])
            total = total + cfg.lambda_object * obj
            terms["object"] = obj.item()
        terms["total"] = total.item()
        return total, terms

    @torch.inference_mode()
    def answer(self, composite: NDArray[np.uint8], present: NDArray[np.bool_], question: str) -> str:
        """Greedy VQA answer (for evaluating the VQA head)."""
        U, U_valid = self.model.vlm(self._observation([composite], [present], [question]))
        return self.text_tokenizer.decode(self.model.vlm.vqa.generate(U, U_valid)[0].tolist())

    # ----- checkpoints --------------------------------------------------------------------------

    def save(self, directory: Path) -> Path:
        directory = Path(directory)
        directory.mkdir(parents=True, exist_ok=True)
        self.text_tokenizer.save(directory / TEXT_TOKENIZER_FILE)
        if self.fast_tokenizer is not None:
            self.fast_tokenizer.save(directory / FAST_TOKENIZER_FILE)
        manifest = {
            "config": to_dict(self.config),
            "normalizer": self.normalizer.to_dict(),
            "version": self.info.version,
            "parent_version": self.info.parent_version,
            "data_summary": dict(self.info.data_summary),
            "text_tokenizer": TEXT_TOKENIZER_FILE,
            "fast_tokenizer": FAST_TOKENIZER_FILE if self.fast_tokenizer is not None else None,
        }
        return save_checkpoint(directory, "policy", self.model, manifest)

    @classmethod
    def load(cls, directory: Path) -> VLWAPolicy:
        """The policy saved in `directory` (by `save`)."""
        directory = Path(directory)
        manifest = read_manifest(directory, "policy")
        fast = manifest["fast_tokenizer"]
        return cls._assemble(
            manifest,
            load_weights(directory, manifest),
            (directory / manifest["text_tokenizer"]).read_text(),
            None if fast is None else (directory / fast).read_text(),
        )

    @staticmethod
    def networks_for(files: Mapping[str, bytes]) -> PolicyModel:
        """Untrained networks of the architecture of a checkpoint in memory, for `from_files(networks=...)`."""
        manifest = parse_manifest(_checkpoint_file(files, MANIFEST), "policy", "checkpoint in memory")
        return PolicyModel(from_dict(PolicyConfig, manifest["config"]))

    @classmethod
    def from_files(cls, files: Mapping[str, bytes], *, networks: PolicyModel | None = None) -> VLWAPolicy:
        """The policy of a checkpoint held in memory, {file name: bytes} (what `shared.weights.artifacts.read_bundle`
        gives for a bundled checkpoint directory). `networks` (from `networks_for`) lets a caller build the
        networks, the costly part, at a moment of its choosing (the inference service: between two batches)."""
        where = "checkpoint in memory"
        manifest = parse_manifest(_checkpoint_file(files, MANIFEST), "policy", where)
        fast = manifest["fast_tokenizer"]
        return cls._assemble(
            manifest,
            weights_from_bytes(_checkpoint_file(files, WEIGHTS), manifest, where),
            _checkpoint_file(files, manifest["text_tokenizer"]).decode(),
            None if fast is None else _checkpoint_file(files, fast).decode(),
            networks,
        )

    @classmethod
    def _assemble(
        cls,
        manifest: dict[str, Any],
        weights: dict[str, Tensor],
        text_json: str,
        fast_json: str | None,
        networks: PolicyModel | None = None,
    ) -> VLWAPolicy:
        config = from_dict(PolicyConfig, manifest["config"])
        model = PolicyModel(config) if networks is None else networks
        model.load_state_dict(weights)  # strict: networks of another architecture fail here
        fast = None if fast_json is None else FASTTokenizer.from_json(config.fast, fast_json)
        info = PolicyInfo(manifest["version"], manifest["parent_version"], manifest["data_summary"])
        normalizer = Normalizer.from_dict(manifest["normalizer"])
        return cls(config, model, TextTokenizer.from_json(text_json), normalizer, fast_tokenizer=fast, info=info)


def _checkpoint_file(files: Mapping[str, bytes], name: str) -> bytes:
    if name not in files:
        raise ValueError(f"checkpoint in memory: no {name} (has {sorted(files)})")
    return files[name]

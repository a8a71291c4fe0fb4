"""Configs of every VLWA component: frozen dataclasses, one per component, JSON round-trippable.

Defaults are sized for the 2-core CPU this project trains on (width 128, 2-3 layers, 16 tokens per
64x64 view). `to_dict` / `from_dict` give the JSON form stored in checkpoint manifests; `from_dict`
rejects unknown or missing fields by name so an old manifest fails loudly instead of loading a
silently different model. The one exception: a field marked `ADDITIVE` (one whose default is what every
model saved before it did) may be missing, and takes its default.
"""

from __future__ import annotations

import dataclasses
import types
import typing
from dataclasses import dataclass, field
from typing import Any, Literal, TypeVar

ActionSpaceName = Literal["canonical", "padded"]

ADDITIVE = {"additive": True}
"""Field metadata: checkpoints saved before this field existed load with its default (`from_dict`)."""


TAU_SCHEDULES = ("uniform", "noise_heavy")
"""How flow times are drawn in training (`shared.vlwa.flow.sample_tau`)."""


def _check_tau_schedule(where: str, value: str) -> None:
    if value not in TAU_SCHEDULES:
        raise ValueError(f"{where}: tau_schedule must be one of {TAU_SCHEDULES}, got {value!r}")


@dataclass(frozen=True)
class VisionConfig:
    """Per-view conv stem -> a grid x grid token map per view (views never mix inside the stem)."""

    image_size: int = 64
    channels: tuple[int, ...] = (32, 64, 128)
    """Widths of the stride-2 3x3 convolutions; 64 px -> 8 px with three of them."""
    grid: int = 4
    """Tokens per side per view (average pooling of the last conv map)."""
    dim: int = 128
    keypoints: int = 0
    """Spatial-softmax keypoints per view (0: none). With K > 0 each view gets one more token, a
    projection of the expected image coordinates of K learned feature maps: where an object is, to a
    fraction of a pixel of the last conv map, which average pooling into a grid x grid map blurs to a
    cell (robomimic and Diffusion Policy use the same read-out for manipulation)."""

    @property
    def tokens_per_view(self) -> int:
        return self.grid * self.grid + (1 if self.keypoints else 0)

    def __post_init__(self) -> None:
        if self.keypoints < 0:
            raise ValueError(f"vision: keypoints must be >= 0, got {self.keypoints}")
        final = self.image_size // 2 ** len(self.channels)
        if final < self.grid or final % self.grid:
            raise ValueError(
                f"vision: {self.image_size}px with {len(self.channels)} stride-2 convs "
                f"gives {final}px, not a multiple of grid {self.grid}"
            )


@dataclass(frozen=True)
class TextConfig:
    vocab_size: int = 512
    max_len: int = 20
    """Instruction/question tokens kept (longer inputs are truncated, see `TextTokenizer`)."""
    dim: int = 128
    layers: int = 1
    heads: int = 4


@dataclass(frozen=True)
class DecoderConfig:
    """A small causal decoder that cross-attends to the VLM's tokens (VQA answers, FAST actions)."""

    vocab_size: int = 512
    max_len: int = 64
    dim: int = 128
    layers: int = 1
    heads: int = 4


@dataclass(frozen=True)
class VLMConfig:
    vision: VisionConfig = field(default_factory=VisionConfig)
    text: TextConfig = field(default_factory=TextConfig)
    dim: int = 128
    layers: int = 2
    heads: int = 4
    mlp_ratio: int = 4
    vqa: DecoderConfig = field(default_factory=lambda: DecoderConfig(max_len=8, layers=1))
    fast: DecoderConfig = field(default_factory=lambda: DecoderConfig(max_len=64, layers=2))

    @property
    def num_tokens(self) -> int:
        """L_V: visual tokens of the three views plus the text positions."""
        return 3 * self.vision.tokens_per_view + self.text.max_len


@dataclass(frozen=True)
class FrameAEConfig:
    """Per-view autoencoder: 64x64x3 -> latent_grid^2 x latent_channels (the LAC-WM's future targets)."""

    image_size: int = 64
    channels: tuple[int, ...] = (16, 32, 64, 64)
    """Encoder widths of the stride-2 convolutions; the decoder mirrors them (narrow at full resolution,
    where a conv costs the most)."""
    latent_channels: int = 8
    l1_weight: float = 1.0
    ssim_weight: float = 0.5

    @property
    def latent_grid(self) -> int:
        return self.image_size // 2 ** len(self.channels)


@dataclass(frozen=True)
class LAMConfig:
    """Latent action model over composite (S, 3S) observation pairs. Loss weights documented in `lam.py`."""

    image_size: int = 64
    resolution: int = 32
    """Per-view side the LAM works at: composites are average-pooled from image_size first. Half
    resolution costs a quarter of the work and still shows the gripper and the objects moving."""
    enc_channels: tuple[int, ...] = (16, 32, 64, 64)
    dec_channels: tuple[int, ...] = (16, 32, 64)
    z_dim: int = 16
    z_map_channels: int = 8
    decoder: str = "warp"
    """"warp": the decoder moves o_t's pixels by a predicted flow plus a colour residual; "residual":
    it only adds a change to o_t (see `shared.vlwa.lam`)."""
    max_flow_px: float = 4.0
    """Largest flow the warping decoder predicts, in pixels at `resolution`."""
    beta: float = 1e-4
    free_bits: float = 1.0
    """Nats per latent dimension the KL term does not charge for (batch-mean KL per dimension, clamped
    from below): without it the posterior collapsed to the prior on the mixed arm7 + biarm + human corpus
    before the decoder had learnt to use z (KL 27 -> 0.08 nats, inferred = zeroed = shuffled error)."""
    l1_weight: float = 1.0
    ssim_weight: float = 0.5
    motion_weight: float = 6.0
    depth_weight: float = 0.5
    motion_threshold: float = 0.04
    """A pixel counts as moving when any channel changes by more than this (images in [0, 1])."""
    depth_scale: float = 2.0
    """Depth in metres is divided by this (and clipped to [0, 1]) before the L1 depth term."""

    def __post_init__(self) -> None:
        if self.image_size % self.resolution or self.resolution % 2 ** len(self.enc_channels):
            raise ValueError(
                f"lam: resolution {self.resolution} must divide image_size {self.image_size} "
                f"and be divisible by 2^{len(self.enc_channels)}"
            )
        if len(self.dec_channels) != 3 or self.resolution % 8:
            raise ValueError("lam: the decoder has three stride-2 levels (resolution divisible by 8)")
        if self.free_bits < 0:
            raise ValueError(f"lam: free_bits must be >= 0, got {self.free_bits}")
        if self.decoder not in ("warp", "residual"):
            raise ValueError(f"lam: decoder must be 'warp' or 'residual', got {self.decoder!r}")
        if self.max_flow_px <= 0:
            raise ValueError(f"lam: max_flow_px must be positive, got {self.max_flow_px}")


@dataclass(frozen=True)
class WMConfig:
    """LAC-WM: block-causal transformer over [text | frame 0 | future 1..K] tokens."""

    vision: VisionConfig = field(default_factory=VisionConfig)
    text: TextConfig = field(default_factory=TextConfig)
    dim: int = 128
    layers: int = 3
    heads: int = 4
    mlp_ratio: int = 4
    horizon: int = 4
    """H_v = K: future frames predicted (the latent-action chunk has the same length)."""
    latent_grid: int = 4
    latent_channels: int = 8
    """Frame-AE latent of one view: latent_grid^2 x latent_channels (must match the frame AE)."""
    future_patch: int = 2
    """Future tokens cover future_patch^2 latent cells of one view (fewer tokens, same information)."""
    z_dim: int = 16
    latent_conditioning: bool = True
    """False gives the paper's "standard WM" ablation: same network, never conditioned on latent actions."""
    p_drop: float = 0.3
    lambda_temporal: float = 1.0
    tau_schedule: str = "noise_heavy"
    """Training flow times: "uniform" or "noise_heavy" (see `shared.vlwa.flow.sample_tau`)."""
    predict_change: bool = True
    """Flow-match the future latents' change from the current frame's latent (given to `loss` and
    `predict*` as `current`) rather than the latents themselves: most of a future frame is the current
    one, and an untrained network then starts at "nothing moves" instead of far below it (measured:
    after 300 steps the absolute target left the model 17x worse than "nothing moves")."""

    @property
    def future_tokens_per_frame(self) -> int:
        return 3 * (self.latent_grid // self.future_patch) ** 2

    @property
    def future_token_dim(self) -> int:
        return self.future_patch**2 * self.latent_channels

    @property
    def num_feature_tokens(self) -> int:
        """L_W: the first-frame tokens that make up D_t."""
        return 3 * self.vision.tokens_per_view

    def __post_init__(self) -> None:
        if self.latent_grid % self.future_patch:
            raise ValueError(f"wm: latent_grid {self.latent_grid} not divisible by future_patch {self.future_patch}")
        if not 0.0 <= self.p_drop <= 1.0:
            raise ValueError(f"wm: p_drop must be in [0, 1], got {self.p_drop}")
        _check_tau_schedule("wm", self.tau_schedule)


@dataclass(frozen=True)
class ExpertConfig:
    dim: int = 128
    layers: int = 3
    heads: int = 4
    mlp_ratio: int = 2
    """Narrower than the VLM's: the expert runs flow_steps times per chunk, and its MLP is most of that."""
    horizon: int = 16
    """H: actions per chunk."""
    action_dim: int = 130
    flow_steps: int = 10
    tau_schedule: str = "noise_heavy"
    """Training flow times: "uniform" or "noise_heavy" (see `shared.vlwa.flow.sample_tau`). Measured on
    stage 3 alone (100 arm7 demonstrations of cube_in_bin and block_on_mat, 1500 steps, no world
    model): "uniform" scored 0 on both (20 seen trials each), its predicted ee path on a training sample
    8 cm off at the chunk's first step and 22 cm at its fourth; "noise_heavy" scored 17.5 and 47.5, and
    was 2 cm and 0.3 cm off there."""
    object_token: bool = False
    """One more context token: the object-offset head's prediction (detached), so the expert reads the
    localisation the head is trained for instead of recovering it from U_t. Needs lambda_object > 0.
    Measured on stage 3 alone: seen PnP-Easy 51.25 / 17.5 for training seeds 1 / 2 against 13.75 / 37.5
    without it: no consistent effect beside the seed's."""
    wm_drop: float = 0.0
    """Modality dropout: the probability that a training chunk's D_t is hidden from the expert (all its
    tokens masked), so the expert also learns to act from U_t alone and cannot lean on the frozen
    world model's features for what the VLM's tokens show. Never applied outside training."""
    wm_norm: bool = False
    """LayerNorm over D_t before its projection. The LAC-WM's features are its residual stream after
    the second-to-last block, with no final norm, so their scale is the world model's, not U_t's (which
    the VLM normalises). Measured on the medium recipe: D_t's RMS 1.87 against U_t's 1.00, and alone it
    changed little (seen PnP-Easy 67.5 against 66.25)."""
    train_prefix_delay: int = field(default=0, metadata=ADDITIVE)
    """Training-time real-time chunking (Black et al. 2025, "Training-Time Action Conditioning"): with
    probability `train_prefix_prob` a training chunk's first d ~ U{1..train_prefix_delay} steps are given
    clean (flow time 1) and left out of the loss, so the expert learns to continue a committed prefix. A
    request's real-time-chunking prefix is then imposed the same way (its `delay` steps held, no guidance,
    no gradients) instead of inpainted. 0: off (requests with a prefix are inpainted with guidance)."""
    train_prefix_prob: float = field(default=0.5, metadata=ADDITIVE)

    def __post_init__(self) -> None:
        _check_tau_schedule("expert", self.tau_schedule)
        if not 0.0 <= self.wm_drop < 1.0:
            raise ValueError(f"expert: wm_drop must be in [0, 1), got {self.wm_drop}")
        if not 0 <= self.train_prefix_delay < self.horizon:
            raise ValueError(f"expert: train_prefix_delay must be in [0, horizon), got {self.train_prefix_delay}")
        if not 0.0 < self.train_prefix_prob <= 1.0:
            raise ValueError(f"expert: train_prefix_prob must be in (0, 1], got {self.train_prefix_prob}")


@dataclass(frozen=True)
class FASTConfig:
    """FAST action tokenizer: per-dimension DCT over the chunk, scaled rounding, BPE (see `fast.py`)."""

    horizon: int = 16
    scale: float = 10.0
    clip: float = 1.5
    """Normalised actions are clipped to [-clip, clip] before the DCT (quantile normalisation maps the
    1st-99th percentile to [-1, 1], so a few values lie outside)."""
    vocab_size: int = 512


@dataclass(frozen=True)
class PolicyConfig:
    vlm: VLMConfig = field(default_factory=VLMConfig)
    wm: WMConfig | None = field(default_factory=WMConfig)
    """None gives the "no world model" ablation (C_t = U_t)."""
    expert: ExpertConfig = field(default_factory=ExpertConfig)
    fast: FASTConfig = field(default_factory=FASTConfig)
    action_space: ActionSpaceName = "canonical"
    """"padded" is the "no explicit alignment" ablation (`Embodiment.to_padded`, absolute ee poses)."""
    lambda_fm: float = 1.0
    lambda_fast: float = 0.1
    lambda_vqa: float = 0.1
    lambda_object: float = 0.0
    """Weight of the object-offset regression (`shared.vlwa.object_head`); 0: the policy has no such head."""

    def __post_init__(self) -> None:
        if self.lambda_object < 0:
            raise ValueError(f"policy: lambda_object must be >= 0, got {self.lambda_object}")
        if self.expert.object_token and self.lambda_object == 0:
            raise ValueError("policy: expert.object_token reads the object-offset head, which needs lambda_object > 0")
        if self.fast.horizon != self.expert.horizon:
            raise ValueError(f"policy: fast.horizon {self.fast.horizon} != expert.horizon {self.expert.horizon}")
        if self.vlm.fast.vocab_size < self.fast.vocab_size:
            raise ValueError("policy: vlm.fast.vocab_size must hold the FAST tokenizer's vocabulary")
        if self.wm is not None and self.wm.vision.image_size != self.vlm.vision.image_size:
            raise ValueError("policy: the VLM and the world model must see the same image size")


C = TypeVar("C")


def to_dict(config: Any) -> dict[str, Any]:
    """A config dataclass -> plain JSON-able dict (tuples become lists)."""
    return dataclasses.asdict(config)


def differences(a: Any, b: Any, prefix: str = "") -> list[tuple[str, Any, Any]]:
    """Every leaf where two configs (dataclasses or their `to_dict`) differ: (dotted path, a's value, b's)."""
    a = to_dict(a) if dataclasses.is_dataclass(a) else a
    b = to_dict(b) if dataclasses.is_dataclass(b) else b
    if isinstance(a, dict) and isinstance(b, dict):
        return [d for key in sorted(set(a) | set(b)) for d in differences(a.get(key), b.get(key), f"{prefix}{key}.")]
    return [] if a == b else [(prefix.rstrip("."), a, b)]


def from_dict(cls: type[C], data: dict[str, Any]) -> C:
    """Inverse of `to_dict`; unknown or missing fields raise ValueError naming them, except that an `ADDITIVE`
    field may be missing (a checkpoint saved before it existed) and then takes its default."""
    if not isinstance(data, dict):
        raise ValueError(f"{cls.__name__}: expected an object, got {type(data).__name__}")
    hints = typing.get_type_hints(cls)
    fields = dataclasses.fields(cls)  # type: ignore[arg-type]
    names = {f.name for f in fields}
    additive = {f.name for f in fields if f.metadata.get("additive")}
    unknown, missing = set(data) - names, names - set(data) - additive
    if unknown or missing:
        raise ValueError(f"{cls.__name__}: unknown fields {sorted(unknown)}, missing fields {sorted(missing)}")
    kwargs = {name: _convert(hints[name], data[name], f"{cls.__name__}.{name}") for name in names & set(data)}
    return cls(**kwargs)


def _convert(hint: Any, value: Any, where: str) -> Any:
    origin = typing.get_origin(hint)
    if origin in (typing.Union, types.UnionType):
        args = [a for a in typing.get_args(hint) if a is not type(None)]
        if value is None:
            return None
        return _convert(args[0], value, where)
    if dataclasses.is_dataclass(hint):
        return from_dict(hint, value)  # type: ignore[arg-type]
    if origin is tuple:
        if not isinstance(value, list | tuple):
            raise ValueError(f"{where}: expected a list, got {value!r}")
        (item,) = {a for a in typing.get_args(hint) if a is not Ellipsis}
        return tuple(_convert(item, v, where) for v in value)
    if origin is Literal and value not in typing.get_args(hint):
        raise ValueError(f"{where}: {value!r} is not one of {typing.get_args(hint)}")
    if hint is float and isinstance(value, int) and not isinstance(value, bool):
        value = float(value)
    if hint in (int, float, bool, str) and not isinstance(value, hint):
        raise ValueError(f"{where}: expected {hint.__name__}, got {value!r}")
    return value

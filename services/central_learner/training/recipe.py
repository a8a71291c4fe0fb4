"""Training recipes: what stages 1-3 read, how long they train, and the model they build (YAML files in configs/).

A recipe is validated once, when it is loaded (`load_recipe`): unknown keys and bad values raise an error
naming the field. Model sizes are overrides of the `shared.vlwa.config` defaults (`model_configs`), so
a recipe states only what it changes. Paths are relative to the working directory (the repository root).
"""

from __future__ import annotations

import copy
from pathlib import Path
from typing import Any, Literal

import yaml
from pydantic import BaseModel, ConfigDict, Field, ValidationError, model_validator

from shared.vlwa.config import FrameAEConfig, LAMConfig, PolicyConfig, WMConfig, from_dict, to_dict

Channel = Literal["explicit", "implicit"]


class _Frozen(BaseModel):
    model_config = ConfigDict(frozen=True, extra="forbid")


class GenerateJob(_Frozen):
    """Scripted-expert episodes the recipe expects (`python -m services.central_learner.train data`)."""

    source: str = Field(description="arm7 | biarm | human")
    tasks: tuple[str, ...]
    episodes: int = Field(ge=1, description="per task")
    out: Path
    split: str = "seen"
    noise: float = Field(0.3, ge=0, le=1)
    seed: int = 0
    image_size: int = Field(64, ge=8)


class DataSource(_Frozen):
    """Where the episodes are: a curation manifest (preferred) or directories of MCAP files."""

    dirs: tuple[Path, ...] = Field((), description="episode directories, searched recursively")
    manifest: Path | None = Field(None, description="a curation manifest (`python -m services.central_learner.curate`)")
    generate: tuple[GenerateJob, ...] = Field((), description="how to make the episodes when they are missing")

    @model_validator(mode="after")
    def _some(self) -> DataSource:
        if not self.dirs and self.manifest is None:
            raise ValueError("data: give a manifest or at least one directory")
        return self


class Selection(_Frozen):
    """Which episodes and steps one stage trains on."""

    sources: tuple[str, ...] = Field(description="embodiments: arm7, biarm, human")
    channel: Channel = Field(
        description="explicit: action supervision (robots + confident human clips); implicit: every kept clip"
    )
    splits: tuple[str, ...] = ("seen",)
    tasks: tuple[str, ...] | None = Field(None, description="only these tasks (default: all)")
    min_confidence: float = Field(
        0.7, ge=0, le=1, description="without a manifest: human clips need this mean pose confidence for explicit"
    )
    episodes_per_group: int | None = Field(
        None, ge=1, description="at most this many episodes per (source, task), the first by file name"
    )
    step_stride: int = Field(1, ge=1, description="use every n-th step as a sample's current step")
    shares: dict[str, float] = Field(
        default_factory=dict,
        description="source -> the share of each task's episodes read (the first by file name, after "
        "episodes_per_group), so a smaller share is part of every larger one (the scaling study)",
    )

    @model_validator(mode="after")
    def _shares(self) -> Selection:
        for source, share in self.shares.items():
            if source not in self.sources:
                raise ValueError(f"shares: {source!r} is not one of the sources {list(self.sources)}")
            if not 0 < share <= 1:
                raise ValueError(f"shares.{source}: {share} is not in (0, 1]")
        return self


class OptimConfig(_Frozen):
    """One network's optimisation: AdamW, linear warm-up then cosine decay."""

    steps: int = Field(ge=0)
    batch_size: int = Field(ge=1)
    lr: float = Field(gt=0)
    weight_decay: float = Field(0.0, ge=0)
    warmup: int = Field(0, ge=0, description="linear warm-up steps")
    min_lr_ratio: float = Field(0.1, ge=0, le=1, description="the cosine ends at lr * this")
    grad_clip: float = Field(1.0, gt=0)
    checkpoint_every: int = Field(200, ge=1, description="steps between resumable checkpoints")
    ema: float = Field(
        0.0,
        ge=0,
        lt=1,
        description="decay of an exponential moving average of the weights, which the loop returns (0: off); "
        "0.999 on stage 3 alone: +2.5 seen PnP-Easy over three seeds, inside the seed spread",
    )


class Stage1Recipe(_Frozen):
    data: Selection
    frame_ae: OptimConfig
    lam: OptimConfig
    wm: OptimConfig
    gap: int = Field(1, ge=1, description="frames between o_t and o_t+1 (LAM pairs and LAC-WM future positions)")
    holdout_fraction: float = Field(0.1, ge=0, lt=1, description="episodes kept out of training for diagnostics")
    diagnostics_batch: int = Field(256, ge=4)


class Photometric(_Frozen):
    """Strengths of the photometric jitter: each factor is drawn uniformly from [1 - s, 1 + s] (0: off)."""

    brightness: float = Field(0.0, ge=0, le=0.9, description="scale of every pixel of a view")
    contrast: float = Field(0.0, ge=0, le=0.9, description="scale of a view's deviation from its mean")
    color: float = Field(0.0, ge=0, le=0.9, description="gain of each RGB channel of a view")

    @property
    def off(self) -> bool:
        return not (self.brightness or self.contrast or self.color)


class TrainPrefix(_Frozen):
    """Training-time real-time chunking (Black et al. 2025): chunks whose first steps are given clean, as a
    request's prefix will be; the policy this stage saves then serves prefixes by holding them, unguided."""

    max_delay: int = Field(4, ge=1, description="a prefix is 1..max_delay steps (the delays the robot will see)")
    prob: float = Field(0.5, gt=0, le=1, description="share of training chunks that get a prefix")


class PolicyStageRecipe(_Frozen):
    data: Selection
    optim: OptimConfig
    vqa_per_episode: int = Field(8, ge=0, description="VQA samples (question, answer) drawn per episode")
    shift_augment: int = Field(0, ge=0, le=16, description="random shift of every view by up to this many pixels")
    photometric: Photometric = Field(default_factory=Photometric, description="brightness, contrast, colour jitter")
    fast_fraction: float = Field(
        1.0, ge=0, le=1, description="chunk samples that keep their FAST target (the FAST head costs ~1/3 of a step)"
    )
    train_prefix: TrainPrefix | None = Field(None, description="training-time real-time chunking (off: null)")


class ModelRecipe(_Frozen):
    """Overrides of the `shared.vlwa.config` defaults (nested dicts of field values)."""

    frame_ae: dict[str, Any] = Field(default_factory=dict)
    lam: dict[str, Any] = Field(default_factory=dict)
    wm: dict[str, Any] | None = Field(default_factory=dict, description="null: no world model (ablation)")
    policy: dict[str, Any] = Field(default_factory=dict, description="PolicyConfig fields other than wm")


class EvalRecipe(_Frozen):
    splits: tuple[str, ...] = ("seen", "stg", "ocag", "big")
    trials: int = Field(20, ge=1, description="trials per task and split")
    chunk_steps: int = Field(8, ge=1, description="steps of each chunk executed before replanning")
    videos: int = Field(1, ge=0, description="trials per task and split saved as GIF")


class Recipe(_Frozen):
    name: str
    seed: int = 0
    run_dir: Path = Field(description="where every stage writes (overridable with --out)")
    data: DataSource
    model: ModelRecipe = Field(default_factory=ModelRecipe)
    stage1: Stage1Recipe | None = Field(None, description="null only when model.wm is null")
    stage2: PolicyStageRecipe | None = Field(None, description="null: stage 3 starts from a fresh policy")
    stage3: PolicyStageRecipe
    evaluation: EvalRecipe = Field(default_factory=EvalRecipe)

    @model_validator(mode="after")
    def _stage1_when_wm(self) -> Recipe:
        if self.model.wm is not None and self.stage1 is None:
            raise ValueError("stage1 is required when the model has a world model")
        return self


class RecipeError(ValueError):
    pass


def load_recipe(path: Path, overrides: list[str] | None = None) -> Recipe:
    """Read a YAML recipe; `overrides` are ``dotted.key=value`` strings (value parsed as YAML)."""
    path = Path(path)
    data = _read(path, ())
    for item in overrides or []:
        set_dotted(data, item)
    try:
        return Recipe.model_validate(data)
    except ValidationError as e:
        raise RecipeError(f"recipe {path}: {e}") from None


def _read(path: Path, chain: tuple[Path, ...]) -> dict[str, Any]:
    """A recipe file with its `base` (a recipe path relative to it) laid underneath: mappings merge key by
    key, anything else in this file replaces the base's value. One recipe can then name only what it changes."""
    if not path.is_file():
        raise RecipeError(f"recipe {path}: no such file")
    data = yaml.safe_load(path.read_text())
    if not isinstance(data, dict):
        raise RecipeError(f"recipe {path}: expected a mapping at the top level")
    base = data.pop("base", None)
    if base is None:
        return data
    if not isinstance(base, str):
        raise RecipeError(f"recipe {path}: base must be a recipe path, got {base!r}")
    parent = (path.parent / base).resolve()
    if parent in chain or parent == path.resolve():
        raise RecipeError(f"recipe {path}: base {base!r} leads back to itself")
    return _overlay(_read(parent, (*chain, path.resolve())), data)


def _overlay(base: dict[str, Any], top: dict[str, Any]) -> dict[str, Any]:
    out = dict(base)
    for key, value in top.items():
        both = isinstance(value, dict) and isinstance(out.get(key), dict)
        out[key] = _overlay(out[key], value) if both else value
    return out


def set_dotted(data: dict[str, Any], item: str) -> None:
    """Apply ``a.b.c=value`` to nested dicts in place (missing levels are created)."""
    key, sep, raw = item.partition("=")
    if not sep or not key:
        raise RecipeError(f"override {item!r}: expected key=value")
    *parents, leaf = key.split(".")
    node = data
    for name in parents:
        child = node.get(name)
        if child is None:
            child = node[name] = {}
        if not isinstance(child, dict):
            raise RecipeError(f"override {item!r}: {name} is not a mapping")
        node = child
    node[leaf] = yaml.safe_load(raw)


def _merged(defaults: dict[str, Any], overrides: dict[str, Any], where: str) -> dict[str, Any]:
    out = copy.deepcopy(defaults)
    for key, value in overrides.items():
        if key not in out:
            raise RecipeError(f"model.{where}: unknown field {key!r}; known: {sorted(out)}")
        if isinstance(value, dict) and isinstance(out[key], dict):
            out[key] = _merged(out[key], value, f"{where}.{key}")
        else:
            out[key] = value
    return out


def _build(cls: type, overrides: dict[str, Any], where: str, base: dict[str, Any] | None = None) -> Any:
    try:
        return from_dict(cls, _merged(base if base is not None else to_dict(cls()), overrides, where))
    except (TypeError, ValueError) as e:
        if isinstance(e, RecipeError):
            raise
        raise RecipeError(f"model.{where}: {e}") from None


def model_configs(recipe: Recipe) -> tuple[FrameAEConfig, LAMConfig, WMConfig | None, PolicyConfig]:
    """The component configs of a recipe. The world model's latent grid and channels follow the frame
    autoencoder, its z_dim the LAM, and its vision/text towers the VLM's image size."""
    m = recipe.model
    frame_ae = _build(FrameAEConfig, m.frame_ae, "frame_ae")
    lam = _build(LAMConfig, m.lam, "lam")
    policy_fields = _merged(to_dict(PolicyConfig(wm=None)), m.policy, "policy")
    wm = None
    if m.wm is not None:
        derived = {"latent_grid": frame_ae.latent_grid, "latent_channels": frame_ae.latent_channels, "z_dim": lam.z_dim}
        for key, value in derived.items():
            if key in m.wm and m.wm[key] != value:
                raise RecipeError(f"model.wm.{key}={m.wm[key]} contradicts the frame AE / LAM ({value})")
        wm = _build(WMConfig, {**derived, **m.wm}, "wm")
    policy_fields["wm"] = to_dict(wm) if wm is not None else None
    return frame_ae, lam, wm, _build(PolicyConfig, {}, "policy", base=policy_fields)

"""Seeded variation: the evaluation splits, the workspace regions and the appearance palettes.

A split says which factors leave the training distribution (paper, Experiments: seen vs STG/OCAG/BIG):

- ``seen``: the training distribution. Objects start inside their task's seen boxes (the movable
  objects' boxes all inside `SEEN_REGION`), in the task's usual spatial relation; colours, sizes and
  shapes from the seen sets; plain light-wood table; white key light from above.
- ``stg`` (spatial and topological): every object starts in `WORKSPACE` minus its seen box, and the
  task's spatial relation between its objects is reversed (e.g. the cube to the right of the bin
  instead of the left). The RL experiments use this as "object positions beyond the post-training
  region": the post-training region is `SEEN_REGION`, the beyond region is `WORKSPACE` minus it.
- ``ocag`` (object category and attribute): colours from `UNSEEN_COLOURS`, sizes outside the seen
  range and the task's unseen shapes (e.g. a cylinder where the seen object is a cube).
- ``big`` (background and illumination): unseen table colours and textures (checker, gradient),
  light intensity well below or above the seen level, tilted light direction and tinted light colour.
- ``near``: every object starts in a `NEAR_MARGIN` ring just outside its seen box, in the usual
  spatial relation. Not one of the paper's generalisation splits: it is the setting of the paper's RL
  experiments (objects placed outside the post-training region, the task otherwise unchanged), where
  the base policy still succeeds sometimes and the inner loop has something to refine. ``stg`` moves
  objects anywhere in the workspace and reverses their relation, which no bounded residual can undo.
- ``broad``: the breadth of a pretraining corpus (paper, Data: broad ego-centric human video), not an
  evaluation split. Objects start anywhere in `WORKSPACE` in either relation; each object and the scene
  are drawn from their seen or their unseen sets with probability 1/2 each, except the values in
  `HELD_OUT`, which no ``broad`` episode shows, so the evaluation can tell what a corpus taught from
  what it only made easier (`held_out_in`).

Everything random is drawn from one `numpy.random.Generator` built from (seed, split, task), so an
episode is a pure function of those three.
"""

from __future__ import annotations

import zlib
from collections.abc import Mapping
from dataclasses import dataclass, field
from types import MappingProxyType
from typing import Literal

import numpy as np

RGBA = tuple[float, float, float, float]


@dataclass(frozen=True)
class Region:
    """An axis-aligned box on the table top, world metres."""

    x: tuple[float, float]
    y: tuple[float, float]

    def sample(self, rng: np.random.Generator) -> tuple[float, float]:
        return float(rng.uniform(*self.x)), float(rng.uniform(*self.y))

    def contains(self, x: float, y: float) -> bool:
        return self.x[0] <= x <= self.x[1] and self.y[0] <= y <= self.y[1]

    def grown(self, margin: float, within: Region) -> Region:
        """This box widened by `margin` on every side, clipped to `within`."""
        return Region(
            x=(max(self.x[0] - margin, within.x[0]), min(self.x[1] + margin, within.x[1])),
            y=(max(self.y[0] - margin, within.y[0]), min(self.y[1] + margin, within.y[1])),
        )


WORKSPACE = Region(x=(0.30, 0.60), y=(-0.26, 0.26))
"""Where any object may start in any split: reachable by every arm and inside the head view."""

SEEN_REGION = Region(x=(0.36, 0.54), y=(-0.20, 0.20))
"""The post-training (seen) region: every movable object's seen box lies inside it (fixtures such as
the drawer cabinet may sit further back, still inside `WORKSPACE`)."""


NEAR_MARGIN = 0.05
"""Width of the ring around each seen box that split ``near`` samples from (metres)."""


def sample_outside(
    rng: np.random.Generator, inner: Region, outer: Region = WORKSPACE, max_tries: int = 1000
) -> tuple[float, float]:
    """A uniform point of `outer` minus `inner` (rejection sampling)."""
    for _ in range(max_tries):
        x, y = outer.sample(rng)
        if not inner.contains(x, y):
            return x, y
    raise RuntimeError(f"could not sample outside {inner} within {outer}")


@dataclass(frozen=True)
class SplitSpec:
    """Which factors of variation leave the training distribution."""

    name: str
    positions: Literal["seen", "beyond", "near", "anywhere"] = "seen"
    objects: Literal["seen", "unseen", "any"] = "seen"
    """any: each object seen or unseen (1/2 each), unseen values outside `HELD_OUT`"""
    scene: Literal["seen", "unseen", "any"] = "seen"
    """any: the seen or the unseen look (1/2 each), unseen values outside `HELD_OUT`"""
    description: str = ""


SPLITS: Mapping[str, SplitSpec] = MappingProxyType(
    {
        s.name: s
        for s in (
            SplitSpec("seen", description="training distribution"),
            SplitSpec("stg", positions="beyond", description="positions beyond the seen region, relations reversed"),
            SplitSpec("ocag", objects="unseen", description="unseen colours, sizes and shapes"),
            SplitSpec("big", scene="unseen", description="unseen table appearance and lighting"),
            SplitSpec("near", positions="near", description="positions just outside the seen boxes, relations kept"),
            SplitSpec(
                "broad",
                positions="anywhere",
                objects="any",
                scene="any",
                description="a corpus's breadth: anywhere, seen or unseen objects and scenes, none of HELD_OUT",
            ),
        )
    }
)


def get_split(name: str) -> SplitSpec:
    try:
        return SPLITS[name]
    except KeyError:
        raise KeyError(f"unknown split {name!r}; known: {', '.join(SPLITS)}") from None


SEEN_COLOURS: Mapping[str, RGBA] = MappingProxyType(
    {
        "red": (0.85, 0.12, 0.10, 1.0),
        "green": (0.10, 0.70, 0.20, 1.0),
        "blue": (0.12, 0.30, 0.90, 1.0),
        "yellow": (0.95, 0.85, 0.10, 1.0),
    }
)
UNSEEN_COLOURS: Mapping[str, RGBA] = MappingProxyType(
    {
        "orange": (0.98, 0.50, 0.05, 1.0),
        "purple": (0.55, 0.15, 0.75, 1.0),
        "cyan": (0.10, 0.85, 0.90, 1.0),
        "pink": (0.98, 0.45, 0.70, 1.0),
    }
)
SEEN_CONTAINER_COLOURS: Mapping[str, RGBA] = MappingProxyType(
    {"white": (0.92, 0.92, 0.90, 1.0), "black": (0.12, 0.12, 0.13, 1.0)}
)
UNSEEN_CONTAINER_COLOURS: Mapping[str, RGBA] = MappingProxyType(
    {"teal": (0.05, 0.45, 0.45, 1.0), "maroon": (0.45, 0.08, 0.12, 1.0)}
)


@dataclass(frozen=True)
class HeldOut:
    """Unseen factor values no ``broad`` episode shows (they appear in ``ocag`` and ``big`` only)."""

    colours: tuple[str, ...] = ("pink",)
    container_colours: tuple[str, ...] = ()
    tables: tuple[tuple[float, float, float], ...] = ((0.35, 0.35, 0.35),)
    textures: tuple[str, ...] = ("gradient",)


HELD_OUT = HeldOut()


def _without(palette: Mapping[str, RGBA], held: tuple[str, ...]) -> Mapping[str, RGBA]:
    return MappingProxyType({k: v for k, v in palette.items() if k not in held})


def pick_colour(rng: np.random.Generator, palette: Mapping[str, RGBA], exclude: tuple[str, ...] = ()) -> str:
    names = [n for n in palette if n not in exclude]
    return names[int(rng.integers(len(names)))]


@dataclass(frozen=True)
class SceneLook:
    """Table appearance and lighting of one episode (the BIG factors)."""

    table_rgb: tuple[float, float, float]
    table_texture: Literal["flat", "checker", "gradient"]
    table_rgb2: tuple[float, float, float]
    light_dir: tuple[float, float, float]
    light_diffuse: tuple[float, float, float]
    ambient: tuple[float, float, float]

    def as_dict(self) -> dict[str, object]:
        return {
            "table_rgb": list(self.table_rgb),
            "table_texture": self.table_texture,
            "table_rgb2": list(self.table_rgb2),
            "light_dir": list(self.light_dir),
            "light_diffuse": list(self.light_diffuse),
            "ambient": list(self.ambient),
        }


_SEEN_TABLES = ((0.72, 0.58, 0.42), (0.66, 0.52, 0.38), (0.76, 0.64, 0.48))
_UNSEEN_TABLES = ((0.20, 0.28, 0.55), (0.25, 0.45, 0.25), (0.55, 0.18, 0.18), (0.85, 0.85, 0.85), (0.35, 0.35, 0.35))
_UNSEEN_TEXTURES: tuple[Literal["flat", "checker", "gradient"], ...] = ("checker", "gradient", "flat")
_TINTS = ((1.0, 0.78, 0.55), (0.6, 0.75, 1.0), (0.75, 1.0, 0.7), (1.0, 1.0, 1.0))


def sample_look(rng: np.random.Generator, split: SplitSpec) -> SceneLook:
    held = split.scene == "any"  # a corpus's breadth: keep HELD_OUT out of it
    if split.scene == "seen" or (held and rng.random() < 0.5):
        table = _SEEN_TABLES[int(rng.integers(len(_SEEN_TABLES)))]
        tilt = rng.uniform(-0.08, 0.08, size=2)
        level = float(rng.uniform(0.65, 0.75))
        return SceneLook(
            table_rgb=table,
            table_texture="flat",
            table_rgb2=table,
            light_dir=_unit((tilt[0], tilt[1], -1.0)),
            light_diffuse=(level, level, level),
            ambient=(0.25, 0.25, 0.25),
        )
    tables = [t for t in _UNSEEN_TABLES if not (held and t in HELD_OUT.tables)]
    textures = [t for t in _UNSEEN_TEXTURES if not (held and t in HELD_OUT.textures)]
    table = tables[int(rng.integers(len(tables)))]
    table2 = tables[int(rng.integers(len(tables)))]
    texture = textures[int(rng.integers(len(textures)))]
    # Dimmer or brighter than seen, never in between.
    level = float(rng.uniform(0.25, 0.4) if rng.random() < 0.5 else rng.uniform(1.0, 1.3))
    tint = np.asarray(_TINTS[int(rng.integers(len(_TINTS)))])
    tilt = float(rng.uniform(0.5, 1.0))  # 27 to 45 degrees off vertical
    azimuth = float(rng.uniform(0, 2 * np.pi))
    ambient = float(rng.uniform(0.1, 0.4))
    return SceneLook(
        table_rgb=table,
        table_texture=texture,
        table_rgb2=tuple(0.5 * np.asarray(table2) + 0.25),
        light_dir=_unit((tilt * np.cos(azimuth), tilt * np.sin(azimuth), -1.0)),
        light_diffuse=tuple(float(v) for v in level * tint),
        ambient=tuple(float(v) for v in ambient * tint),
    )


def _unit(v: tuple[float, float, float]) -> tuple[float, float, float]:
    a = np.asarray(v, dtype=np.float64)
    a /= np.linalg.norm(a)
    return float(a[0]), float(a[1]), float(a[2])


def episode_rng(seed: int, split: str, task: str) -> np.random.Generator:
    """The generator of one episode's variation: a pure function of (seed, split, task)."""
    if seed < 0:
        raise ValueError(f"seed must be >= 0, got {seed}")
    return np.random.default_rng([seed, zlib.crc32(split.encode()), zlib.crc32(task.encode())])


@dataclass(frozen=True)
class ObjectLook:
    """What an instruction can say about one object, and the geometry that goes with it."""

    category: str  # e.g. "cube", "bin"
    shape: str  # "box", "cylinder", ...
    colour: str
    rgba: RGBA
    size: str  # "small", "medium", "large"
    half_extents: tuple[float, float, float]

    def as_dict(self) -> dict[str, object]:
        return {
            "category": self.category,
            "shape": self.shape,
            "colour": self.colour,
            "rgba": list(self.rgba),
            "size": self.size,
            "half_extents": list(self.half_extents),
        }


@dataclass(frozen=True)
class Placement:
    """Initial pose of an object on the table: position (m) and yaw (rad)."""

    x: float
    y: float
    yaw: float = 0.0


@dataclass(frozen=True)
class Variation:
    """Everything that was drawn for one episode."""

    split: str
    seed: int
    look: SceneLook
    objects: Mapping[str, ObjectLook]
    placements: Mapping[str, Placement]
    params: Mapping[str, float] = field(default_factory=dict)
    """Task-specific scalars (e.g. the drawer's travel)."""
    joint_offsets: tuple[float, ...] = ()
    """Added to the robot's home joints at reset (same for every arm)."""

    def as_dict(self) -> dict[str, object]:
        """A JSON-ready copy (fresh containers on every call)."""
        return {
            "split": self.split,
            "seed": self.seed,
            "look": self.look.as_dict(),
            "objects": {k: v.as_dict() for k, v in self.objects.items()},
            "placements": {k: [p.x, p.y, p.yaw] for k, p in self.placements.items()},
            "params": dict(self.params),
            "joint_offsets": list(self.joint_offsets),
        }


@dataclass(frozen=True)
class ObjectFamily:
    """How one task object varies: its seen and unseen shapes, sizes and palette.

    In ``ocag`` the colour always comes from the unseen palette, and the shape and the size each leave
    their seen set with probability 1/2. Cylinders take the radius min(hx, hy) of the box they replace.
    """

    category: str
    base: tuple[float, float, float]
    """Seen half extents at scale 1 (box convention)."""
    seen_shapes: tuple[str, ...] = ("box",)
    unseen_shapes: tuple[str, ...] = ("cylinder",)
    seen_scale: tuple[float, float] = (0.95, 1.05)
    unseen_scales: tuple[tuple[str, float, float], ...] = (("small", 0.72, 0.8), ("large", 1.22, 1.3))
    container: bool = False
    """Containers and fixtures draw from the container palettes."""
    scale_z: bool = True
    """Whether the height scales with the size (False for mats and fixtures of fixed height)."""

    def sample(self, rng: np.random.Generator, split: SplitSpec, exclude_colours: tuple[str, ...] = ()) -> ObjectLook:
        held = split.objects == "any"  # a corpus's breadth: keep HELD_OUT out of it
        unseen = split.objects == "unseen" or (held and rng.random() < 0.5)
        if self.container:
            palette = UNSEEN_CONTAINER_COLOURS if unseen else SEEN_CONTAINER_COLOURS
            if held:
                palette = _without(palette, HELD_OUT.container_colours)
        else:
            palette = UNSEEN_COLOURS if unseen else SEEN_COLOURS
            if held:
                palette = _without(palette, HELD_OUT.colours)
        colour = pick_colour(rng, palette, exclude_colours)
        shapes = self.unseen_shapes if unseen and self.unseen_shapes and rng.random() < 0.5 else self.seen_shapes
        shape = shapes[int(rng.integers(len(shapes)))]
        if unseen and self.unseen_scales and rng.random() < 0.5:
            size, lo, hi = self.unseen_scales[int(rng.integers(len(self.unseen_scales)))]
        else:
            size, (lo, hi) = "medium", self.seen_scale
        k = float(rng.uniform(lo, hi))
        hx, hy, hz = (v * k for v in self.base)
        if not self.scale_z:
            hz = self.base[2]
        if shape == "cylinder":
            hx = hy = min(hx, hy)
        return ObjectLook(
            category=self.category,
            shape=shape,
            colour=colour,
            rgba=palette[colour],
            size=size,
            half_extents=(hx, hy, hz),
        )


def held_out_in(variation: Variation) -> tuple[str, ...]:
    """The `HELD_OUT` values an episode shows, as ``factor:value`` (empty: a ``broad`` corpus could show it)."""
    held_colours = (*HELD_OUT.colours, *HELD_OUT.container_colours)
    out = [f"colour:{o.colour}" for o in variation.objects.values() if o.colour in held_colours]
    look = variation.look
    if look.table_texture in HELD_OUT.textures:
        out.append(f"texture:{look.table_texture}")
    if look.table_rgb in HELD_OUT.tables:
        out.append(f"table:{look.table_rgb}")
    return tuple(dict.fromkeys(out))

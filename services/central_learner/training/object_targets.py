"""Where the current subtask's object is, relative to the hand: the target of the policy's object-offset head.

For a recorded step t the target object is what the first unfinished subtask acts on: the object a
"pick up ..." subtask names, and after that pick-up the other object the next subtasks name (the bin,
the mat, the hole's fixture). The offset is that object's resting position (its initial placement;
the top of a destination, the centre of an object to pick) minus the tool position, in the
head-camera frame C_t (metres): the vector the hand has to travel next, in the frame the policy's ee
poses are in. It is what the simulator knows, never a model's guess, and `None` where it is not
defined: an object that has been picked (it moves with the hand), a subtask that names no placed
object other than the picked one (opening a drawer: its handle is not a placement), human clips
(their hand poses are estimates) and robots without exactly one tool.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from services.central_learner.training.vqa import holding_spans, object_noun
from shared.recording import Episode

ALIASES = {"fixture": ("hole",), "cabinet": ("drawer",)}
"""Other words labels use for an object of this category ("insert the peg into the hole")."""
NOT_TARGETS = ("cabinet",)
"""Categories whose placement is not where the hand goes (a cabinet's drawer handle moves with the drawer)."""


def _names(key: str, attrs: dict) -> set[str]:
    return {object_noun(key, attrs), *ALIASES.get(str(attrs.get("category")), ())}


def pick_object(ep: Episode) -> str | None:
    """Key of the object the episode's first "pick up ..." subtask names, when one object matches it."""
    spans = holding_spans(ep.meta.subtask_labels)
    if not spans:
        return None
    words = spans[0][0].split()
    attrs = ep.meta.object_attributes
    keys = [k for k, a in attrs.items() if _names(k, a) & set(words)]
    if not keys and "object" in words:
        # drawer_stow says "the object" for its one loose item, whatever its shape.
        keys = [k for k, a in attrs.items() if a.get("category") == "item"]
    return keys[0] if len(keys) == 1 else None


def subtask_object(ep: Episode, subtask: int) -> str | None:
    """Key of the object subtask `subtask` acts on (see the module docstring), or None."""
    labels = ep.meta.subtask_labels
    spans = holding_spans(labels)
    picked = pick_object(ep)
    if not spans or picked is None or not 0 <= subtask < len(labels):
        return None
    if subtask <= spans[0][1]:
        return picked if subtask == spans[0][1] else None
    words = set(labels[subtask].split())
    attrs = ep.meta.object_attributes
    keys = [k for k, a in attrs.items() if k != picked and _names(k, a) & words]
    if len(keys) != 1 or attrs[keys[0]].get("category") in NOT_TARGETS:
        return None
    return keys[0]


def target_offset(ep: Episode, t: int) -> NDArray[np.float32] | None:
    """(3,) the current subtask's object minus the tool position in C_t at step t, or None."""
    if ep.confidence is not None or len(ep.ee_world) != 1 or "head" not in ep.cam_world:
        return None
    key = subtask_object(ep, int(ep.subtask[t]))
    placements = ep.meta.variation.get("placements", {})
    if key is None or key not in placements:
        return None
    x, y = (float(v) for v in placements[key][:2])
    half_height = float(ep.meta.object_attributes[key]["half_extents"][2])
    z = half_height if key == pick_object(ep) else 2 * half_height
    tool = next(iter(ep.ee_world.values()))[t]
    cam = ep.cam_world["head"][t]
    offset = cam[:3, :3].T @ (np.array([x, y, z]) - tool[:3, 3])
    return offset.astype(np.float32) if np.isfinite(offset).all() else None

"""Where the object to pick is, relative to the hand: the target of the policy's object-offset head.

For a recorded step t before the first pick-up subtask is done, the offset is the object's resting
position minus the tool position, in the head-camera frame C_t (metres): the vector the hand has to
travel to the grasp, in the frame the policy's ee poses are in. It is what the simulator knows
(the initial placement and the half height of the object, the recorded tool and camera poses), never
a model's guess, and `None` where it is not defined: after the pick-up (the object has moved), for
tasks whose first subtask picks nothing, for human clips (their hand poses are estimates) and for
robots without exactly one tool.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from services.central_learner.training.vqa import holding_spans, object_noun
from shared.recording import Episode


def pick_object(ep: Episode) -> str | None:
    """Key of the object the episode's first "pick up ..." subtask names, when one object matches it."""
    spans = holding_spans(ep.meta.subtask_labels)
    if not spans:
        return None
    phrase = spans[0][0]
    attrs = ep.meta.object_attributes
    nouns = {key: object_noun(key, a) for key, a in attrs.items()}
    keys = [k for k, noun in nouns.items() if noun in phrase.split()]
    if not keys and "object" in phrase.split():
        # drawer_stow says "the object" for its one loose item, whatever its shape.
        keys = [k for k, a in attrs.items() if a.get("category") == "item"]
    return keys[0] if len(keys) == 1 else None


def pick_offset(ep: Episode, t: int) -> NDArray[np.float32] | None:
    """(3,) object minus tool position in C_t at step t, or None (see the module docstring)."""
    if ep.confidence is not None or len(ep.ee_world) != 1 or "head" not in ep.cam_world:
        return None
    key = pick_object(ep)
    placements = ep.meta.variation.get("placements", {})
    if key is None or key not in placements:
        return None
    pick = holding_spans(ep.meta.subtask_labels)[0][1]
    if bool(ep.subtasks_done[t][pick]):
        return None
    x, y = (float(v) for v in placements[key][:2])
    z = float(ep.meta.object_attributes[key]["half_extents"][2])
    tool = next(iter(ep.ee_world.values()))[t]
    cam = ep.cam_world["head"][t]
    offset = cam[:3, :3].T @ (np.array([x, y, z]) - tool[:3, 3])
    return offset.astype(np.float32) if np.isfinite(offset).all() else None

"""VQA questions generated from simulator ground truth, per recorded step.

What the recordings carry and the questions asked from it:

- object attributes (`meta.object_attributes`): "what colour is the cube?" -> "red", and "which object
  is red?" -> "cube" (only when the noun, resp. the colour, names one object);
- initial placements (`meta.variation["placements"]`, world x forward, y left): "where is the cube
  relative to the bin?" -> "left" / "right" / "farther" / "closer", along the axis that separates them
  more; asked only before the first pick-up subtask is done, while nothing has been moved;
- the same placements on a 2 cm grid of the table: "where is the cube on the table?" -> "x 21 y -4"
  (world cells, floor(metres / 0.02)), asked under the same condition, to ground the VLM's tokens in
  where things are. Stage-3 probes with these questions (and noisier demonstrations) ended their reach
  a median 0.7-1.5 cm from the cube on held-out layouts, against 2.6-3.5 cm with neither; their trial
  success did not change;
- subtask flags (`subtasks_done`): "is the gripper holding the cube?" -> "yes" between the pick-up
  subtask of that object and the subtask that puts it down (its label names the same object), else "no";
- the first unfinished subtask (`subtask_label`): "what is the next subtask?" -> its label.

Answers are what the simulator knows, never a model's guess; `questions` is a pure function of the
episode and the step.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np

from shared.recording import Episode

NEXT_SUBTASK = "what is the next subtask?"
RELEASE_VERBS = ("put ", "insert ")


@dataclass(frozen=True)
class QA:
    question: str
    answer: str
    kind: str


def object_noun(key: str, attrs: Mapping[str, Any]) -> str:
    """How instructions name an object: its category, its shape when it is not a box, 'block' for the hole fixture."""
    category = str(attrs.get("category", key))
    shape = str(attrs.get("shape", "box"))
    if category == "fixture":
        return "block"
    if category in ("item", "cube"):
        return "cube" if shape == "box" else shape
    return category if shape == "box" or category in ("bin", "mat", "cabinet") else shape


def _nouns(ep: Episode) -> dict[str, str]:
    return {key: object_noun(key, attrs) for key, attrs in ep.meta.object_attributes.items()}


def attribute_questions(ep: Episode) -> list[QA]:
    attrs = ep.meta.object_attributes
    nouns = _nouns(ep)
    out = []
    for key, noun in nouns.items():
        colour = str(attrs[key].get("colour", ""))
        if not colour:
            continue
        if list(nouns.values()).count(noun) == 1:
            out.append(QA(f"what colour is the {noun}?", colour, "colour"))
        if [str(a.get("colour")) for a in attrs.values()].count(colour) == 1:
            out.append(QA(f"which object is {colour}?", noun, "which_object"))
    return out


def relation(a_xy: tuple[float, float], b_xy: tuple[float, float]) -> str:
    """Where a is relative to b, seen from the robot (x forward, y left)."""
    dx, dy = a_xy[0] - b_xy[0], a_xy[1] - b_xy[1]
    if abs(dy) >= abs(dx):
        return "left" if dy > 0 else "right"
    return "farther" if dx > 0 else "closer"


def relation_questions(ep: Episode) -> list[QA]:
    placements = ep.meta.variation.get("placements", {})
    nouns = _nouns(ep)
    keys = [k for k in nouns if k in placements and list(nouns.values()).count(nouns[k]) == 1]
    out = []
    for a in keys:
        for b in keys:
            if a != b:
                pa, pb = placements[a], placements[b]
                answer = relation((float(pa[0]), float(pa[1])), (float(pb[0]), float(pb[1])))
                out.append(QA(f"where is the {nouns[a]} relative to the {nouns[b]}?", answer, "relation"))
    return out


LOCATION_CELL = 0.02
"""Metres per cell of the location answers."""


def location(x: float, y: float) -> str:
    """A table position (world metres) as its cell of the `LOCATION_CELL` grid: (0.43, -0.07) -> "x 21 y -4"."""
    return f"x {math.floor(x / LOCATION_CELL)} y {math.floor(y / LOCATION_CELL)}"


def location_questions(ep: Episode) -> list[QA]:
    placements = ep.meta.variation.get("placements", {})
    nouns = _nouns(ep)
    return [
        QA(f"where is the {noun} on the table?", location(float(placements[k][0]), float(placements[k][1])), "location")
        for k, noun in nouns.items()
        if k in placements and list(nouns.values()).count(noun) == 1
    ]


def holding_spans(labels: tuple[str, ...]) -> list[tuple[str, int, int | None]]:
    """(object phrase, pick-up subtask, put-down subtask or None) for every "pick up <phrase>" label."""
    out = []
    for k, label in enumerate(labels):
        if not label.startswith("pick up "):
            continue
        phrase = label.removeprefix("pick up ")
        release = next(
            (j for j in range(k + 1, len(labels)) if labels[j].startswith(RELEASE_VERBS) and phrase in labels[j]), None
        )
        out.append((phrase, k, release))
    return out


def holding(done: np.ndarray, pick: int, release: int | None) -> bool:
    return bool(done[pick]) and (release is None or not bool(done[release]))


def questions(ep: Episode, t: int) -> list[QA]:
    """Every question with a ground-truth answer at step t."""
    if not 0 <= t < ep.num_steps:
        raise ValueError(f"{ep.path}: step {t} outside [0, {ep.num_steps})")
    labels = ep.meta.subtask_labels
    done = ep.subtasks_done[t]
    out = attribute_questions(ep)
    spans = holding_spans(labels)
    if not any(done[k] for _, k, _ in spans):
        out += relation_questions(ep) + location_questions(ep)
    hand = "hand" if ep.confidence is not None else "gripper"
    for phrase, k, release in spans:
        out.append(QA(f"is the {hand} holding {phrase}?", "yes" if holding(done, k, release) else "no", "holding"))
    if labels and 0 <= int(ep.subtask[t]) < len(labels):
        out.append(QA(NEXT_SUBTASK, labels[int(ep.subtask[t])], "next_subtask"))
    return out


def corpus_for(ep: Episode) -> list[str]:
    """Texts the tokenizer should know for this episode: instruction, labels, every question and answer."""
    texts = [ep.language, *ep.meta.subtask_labels]
    for t in range(0, ep.num_steps, max(1, ep.num_steps // 4)):
        for qa in questions(ep, t):
            texts += [qa.question, qa.answer]
    return texts

"""Cross-modal consistency: does the instruction name the object that was actually manipulated?

The recording says which object moved (the simulator measures it; a real pipeline would get it from
object tracking) and what that object looks like (category, shape, colour). The instruction must
name it as a phrase: its colour (when known) followed within a few words by a noun for it.

Nouns for an object are its name and category, plus its shape when the shape is distinctive
("cylinder"; a box is not). Only when the instructions of the corpus never use the name or the
category (an internal name such as "item") do the usual nouns for its shape stand in ("cube",
"block" for a box).
"""

from __future__ import annotations

import re
from collections.abc import Collection, Mapping
from typing import Any

_WORD = re.compile(r"[a-z]+")

_SHAPE_NOUNS = {
    "box": frozenset({"cube", "block", "box", "brick"}),
    "cylinder": frozenset({"cylinder", "can", "round"}),
}
_PLAIN_SHAPES = frozenset({"box"})
_PHRASE_GAP = 3
"""Words allowed between the colour and the noun ("red square peg", "small red cube")."""


def _words(text: str) -> list[str]:
    return _WORD.findall(text.lower())


def object_nouns(moved: str, attributes: Mapping[str, Any], spoken: Collection[str]) -> set[str]:
    """The nouns an instruction may use for the moved object (see the module docstring)."""
    names = set(_words(moved.rsplit("/", maxsplit=1)[-1].replace("_", " ")))
    category, shape = attributes.get("category"), attributes.get("shape")
    if isinstance(category, str):
        names |= set(_words(category))
    nouns = set(names)
    if isinstance(shape, str) and shape not in _PLAIN_SHAPES:
        nouns |= set(_words(shape))
    if isinstance(shape, str) and not names & set(spoken):
        nouns |= _SHAPE_NOUNS.get(shape, set())
    return nouns


def instruction_names_object(
    instruction: str, moved: str, attributes: Mapping[str, Any], spoken: Collection[str] = ()
) -> bool:
    """True when ``instruction`` names the moved object ``moved`` (a body name, maybe with a
    ``prefix/``) described by ``attributes`` (``category``, ``shape``, ``colour``; all optional).
    ``spoken`` is the vocabulary the corpus's instructions use."""
    said = _words(instruction)
    nouns = object_nouns(moved, attributes, spoken)
    colour = attributes.get("colour")
    if not isinstance(colour, str):
        return bool(nouns & set(said))
    colour_words = _words(colour)
    n = len(colour_words)
    for i in range(len(said) - n + 1):
        if said[i : i + n] == colour_words and nouns & set(said[i + n : i + n + 1 + _PHRASE_GAP]):
            return True
    return False

"""Cross-modal consistency: does the instruction name the object that was actually manipulated?

The recording says which object moved (the simulator measures it; a real pipeline would get it from
object tracking) and what that object looks like (category, shape, colour). The instruction must
name it: its category or its shape as a noun, and its colour when one is known.
"""

from __future__ import annotations

import re
from collections.abc import Mapping
from typing import Any

_WORD = re.compile(r"[a-z]+")

_GENERIC_SHAPES = frozenset({"box"})
"""Shapes that instructions never use as a noun (a box-shaped cube is a "cube")."""


def _words(text: str) -> set[str]:
    return set(_WORD.findall(text.lower()))


def instruction_names_object(instruction: str, moved: str, attributes: Mapping[str, Any]) -> bool:
    """True when ``instruction`` mentions the moved object ``moved`` (a body name, maybe with a
    ``prefix/``) described by ``attributes`` (``category``, ``shape``, ``colour``; all optional)."""
    said = _words(instruction)
    name = moved.rsplit("/", maxsplit=1)[-1]
    nouns = _words(name.replace("_", " "))
    for key in ("category", "shape"):
        value = attributes.get(key)
        if isinstance(value, str) and value not in _GENERIC_SHAPES:
            nouns |= _words(value)
    if not nouns & said:
        return False
    colour = attributes.get("colour")
    return not isinstance(colour, str) or _words(colour) <= said

"""Label normalisation shared by the prompts, the sanitiser, the reasoning and the simulated LLM."""

from __future__ import annotations

import re

__all__ = ["ROOM_PREFIXES", "contains_phrase", "match_key", "normalize_label", "strip_room_prefix"]

#: Room words stripped from the front of a tag when it is matched against atlas names.
ROOM_PREFIXES: tuple[str, ...] = ("kitchen", "bathroom", "bedroom", "living room", "livingroom")

_SEPARATORS = re.compile(r"[_,;|\t\r\n]+")
_KEEP = re.compile(r"[^0-9a-z /&'\-]+")
_SPACES = re.compile(r" +")


def normalize_label(text: str) -> str:
    """Lower-case a tag or label, turn separators into spaces, drop odd characters, collapse spaces.

    ``"Kitchen_Cabinet"`` → ``"kitchen cabinet"``; ``"  TV "`` → ``"tv"``; ``"foucet / handle"`` is kept.
    """
    s = _SEPARATORS.sub(" ", text.lower())
    s = _KEEP.sub("", s)
    return _SPACES.sub(" ", s).strip(" -/&'")


def match_key(label: str) -> str:
    """Space-insensitive matching key of a normalised label (``"tv stand"`` and ``"tvstand"`` match)."""
    return label.replace(" ", "").replace("-", "")


def strip_room_prefix(label: str, prefixes: tuple[str, ...] = ROOM_PREFIXES) -> str:
    """``"kitchen sink"`` → ``"sink"``; a label that is only a room word is returned unchanged."""
    for room in prefixes:
        if label.startswith(room + " ") and len(label) > len(room) + 1:
            return label[len(room) + 1 :]
    return label


def contains_phrase(label: str, phrase: str) -> bool:
    """The words of ``phrase`` appear consecutively in ``label`` (``"tap"`` is not in ``"laptop"``)."""
    words = label.split()
    target = phrase.split()
    n = len(target)
    return n > 0 and any(words[i : i + n] == target for i in range(len(words) - n + 1))

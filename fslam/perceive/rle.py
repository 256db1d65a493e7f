"""COCO run-length encoded masks (the ``{"size": [h, w], "counts": ...}`` objects of COCO results).

Decoding and encoding are pycocotools' (``pycocotools.mask``). pycocotools does not check that the counts
cover the mask exactly: a short string decodes to uninitialised pixels and an empty one to garbage, so
:func:`decode_rle` first parses and checks the counts itself (:func:`rle_counts`) and raises
:class:`RleError` naming what is wrong.

COCO counts alternate background and foreground run lengths over the mask in column-major order (down
the first column first), starting with background. ``counts`` is either a list of ints (uncompressed
RLE) or COCO's compressed string (six bits per character, offset 48, later counts coded as the
difference to the count two places before).
"""

from __future__ import annotations

import warnings
from collections.abc import Mapping
from typing import Any

import numpy as np

from fslam.perceive.errors import PerceiveError

__all__ = ["RleError", "decode_rle", "encode_rle", "rle_counts"]


class RleError(PerceiveError):
    """A COCO RLE object is malformed (the message says how, without naming the file)."""


def _parse_string(s: str) -> list[int]:
    counts: list[int] = []
    p = 0
    n = len(s)
    while p < n:
        x = 0
        k = 0
        more = True
        while more:
            if p >= n:
                raise RleError("counts string ends inside a run length")
            c = ord(s[p]) - 48
            if not 0 <= c < 64:
                raise RleError(f"counts string has the character {s[p]!r} at {p} (allowed: '0' to 'o')")
            x |= (c & 0x1F) << (5 * k)
            more = bool(c & 0x20)
            p += 1
            k += 1
            if not more and c & 0x10:
                x |= -1 << (5 * k)
        if len(counts) > 2:
            x += counts[-2]
        counts.append(x)
    return counts


def rle_counts(rle: Mapping[str, Any]) -> tuple[int, int, list[int]]:
    """Height, width and run lengths of a COCO RLE object, checked.

    Raises:
        RleError: ``size`` is not ``[height, width]`` of positive ints, ``counts`` is neither a list of
            ints nor a valid compressed string, a run length is negative, or the runs do not add up to
            ``height * width``.
    """
    if not isinstance(rle, Mapping):
        raise RleError(f"an RLE must be an object with 'size' and 'counts', got {type(rle).__name__}")
    size = rle.get("size")
    if (
        not isinstance(size, list | tuple)
        or len(size) != 2
        or not all(isinstance(v, int) and not isinstance(v, bool) and v > 0 for v in size)
    ):
        raise RleError(f"'size' must be [height, width] (positive ints), got {size!r}")
    h, w = int(size[0]), int(size[1])
    raw = rle.get("counts")
    if isinstance(raw, bytes):
        try:
            raw = raw.decode("ascii")
        except UnicodeDecodeError:
            raise RleError("counts bytes are not ASCII") from None
    if isinstance(raw, str):
        counts = _parse_string(raw)
    elif isinstance(raw, list) and all(isinstance(v, int) and not isinstance(v, bool) for v in raw):
        counts = list(raw)
    else:
        raise RleError(f"'counts' must be a COCO string or a list of ints, got {type(raw).__name__}")
    if any(c < 0 for c in counts):
        raise RleError(f"'counts' has a negative run length ({min(counts)})")
    total = sum(counts)
    if total != h * w:
        raise RleError(f"'counts' cover {total} pixels, but 'size' {h}x{w} has {h * w}")
    return h, w, counts


def decode_rle(rle: Mapping[str, Any]) -> np.ndarray:
    """The H×W boolean mask of a COCO RLE object (checked by :func:`rle_counts` first).

    Raises:
        RleError: The object is malformed.
    """
    from pycocotools import mask as coco_mask

    h, w, counts = rle_counts(rle)
    raw = rle["counts"]
    if isinstance(raw, list):
        obj = coco_mask.frPyObjects({"size": [h, w], "counts": counts}, h, w)
    else:
        obj = {"size": [h, w], "counts": raw.encode("ascii") if isinstance(raw, str) else raw}
    with warnings.catch_warnings():
        # pycocotools 2.0.x passes copy=False to its own array wrapper, which numpy 2 warns about
        warnings.simplefilter("ignore", DeprecationWarning)
        return coco_mask.decode(obj).astype(bool)


def encode_rle(mask: np.ndarray) -> dict[str, Any]:
    """The COCO RLE object of an H×W mask, with ``counts`` as the compressed string (JSON-ready)."""
    from pycocotools import mask as coco_mask

    m = np.asfortranarray(np.asarray(mask, dtype=bool).astype(np.uint8))
    if m.ndim != 2:
        raise RleError(f"a mask to encode must be 2-D, got shape {m.shape}")
    enc = coco_mask.encode(m)
    return {"size": [int(v) for v in enc["size"]], "counts": enc["counts"].decode("ascii")}

"""Existence matching (OpenFunGraph) and cardinality-then-quality one-to-one assignment (HH)."""

from __future__ import annotations

import numpy as np
from scipy.optimize import linear_sum_assignment

__all__ = ["first_valid", "one_to_one"]


def first_valid(valid: np.ndarray) -> np.ndarray:
    """For each row, the first column where ``valid`` is true, or -1 (existence semantics, §1.6)."""
    v = np.asarray(valid, dtype=bool)
    if v.shape[1] == 0:
        return np.full(v.shape[0], -1, dtype=np.int64)
    first = np.argmax(v, axis=1)
    return np.where(v.any(axis=1), first, -1).astype(np.int64)


def one_to_one(valid: np.ndarray, quality: np.ndarray) -> np.ndarray:
    """One-to-one assignment maximising the number of matched valid pairs, then their summed quality.

    Each valid pair costs ``-(B + quality)`` with ``B = max(rows, cols) + 1``, invalid pairs cost 0 and are
    dropped after solving (evaluation.md §1.10 item 3). Quality must lie in [0, 1] (an IoU or a mean of
    IoUs), so no trade of one match for more quality is possible.

    Returns:
        For each row, the matched column or -1.
    """
    v = np.asarray(valid, dtype=bool)
    n, m = v.shape
    out = np.full(n, -1, dtype=np.int64)
    if n == 0 or m == 0 or not v.any():
        return out
    q = np.clip(np.nan_to_num(np.asarray(quality, dtype=np.float64), nan=0.0), 0.0, 1.0)
    big = float(max(n, m) + 1)
    cost = np.where(v, -(big + q), 0.0)
    rows, cols = linear_sum_assignment(cost)
    keep = v[rows, cols]
    out[rows[keep]] = cols[keep]
    return out

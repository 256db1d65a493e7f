"""Which keyframes a pose update logs: the ones that changed since the log last held them.

Readers rebuild a keyframe's pose from "the latest ``/optimize/poses`` update that holds it"
(:func:`fslam.eval.log_eval.keyframe_poses`). An update therefore only needs the keyframes whose
pose differs from that rule's answer. :class:`ChangedKeyframes` keeps, per keyframe, the pose the log
last held for it and selects, from a new full solution:

- every keyframe the log has never held (new since the previous update), and
- every keyframe whose optimised pose (the 4×4 matrix or the Sim(3) scale) differs in any bit from
  the pose the log last held for it.

Every other keyframe is bit-identical to what readers already have, so rebuilding from the partial
updates gives exactly the full solution, update by update.
"""

from __future__ import annotations

import numpy as np

from fslam.optimize.errors import OptimizeError

__all__ = ["ChangedKeyframes"]


class ChangedKeyframes:
    """The poses the log holds, and the selection rule of the module docstring."""

    def __init__(self) -> None:
        self._ids = np.zeros(0, dtype=np.int64)
        self._T = np.zeros((0, 4, 4))
        self._s = np.zeros(0)

    def select(self, kf_ids: tuple[int, ...], T_world_kf: np.ndarray, scale: np.ndarray) -> np.ndarray:
        """Rows of a full solution that an update must hold, and remember them as logged.

        Args:
            kf_ids: Keyframe ids of the solution, ascending.
            T_world_kf: K×4×4 poses, one per id.
            scale: K Sim(3) scales.

        Returns:
            The selected row indices (ascending).

        Raises:
            OptimizeError: The ids are not ascending, or a keyframe the log holds is missing.
        """
        ids = np.asarray(kf_ids, dtype=np.int64)
        T = np.asarray(T_world_kf, dtype=np.float64)
        s = np.asarray(scale, dtype=np.float64)
        if len(ids) > 1 and np.any(np.diff(ids) <= 0):
            raise OptimizeError("pose update: keyframe ids must be ascending")
        pos = np.searchsorted(ids, self._ids)
        if len(self._ids) and (
            np.any(pos >= len(ids)) or np.any(ids[np.minimum(pos, len(ids) - 1)] != self._ids)
        ):
            raise OptimizeError("pose update: a keyframe of an earlier update is missing from the solution")
        changed = np.ones(len(ids), dtype=bool)
        if len(pos):
            same_T = np.all(
                T[pos].reshape(len(pos), 16).view(np.uint64) == self._T.reshape(-1, 16).view(np.uint64),
                axis=1,
            )
            same_s = s[pos].view(np.uint64) == self._s.view(np.uint64)
            changed[pos] = ~(same_T & same_s)
        self._ids, self._T, self._s = ids.copy(), T.copy(), s.copy()
        return np.flatnonzero(changed)

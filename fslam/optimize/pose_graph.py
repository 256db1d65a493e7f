"""Keyframe pose graph on gtsam 4.3: odometry and loop factors, robust kernels, GNC-TLS, Sim(3).

Keyframe ``k`` is variable ``X(k)``: a ``Pose3`` (camera-to-world ``T_world_kf``) or, with
``similarity``, a ``Similarity3`` ``S_world_kf`` for backbones whose scale drifts. Factors:

- a prior on the first keyframe added (fixes the gauge; for Sim(3) also the scale);
- odometry ``BetweenFactorPose3`` / ``BetweenFactorSimilarity3`` from tracking (always trusted);
- loop factors of the same type from verified candidates, optionally under a robust kernel
  (:class:`RobustKernel`), or handled by graduated non-convexity with a truncated-least-squares loss
  (``Solver.GNC_TLS``, Yang et al. 2020, ``gtsam.GncLMOptimizer``) with the prior and odometry
  declared known inliers.

:meth:`PoseGraph.optimize` updates the solution. With ``Solver.ISAM2`` (the default) the factors and
keyframes added since the last solver run go into gtsam's ISAM2, which re-eliminates only the part of
the Bayes tree they touch; the estimates, errors and loop weights are then refreshed only for the
keyframes whose estimate moved, so a step costs what the loop touches, not the size of the graph
(``docs/optimize.md``). The batch solvers re-optimise the whole graph (warm started from the
previous solution); ``Solver.WINDOW`` re-solves with LM only the keyframes from
``window_margin_keyframes`` before the oldest keyframe of a new factor, holding the rest (bounded cost,
far corrections left out). When the only change since the last call is new keyframes each attached by a
single odometry factor, the optimum is known in closed form (the new poses are the composition of
the odometry, nothing else moves) and no solver runs; ISAM2 receives those factors with the next
step that needs the solver. Every loop factor reports a weight in [0, 1]: the GNC weight, or the
robust kernel's IRLS weight at the solution (1 without a kernel), so a wrong loop can be shown
rejected.

Each factor's noise is either diagonal sigmas (the configured defaults) or a full information
matrix from the backbone (:meth:`PoseGraph.add_odometry`, :meth:`PoseGraph.add_loop`).
"""

from __future__ import annotations

import enum
from dataclasses import dataclass

import gtsam
import numpy as np
from gtsam.symbol_shorthand import X

from fslam.config import check_range, setting
from fslam.geom.se3 import check_T
from fslam.optimize.errors import OptimizeError

__all__ = ["LoopFactorReport", "PoseGraph", "PoseGraphConfig", "PoseGraphResult", "RobustKernel", "Solver"]


class RobustKernel(enum.StrEnum):
    """M-estimator on loop factors (``none`` = plain least squares, as the reference's loop edges)."""

    NONE = "none"
    HUBER = "huber"
    CAUCHY = "cauchy"
    TUKEY = "tukey"
    GEMAN_MCCLURE = "geman_mcclure"
    DCS = "dcs"


class Solver(enum.StrEnum):
    """Solver: batch Levenberg-Marquardt, batch GNC, incremental ISAM2, or LM over a bounded window."""

    LM = "lm"
    GNC_TLS = "gnc_tls"
    GNC_GM = "gnc_gm"
    ISAM2 = "isam2"
    WINDOW = "window"


@dataclass(frozen=True)
class PoseGraphConfig:
    """Settings of the keyframe pose graph (section ``optimize``)."""

    similarity: bool = setting(False, "Optimise Sim(3) keyframe poses (scale-drifting backbones).")
    solver: Solver = setting(
        Solver.ISAM2,
        "Solver: isam2 (incremental), lm (batch), gnc_tls / gnc_gm (batch GNC), or window (bounded LM).",
    )
    loop_kernel: RobustKernel = setting(RobustKernel.HUBER, "Robust kernel on loop factors (lm and isam2).")
    kernel_k: float = setting(
        1.345, "Kernel parameter on the whitened loop residual (Huber 1.345, Cauchy 1)."
    )
    prior_sigma_rot_rad: float = setting(1e-4, "Prior on the first keyframe: rotation sigma (radians).")
    prior_sigma_trans_m: float = setting(1e-4, "Prior on the first keyframe: translation sigma (metres).")
    prior_sigma_log_scale: float = setting(1e-4, "Prior on the first keyframe: log-scale sigma (Sim(3)).")
    odom_sigma_rot_rad: float = setting(0.01, "Default odometry rotation sigma (radians).")
    odom_sigma_trans_m: float = setting(0.02, "Default odometry translation sigma (metres).")
    odom_sigma_log_scale: float = setting(0.01, "Default odometry log-scale sigma (Sim(3)).")
    loop_sigma_rot_rad: float = setting(0.02, "Default loop rotation sigma (radians).")
    loop_sigma_trans_m: float = setting(0.05, "Default loop translation sigma (metres).")
    loop_sigma_log_scale: float = setting(0.02, "Default loop log-scale sigma (Sim(3)).")
    max_iterations: int = setting(100, "Levenberg-Marquardt iteration cap.")
    relative_error_tol: float = setting(1e-5, "Stop when the relative error decrease falls below this.")
    absolute_error_tol: float = setting(1e-5, "Stop when the absolute error decrease falls below this.")
    gnc_inlier_probability: float = setting(
        0.99, "GNC: a factor is an inlier when its χ² error is below this quantile of its dimension."
    )
    loop_reject_weight: float = setting(0.5, "A loop with a final weight below this is reported rejected.")
    isam2_relinearize_threshold: float = setting(
        0.01, "ISAM2: relinearise variables whose update exceeds this."
    )
    isam2_extra_updates: int = setting(2, "ISAM2: extra update iterations after a step that adds loops.")
    window_margin_keyframes: int = setting(
        20, "window: keyframes added before the oldest keyframe of a new factor that are re-solved too."
    )

    def __post_init__(self) -> None:
        for name in (
            "prior_sigma_rot_rad",
            "prior_sigma_trans_m",
            "prior_sigma_log_scale",
            "odom_sigma_rot_rad",
            "odom_sigma_trans_m",
            "odom_sigma_log_scale",
            "loop_sigma_rot_rad",
            "loop_sigma_trans_m",
            "loop_sigma_log_scale",
            "kernel_k",
        ):
            value = getattr(self, name)
            check_range(f"optimize.{name}", value, lo=1e-12)
        check_range("optimize.gnc_inlier_probability", self.gnc_inlier_probability, lo=0.5, hi=0.999999)
        check_range("optimize.loop_reject_weight", self.loop_reject_weight, lo=0.0, hi=1.0)
        check_range("optimize.max_iterations", self.max_iterations, lo=1)
        check_range("optimize.window_margin_keyframes", self.window_margin_keyframes, lo=0)


@dataclass(frozen=True, eq=False)
class LoopFactorReport:
    """State of one loop factor after optimisation.

    Attributes:
        loop_index: Index in the order loops were added.
        kf_a: First keyframe.
        kf_b: Second keyframe (the measurement is ``T_a_b``).
        weight: GNC weight, or the robust kernel's IRLS weight at the solution (1 without a kernel).
        accepted: ``weight >= loop_reject_weight``.
        chi2: Squared whitened residual of the (non-robust) factor at the solution.
    """

    loop_index: int
    kf_a: int
    kf_b: int
    weight: float
    accepted: bool
    chi2: float


@dataclass(frozen=True, eq=False)
class PoseGraphResult:
    """Optimised keyframe poses.

    Attributes:
        kf_ids: Keyframe ids in ascending order.
        T_world_kf: K×4×4 float64 rigid camera-to-world poses (the rotation and the camera centre;
            for Sim(3) the scale is reported separately).
        scale: K float64 Sim(3) scales (1 for SE(3)).
        loops: One report per loop factor.
        iterations: Solver iterations (0 when the solution was composed in closed form).
        error_before: Graph error (½ Σ squared whitened residuals, robust loss where used) at the
            initial values.
        error_after: Graph error at the solution.
        moved: Keyframes whose estimate this call changed, ascending: every keyframe for a batch
            solve, the keyframes ISAM2 moved (bitwise) plus the keyframes new to it for an ISAM2
            step, the new keyframes for a closed-form extension.
    """

    kf_ids: tuple[int, ...]
    T_world_kf: np.ndarray
    scale: np.ndarray
    loops: tuple[LoopFactorReport, ...]
    iterations: int
    error_before: float
    error_after: float
    moved: tuple[int, ...] = ()

    def pose(self, kf_id: int) -> np.ndarray:
        """``T_world_kf`` of one keyframe."""
        try:
            return self.T_world_kf[self.kf_ids.index(kf_id)]
        except ValueError:
            raise OptimizeError(f"keyframe {kf_id} is not in the optimised graph") from None


@dataclass(frozen=True, eq=False)
class _Edge:
    kf_a: int
    kf_b: int
    T_a_b: np.ndarray
    scale_ab: float
    sigmas: np.ndarray
    information: np.ndarray | None = None


def _to_gtsam(T: np.ndarray, scale: float, similarity: bool) -> gtsam.Pose3 | gtsam.Similarity3:
    pose = gtsam.Pose3(gtsam.Rot3(T[:3, :3]), T[:3, 3])
    if not similarity:
        return pose
    # fslam Sim(3): p_a = s R p_b + t. gtsam's Similarity3(R, t', s) acts as s (R p + t'), so t' = t / s.
    return gtsam.Similarity3(gtsam.Rot3(T[:3, :3]), T[:3, 3] / scale, scale)


def _from_gtsam(v: gtsam.Pose3 | gtsam.Similarity3) -> tuple[np.ndarray, float]:
    if isinstance(v, gtsam.Pose3):
        return v.matrix(), 1.0
    s = float(v.scale())
    T = np.eye(4)
    T[:3, :3] = v.rotation().matrix()
    T[:3, 3] = s * np.asarray(v.translation())
    return T, s


class PoseGraph:
    """A keyframe pose graph (see the module docstring).

    Args:
        config: Graph settings.
    """

    def __init__(self, config: PoseGraphConfig | None = None) -> None:
        self.config = config if config is not None else PoseGraphConfig()
        self._sim = self.config.similarity
        self._init: dict[int, tuple[np.ndarray, float]] = {}
        self._odom: list[_Edge] = []
        self._loops: list[_Edge] = []
        self._estimate: dict[int, tuple[np.ndarray, float]] = {}
        self._first: int | None = None
        self._n_opt_kfs = 0
        self._n_odom_at_opt = 0
        self._n_loops_at_opt = 0
        self._last: PoseGraphResult | None = None
        self._graph = gtsam.NonlinearFactorGraph()
        self._loop_factor_idx: list[int] = []
        self._loop_base: list[gtsam.NonlinearFactor] = []
        self._values: gtsam.Values | None = None
        self._isam: gtsam.ISAM2 | None = None
        self._n_factors_in_isam = 0
        self._n_kfs_in_isam = 0
        self._isam_keys = gtsam.KeyVector()
        self._isam_kfs: list[int] = []
        self._isam_row_of_key: dict[int, int] = {}
        self._delta = np.zeros((0, 7 if self.config.similarity else 6))
        self._factor_err = np.zeros(0)
        self._factor_kfs: list[tuple[int, ...]] = []
        self._factors_of: dict[int, list[int]] = {}
        self._loop_of_factor: dict[int, int] = {}
        self._weights = np.ones(0)
        self._row: dict[int, int] = {}
        self._buf_T = np.zeros((0, 4, 4))
        self._buf_s = np.zeros(0)
        self._rows_ascending = True
        self._order_row: dict[int, int] = {}
        self._max_row_kf = -1
        self._init_order: list[int] = []
        self._n_init_seen = 0
        self._n_propagated = 0
        self._pending_odom: list[_Edge] = []
        self._uf: dict[int, int] = {}
        self._n_checked = 0

    # ------------------------------------------------------------------ building

    @property
    def kf_ids(self) -> tuple[int, ...]:
        """Keyframes in the graph, ascending."""
        return tuple(sorted(self._init))

    @property
    def n_loops(self) -> int:
        """Loop factors added."""
        return len(self._loops)

    def add_keyframe(self, kf_id: int, T_world_kf: np.ndarray, *, scale: float = 1.0) -> None:
        """Add a keyframe variable with an initial pose (and Sim(3) scale).

        The first keyframe added gets the prior. Later initial poses are used only when the keyframe
        cannot be reached through odometry from an already estimated keyframe.

        Raises:
            OptimizeError: Duplicate id, invalid pose or non-positive scale.
        """
        kf_id = int(kf_id)
        if kf_id in self._init:
            raise OptimizeError(f"keyframe {kf_id} added twice")
        T = self._checked(T_world_kf, f"keyframe {kf_id} initial pose")
        if not (np.isfinite(scale) and scale > 0):
            raise OptimizeError(f"keyframe {kf_id}: scale must be positive and finite, got {scale!r}")
        self._init[kf_id] = (T, float(scale))
        self._init_order.append(kf_id)
        self._uf[kf_id] = kf_id
        if self._first is None:
            self._first = kf_id
            self._add_factor(self._prior(T, float(scale)), (kf_id,))

    def add_odometry(
        self,
        kf_a: int,
        kf_b: int,
        T_a_b: np.ndarray,
        *,
        scale_ab: float = 1.0,
        sigmas: np.ndarray | None = None,
        information: np.ndarray | None = None,
    ) -> int:
        """Add an odometry (tracking) constraint ``T_a_b`` (pose of ``b`` in ``a``'s frame).

        Args:
            kf_a: Reference keyframe.
            kf_b: Constrained keyframe.
            T_a_b: 4×4 rigid relative pose (metres).
            scale_ab: Relative Sim(3) scale (ignored for SE(3)).
            sigmas: 6 (SE(3): rot rad ×3, trans m ×3) or 7 (Sim(3): + log-scale) standard deviations;
                the configured defaults when omitted.
            information: 6×6 information matrix of ``T_a_b`` (tangent [rotation, translation], right
                perturbation ``T_a_b · Exp(ε)``), e.g. the tracker's; replaces ``sigmas``. For
                Sim(3) the log-scale keeps its sigma.

        Returns:
            The odometry factor's index.
        """
        edge = self._edge(kf_a, kf_b, T_a_b, scale_ab, sigmas, loop=False, information=information)
        self._odom.append(edge)
        self._union(edge.kf_a, edge.kf_b)
        self._add_factor(self._between(edge, self._edge_noise(edge)), (edge.kf_a, edge.kf_b))
        return len(self._odom) - 1

    def add_loop(
        self,
        kf_a: int,
        kf_b: int,
        T_a_b: np.ndarray,
        *,
        scale_ab: float = 1.0,
        sigmas: np.ndarray | None = None,
        information: np.ndarray | None = None,
    ) -> int:
        """Add a loop constraint from a verified candidate (same conventions as :meth:`add_odometry`;
        ``information`` is e.g. the verification's inlier geometry).

        Returns:
            The loop's index (its position in :attr:`PoseGraphResult.loops`).
        """
        edge = self._edge(kf_a, kf_b, T_a_b, scale_ab, sigmas, loop=True, information=information)
        self._loops.append(edge)
        self._union(edge.kf_a, edge.kf_b)
        base = self._edge_noise(edge)
        idx = int(self._graph.size())
        self._loop_factor_idx.append(idx)
        self._loop_of_factor[idx] = len(self._loops) - 1
        self._add_factor(self._between(edge, self._robust(base)), (edge.kf_a, edge.kf_b))
        self._loop_base.append(self._between(edge, base))
        self._weights = np.append(self._weights, 1.0)
        return len(self._loops) - 1

    def pose_estimate(self, kf_id: int) -> np.ndarray:
        """Current ``T_world_kf`` (the last solution, odometry-propagated for newer keyframes)."""
        kf_id = int(kf_id)
        if kf_id not in self._init:
            raise OptimizeError(f"keyframe {kf_id} is not in the graph")
        est = self._propagated()
        return est[kf_id][0].copy()

    # ------------------------------------------------------------------ solving

    def optimize(self) -> PoseGraphResult:
        """Optimise all keyframe poses (closed form for pure chain extensions, batch otherwise).

        Raises:
            OptimizeError: The graph is empty or a keyframe is not connected to the first one.
        """
        if self._first is None:
            raise OptimizeError("optimize: the pose graph has no keyframes")
        self._check_connected()
        est = self._propagated()
        new_kfs = self._init_order[self._n_opt_kfs :]
        new_set = set(new_kfs)
        new_odom = self._odom[self._n_odom_at_opt :]
        last = self._last
        chain_only = (
            last is not None
            and len(self._loops) == self._n_loops_at_opt
            and len(new_odom) == len(new_kfs)
            and all(e.kf_b in new_set for e in new_odom)
            and len({e.kf_b for e in new_odom}) == len(new_odom)
        )
        if self._values is None:
            self._values = gtsam.Values()
        for k in new_kfs:
            T, sc = est[k]
            self._values.insert(X(k), _to_gtsam(T, sc, self._sim))
        n_loops_before = self._n_loops_at_opt
        self._n_opt_kfs = len(self._init_order)
        self._n_odom_at_opt = len(self._odom)
        self._n_loops_at_opt = len(self._loops)
        if self.config.solver is Solver.ISAM2 and not (chain_only and last is not None):
            return self._isam2_step(est, loops_added=len(self._loops) > n_loops_before)
        if self.config.solver is Solver.WINDOW and not (chain_only and last is not None):
            return self._window_step(est)
        if chain_only and last is not None:
            # Each new keyframe hangs on one odometry factor: composing it has zero residual and
            # leaves the optimum of the rest unchanged.
            if new_kfs and min(new_kfs) > last.kf_ids[-1] and new_kfs == sorted(new_kfs):
                ids = last.kf_ids + tuple(new_kfs)
                T_all = np.concatenate([last.T_world_kf, np.stack([est[k][0] for k in new_kfs])])
                s_all = np.concatenate([last.scale, np.array([est[k][1] for k in new_kfs])])
            else:
                ids, T_all, s_all = self._stacked(est)
            res = PoseGraphResult(
                ids, T_all, s_all, last.loops, 0, last.error_after, last.error_after, tuple(sorted(new_kfs))
            )
            self._last = res
            return res
        error_before = float(self._graph.error(self._values))
        values, iterations, weights, eval_graph = self._solve(self._graph, self._values)
        error_after = float(eval_graph.error(values))
        self._values = values
        self._estimate = est = self._estimates_from(values)
        reports = tuple(
            LoopFactorReport(
                i,
                e.kf_a,
                e.kf_b,
                float(weights[i]),
                float(weights[i]) >= self.config.loop_reject_weight,
                2.0 * float(self._loop_base[i].error(values)),
            )
            for i, e in enumerate(self._loops)
        )
        ids, T_all, s_all = self._stacked(est)
        res = PoseGraphResult(ids, T_all, s_all, reports, iterations, error_before, error_after, ids)
        self._last = res
        return res

    def _isam2_step(self, est: dict[int, tuple[np.ndarray, float]], *, loops_added: bool) -> PoseGraphResult:
        """Incremental update: the factors and keyframes not yet in ISAM2 go in; then only the keyframes
        whose estimate moved are read back, and only the factors touching them are re-evaluated."""
        c = self.config
        if self._isam is None:
            params = gtsam.ISAM2Params()
            params.setRelinearizeThreshold(c.isam2_relinearize_threshold)
            params.relinearizeSkip = 1
            self._isam = gtsam.ISAM2(params)
        assert self._values is not None
        f0, f1 = self._n_factors_in_isam, int(self._graph.size())
        new_factors = gtsam.NonlinearFactorGraph()
        for i in range(f0, f1):
            new_factors.add(self._graph.at(i))
        self._n_factors_in_isam = f1
        new_kfs = self._init_order[self._n_kfs_in_isam :]
        self._n_kfs_in_isam = len(self._init_order)
        new_values = gtsam.Values()
        for k in new_kfs:
            T, sc = est[k]
            new_values.insert(X(k), _to_gtsam(T, sc, self._sim))
            self._isam_row_of_key[int(X(k))] = len(self._isam_kfs)
            self._isam_keys.append(X(k))
            self._isam_kfs.append(k)
        if len(self._factor_err) < f1:
            self._factor_err = np.concatenate([self._factor_err, np.zeros(f1 - len(self._factor_err))])
        for i in range(f0, f1):
            self._factor_err[i] = float(self._graph.at(i).error(self._values))
        error_before = float(self._factor_err.sum())
        marked: set[int] = set()
        result = self._isam.update(new_factors, new_values)
        marked.update(int(k) for k in result.getMarkedKeys())
        iterations = 1
        if loops_added:
            for _ in range(c.isam2_extra_updates):
                result = self._isam.update()
                marked.update(int(k) for k in result.getMarkedKeys())
                iterations += 1
        dim = 7 if self._sim else 6
        delta = np.asarray(self._isam.getDelta().vector(self._isam_keys)).reshape(-1, dim)
        n_old = len(self._delta)
        # An estimate is theta ⊕ delta: a keyframe moved iff its delta changed bitwise or its theta
        # may have been relinearised (ISAM2 reports those among its marked keys), or it is new.
        differs = np.any(delta[:n_old].view(np.uint64) != self._delta.view(np.uint64), axis=1)
        rows = set(np.flatnonzero(differs).tolist())
        rows.update(range(n_old, len(delta)))
        key_row = self._isam_row_of_key
        rows.update(key_row[k] for k in marked if k in key_row)
        self._delta = delta
        moved = sorted(self._isam_kfs[r] for r in rows)
        for k in moved:
            v = (
                self._isam.calculateEstimateSimilarity3(X(k))
                if self._sim
                else self._isam.calculateEstimatePose3(X(k))
            )
            self._values.update(X(k), v)
            est[k] = _from_gtsam(v)
        self._estimate = est
        self._set_rows(moved, est)
        touched = sorted({f for k in moved for f in self._factors_of.get(k, ())} | set(range(f0, f1)))
        kernel = self._kernel()
        touched_loops = set()
        for f in touched:
            self._factor_err[f] = float(self._graph.at(f).error(self._values))
            li = self._loop_of_factor.get(f)
            if li is not None:
                touched_loops.add(li)
            if li is not None and kernel is not None:
                d = float(np.sqrt(2.0 * self._loop_base[li].error(self._values)))
                self._weights[li] = float(kernel.weight(d))  # type: ignore[attr-defined]
        error_after = float(self._factor_err.sum())
        reports = self._reports(self._values, touched_loops)
        ids, T_all, s_all = self._rows_result()
        res = PoseGraphResult(ids, T_all, s_all, reports, iterations, error_before, error_after, tuple(moved))
        self._last = res
        return res

    def _window_step(self, est: dict[int, tuple[np.ndarray, float]]) -> PoseGraphResult:
        """LM over a bounded window: the keyframes from ``window_margin_keyframes`` before the oldest
        keyframe of a factor added since the last solve up to the newest are free; keyframes outside it
        that share a factor with it are held by a tight prior at their current estimate (and are not
        read back). Cost and moved set follow the window, not the graph."""
        c = self.config
        assert self._values is not None
        f0, f1 = self._n_factors_in_isam, int(self._graph.size())
        self._n_factors_in_isam = f1
        order_row = self._order_row
        for k in self._init_order[len(order_row) :]:
            order_row[k] = len(order_row)
        new_kfs = {k for f in range(f0, f1) for k in self._factor_kfs[f]}
        lo = max(0, min(order_row[k] for k in new_kfs) - c.window_margin_keyframes) if new_kfs else 0
        free = self._init_order[lo:]
        free_set = set(free)
        factors = sorted({f for k in free for f in self._factors_of.get(k, ())})
        sub = gtsam.NonlinearFactorGraph()
        values = gtsam.Values()
        held: set[int] = set()
        for f in factors:
            sub.add(self._graph.at(f))
            held.update(k for k in self._factor_kfs[f] if k not in free_set)
        for k in free:
            values.insert(X(k), self._values.atSimilarity3(X(k)) if self._sim else self._values.atPose3(X(k)))
        dim = 7 if self._sim else 6
        hold = self._noise(np.full(dim, 1e-6))
        for k in sorted(held):
            v = self._values.atSimilarity3(X(k)) if self._sim else self._values.atPose3(X(k))
            values.insert(X(k), v)
            sub.add(
                gtsam.PriorFactorSimilarity3(X(k), v, hold)
                if self._sim
                else gtsam.PriorFactorPose3(X(k), v, hold)
            )
        error_before = float(sub.error(values))
        opt = gtsam.LevenbergMarquardtOptimizer(sub, values, self._lm_params())
        result = opt.optimize()
        error_after = float(sub.error(result))
        moved = []
        for k in free:
            v = result.atSimilarity3(X(k)) if self._sim else result.atPose3(X(k))
            T, sc = _from_gtsam(v)
            old = est.get(k)
            if k not in self._row or old is None or not (np.array_equal(old[0], T) and old[1] == sc):
                moved.append(k)
            est[k] = (T, sc)
            self._values.update(X(k), v)
        self._estimate = est
        self._set_rows(free, est)
        kernel = self._kernel()
        touched_loops = set()
        for f in factors:
            li = self._loop_of_factor.get(f)
            if li is None:
                continue
            touched_loops.add(li)
            if kernel is not None:
                d = float(np.sqrt(2.0 * self._loop_base[li].error(self._values)))
                self._weights[li] = float(kernel.weight(d))  # type: ignore[attr-defined]
        reports = self._reports(self._values, touched_loops)
        ids, T_all, s_all = self._rows_result()
        res = PoseGraphResult(
            ids, T_all, s_all, reports, int(opt.iterations()), error_before, error_after, tuple(sorted(moved))
        )
        self._last = res
        return res

    def _reports(self, values: gtsam.Values, touched: set[int]) -> tuple[LoopFactorReport, ...]:
        """Loop reports: recomputed for the loops whose factor was re-evaluated, else kept."""
        c = self.config
        last = self._last.loops if self._last is not None else ()
        out = []
        for i, e in enumerate(self._loops):
            if i < len(last) and i not in touched:
                out.append(last[i])
                continue
            w = float(self._weights[i])
            chi2 = 2.0 * float(self._loop_base[i].error(values))
            out.append(LoopFactorReport(i, e.kf_a, e.kf_b, w, w >= c.loop_reject_weight, chi2))
        return tuple(out)

    def _set_rows(self, kfs: list[int], est: dict[int, tuple[np.ndarray, float]]) -> None:
        """Copy estimates into the row buffer (rows in the order keyframes were added)."""
        for k in kfs:
            r = self._row.get(k)
            if r is None:
                r = len(self._row)
                if self._row and k < self._max_row_kf:
                    self._rows_ascending = False
                self._max_row_kf = max(self._max_row_kf, k)
                self._row[k] = r
                if r >= len(self._buf_T):
                    cap = max(16, 2 * len(self._buf_T))
                    T_new = np.zeros((cap, 4, 4))
                    T_new[: len(self._buf_T)] = self._buf_T
                    s_new = np.ones(cap)
                    s_new[: len(self._buf_s)] = self._buf_s
                    self._buf_T, self._buf_s = T_new, s_new
            T, sc = est[k]
            self._buf_T[r] = T
            self._buf_s[r] = sc

    def _rows_result(self) -> tuple[tuple[int, ...], np.ndarray, np.ndarray]:
        n = len(self._row)
        ids = list(self._row)
        if self._rows_ascending:
            return tuple(ids), self._buf_T[:n].copy(), self._buf_s[:n].copy()
        order = np.argsort(np.array(ids), kind="stable")
        return tuple(ids[i] for i in order), self._buf_T[:n][order], self._buf_s[:n][order]

    def _stacked(
        self, est: dict[int, tuple[np.ndarray, float]]
    ) -> tuple[tuple[int, ...], np.ndarray, np.ndarray]:
        ids = tuple(sorted(est))
        return ids, np.stack([est[k][0] for k in ids]), np.array([est[k][1] for k in ids])

    # ------------------------------------------------------------------ internals

    def _checked(self, T: np.ndarray, what: str) -> np.ndarray:
        try:
            return check_T(T, what, tol=1e-5)
        except Exception as exc:
            raise OptimizeError(str(exc)) from None

    def _edge(
        self,
        kf_a: int,
        kf_b: int,
        T_a_b: np.ndarray,
        scale_ab: float,
        sigmas: np.ndarray | None,
        *,
        loop: bool,
        information: np.ndarray | None = None,
    ) -> _Edge:
        kind = "loop" if loop else "odometry"
        kf_a, kf_b = int(kf_a), int(kf_b)
        for k in (kf_a, kf_b):
            if k not in self._init:
                raise OptimizeError(f"{kind} {kf_a}->{kf_b}: keyframe {k} is not in the graph")
        if kf_a == kf_b:
            raise OptimizeError(f"{kind} {kf_a}->{kf_b}: a factor needs two different keyframes")
        T = self._checked(T_a_b, f"{kind} {kf_a}->{kf_b} measurement")
        if not (np.isfinite(scale_ab) and scale_ab > 0):
            raise OptimizeError(f"{kind} {kf_a}->{kf_b}: scale must be positive and finite, got {scale_ab!r}")
        dim = 7 if self._sim else 6
        if sigmas is None:
            c = self.config
            if loop:
                rot, trans, sc = c.loop_sigma_rot_rad, c.loop_sigma_trans_m, c.loop_sigma_log_scale
            else:
                rot, trans, sc = c.odom_sigma_rot_rad, c.odom_sigma_trans_m, c.odom_sigma_log_scale
            sig = np.array([rot] * 3 + [trans] * 3 + ([sc] if self._sim else []), dtype=np.float64)
        else:
            sig = np.asarray(sigmas, dtype=np.float64).reshape(-1)
            if sig.shape != (dim,) or not np.all(np.isfinite(sig)) or np.any(sig <= 0):
                raise OptimizeError(
                    f"{kind} {kf_a}->{kf_b}: sigmas must be {dim} positive numbers, got {sig}"
                )
        info = None
        if information is not None:
            info = np.asarray(information, dtype=np.float64)
            if info.shape != (6, 6) or not np.all(np.isfinite(info)):
                raise OptimizeError(
                    f"{kind} {kf_a}->{kf_b}: information must be a finite 6×6 matrix, got {info.shape}"
                )
            info = 0.5 * (info + info.T)
            if np.linalg.eigvalsh(info)[0] <= 0.0:
                raise OptimizeError(f"{kind} {kf_a}->{kf_b}: information matrix is not positive definite")
            if self._sim:
                full = np.zeros((7, 7))
                full[:6, :6] = info
                full[6, 6] = 1.0 / sig[6] ** 2
                info = full
        return _Edge(kf_a, kf_b, T, float(scale_ab), sig, info)

    def _propagated(self) -> dict[int, tuple[np.ndarray, float]]:
        """Estimates of all keyframes: the last solution, newer keyframes reached by odometry from it
        (else their initial guess). Updates the stored estimate in place (only new keyframes change)."""
        est = self._estimate
        if self._first is not None and self._first not in est:
            est[self._first] = self._init[self._first]
        pending = [e for e in self._odom[self._n_propagated :] if e.kf_b not in est]
        self._n_propagated = len(self._odom)
        progress = True
        while pending and progress:
            progress = False
            rest = []
            for e in pending:
                if e.kf_b in est:
                    continue
                if e.kf_a in est:
                    Ta, sa = est[e.kf_a]
                    if self._sim:
                        T = np.eye(4)
                        T[:3, :3] = Ta[:3, :3] @ e.T_a_b[:3, :3]
                        T[:3, 3] = sa * Ta[:3, :3] @ e.T_a_b[:3, 3] + Ta[:3, 3]
                        est[e.kf_b] = (T, sa * e.scale_ab)
                    else:
                        est[e.kf_b] = (Ta @ e.T_a_b, 1.0)
                    progress = True
                else:
                    rest.append(e)
            pending = rest
        self._pending_odom = pending
        for k in self._init_order[self._n_init_seen :]:
            est.setdefault(k, self._init[k])
        self._n_init_seen = len(self._init_order)
        return est

    def _noise(self, sig: np.ndarray) -> gtsam.noiseModel.Base:
        return gtsam.noiseModel.Diagonal.Sigmas(sig)

    def _edge_noise(self, e: _Edge) -> gtsam.noiseModel.Base:
        if e.information is not None:
            return gtsam.noiseModel.Gaussian.Information(e.information)
        return self._noise(e.sigmas)

    def _add_factor(self, factor: gtsam.NonlinearFactor, kfs: tuple[int, ...]) -> None:
        idx = int(self._graph.size())
        self._graph.add(factor)
        self._factor_kfs.append(kfs)
        for k in kfs:
            self._factors_of.setdefault(k, []).append(idx)

    def _robust(self, base: gtsam.noiseModel.Base) -> gtsam.noiseModel.Base:
        kernel = self._kernel()
        if kernel is None:
            return base
        return gtsam.noiseModel.Robust.Create(kernel, base)

    def _kernel(self) -> object | None:
        c = self.config
        if c.solver not in (Solver.LM, Solver.ISAM2, Solver.WINDOW) or c.loop_kernel is RobustKernel.NONE:
            return None
        m = gtsam.noiseModel.mEstimator
        factories = {
            RobustKernel.HUBER: m.Huber,
            RobustKernel.CAUCHY: m.Cauchy,
            RobustKernel.TUKEY: m.Tukey,
            RobustKernel.GEMAN_MCCLURE: m.GemanMcClure,
            RobustKernel.DCS: m.DCS,
        }
        return factories[c.loop_kernel].Create(c.kernel_k)

    def _between(self, e: _Edge, noise: gtsam.noiseModel.Base) -> gtsam.NonlinearFactor:
        z = _to_gtsam(e.T_a_b, e.scale_ab, self._sim)
        if self._sim:
            return gtsam.BetweenFactorSimilarity3(X(e.kf_a), X(e.kf_b), z, noise)
        return gtsam.BetweenFactorPose3(X(e.kf_a), X(e.kf_b), z, noise)

    def _prior(self, T: np.ndarray, scale: float) -> gtsam.NonlinearFactor:
        c = self.config
        assert self._first is not None
        sig = [c.prior_sigma_rot_rad] * 3 + [c.prior_sigma_trans_m] * 3
        if self._sim:
            sig.append(c.prior_sigma_log_scale)
            noise = self._noise(np.array(sig))
            return gtsam.PriorFactorSimilarity3(X(self._first), _to_gtsam(T, scale, True), noise)
        return gtsam.PriorFactorPose3(X(self._first), _to_gtsam(T, scale, False), self._noise(np.array(sig)))

    def _estimates_from(self, values: gtsam.Values) -> dict[int, tuple[np.ndarray, float]]:
        if not self._sim:
            rows = gtsam.utilities.extractPose3(values)
            ids = sorted(self._init)
            out = {}
            for k, row in zip(ids, rows, strict=True):
                T = np.eye(4)
                T[:3, :3] = row[:9].reshape(3, 3)
                T[:3, 3] = row[9:]
                out[k] = (T, 1.0)
            return out
        return {k: _from_gtsam(values.atSimilarity3(X(k))) for k in self._init}

    def _find(self, k: int) -> int:
        uf = self._uf
        root = k
        while uf[root] != root:
            root = uf[root]
        while uf[k] != root:
            uf[k], k = root, uf[k]
        return root

    def _union(self, a: int, b: int) -> None:
        ra, rb = self._find(a), self._find(b)
        if ra != rb:
            self._uf[max(ra, rb)] = min(ra, rb)

    def _check_connected(self) -> None:
        """Every keyframe added since the last check must be connected to the first keyframe."""
        assert self._first is not None
        root = self._find(self._first)
        new = self._init_order[self._n_checked :]
        missing = [k for k in new if self._find(k) != root]
        if missing:
            raise OptimizeError(
                f"optimize: keyframes {missing[:10]} are not connected to the first keyframe {self._first}"
            )
        self._n_checked = len(self._init_order)

    def _lm_params(self) -> gtsam.LevenbergMarquardtParams:
        c = self.config
        p = gtsam.LevenbergMarquardtParams()
        p.setMaxIterations(c.max_iterations)
        p.setRelativeErrorTol(c.relative_error_tol)
        p.setAbsoluteErrorTol(c.absolute_error_tol)
        return p

    def _solve(
        self, graph: gtsam.NonlinearFactorGraph, values: gtsam.Values
    ) -> tuple[gtsam.Values, int, np.ndarray, gtsam.NonlinearFactorGraph]:
        """Returns the solution, iterations, loop weights and the graph its error is reported on."""
        c = self.config
        loop_idx = self._loop_factor_idx
        if c.solver is Solver.LM:
            opt = gtsam.LevenbergMarquardtOptimizer(graph, values, self._lm_params())
            result = opt.optimize()
            return result, int(opt.iterations()), self._kernel_weights(result), graph
        params = gtsam.GncLMParams(self._lm_params())
        params.setLossType(gtsam.GncLossType.TLS if c.solver is Solver.GNC_TLS else gtsam.GncLossType.GM)
        loops = set(loop_idx)
        params.setKnownInliers([i for i in range(int(graph.size())) if i not in loops])
        opt = gtsam.GncLMOptimizer(graph, values, params)
        opt.setInlierCostThresholdsAtProbability(c.gnc_inlier_probability)
        result = opt.optimize()
        all_w = np.asarray(opt.getWeights(), dtype=np.float64)
        kept = self._weighted(graph, all_w)
        # GNC does not expose its iteration count: a final LM polish on the kept factors reports one.
        polish = gtsam.LevenbergMarquardtOptimizer(kept, result, self._lm_params())
        result = polish.optimize()
        weights = all_w[loop_idx] if loop_idx else np.ones(0)
        return result, int(polish.iterations()), weights, kept

    @staticmethod
    def _weighted(graph: gtsam.NonlinearFactorGraph, weights: np.ndarray) -> gtsam.NonlinearFactorGraph:
        """The graph without the factors GNC gave a weight of at most 0.5 (TLS weights end at 0 or 1)."""
        out = gtsam.NonlinearFactorGraph()
        for i in range(int(graph.size())):
            if weights[i] > 0.5:
                out.add(graph.at(i))
        return out

    def _kernel_weights(self, values: gtsam.Values) -> np.ndarray:
        """IRLS weight of each loop factor's kernel at the solution (1 without a kernel)."""
        kernel = self._kernel()
        out = np.ones(len(self._loops))
        if kernel is None:
            return out
        for i, base in enumerate(self._loop_base):
            d = float(np.sqrt(2.0 * base.error(values)))
            out[i] = float(kernel.weight(d))  # type: ignore[attr-defined]
        return out

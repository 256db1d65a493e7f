"""PNG plots of a benchmark suite (matplotlib, Agg backend: no display needed).

* :func:`plot_ate_success`: cumulative ATE success curve over 0–60 mm, one curve per variant (the paper's
  localization figure): the fraction of sequences whose ATE RMSE is at most the threshold;
* :func:`plot_trajectories`: x–y (top-down) of the aligned estimates against the ground truth, per sequence;
* :func:`plot_runtime`: mean ms/frame per stage and variant;
* :func:`plot_perturbation`: recall against the perturbation level, one line per perturbation kind.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")

import matplotlib.pyplot as plt
import numpy as np

__all__ = [
    "plot_ate_success",
    "plot_perturbation",
    "plot_runtime",
    "plot_trajectories",
    "write_suite_plots",
]

_DPI = 130
_STAGE_ORDER = ("track", "perceive", "lift", "map", "loop", "optimize")


def _colors(n: int) -> list[Any]:
    """``n`` distinct colours: tab10 up to 10, tab20 up to 20 (then repeating)."""
    if n <= 10:
        cmap = plt.get_cmap("tab10")
        return [cmap(i) for i in range(n)]
    cmap = plt.get_cmap("tab20")
    return [cmap(i % 20) for i in range(n)]


def _save(fig: Any, path: Path) -> Path:
    fig.savefig(path, dpi=_DPI, bbox_inches="tight", facecolor="white")
    plt.close(fig)
    return path


def plot_ate_success(
    curves: Mapping[str, Sequence[float]],
    thresholds_mm: Sequence[float],
    path: Path,
    *,
    odometry: Mapping[str, Sequence[float]] | None = None,
    auc: Mapping[str, float] | None = None,
    n_sequences: int | None = None,
) -> Path:
    """Cumulative success (fraction of sequences with ATE RMSE ≤ threshold) per variant.

    Args:
        curves: Variant → success fraction at each threshold (loop-closed trajectory).
        thresholds_mm: The thresholds (mm).
        path: PNG to write.
        odometry: Optional variant → success of the odometry-only trajectory (drawn dashed).
        auc: Optional variant → normalised area under the curve (shown in the legend).
        n_sequences: Sequences per variant (shown in the title).
    """
    fig, ax = plt.subplots(figsize=(6.4, 4.4))
    x = np.asarray(thresholds_mm, dtype=float)
    for color, (name, ys) in zip(_colors(len(curves)), curves.items(), strict=True):
        label = name if auc is None or name not in auc else f"{name} (AUC {auc[name]:.2f})"
        ax.step(x, 100.0 * np.asarray(ys), where="post", color=color, lw=2.2, label=label)
        if odometry and name in odometry:
            ax.step(
                x, 100.0 * np.asarray(odometry[name]), where="post", color=color, lw=1.2, ls="--", alpha=0.8
            )
    if odometry:
        ax.plot([], [], color="grey", lw=1.2, ls="--", label="(dashed: odometry only)")
    ax.set_xlim(float(x[0]), float(x[-1]))
    ax.set_ylim(-2, 102)
    ax.set_xlabel("ATE RMSE threshold (mm)")
    ax.set_ylabel("sequences with ATE ≤ threshold (%)")
    title = "Cumulative ATE success"
    if n_sequences:
        title += f" ({n_sequences} sequences per variant)"
    ax.set_title(title)
    ax.grid(True, alpha=0.3)
    ax.legend(loc="lower right", fontsize=8, framealpha=0.9)
    return _save(fig, path)


def plot_trajectories(sequences: Sequence[Mapping[str, Any]], path: Path, *, max_cols: int = 5) -> Path:
    """Top-down (x–y) trajectories: ground truth in black, each variant's aligned estimate in colour.

    Args:
        sequences: One mapping per sequence: ``title``, ``ground_truth`` (N×3 positions) and
            ``estimates`` (variant → M×3 positions, already aligned to the ground truth).
        path: PNG to write.
        max_cols: Subplots per row.
    """
    n = max(1, len(sequences))
    cols = min(max_cols, n)
    rows = math.ceil(n / cols)
    fig, axes = plt.subplots(
        rows, cols, figsize=(3.2 * cols + 0.4, 3.1 * rows + 0.9), squeeze=False, layout="constrained"
    )
    names = list(dict.fromkeys(v for s in sequences for v in s.get("estimates", {})))
    colors = dict(zip(names, _colors(len(names)), strict=True))
    for ax in axes.flat[n:]:
        ax.axis("off")
    for ax, seq in zip(axes.flat, sequences, strict=False):
        gt = np.asarray(seq["ground_truth"], dtype=float).reshape(-1, 3)
        ax.plot(gt[:, 0], gt[:, 1], color="black", lw=2.6, alpha=0.45)
        for name, xyz in seq.get("estimates", {}).items():
            e = np.asarray(xyz, dtype=float).reshape(-1, 3)
            ax.plot(e[:, 0], e[:, 1], color=colors[name], lw=1.1)
        if len(gt):
            ax.plot(gt[0, 0], gt[0, 1], "o", color="black", ms=4)
        ax.set_title(str(seq.get("title", "")), fontsize=9)
        ax.set_aspect("equal", adjustable="datalim")
        ax.tick_params(labelsize=7)
        ax.grid(True, alpha=0.3)
    handles = [plt.Line2D([], [], color="black", lw=2.6, alpha=0.45, label="ground truth")]
    handles += [plt.Line2D([], [], color=colors[v], lw=1.5, label=v) for v in names]
    handles += [plt.Line2D([], [], color="black", marker="o", ls="", ms=4, label="start")]
    fig.legend(
        handles=handles, loc="outside lower center", ncol=min(7, len(handles)), fontsize=8, frameon=False
    )
    fig.suptitle(
        "Keyframe trajectories, top-down x–y in metres (estimates Sim(3)-aligned to the ground truth)",
        fontsize=10,
    )
    return _save(fig, path)


def plot_runtime(runtime: Mapping[str, Mapping[str, float]], path: Path) -> Path:
    """Grouped bars: mean ms/frame of each stage (x) for each variant (colour).

    Args:
        runtime: Variant → stage → mean ms/frame.
        path: PNG to write.
    """
    stages = sorted(
        {st for t in runtime.values() for st in t},
        key=lambda s: (_STAGE_ORDER.index(s) if s in _STAGE_ORDER else len(_STAGE_ORDER), s),
    )
    names = list(runtime)
    fig, ax = plt.subplots(figsize=(max(6.4, 1.3 * len(stages) * max(1, len(names)) / 2.5), 4.2))
    width = 0.8 / max(1, len(names))
    x = np.arange(len(stages))
    top = max((v for t in runtime.values() for v in t.values()), default=1.0)
    for i, (name, color) in enumerate(zip(names, _colors(len(names)), strict=True)):
        ys = [runtime[name].get(st, 0.0) for st in stages]
        bars = ax.bar(x + (i - (len(names) - 1) / 2) * width, ys, width * 0.95, color=color, label=name)
        for b, y in zip(bars, ys, strict=True):
            if y > 0:
                text = f"{y:.0f}" if y >= 10 else f"{y:.1f}"
                ax.text(
                    b.get_x() + b.get_width() / 2, y + 0.01 * top, text, ha="center", va="bottom", fontsize=7
                )
    ax.set_xticks(x, stages)
    ax.set_ylabel("mean ms / frame")
    ax.set_ylim(0, top * 1.15 if top > 0 else 1)
    ax.set_title("Runtime per module")
    ax.grid(True, axis="y", alpha=0.3)
    ax.legend(fontsize=8)
    return _save(fig, path)


def plot_perturbation(
    panels: Sequence[tuple[str, Mapping[str, Mapping[float, float | None]]]], path: Path
) -> Path:
    """Recall (%) against the perturbation level (% of nodes), one line per kind, one panel per metric.

    Args:
        panels: (panel title, kind → level → recall in [0, 1] or None) per panel.
        path: PNG to write.
    """
    cols = min(2, max(1, len(panels)))
    rows = math.ceil(len(panels) / cols)
    fig, axes = plt.subplots(rows, cols, figsize=(5.0 * cols, 3.6 * rows), squeeze=False)
    for ax in axes.flat[len(panels) :]:
        ax.axis("off")
    kinds = list(dict.fromkeys(k for _t, series in panels for k in series))
    colors = dict(zip(kinds, _colors(len(kinds)), strict=True))
    styles = dict(
        zip(kinds, [("o", "-"), ("s", "--"), ("^", "-."), ("D", ":"), ("v", "-")] * 4, strict=False)
    )
    for ax, (title, series) in zip(axes.flat, panels, strict=False):
        for kind, pts in series.items():
            lv = sorted(pts)
            ys = [np.nan if pts[v] is None else 100.0 * float(pts[v]) for v in lv]  # type: ignore[arg-type]
            marker, ls = styles[kind]
            ax.plot(
                [100.0 * v for v in lv],
                ys,
                marker=marker,
                ls=ls,
                color=colors[kind],
                lw=1.7,
                ms=5,
                label=kind,
                alpha=0.9,
            )
        ax.set_title(title, fontsize=9)
        ax.set_xlabel("perturbed (% of nodes / edges)")
        ax.set_ylabel("recall (%)")
        ax.set_ylim(-3, 103)
        ax.grid(True, alpha=0.3)
    axes.flat[0].legend(fontsize=7, loc="lower left")
    fig.suptitle("GT perturbation study", fontsize=10)
    fig.tight_layout()
    return _save(fig, path)


def write_suite_plots(
    out_dir: Path, results: Mapping[str, Any], trajectories: Sequence[Mapping[str, Any]]
) -> list[str]:
    """Write the suite's plots that have data; returns the file names written.

    Args:
        out_dir: Results directory.
        results: The harness's ``results`` dict (``summary``, ``perturbation``, ``suite``).
        trajectories: Per sequence: ``title``, ``ground_truth`` and ``estimates`` (see :func:`plot_trajectories`).
    """
    from fslam.bench.aggregate import ATE_THRESHOLDS_MM

    out_dir = Path(out_dir)
    written: list[str] = []
    evaluations = results["suite"]["evaluations"]
    summary = results["summary"]
    if "ate" in evaluations and summary["ate"]:
        ate = summary["ate"]
        if any(a["valid"] for a in ate.values()):
            plot_ate_success(
                {v: a["success_curve"] for v, a in ate.items()},
                ATE_THRESHOLDS_MM,
                out_dir / "ate_success.png",
                odometry={v: a["odometry_success_curve"] for v, a in ate.items()},
                auc={v: a["auc_60mm"] for v, a in ate.items()},
                n_sequences=max(a["sequences"] for a in ate.values()),
            )
            written.append("ate_success.png")
        if trajectories:
            plot_trajectories(trajectories, out_dir / "trajectories.png")
            written.append("trajectories.png")
    if "runtime" in evaluations:
        rt = {v: t["ms_per_frame"] for v, t in summary["runtime"].items() if t["ms_per_frame"]}
        if rt:
            plot_runtime(rt, out_dir / "runtime.png")
            written.append("runtime.png")
    pert = results.get("perturbation")
    if pert and pert["table"]:
        panels = []
        for profile, what, k, metric, title in (
            ("openfungraph", "nodes", "3", "overall", "openfungraph: Overall Nodes R@3"),
            ("openfungraph", "triplets", "5", "overall", "openfungraph: Overall Triplets R@5"),
            ("hhofg", "nodes", "3", "overall", "hhofg: Overall Nodes R@3"),
            ("hhofg", "triplets", "5", "overall", "hhofg: Overall Triplets R@5"),
        ):
            series: dict[str, dict[float, float | None]] = {}
            for kind, levels in pert["table"].items():
                for lv, entry in levels.items():
                    a = entry["profiles"].get(profile)
                    if a and k in a[what]:
                        series.setdefault(kind, {})[float(lv)] = a[what][k].get(metric)
            if series:
                panels.append((title, series))
        if panels:
            plot_perturbation(panels, out_dir / "perturbation.png")
            written.append("perturbation.png")
    return written

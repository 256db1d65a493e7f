"""Suites of ``fslam bench`` built on the harness: ``synthetic``, ``quick`` and ``eval``.

* ``synthetic``: ``benchmarks/suites/synthetic.toml`` (presets × seeds × variants, the committed issue-5
  results);
* ``quick``: ``benchmarks/suites/quick.toml`` (a tiny smoke version for tests and CI);
* ``eval``: the graph evaluator's time per scene (:func:`fslam.eval.graph_bench.bench_evaluator`).
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import Any

from fslam.bench.executor import ExecutorSpec
from fslam.bench.harness import Progress, run_toml_suite
from fslam.bench.suites import write_results

__all__ = ["evaluator", "quick", "synthetic"]


def _quiet(_s: str) -> None:
    """Print nothing."""


def synthetic(
    out_dir: Path,
    *,
    quick: bool = False,
    say: Callable[[str], None] = _quiet,
    progress: Progress | None = None,
    executor: ExecutorSpec | None = None,
) -> Path:
    """The ``synthetic`` suite (``--quick``: its ``[quick]`` subset)."""
    return run_toml_suite("synthetic", out_dir, quick=quick, say=say, progress=progress, executor=executor)


def quick(
    out_dir: Path,
    *,
    quick: bool = False,
    say: Callable[[str], None] = _quiet,
    progress: Progress | None = None,
    executor: ExecutorSpec | None = None,
) -> Path:
    """The ``quick`` smoke suite (already tiny; ``--quick`` changes nothing)."""
    return run_toml_suite("quick", out_dir, quick=quick, say=say, progress=progress, executor=executor)


def evaluator(out_dir: Path, *, quick: bool = False, say: Callable[[str], None] = _quiet) -> Path:
    """The ``eval`` suite: evaluator time per scene and profile on a seeded kitchen-size scene."""
    from fslam.eval.graph_bench import bench_evaluator

    repeats = 3 if quick else 15
    say(f"evaluator: {repeats} repetitions per profile")
    r = bench_evaluator(repeats=repeats)
    results: dict[str, Any] = r.to_dict()
    for p, s in r.per_scene_s.items():
        say(f"{p}: {1e3 * s:.1f} ms per scene (median)")
    return write_results(
        Path(out_dir), "eval", results, _markdown(results), config={"quick": quick, "repeats": repeats}
    )


def _markdown(r: dict[str, Any]) -> str:
    lines = [
        "Time of one graph evaluation (node and triplet Recall@K, all K values of the profile) of a seeded, "
        f"kitchen-size synthetic scene: {r['n_gt_nodes']} ground-truth nodes with {r['n_gt_relations']} relations "
        f"against a prediction of {r['n_pred_nodes']} nodes and {r['n_pred_edges']} edges (jittered boxes, "
        "synonym labels, a few dropped nodes; `fslam.eval.graph_bench.kitchen_scene`). Vocabularies: "
        f"{r['label_vocabulary']} labels, {r['relation_vocabulary']} relation texts.",
        "",
        f"Text encoders: labels `{r['label_encoder']}`, relations `{r['relation_encoder']}`.",
        "",
        "| profile | median ms / scene | fastest ms / scene | repetitions |",
        "|---|---|---|---|",
    ]
    for p, s in r["per_scene_s"].items():
        lines.append(f"| {p} | {1e3 * s:.1f} | {1e3 * r['per_scene_min_s'][p]:.1f} | {r['repeats']} |")
    lines += [
        "",
        "Each repetition clears the query-embedding cache, so the predicted labels and relation texts are "
        "encoded anew (the per-scene cost); the vocabulary embeddings stay cached, as in a dataset run.",
        "",
        "| one-off cost | seconds |",
        "|---|---|",
        f"| loading the encoders | {r['encoder_load_s']:.2f} |",
        f"| encoding the vocabularies (first evaluation minus a warm one) | {r['vocabulary_encode_s']:.2f} |",
        "",
    ]
    return "\n".join(lines)

"""Suite files (``benchmarks/suites/<name>.toml``): finding them and parsing them into :class:`SuiteSpec`.

The format is in ``docs/benchmarks.md``.
"""

from __future__ import annotations

import dataclasses
import tomllib
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import fslam
from fslam.bench.evaluate import DEFAULT_EVALUATIONS, EVALUATIONS, _eval_config
from fslam.bench.perturb import PerturbConfig
from fslam.bench.suites import BenchError
from fslam.errors import FslamError

__all__ = ["PresetSpec", "SuiteSpec", "VariantSpec", "find_suite", "load_suite", "suite_dirs"]


#: Row groups of the graph tables by pose setting.
_POSE_GROUP = {"gt": "GT pose", "estimated": "Estimated pose"}


@dataclass(frozen=True)
class PresetSpec:
    """A recording preset of a suite.

    Attributes:
        name: Name in tables and sequence ids.
        recorder: A recording preset (``recorders/<name>.toml``) by name, or a preset file path.
        sets: ``--set`` overrides for this preset (after the suite's).
        description: One line for the README.
    """

    name: str
    recorder: str
    sets: tuple[str, ...] = ()
    description: str = ""


@dataclass(frozen=True)
class VariantSpec:
    """One way to obtain a log from a recording.

    Attributes:
        name: Name in tables (the "Method" column).
        label: Longer description for the README.
        replay: False: evaluate the recording itself; True: replay it with the settings below.
        from_stage: First recomputed stage (empty: a recipe's ``[replay] from``, else the replay default).
        recipes: Replay recipes (``replays/<name>.toml`` by name, or paths).
        sets: ``--set`` overrides of the replay.
        pose_setting: ``gt`` (graph metrics without alignment: the run used ground-truth poses) or
            ``estimated`` (aligned with the ATE Sim(3)); also the row group of the graph tables.
        group: Row group of the graph tables (empty: "GT pose" / "Estimated pose" from ``pose_setting``),
            e.g. to tell two drift levels of the estimated pose apart.
    """

    name: str
    label: str = ""
    replay: bool = True
    from_stage: str = ""
    recipes: tuple[str, ...] = ()
    sets: tuple[str, ...] = ()
    pose_setting: str = "estimated"
    group: str = ""

    def to_dict(self) -> dict[str, Any]:
        """Plain dict (``group`` only when set)."""
        d = dataclasses.asdict(self)
        if not self.group:
            del d["group"]
        return d

    def group_label(self) -> str:
        """The row group of the graph tables."""
        return self.group or _POSE_GROUP[self.pose_setting]


@dataclass(frozen=True)
class SuiteSpec:
    """A parsed benchmark suite.

    Attributes:
        name: Suite name (results go to ``benchmarks/results/<name>/``).
        path: The TOML file.
        description: What the suite measures (README).
        presets: Recording presets.
        seeds: Seeds; each is written to every key of ``seed_keys``.
        seed_keys: Config keys a seed sets (default ``run.seed`` and ``source.seed``).
        sets: ``--set`` overrides applied to every recording (e.g. a smaller resolution).
        variants: Variants, in table order.
        evaluations: Which of :data:`EVALUATIONS` to run.
        workers: Worker processes (0: ``min(2, cpu count)``).
        cache_dir: Cache directory (empty: ``benchmarks/.cache`` next to the suites folder).
        perturbation: GT perturbation study settings (None: no study).
        quick: True when the ``[quick]`` overrides were applied.
        eval_sets: ``--set`` overrides of the evaluation (``fslam eval``'s keys, e.g.
            ``graph.openfungraph.node_ks=[1,3,10]``).
        graph_per_preset: Also tabulate the graph metrics of each preset (over its seeds).
    """

    name: str
    path: str
    description: str
    presets: tuple[PresetSpec, ...]
    seeds: tuple[int, ...]
    variants: tuple[VariantSpec, ...]
    seed_keys: tuple[str, ...] = ("run.seed", "source.seed")
    sets: tuple[str, ...] = ()
    evaluations: tuple[str, ...] = EVALUATIONS
    workers: int = 0
    cache_dir: str = ""
    perturbation: PerturbConfig | None = None
    quick: bool = False
    eval_sets: tuple[str, ...] = ()
    graph_per_preset: bool = False

    def to_dict(self) -> dict[str, Any]:
        """Plain dict (for ``results.json``; ``eval_sets`` and ``graph_per_preset`` only when set)."""
        extra: dict[str, Any] = {}
        if self.eval_sets:
            extra["eval_sets"] = list(self.eval_sets)
        if self.graph_per_preset:
            extra["graph_per_preset"] = True
        return {
            "name": self.name,
            "path": self.path,
            "description": self.description,
            "presets": [dataclasses.asdict(p) for p in self.presets],
            "seeds": list(self.seeds),
            "seed_keys": list(self.seed_keys),
            "sets": list(self.sets),
            "variants": [v.to_dict() for v in self.variants],
            "evaluations": list(self.evaluations),
            "perturbation": None if self.perturbation is None else self.perturbation.to_dict(),
            "quick": self.quick,
            **extra,
        }


def suite_dirs() -> list[Path]:
    """Where suites are searched by name: ``./benchmarks/suites``, then the project's."""
    cands = [
        Path.cwd() / "benchmarks" / "suites",
        Path(fslam.__file__).resolve().parent.parent / "benchmarks" / "suites",
    ]
    out: list[Path] = []
    for d in cands:
        if d.is_dir() and d.resolve() not in [o.resolve() for o in out]:
            out.append(d)
    return out


def find_suite(name: str | Path) -> Path:
    """The suite file given by path or by name (``benchmarks/suites/<name>.toml``).

    Raises:
        BenchError: Neither a file nor a known suite name (the message lists the known ones).
    """
    p = Path(name)
    if p.suffix == ".toml":
        if p.is_file():
            return p
        raise BenchError(f"{p}: no such suite file")
    for d in suite_dirs():
        cand = d / f"{name}.toml"
        if cand.is_file():
            return cand
    known = sorted({q.stem for d in suite_dirs() for q in d.glob("*.toml")})
    raise BenchError(f"no suite {str(name)!r} in benchmarks/suites/ (known: {', '.join(known) or 'none'})")


def _check_keys(where: str, table: Mapping[str, Any], allowed: Sequence[str]) -> None:
    unknown = sorted(set(table) - set(allowed))
    if unknown:
        raise BenchError(f"{where}: unknown key(s) {', '.join(unknown)} (allowed: {', '.join(allowed)})")


def _strs(where: str, value: Any) -> tuple[str, ...]:
    if isinstance(value, str) or not isinstance(value, list) or not all(isinstance(v, str) for v in value):
        raise BenchError(f"{where}: expected a list of strings, got {value!r}")
    return tuple(value)


def _preset(where: str, item: Any) -> PresetSpec:
    if isinstance(item, str):
        return PresetSpec(item, item)
    if not isinstance(item, dict):
        raise BenchError(f"{where}: a preset is a recorder name or a table, got {item!r}")
    _check_keys(where, item, ("name", "recorder", "sets", "description"))
    if "recorder" not in item and "name" not in item:
        raise BenchError(f"{where}: a preset table needs 'recorder' (a recorders/ preset name or path)")
    recorder = str(item.get("recorder", item.get("name")))
    return PresetSpec(
        str(item.get("name", Path(recorder).stem)),
        recorder,
        _strs(f"{where}.sets", item.get("sets", [])),
        str(item.get("description", "")),
    )


def _variant(where: str, item: Any) -> VariantSpec:
    if not isinstance(item, dict):
        raise BenchError(f"{where}: a variant is a table, got {item!r}")
    _check_keys(where, item, ("name", "label", "replay", "from", "recipes", "sets", "pose_setting", "group"))
    if "name" not in item:
        raise BenchError(f"{where}: a variant needs a 'name'")
    pose = str(item.get("pose_setting", "estimated"))
    if pose not in ("gt", "estimated"):
        raise BenchError(f"{where}.pose_setting: 'gt' or 'estimated', got {pose!r}")
    replay = bool(item.get("replay", True))
    recipes = _strs(f"{where}.recipes", item.get("recipes", []))
    sets = _strs(f"{where}.sets", item.get("sets", []))
    if not replay and (recipes or sets or item.get("from")):
        raise BenchError(
            f"{where}: 'replay = false' evaluates the recording; it takes no recipes, sets or from"
        )
    return VariantSpec(
        str(item["name"]),
        str(item.get("label", "")),
        replay,
        str(item.get("from", "")),
        recipes,
        sets,
        pose,
        str(item.get("group", "")),
    )


def load_suite(name: str | Path, *, quick: bool = False) -> SuiteSpec:
    """Parse a suite file (by name or path); ``quick`` applies its ``[quick]`` overrides.

    Raises:
        BenchError: A missing file, invalid TOML, an unknown key, or an empty preset / seed / variant list.
    """
    path = find_suite(name)
    try:
        data = tomllib.loads(path.read_text(encoding="utf-8"))
    except tomllib.TOMLDecodeError as exc:
        raise BenchError(f"{path}: invalid TOML ({exc})") from None
    _check_keys(str(path), data, ("suite", "presets", "variants", "perturbation", "quick"))
    head = data.get("suite", {})
    _check_keys(
        f"{path} [suite]",
        head,
        (
            "name",
            "description",
            "seeds",
            "seed_keys",
            "sets",
            "evaluations",
            "workers",
            "cache_dir",
            "eval_sets",
            "graph_per_preset",
        ),
    )
    presets = tuple(_preset(f"{path} presets[{i}]", p) for i, p in enumerate(data.get("presets", [])))
    variants = tuple(_variant(f"{path} variants[{i}]", v) for i, v in enumerate(data.get("variants", [])))
    seeds = head.get("seeds", [0])
    sets = list(_strs(f"{path} suite.sets", head.get("sets", [])))
    workers = int(head.get("workers", 0))
    pert = data.get("perturbation")
    if quick and "quick" in data:
        q = data["quick"]
        _check_keys(f"{path} [quick]", q, ("seeds", "presets", "variants", "sets", "workers", "levels"))
        seeds = q.get("seeds", seeds)
        sets += _strs(f"{path} quick.sets", q.get("sets", []))
        workers = int(q.get("workers", workers))
        if "presets" in q:
            keep = _strs(f"{path} quick.presets", q["presets"])
            presets = tuple(p for p in presets if p.name in keep)
        if "variants" in q:
            keep = _strs(f"{path} quick.variants", q["variants"])
            variants = tuple(v for v in variants if v.name in keep)
        if "levels" in q and pert is not None:
            pert = {**pert, "levels": q["levels"]}
    if not isinstance(seeds, list) or not seeds or not all(isinstance(s, int) for s in seeds):
        raise BenchError(f"{path}: 'seeds' must be a non-empty list of integers, got {seeds!r}")
    if not presets:
        raise BenchError(f"{path}: no presets")
    if not variants:
        raise BenchError(f"{path}: no variants")
    for what, names in (("preset", [p.name for p in presets]), ("variant", [v.name for v in variants])):
        dup = sorted({n for n in names if names.count(n) > 1})
        if dup:
            raise BenchError(f"{path}: {what} name(s) {', '.join(dup)} appear twice")
    evaluations = _strs(f"{path} suite.evaluations", head.get("evaluations", list(DEFAULT_EVALUATIONS)))
    bad = sorted(set(evaluations) - set(EVALUATIONS))
    if bad:
        raise BenchError(f"{path}: unknown evaluation(s) {', '.join(bad)} (known: {', '.join(EVALUATIONS)})")
    eval_sets = _strs(f"{path} suite.eval_sets", head.get("eval_sets", []))
    try:
        _eval_config("estimated", eval_sets)
    except FslamError as exc:
        raise BenchError(f"{path} suite.eval_sets: {exc}") from None
    perturbation = None
    if pert is not None and "perturbation" in evaluations:
        try:
            perturbation = PerturbConfig.from_dict(dict(pert))
        except (ValueError, TypeError) as exc:
            raise BenchError(f"{path} [perturbation]: {exc}") from None
        except BenchError as exc:
            raise BenchError(f"{path} [perturbation]: {exc}") from None
    elif "perturbation" in evaluations:
        perturbation = PerturbConfig()
    return SuiteSpec(
        name=str(head.get("name", path.stem)),
        path=str(path),
        description=str(head.get("description", "")),
        presets=presets,
        seeds=tuple(int(s) for s in seeds),
        variants=variants,
        seed_keys=_strs(f"{path} suite.seed_keys", head.get("seed_keys", ["run.seed", "source.seed"])),
        sets=tuple(sets),
        evaluations=evaluations,
        workers=workers,
        cache_dir=str(head.get("cache_dir", "")),
        perturbation=perturbation,
        quick=quick,
        eval_sets=eval_sets,
        graph_per_preset=bool(head.get("graph_per_preset", False)),
    )

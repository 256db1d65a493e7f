"""The ``fslam`` command line: record, replay, info, repair, diff, why, view, demo, eval, export, config, bench.

Known errors (:class:`~fslam.errors.FslamError`) become one line on stderr and exit code 1 (``diff``
uses 2 for errors, since 1 means "different"); usage errors exit 2.
"""

from __future__ import annotations

import contextlib
import enum
import json
import sys
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Annotated, Any, TypeVar

import click
import typer
from rich.console import Console
from rich.markup import escape
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn
from rich.table import Table
from typer.core import TyperCommand

from fslam import __version__
from fslam.errors import FslamError

__all__ = ["app", "main"]

F = TypeVar("F", bound=Callable[..., Any])

app = typer.Typer(
    name="fslam",
    help="Record, replay, diff and inspect online functional-scene-graph SLAM runs (MCAP logs).",
    no_args_is_help=True,
    add_completion=False,
    rich_markup_mode="rich",
    pretty_exceptions_enable=False,
)
out = Console(highlight=False, soft_wrap=True)
err = Console(stderr=True, highlight=False, soft_wrap=True)


def _fail(exc: FslamError, code: int = 1) -> typer.Exit:
    err.print(f"[bold red]error:[/] {escape(str(exc))}", markup=True, highlight=False)
    return typer.Exit(code)


@contextlib.contextmanager
def _progress(description: str) -> Iterator[Callable[[int, int | None], None]]:
    """A rich progress bar on stderr (only drawn on a terminal)."""
    with Progress(
        TextColumn("{task.description}"),
        BarColumn(),
        MofNCompleteColumn(),
        TimeElapsedColumn(),
        console=err,
        transient=True,
    ) as prog:
        task = prog.add_task(description, total=None)

        def update(done: int, total: int | None) -> None:
            prog.update(task, completed=done, total=total)

        yield update


def _version(value: bool) -> None:
    if value:
        out.print(f"fslam {__version__}")
        raise typer.Exit(0)


@app.callback()
def _root(
    version: Annotated[
        bool, typer.Option("--version", callback=_version, is_eager=True, help="Print the version and exit.")
    ] = False,
) -> None:
    """fslam: a faithful Functional-SLAM (CoRL 2026) built as an offline record/replay log tool."""


def _resolve_recording(spec: str) -> tuple[str, str, list[Any]]:
    """(pipeline, source kind, recipes) for ``fslam record SPEC``."""
    from fslam.errors import ConfigError
    from fslam.pipeline import find_preset, load_recipe, preset_names, source_names

    preset = find_preset(spec)
    if preset is not None:
        recipe = load_recipe(preset)
        pipeline = recipe.preset.get("pipeline")
        source = recipe.preset.get("source")
        if not pipeline or not source:
            raise ConfigError(f"{preset}: a recording preset needs [preset] pipeline and source")
        return str(pipeline), str(source), [recipe]
    from fslam.pipeline import Recipe, get_source

    kind, sep, arg = spec.partition(":")
    if kind in source_names():
        recipes: list[Any] = []
        if sep:
            field = "device" if kind == "camera" else "path"
            recipes.append(Recipe(f"record {spec}", {"source": {field: arg}}, {}, {}))
        return get_source(kind).default_pipeline, kind, recipes
    known = ", ".join(
        preset_names() + [f"{k}:<path>" if k not in ("builtin", "synthetic") else k for k in source_names()]
    )
    raise ConfigError(f"{spec!r} is neither a preset (recorders/*.toml) nor a source kind; known: {known}")


def _stage_list(stages: list[tuple[str, str, Any]]) -> str:
    """``source (live), perceive (live; files tagger, segmenter; simulated LLM), ...``.

    Each stage's ``(back end, kind)`` pairs are grouped by kind, kinds in order of first appearance.
    """

    def kinds(backends: Any) -> str:
        groups: dict[str, list[str]] = {}
        for name, kind in backends:
            groups.setdefault(str(kind), []).append(name)
        return "".join(f"; {k} {', '.join(names)}" for k, names in groups.items())

    return ", ".join(f"{n} ({m}{kinds(b)})" for n, m, b in stages)


@app.command()
def record(
    source: Annotated[
        str, typer.Argument(help="A preset name (recorders/<name>.toml), a preset path, or a source kind.")
    ],
    output: Annotated[Path, typer.Option("-o", "--output", help="Log to write (must not exist).")],
    recipe: Annotated[
        list[Path] | None, typer.Option("--recipe", help="Extra TOML overlay (repeatable).")
    ] = None,
    set_: Annotated[
        list[str] | None, typer.Option("--set", help="Override a config key: key=value (repeatable).")
    ] = None,
    frames: Annotated[int | None, typer.Option("--frames", help="Stop after N frames.")] = None,
) -> None:
    """Record a run live: source, every stage, every external call.

    [bold]Examples[/]

      fslam record demo -o run.mcap

      fslam record synthetic-kitchen -o run.mcap --set run.seed=3

      fslam record tum:path/to/tum_fr3_cabinet -o cabinet.mcap
    """
    from fslam.pipeline import load_recipe
    from fslam.pipeline import record as run_record

    try:
        pipeline, kind, recipes = _resolve_recording(source)
        recipes += [load_recipe(p) for p in recipe or []]
        sets = list(set_ or [])
        if frames is not None:
            sets.append(f"run.max_frames={frames}")
        with _progress(f"record {output.name}") as update:
            result = run_record(
                pipeline_name=pipeline,
                source_name=kind,
                recipes=recipes,
                sets=sets,
                out=output,
                progress=update,
            )
    except FslamError as exc:
        raise _fail(exc) from None
    note = "" if result.status == "complete" else f" ({result.status}; the log is complete)"
    out.print(f"recorded {result.frames} frames to {result.path}{note}")
    out.print("stages: " + _stage_list([(s.name, s.mode.value, s.backends) for s in result.stages]))


@app.command()
def replay(
    log: Annotated[Path, typer.Argument(help="The log to replay.")],
    recipes: Annotated[
        list[Path] | None, typer.Argument(help="Replay recipes (TOML overlays), applied in order.")
    ] = None,
    output: Annotated[
        Path | None, typer.Option("-o", "--output", help="Log to write (must not exist).")
    ] = None,
    set_: Annotated[
        list[str] | None, typer.Option("--set", help="Override a config key: key=value (repeatable).")
    ] = None,
    from_stage: Annotated[
        str | None,
        typer.Option(
            "--from",
            help="First stage to recompute (default: the last recipe's [replay] from, else map when the "
            "pipeline has it, else its first stage).",
        ),
    ] = None,
    standalone: Annotated[
        bool, typer.Option("--standalone", help="Write a full copy instead of an overlay.")
    ] = False,
    cassette: Annotated[
        str | None, typer.Option("--cassette", help="External calls: replay (default), fill or record.")
    ] = None,
    skip_damaged: Annotated[
        bool,
        typer.Option(
            "--skip-damaged",
            help="Skip the frames that damaged chunks cover (recorded in the output's fslam.damage) instead of stopping.",
        ),
    ] = False,
    recompute_all: Annotated[
        bool,
        typer.Option(
            "--recompute-all",
            help="Re-run every stage after --from, also those whose inputs and config are unchanged "
            "(same bytes, slower).",
        ),
    ] = False,
) -> None:
    """Replay a log, recomputing a stage and every later stage whose inputs or config change.

    A later stage whose config section and read inputs are unchanged (the loop stage when the
    functional-topology stream is off, after a mapper change) keeps its recorded outputs, which are
    what it would compute; `--recompute-all` re-runs it anyway.

    [bold]Examples[/]

      fslam replay run.mcap -o same.mcap

      fslam replay run.mcap wo-temporal-edge-posterior -o ablation.mcap

      fslam replay run.mcap --from track --set track.rgbd.kf_min_inliers=80 -o b.mcap
    """
    from fslam.log import open_log
    from fslam.pipeline import load_recipe
    from fslam.pipeline import replay as run_replay
    from fslam.pipeline.config import find_recipe

    if output is None:
        err.print("[bold red]error:[/] missing option -o/--output")
        raise typer.Exit(2)
    try:
        loaded = [load_recipe(find_recipe(str(p))) for p in recipes or []]
        sets = list(set_ or [])
        if cassette is not None:
            sets.append(f"cassette.mode={json.dumps(cassette)}")
        with _progress(f"replay {output.name}") as update:
            result = run_replay(
                log,
                out=output,
                recipes=loaded,
                sets=sets,
                from_stage=from_stage,
                standalone=standalone,
                skip_damaged=skip_damaged,
                recompute_all=recompute_all,
                progress=update,
            )
        damage = open_log(result.path, verify_parents=False).files[0].damage_records if skip_damaged else []
    except FslamError as exc:
        raise _fail(exc) from None
    recomputed = [s.name for s in result.stages if s.mode.value == "replayed"]
    kind = "standalone log" if standalone else "overlay"
    out.print(
        f"replayed {result.frames} frames ({', '.join(recomputed)} recomputed) to {result.path} ({kind})"
    )
    for rec in damage:
        frames = ", ".join(map(str, rec.frames)) or "none"
        out.print(f"skipped {len(rec.frames)} frames ({frames}) for {len(rec.chunks)} damaged chunks:")
        for c in rec.chunks:
            out.print(f"  {c.describe()}", markup=False)


@app.command()
def info(
    log: Annotated[Path, typer.Argument(help="The log.")],
    json_: Annotated[bool, typer.Option("--json", help="Machine-readable output.")] = False,
) -> None:
    """Channels (count, duration and rate of each), duration, stages (live / replayed), overlay chain, truncation.

    [bold]Example[/]

      fslam info run.mcap
    """
    from fslam.log import open_log
    from fslam.log.info import log_info

    try:
        li = log_info(open_log(log))
    except FslamError as exc:
        raise _fail(exc) from None
    if json_:
        out.print_json(json.dumps(li.to_json()))
        return
    state = (
        "[bold red]TRUNCATED[/] — " + li.truncation_note + " (run `fslam repair`)"
        if li.truncated
        else "complete"
    )
    out.print(f"[bold]{li.path}[/]  {li.size_bytes / 1e6:.2f} MB  {state}")
    out.print(
        f"created by fslam {li.fslam_version} ({li.created_by}), pipeline {li.pipeline}, source {li.source.get('kind', '?')}"
    )
    out.print(
        f"{li.frames} frames, {li.message_count} messages, {li.duration_s:.2f} s"
        + (f", end: {li.end_status}" if li.end_status else "")
    )
    out.print("stages: " + _stage_list([(n, m, li.backends.get(n, {}).items()) for n, m in li.stages]))
    if len(li.chain) > 1:
        out.print(
            "overlay chain: "
            + " → ".join(
                f"{p} [{c}{' overlay' if o else ''}{' from ' + s if s else ''}]" for p, c, o, s in li.chain
            )
        )
    table = Table(show_edge=False, pad_edge=False)
    for col in ("topic", "schema", "v", "messages", "seconds", "Hz", "stage", "file"):
        table.add_column(col)
    for c in li.channels:
        table.add_row(
            c.topic,
            c.schema,
            str(c.version or ""),
            str(c.count),
            "" if c.duration_s is None else f"{c.duration_s:.2f}",
            "" if c.rate_hz is None else f"{c.rate_hz:.1f}",
            c.stage,
            Path(c.file).name,
        )
    out.print(table)
    if li.attachments:
        out.print("attachments: " + ", ".join(li.attachments))
    for d in li.damage:
        what = "dropped" if d["by"] == "repair" else "skipped"
        out.print(
            f"[bold yellow]DAMAGED INPUT[/] ({d['by']}): {what} {len(d['chunks'])} chunks; frames not whole: "
            + (", ".join(map(str, d["frames"])) or "none")
            + (" and the end-of-run step" if d["finish_skipped"] else "")
        )
        for c in d["chunks"]:
            out.print(
                f"  {c['file']} byte {c['offset']}: {', '.join(c['topics']) or '?'} "
                f"(frames {c['frames'][0]}–{c['frames'][1]}) — {c['reason']}"
                if c["frames"]
                else f"  {c['file']} byte {c['offset']}: {', '.join(c['topics']) or '?'} — {c['reason']}",
                markup=False,
            )


@app.command()
def repair(
    log: Annotated[
        Path, typer.Argument(help="A truncated log (its recorder was killed) or one with damaged chunks.")
    ],
    output: Annotated[
        Path | None, typer.Option("-o", "--output", help="Repaired log (default: <name>.repaired.mcap).")
    ] = None,
) -> None:
    """Write a complete copy of everything recoverable from a truncated or damaged log (the input is never changed).

    Damaged chunks (CRC mismatch, undecodable) are dropped and listed; every intact chunk is kept.

    [bold]Example[/]

      fslam repair crashed.mcap -o fixed.mcap
    """
    from fslam.log.repair import repair_log

    target = output or log.with_name(f"{log.stem}.repaired.mcap")
    try:
        r = repair_log(log, target)
    except FslamError as exc:
        raise _fail(exc) from None
    what = f"truncated: {r.note}" if r.was_truncated else "was complete"
    out.print(
        f"repaired {r.source} ({what}) → {r.output}: {r.messages} messages on {r.channels} channels, {r.attachments} attachments"
    )
    if r.damaged:
        out.print(f"dropped {len(r.damaged)} damaged chunks:")
        for c in r.damaged:
            out.print(f"  {c.describe()}", markup=False)


@app.command()
def diff(
    a: Annotated[Path, typer.Argument(help="First log.")],
    b: Annotated[Path, typer.Argument(help="Second log.")],
    json_: Annotated[bool, typer.Option("--json", help="Machine-readable output (docs/inspect.md).")] = False,
    ignore: Annotated[
        list[str] | None,
        typer.Option("--ignore", help="Topic pattern to skip (repeatable; default /*/timing)."),
    ] = None,
    at_frame: Annotated[
        int | None,
        typer.Option("--at-frame", help="Compare the graphs of the last snapshots at or before frame N."),
    ] = None,
    match: Annotated[
        str,
        typer.Option(
            "--match",
            help="Node correspondence: auto (lineage ids for replays, else geometry), lineage or geometry.",
        ),
    ] = "auto",
    match_dist: Annotated[
        float,
        typer.Option("--match-dist", help="Geometric correspondence gate: metres between world centroids."),
    ] = 0.3,
    tol: Annotated[
        float, typer.Option("--tol", help="A matched node's geometry changed beyond this many metres.")
    ] = 0.05,
    limit: Annotated[
        int, typer.Option("--limit", help="Rows per table of changes (the JSON is always complete).")
    ] = 20,
    no_metrics: Annotated[
        bool, typer.Option("--no-metrics", help="Skip the metric deltas (no evaluation of either run).")
    ] = False,
    view_out: Annotated[
        Path | None,
        typer.Option(
            "--view",
            help="Also write an .rrd (must not exist) that highlights the differences (docs/inspect.md).",
        ),
    ] = None,
) -> None:
    """Compare two runs: channels, the graph, the first divergent decision, and metric deltas.

    [bold]Channels[/]: the first differing frame per channel (byte for byte). [bold]Graph[/]: the final
    (or `--at-frame`) graphs, nodes matched by lineage id when one run is a replay of the other, else by
    label and world centroid (`--match-dist`); nodes and edges added, removed or changed (label, role,
    parent, stable, geometry beyond `--tol`; edge status, retention and texts). [bold]Decisions[/]: the
    first association, birth, anchor, promotion, merge, deletion, edge or remote commit, or loop decision
    that differs, with both runs' score terms, and the config keys that differ. [bold]Metrics[/]: ATE and
    node / triplet Recall@K of both runs where ground truth exists.

    Exit 0 when identical, 1 when different, 2 on error.

    [bold]Examples[/]

      fslam diff run.mcap replay.mcap

      fslam diff run.mcap ablation.mcap --at-frame 120 --limit 50

      fslam diff seed0.mcap seed1.mcap --match geometry --match-dist 0.2 --json

      fslam diff run.mcap ablation.mcap --view diff.rrd && rerun diff.rrd
    """
    from fslam.diff import GraphDiffConfig, MatchMode, diff_runs
    from fslam.diff.channels import DEFAULT_IGNORE
    from fslam.diff.errors import DiffError
    from fslam.diff.render import diff_renderables
    from fslam.log import open_log

    try:
        try:
            mode = MatchMode(match)
        except ValueError:
            raise DiffError(
                f"--match {match!r}: expected one of {', '.join(m.value for m in MatchMode)}"
            ) from None
        if limit < 0:
            raise DiffError(f"--limit {limit}: must be at least 0")
        if view_out is not None and view_out.exists():
            raise DiffError(f"--view {view_out}: exists; choose another output for the diff recording")
        graph_cfg = GraphDiffConfig(match=mode, match_dist_m=match_dist, tol_m=tol, at_frame=at_frame)
        log_a, log_b = open_log(a), open_log(b)
        result = diff_runs(
            log_a,
            log_b,
            ignore=tuple(ignore) if ignore else DEFAULT_IGNORE,
            graph=graph_cfg,
            metrics=not no_metrics,
        )
        viewed = None
        if view_out is not None:
            from fslam.viz.diff_view import write_diff_rrd

            viewed = write_diff_rrd(result, log_a, log_b, view_out)
    except FslamError as exc:
        raise _fail(exc, code=2) from None
    if json_:
        out.print_json(json.dumps(result.to_json(), allow_nan=False))
    else:
        from rich.measure import Measurement

        unbounded = out.options.update_width(1 << 16)
        for part in diff_renderables(result, limit=limit):
            needed = Measurement.get(out, unbounded, part).maximum
            if needed <= out.width:
                out.print(part)
            else:  # never squash a table's numbers into ellipses: print it at its natural width
                Console(file=out.file, width=needed, highlight=False, soft_wrap=True).print(part)
    if viewed is not None:
        msg = f"wrote {viewed.path} (open with `rerun {viewed.path}`)"
        if json_:
            err.print(msg)
        else:
            out.print(msg)
    raise typer.Exit(0 if result.identical else 1)


_E = TypeVar("_E", bound=enum.Enum)


def _choice(cls: type[_E], value: str, option: str) -> _E:
    """``cls(value)``, or a usage error (exit 2) naming the option and its choices: ``a, b or c``."""
    try:
        return cls(value)
    except ValueError:
        names = [str(m.value) for m in cls]
        expected = names[0] if len(names) == 1 else f"{', '.join(names[:-1])} or {names[-1]}"
        raise typer.BadParameter(f"{value!r}: expected {expected}", param_hint=option) from None


class _WhyKind(enum.StrEnum):
    NODE = "node"
    LOOP = "loop"


@app.command()
def why(
    log: Annotated[Path, typer.Argument(help="The log (overlays resolved).")],
    kind: Annotated[_WhyKind, typer.Argument(help="node or loop.")],
    ident: Annotated[
        str, typer.Argument(metavar="ID", help="Node lineage id (node) or query keyframe id (loop).")
    ],
    json_: Annotated[bool, typer.Option("--json", help="Machine-readable output (docs/inspect.md).")] = False,
    all_rows: Annotated[
        bool, typer.Option("--all", help="node: list every gated association row (default: grouped by gate).")
    ] = False,
) -> None:
    """Why a node or a loop decision is the way it is, read back from the log's decision channels.

    [bold]node ID[/]: the birth observation, every association row the node was a candidate of (won, lost
    or gated: every term, the winner, the competitors), anchor events, merges, deletion, its edges with
    their commit reasons, and its edge and remote posteriors over time.

    [bold]loop KF[/]: the query keyframe's candidates by stream, their verification, the consistency gate
    and the pose update that the accepted loops produced.

    Tables are printed at their full width (page wide ones with `less -S`).

    [bold]Examples[/]

      fslam why run.mcap node U-000123-04

      fslam why run.mcap node U-000123-04 --all | less -S

      fslam why run.mcap loop 42 --json
    """
    from fslam.inspect import LoopHistory, loop_history, node_history
    from fslam.inspect.render import loop_renderables, node_renderables
    from fslam.log import open_log

    kf = -1
    if kind is _WhyKind.LOOP:
        try:
            kf = int(ident)
        except ValueError:
            raise typer.BadParameter(f"{ident!r}: a keyframe id is an integer", param_hint="ID") from None
    try:
        opened = open_log(log)
        history = loop_history(opened, kf) if kind is _WhyKind.LOOP else node_history(opened, ident)
    except FslamError as exc:
        raise _fail(exc) from None
    if json_:  # written directly: rich's print_json takes seconds on the megabyte history of a busy node
        typer.echo(json.dumps(history.to_dict(), indent=2, allow_nan=False))
        return
    if isinstance(history, LoopHistory):
        parts = loop_renderables(history)
    else:
        parts = node_renderables(history, all_rows=all_rows)
    # Printed at the tables' natural width (never squashed into ellipses); page wide ones with less -S.
    wide = Console(file=out.file, width=max(out.width, 1 << 14), highlight=False, soft_wrap=True)
    for part in parts:
        wide.print(part)


@app.command()
def view(
    logs: Annotated[list[Path], typer.Argument(help="The log, or two logs to show side by side.")],
    output: Annotated[
        Path | None, typer.Option("-o", "--output", help="Recording to write (default: <name>.rrd).")
    ] = None,
    every: Annotated[
        int, typer.Option("--every", help="Log every N-th image and mask (poses and decisions every frame).")
    ] = 1,
    jpeg_quality: Annotated[
        int,
        typer.Option("--jpeg-quality", help="JPEG quality of the RGB images in the .rrd; 0 stores them raw."),
    ] = 85,
    spawn: Annotated[bool, typer.Option("--spawn", help="Open the native viewer on the recording.")] = False,
    serve: Annotated[
        bool, typer.Option("--serve", help="Serve the web viewer on 127.0.0.1 (until Ctrl-C).")
    ] = False,
    web_port: Annotated[int, typer.Option("--web-port", help="HTTP port of --serve.")] = 9090,
    grpc_port: Annotated[int, typer.Option("--grpc-port", help="gRPC port of --serve.")] = 9876,
) -> None:
    """Write a rerun recording (.rrd) of a log: images, masks, the functional graph and every decision.

    With two logs both runs are shown side by side (entities under /a and /b) on shared timelines.

    [bold]Examples[/]

      fslam view run.mcap -o run.rrd && rerun run.rrd

      fslam view a.mcap b.mcap -o ab.rrd --serve
    """
    import subprocess

    from fslam.log import open_log
    from fslam.viz import write_rrd
    from fslam.viz.launch import serve_command, spawn_command, web_url

    if not 1 <= len(logs) <= 2:
        raise _fail(FslamError(f"fslam view takes one or two logs, got {len(logs)}"), 2)
    if spawn and serve:
        raise _fail(FslamError("choose one of --spawn and --serve"), 2)
    target = output or logs[0].with_suffix(".rrd")
    try:
        opened = [open_log(p) for p in logs]
        with _progress(f"view {target.name}") as update:
            r = write_rrd(opened, target, image_every=every, jpeg_quality=jpeg_quality, progress=update)
        for run in r.runs:
            where = f" as {run.prefix}/" if run.prefix else ""
            out.print(f"{run.log.name}{where}: {run.frames} frames, {run.images} images; {run.alignment}")
        out.print(f"wrote {r.path}: {r.frames} frames, {r.images} images (open with `rerun {r.path}`)")
        if spawn:
            subprocess.Popen(spawn_command(r.path), start_new_session=True)
        elif serve:
            out.print(f"serving on {web_url(web_port=web_port, grpc_port=grpc_port)} (Ctrl-C stops)")
            with contextlib.suppress(KeyboardInterrupt):
                subprocess.run(serve_command(r.path, web_port=web_port, grpc_port=grpc_port), check=False)
    except FslamError as exc:
        raise _fail(exc) from None


@app.command()
def demo(
    out_dir: Annotated[
        Path, typer.Option("--out", help="Directory for the demo's files (a new run-NNN inside).")
    ] = Path("fslam-demo"),
    tiny: Annotated[
        bool, typer.Option("--tiny", help="A seconds-long run on the tiny world (smoke test).")
    ] = False,
) -> None:
    """Record the synthetic kitchen, replay it, diff, change a stage, diff again, evaluate, and view.

    [bold]Example[/]

      fslam demo
    """
    from fslam.demo import DEMO_SETTINGS, TINY_SETTINGS, run_demo

    try:
        report = run_demo(out_dir, settings=TINY_SETTINGS if tiny else DEMO_SETTINGS, say=out.print)
    except FslamError as exc:
        raise _fail(exc) from None
    out.print(f"demo files in {report.directory}")


@app.command()
def ate(
    gt: Annotated[
        Path,
        typer.Argument(
            help="Ground truth: a TUM trajectory (timestamp tx ty tz qx qy qz qw) or an ICL-NUIM / Open3D .log."
        ),
    ],
    est: Annotated[Path, typer.Argument(help="Estimated TUM trajectory.")],
    align: Annotated[
        str, typer.Option("--align", help="Umeyama alignment: sim3 (with scale), se3 or none.")
    ] = "sim3",
    t_max_diff: Annotated[
        float, typer.Option("--t-max-diff", help="Largest stamp difference of a pair (seconds).")
    ] = 0.01,
    t_offset: Annotated[
        float, typer.Option("--t-offset", help="Added to the estimate's stamps before association (seconds).")
    ] = 0.0,
    association: Annotated[
        str,
        typer.Option(
            "--association",
            help="one_to_one (fslam: every stamp used once, closest pairs first) or nearest (evo: each pose "
            "of the shorter trajectory takes its nearest stamp, which may be reused).",
        ),
    ] = "one_to_one",
    gt_format: Annotated[
        str, typer.Option("--gt-format", help="Ground-truth format: tum, log, or auto (.log by extension).")
    ] = "auto",
    gt_fps: Annotated[
        float, typer.Option("--gt-fps", help="A .log ground truth's frame k is at k / fps seconds.")
    ] = 30.0,
    json_: Annotated[bool, typer.Option("--json", help="Machine-readable output.")] = False,
) -> None:
    """ATE (position RMSE after alignment) of a TUM trajectory against a TUM or .log ground truth.

    The same association, Umeyama alignment and statistics as `fslam eval` (docs/evaluation.md, ATE).

    [bold]Examples[/]

      fslam ate groundtruth.txt estimate.txt

      fslam ate groundtruth.txt estimate.txt --align se3 --t-max-diff 0.02 --association nearest --json
    """
    from fslam.eval.ate import (
        AlignMode,
        Association,
        AteConfig,
        TrajectoryFormat,
        compute_ate,
        read_ground_truth,
        read_tum_trajectory,
    )

    fmt = _choice(TrajectoryFormat, gt_format, "--gt-format")
    mode = _choice(AlignMode, align, "--align")
    pairing = _choice(Association, association, "--association")
    try:
        cfg = AteConfig(align=mode, max_diff_s=t_max_diff, offset_s=t_offset, association=pairing)
        g = read_ground_truth(gt, fmt, fps=gt_fps)
        e = read_tum_trajectory(est)
        r = compute_ate(e, g, cfg)
    except FslamError as exc:
        raise _fail(exc) from None
    if json_:
        payload = {
            "ground_truth": str(gt),
            "estimate": str(est),
            "n_ground_truth": len(g),
            "n_estimate": len(e),
            "association": pairing.value,
            "t_max_diff_s": t_max_diff,
            "t_offset_s": t_offset,
            **r.to_json(),
        }
        out.print_json(json.dumps(payload))
        return
    out.print(
        f"[bold]{est}[/] against [bold]{gt}[/]: {r.n_pairs} pairs ({len(e)} estimated, {len(g)} ground-truth "
        f"poses; {pairing.value} within {t_max_diff} s)"
    )
    t = Table(title=f"ATE ({mode.value} alignment)", show_edge=False, pad_edge=False)
    for col in ("RMSE m", "mean m", "median m", "max m", "min m", "std m", "scale"):
        t.add_column(col)
    t.add_row(
        *(f"{v:.6f}" for v in (r.rmse_m, r.mean_m, r.median_m, r.max_m, r.min_m, r.std_m)),
        f"{r.alignment.scale:.6f}",
    )
    out.print(t)


def _pct(r: Any) -> str:
    v = r.value
    return "—" if v is None else f"{100 * v:.1f}"


@app.command("eval")
def eval_(
    log: Annotated[Path, typer.Argument(help="The log (overlays resolved).")],
    json_: Annotated[bool, typer.Option("--json", help="Machine-readable output.")] = False,
    set_: Annotated[
        list[str] | None, typer.Option("--set", help="Override an eval key, e.g. ate.align=se3 (repeatable).")
    ] = None,
    tum_out: Annotated[
        Path | None,
        typer.Option("--tum-out", help="Write estimate / odometry / ground truth TUM files here."),
    ] = None,
    gt: Annotated[
        Path | None,
        typer.Option(
            "--gt",
            help="Ground-truth trajectory (TUM, or a .log whose frame k is the log's frame k) instead of /gt/pose.",
        ),
    ] = None,
    gt_format: Annotated[
        str, typer.Option("--gt-format", help="Format of --gt: tum, log, or auto (.log by extension).")
    ] = "auto",
) -> None:
    """ATE (loop-closed and odometry-only) and node / triplet Recall@K of the final graph.

    The ground truth is the log's own (/gt/pose) unless --gt names a TUM file on the log's stamps.

    [bold]Examples[/]

      fslam eval run.mcap

      fslam eval run.mcap --set ate.align=se3 --set frames=all --json

      fslam eval run.mcap --gt groundtruth.txt
    """
    from fslam.config import apply_set
    from fslam.eval.ate import TrajectoryFormat, read_ground_truth, write_tum_trajectory
    from fslam.eval.log_eval import LogEvalConfig, evaluate_log
    from fslam.log import open_log

    fmt = _choice(TrajectoryFormat, gt_format, "--gt-format")
    try:
        cfg = apply_set(LogEvalConfig(), list(set_ or []))
        opened = open_log(log)
        external = read_ground_truth(gt, fmt, log=opened) if gt is not None else None
        ev = evaluate_log(opened, cfg, ground_truth=external)
        if tum_out is not None:
            tum_out.mkdir(parents=True, exist_ok=True)
            files = [("estimate", ev.trajectories.optimized), ("odometry", ev.trajectories.odometry)]
            if ev.trajectories.ground_truth is not None:
                files.append(("groundtruth", ev.trajectories.ground_truth))
            targets = [(tum_out / f"{log.stem}.{name}.txt", name, traj) for name, traj in files]
            for target, _, _ in targets:
                if target.exists():
                    raise FslamError(f"{target}: exists; choose another --tum-out")
            for target, name, traj in targets:
                write_tum_trajectory(target, traj, header=f"{name} of {log.name} ({ev.frames.value})")
    except FslamError as exc:
        raise _fail(exc) from None
    if json_:
        out.print_json(json.dumps(ev.to_json()))
        return
    out.print(f"[bold]{ev.path}[/]  ({ev.frames.value}, {ev.trajectories.n_pose_updates} pose updates)")
    if gt is not None:
        out.print(f"ground truth: {gt} ({len(external or ())} poses)")
    if ev.ate:
        t = Table(title=f"ATE ({cfg.ate.align.value} alignment)", show_edge=False, pad_edge=False)
        for col in ("trajectory", "pairs", "RMSE mm", "mean mm", "median mm", "max mm", "scale"):
            t.add_column(col)
        for name, r in ev.ate.items():
            t.add_row(
                "loop-closed" if name == "optimized" else "odometry only",
                str(r.n_pairs),
                f"{1000 * r.rmse_m:.1f}",
                f"{1000 * r.mean_m:.1f}",
                f"{1000 * r.median_m:.1f}",
                f"{1000 * r.max_m:.1f}",
                f"{r.alignment.scale:.4f}",
            )
        out.print(t)
    else:
        out.print("ATE: the log has no ground-truth poses")
    if not ev.graph:
        out.print(f"graph: {ev.graph_note}")
    for res in ev.graph:
        title = f"{res.profile}: labels {res.label_encoder}, relations {res.relation_encoder}"
        t = Table(title=title, show_edge=False, pad_edge=False)
        t.add_column("metric")
        for n in res.nodes:
            for c in n.categories:
                t.add_column(f"node R@{n.k} {c}")
        t.add_row("%", *[_pct(r) for n in res.nodes for r in n.categories.values()])
        out.print(t)
        t2 = Table(show_edge=False, pad_edge=False)
        t2.add_column("metric")
        for tr in res.triplets:
            for m in ("Node Assoc.", "Edge Pred.", "Overall"):
                t2.add_column(f"triplet R@{tr.k} {m}")
        t2.add_row("%", *[_pct(x) for tr in res.triplets for x in (tr.node_assoc, tr.edge_pred, tr.overall)])
        out.print(t2)


export_app = typer.Typer(help="Export the graph or the trajectories of a log.", no_args_is_help=True)
app.add_typer(export_app, name="export")


@export_app.command("graph")
def export_graph(
    log: Annotated[Path, typer.Argument(help="The log.")],
    output: Annotated[Path, typer.Option("-o", "--output", help="JSON file to write (must not exist).")],
    all_edges: Annotated[bool, typer.Option("--all-edges", help="Also export tentative edges.")] = False,
) -> None:
    """Export the final functional graph as OpenFunGraph-style JSON.

    Node boxes are rebuilt in the world from each node's anchor keyframe under its latest optimised
    pose (the poses `fslam eval` uses); nodes without an anchor keep the box logged in the snapshot.

    [bold]Example[/]

      fslam export graph run.mcap -o graph.json
    """
    from fslam.eval.log_eval import log_predicted_graph
    from fslam.graph import write_openfungraph_json
    from fslam.log import open_log

    try:
        if output.exists():
            raise FslamError(f"{output}: exists; choose another -o")
        g = log_predicted_graph(open_log(log))
        if g is None:
            raise FslamError(f"{log}: no /map/graph channel; the log has no mapper output to export")
        write_openfungraph_json(g, output, committed_only=not all_edges)
    except FslamError as exc:
        raise _fail(exc) from None
    anchored = sum(1 for n in g.nodes if n.extra.get("world_box") == "anchor")
    out.print(
        f"wrote {output}: {len(g.nodes)} nodes ({anchored} placed from their anchor keyframe's latest pose), "
        f"{len(g.edges)} edges"
    )


@export_app.command("trajectory")
def export_trajectory(
    log: Annotated[Path, typer.Argument(help="The log.")],
    output: Annotated[Path, typer.Option("-o", "--output", help="TUM file to write (must not exist).")],
    frames: Annotated[str, typer.Option("--frames", help="keyframes (default) or all.")] = "keyframes",
    odometry: Annotated[bool, typer.Option("--odometry", help="Odometry only (no loop closure).")] = False,
) -> None:
    """Export the estimated trajectory in TUM format (timestamp tx ty tz qx qy qz qw).

    [bold]Example[/]

      fslam export trajectory run.mcap -o run.txt
    """
    from fslam.eval.ate import write_tum_trajectory
    from fslam.eval.log_eval import FrameSet, log_trajectories
    from fslam.log import open_log

    try:
        if output.exists():
            raise FslamError(f"{output}: exists; choose another -o")
        try:
            which = FrameSet(frames)
        except ValueError:
            raise FslamError(f"--frames {frames!r}: expected keyframes or all") from None
        traj = log_trajectories(open_log(log), frames=which)
        write_tum_trajectory(output, traj.odometry if odometry else traj.optimized)
    except FslamError as exc:
        raise _fail(exc) from None
    out.print(f"wrote {output}")


@app.command()
def config(
    source: Annotated[str, typer.Argument(help="A preset name or path, a source kind, or a log (.mcap).")],
    set_: Annotated[
        list[str] | None, typer.Option("--set", help="Override a config key: key=value (repeatable).")
    ] = None,
) -> None:
    """Print the resolved config as TOML, each key with its one-line doc.

    [bold]Examples[/]

      fslam config demo

      fslam config run.mcap
    """
    from fslam.pipeline import default_config, get_pipeline, get_source, resolve_config
    from fslam.pipeline.config import Recipe, describe_toml

    try:
        if source.endswith(".mcap"):
            from fslam.config import strip_redacted
            from fslam.log import open_log

            info = open_log(source).run_info
            pipe, kind = get_pipeline(info.pipeline), get_source(str(info.source.get("kind", "")))
            base = resolve_config(
                default_config(pipe, kind), [Recipe(source, strip_redacted(info.config), {}, {})]
            )
            cfg = resolve_config(base, (), list(set_ or []))
        else:
            from fslam.pipeline.runner import resolve_record_config

            pipeline, kind_name, recipes = _resolve_recording(source)
            cfg = resolve_record_config(
                get_pipeline(pipeline), get_source(kind_name), recipes, list(set_ or [])
            )
    except FslamError as exc:
        raise _fail(exc) from None
    out.print(describe_toml(cfg), markup=False, highlight=False)


@app.command()
def bench(
    suite: Annotated[
        str,
        typer.Argument(
            help="Suite: log, geometry, world, synthetic, quick, eval, mapper, or a suite TOML (benchmarks/suites/<name>.toml or a path)."
        ),
    ],
    out_dir: Annotated[Path, typer.Option("--out", help="Results directory.")] = Path("benchmarks/results"),
    quick: Annotated[bool, typer.Option("--quick", help="Fewer frames and repetitions (smoke run).")] = False,
    part: Annotated[
        str,
        typer.Option(
            "--part",
            help="mapper: all; quality (part 1 alone); speed (part 2 alone, keeping part 1 of the results.json in --out; needs --force). log: all; bytes (the log bytes alone, keeping the other sections). Other suites: all.",
        ),
    ] = "all",
    force: Annotated[
        bool,
        typer.Option(
            "--force", help="Overwrite the results already in --out/<suite>/ (e.g. the committed ones)."
        ),
    ] = False,
    executor: Annotated[
        str, typer.Option("--executor", help=_EXECUTOR_HELP, rich_help_panel="Executor")
    ] = "local",
    address: Annotated[str, typer.Option("--address", help=_ADDRESS_HELP, rich_help_panel="Executor")] = "",
    max_parallel: Annotated[
        int, typer.Option("--max-parallel", help=_MAX_PARALLEL_HELP, rich_help_panel="Executor")
    ] = 0,
    dashboard: Annotated[
        bool, typer.Option("--dashboard", help=_DASHBOARD_HELP, rich_help_panel="Executor")
    ] = False,
) -> None:
    """Run a benchmark suite and write its results (README.md tables, results.json, plots) under --out/<suite>/.

    An existing, non-empty --out/<suite>/ (such as the committed benchmarks/results/<suite>/) is only
    overwritten with --force; results.json records the git commit and the suite's resolved config.

    [bold]Examples[/]

      fslam bench log --out /tmp/bench

      fslam bench synthetic --force

      fslam bench benchmarks/suites/quick.toml --out /tmp/bench

      fslam bench mapper --part speed --force

      fslam bench synthetic --executor ray --out /tmp/bench
    """
    from fslam.bench import run_suite
    from fslam.bench.executor import ExecutorUnavailableError

    try:
        with _job_progress(f"bench {Path(suite).stem}") as (update, on_counts):
            spec = _executor_spec(executor, address, max_parallel, dashboard, on_counts)

            def progress(done: int, total: int | None, label: str = "") -> None:
                update(done, total)

            path = run_suite(
                suite,
                out_dir,
                quick=quick,
                say=out.print,
                progress=progress,
                part=part,
                force=force,
                executor=spec,
            )
    except ExecutorUnavailableError as exc:
        raise _fail(exc, 2) from None
    except FslamError as exc:
        raise _fail(exc) from None
    out.print(f"results in {path}")


_EXECUTOR_HELP = (
    "Where jobs run: local (a pool of local worker processes, the default) or ray (needs the cluster extra)."
)
_ADDRESS_HELP = (
    "--executor ray: the cluster to join: auto (this machine's `ray start` cluster) or ray://host:port; "
    "empty (default): start Ray on this machine for the run."
)
_MAX_PARALLEL_HELP = (
    "Jobs at a time (0: the suite's workers for bench, 2 for sweep, or every CPU of the Ray cluster)."
)
_DASHBOARD_HELP = "--executor ray without --address: start Ray's dashboard on 127.0.0.1 (off by default)."


@contextlib.contextmanager
def _job_progress(
    description: str,
) -> Iterator[tuple[Callable[[int, int | None], None], Callable[[Any], None]]]:
    """A rich progress bar on stderr with the executor's running and failed jobs beside the count."""
    with Progress(
        TextColumn("{task.description}"),
        BarColumn(),
        MofNCompleteColumn(),
        TextColumn("{task.fields[running]} running · {task.fields[failed]} failed"),
        TimeElapsedColumn(),
        console=err,
        transient=True,
    ) as prog:
        task = prog.add_task(description, total=None, running=0, failed=0)

        def update(done: int, total: int | None) -> None:
            prog.update(task, completed=done, total=total)

        def on_counts(c: Any) -> None:
            prog.update(task, running=c.running, failed=c.failed)

        yield update, on_counts


def _executor_spec(
    executor: str, address: str, max_parallel: int, dashboard: bool, on_counts: Callable[[Any], None]
) -> Any:
    """The :class:`~fslam.bench.executor.ExecutorSpec` of the executor options, or a usage error (exit 2)."""
    from fslam.bench.executor import ExecutorError, ExecutorKind, ExecutorSpec

    kind = _choice(ExecutorKind, executor, "--executor")
    try:
        return ExecutorSpec(
            kind=kind, address=address, max_parallel=max_parallel, dashboard=dashboard, on_counts=on_counts
        )
    except ExecutorError as exc:
        raise typer.BadParameter(str(exc)) from None


def _spread_greedy(args: list[str], names: tuple[str, ...]) -> list[str]:
    """``--recipes A B C`` → ``--recipes A --recipes B --recipes C``: an option that takes several values.

    The values run up to the next option, ``--``, or a ``.mcap`` path (a log, not a recipe).
    """
    out: list[str] = []
    greedy = False
    for i, a in enumerate(args):
        if a == "--":
            out += args[i:]
            break
        if a in names:
            greedy = True
            continue
        if a.startswith("-"):
            greedy = any(a.startswith(f"{n}=") for n in names if n.startswith("--"))
            out.append(a)
            continue
        if greedy and not a.endswith(".mcap"):
            out += [names[0], a]
            continue
        greedy = False
        out.append(a)
    return out


class _SweepCommand(TyperCommand):
    """``fslam sweep``'s command: ``--recipes`` takes several values (``--recipes R1.toml R2.toml``)."""

    def parse_args(self, ctx: click.Context, args: list[str]) -> list[str]:
        return super().parse_args(ctx, _spread_greedy(list(args), ("--recipes", "-r")))


@app.command(cls=_SweepCommand)
def sweep(
    logs: Annotated[
        list[Path], typer.Argument(help="Logs to replay (MCAP); on a cluster, paths every node sees.")
    ],
    recipes: Annotated[
        list[str],
        typer.Option(
            "--recipes",
            "-r",
            help="Replay recipes (replays/<name>.toml by name, or paths), one column group each; the first "
            "is the baseline of the deltas. Takes several values: --recipes R1.toml R2.toml.",
        ),
    ],
    out_dir: Annotated[Path, typer.Option("--out", help="Output directory (JSON, Markdown, plots).")],
    set_: Annotated[
        list[str] | None,
        typer.Option("--set", help="Override a config key of every replay: key=value (repeatable)."),
    ] = None,
    from_stage: Annotated[
        str, typer.Option("--from", help="First stage to recompute (default: each recipe's \\[replay] from).")
    ] = "",
    cache: Annotated[
        Path | None,
        typer.Option(
            "--cache", help="Replay and evaluation cache (default: $FSLAM_BENCH_CACHE, else OUT/.cache)."
        ),
    ] = None,
    evaluations: Annotated[
        str,
        typer.Option(
            "--evaluations",
            help="What to evaluate, comma-separated: ate, graph, runtime, correction, mapper.",
        ),
    ] = "ate,graph,runtime",
    force: Annotated[bool, typer.Option("--force", help="Overwrite the results already in --out.")] = False,
    executor: Annotated[
        str, typer.Option("--executor", help=_EXECUTOR_HELP, rich_help_panel="Executor")
    ] = "local",
    address: Annotated[str, typer.Option("--address", help=_ADDRESS_HELP, rich_help_panel="Executor")] = "",
    max_parallel: Annotated[
        int, typer.Option("--max-parallel", help=_MAX_PARALLEL_HELP, rich_help_panel="Executor")
    ] = 0,
    dashboard: Annotated[
        bool, typer.Option("--dashboard", help=_DASHBOARD_HELP, rich_help_panel="Executor")
    ] = False,
) -> None:
    """Replay and evaluate every log × recipe: one table with a row per log, a column group per recipe and
    the deltas against the first recipe (README.md, results.json, plots in --out; docs/sweep.md).

    A failed job is a marked cell and a line under "Failed jobs": the sweep goes on, writes the table and
    exits 1 (0 when every job ran). A log path that does not exist is refused before anything runs
    (exit 2). An existing, non-empty --out is only overwritten with --force.

    [bold]Examples[/]

      fslam sweep seed0.mcap seed1.mcap --recipes paper-exact rt-variant --out sweep

      fslam sweep a.mcap b.mcap --recipes paper-exact --set map.assoc.w_penalty=0 --out sweep

      fslam sweep /shared/logs/*.mcap --recipes paper-exact rt-variant --executor ray --address auto --out /shared/sweep
    """
    from fslam.bench.executor import ExecutorUnavailableError, ensure_available
    from fslam.bench.sweep import SweepSpec, run_sweep

    try:
        with _job_progress("sweep") as (update, on_counts):
            ex = _executor_spec(executor, address, max_parallel, dashboard, on_counts)
            ensure_available(ex)
            missing = next((p for p in logs if not p.is_file()), None)
            if missing is not None:
                raise _fail(FslamError(f"{missing}: no such log file"), 2)
            spec = SweepSpec(
                logs=tuple(str(p) for p in logs),
                recipes=tuple(recipes),
                sets=tuple(set_ or ()),
                from_stage=from_stage,
                evaluations=tuple(e.strip() for e in evaluations.split(",") if e.strip()),
            )

            def progress(c: Any, total: int) -> None:
                update(c.completed, total)

            report = run_sweep(
                spec, out_dir, cache_dir=cache, executor=ex, force=force, say=out.print, progress=progress
            )
    except ExecutorUnavailableError as exc:
        raise _fail(exc, 2) from None
    except FslamError as exc:
        raise _fail(exc) from None
    jobs = report.results["jobs"]
    out.print(f"{jobs['ok']} of {jobs['total']} jobs ok, {jobs['failed']} failed; results in {report.path}")
    if jobs["failed"]:
        raise typer.Exit(1)


def main() -> None:
    """Entry point of the ``fslam`` console script."""
    try:
        app()
    except FslamError as exc:  # errors raised outside a command body
        err.print(f"error: {exc}")
        sys.exit(1)

"""``fslam bench log``: write/read throughput, stage-thread overhead, small-channel and map-replay read rates.

The workload is a run-like log: per frame one 640×480 RGB + depth frame from the built-in source,
and the stage messages a full Functional-SLAM pipeline writes (tracking, pointmap rule, keyframe
features, tags, the LLM frame result, a detection set with full-resolution masks, observations with
3D support, association matrices, map events, edge posteriors, keyframe graph snapshots and
signatures, loop candidates and verification, pose updates, LLM exchanges, timings).
"""

from __future__ import annotations

import json
import math
import statistics
import tempfile
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from fslam import __version__, msgs
from fslam.bench.suites import BenchError, write_results
from fslam.log import Compression, ImageFormat, LogConfig, LogWriter, RunInfo, StageMode, StageRun, open_log
from fslam.log.reader import LogFile
from fslam.sources.builtin import BuiltinConfig, BuiltinSource

__all__ = ["BYTE_GROUPS", "MAP_REPLAY_TOPICS", "chunk_selection", "log_bytes", "run", "stage_messages"]

_INFO = RunInfo(
    __version__, "bench", "bench", {}, 0, {"kind": "bench"}, (StageRun("source", StageMode.LIVE),), {}
)
_SMALL_TOPICS = (
    "/source/frame",
    "/track/result",
    "/perceive/tags",
    "/perceive/frame_result",
    "/perceive/llm",
    "/map/association",
    "/map/events",
    "/map/edge_posterior",
    "/map/graph",
    "/map/signature",
    "/loop/candidates",
    "/loop/verification",
    "/optimize/poses",
    "/track/timing",
    "/perceive/timing",
    "/lift/timing",
    "/map/timing",
    "/loop/timing",
    "/optimize/timing",
)

#: What a replay from the mapper reads from its parent: ticks, tracking, the LLM frame result and the
#: lifted observations (mid lane), never images, depth, masks, pointmaps or features.
MAP_REPLAY_TOPICS = ("/source/frame", "/track/result", "/perceive/frame_result", "/lift/observations")

#: Channel groups of the per-frame byte breakdown (``log_bytes``); other channels are ``small``.
BYTE_GROUPS: dict[str, tuple[str, ...]] = {
    "images": ("/sensor/rgb", "/sensor/depth", "/sensor/noise"),
    "gt_masks": ("/gt/masks",),
    "detection_masks": ("/perceive/detections", "/perceive/cassette"),
    "track_bulk": ("/track/pointmap", "/track/features"),
    "observations": ("/lift/observations",),
}
_GROUP_CHUNK_BYTES = 4 * 1024 * 1024  # the default bulk-lane chunk size
_GROUP_ZSTD_LEVEL = 3  # the writer's level

_LABELS = ("cabinet", "drawer", "handle", "knob", "door", "stove", "button", "fridge")
_ROLES = (
    msgs.Role.O,
    msgs.Role.C,
    msgs.Role.U,
    msgs.Role.U,
    msgs.Role.C,
    msgs.Role.O,
    msgs.Role.U,
    msgs.Role.O,
)
_NAN3 = (math.nan, math.nan, math.nan)


def _rect_mask(rng: np.random.Generator, h: int, w: int) -> msgs.Mask:
    m = np.zeros((h, w), dtype=bool)
    x0, y0 = int(rng.integers(0, w - 60)), int(rng.integers(0, h - 60))
    m[y0 : y0 + int(rng.integers(8, 60)), x0 : x0 + int(rng.integers(8, 60))] = True
    return msgs.Mask.from_bool(m)


def _t3(v: np.ndarray) -> tuple[float, float, float]:
    return (float(v[0]), float(v[1]), float(v[2]))


def _observation(d: int, rng: np.random.Generator) -> msgs.NodeObservation:
    k = d % len(_LABELS)
    role = _ROLES[k]
    pts = rng.standard_normal((int(rng.integers(100, 512)), 3)).astype(np.float32)
    box = (*(float(v) for v in rng.random(2) * 300), *(float(v) for v in 300 + rng.random(2) * 300))
    parents = () if role is msgs.Role.O else ("cabinet", "stove")
    return msgs.NodeObservation(
        det_id=d,
        label=_LABELS[k],
        raw_label=_LABELS[k].upper(),
        role=role,
        score=float(rng.random()),
        box_xyxy=box,  # type: ignore[arg-type]
        touches_border=bool(d % 7 == 0),
        mask_area_px=int(rng.integers(200, 20_000)),
        n_points_valid=int(rng.integers(200, 20_000)),
        n_points=int(rng.integers(100, 5_000)),
        points_cam=pts,
        centroid_cam=_t3(pts.mean(0)),
        box_min_cam=_t3(pts.min(0)),
        box_max_cam=_t3(pts.max(0)),
        mean_confidence=0.9,
        view_score=0.01,
        iqr_filtered=True,
        dbscan_applied=False,
        allowed_parents=parents,
        preferred_parents=parents[:1],
        fallback_parents=parents[1:],
        preferred_parent_role="" if role is msgs.Role.O else "C",
        is_direct_unit=False,
        owner_mode="" if role is msgs.Role.O else "prefer_carrier",
        local_parent_dets=(0,) if d else (),
        strong_parent_dets=(),
        subtype=f"{_LABELS[k]}@cabinet" if role is msgs.Role.U else "",
        subtype_conf=0.85 if role is msgs.Role.U else 0.0,
        owner_label="cabinet",
    )


def _observations(i: int, stamp: int, rng: np.random.Generator, cam: msgs.CameraIntrinsics) -> Any:
    obs = tuple(_observation(d, rng) for d in range(12))
    evidence = tuple(
        msgs.RelationEvidence(
            child_det=d,
            parent_det=0,
            edge_type=msgs.EdgeType.OU,
            gate=1,
            min_score=0.7,
            mask_overlap=0.8,
            eta=0.56,
            contain=0.9,
            mask_contain=math.nan,
            pass_thr=True,
            selected=d % 2 == 0,
            status=msgs.RelationStatus.CONFIRMED_MASK,
            assign_strength=1.0 if d % 2 == 0 else 0.0,
            relation_text="pull to open",
        )
        for d in range(1, 9)
    )
    chains = (msgs.OcuChain(2, 1, 0), msgs.OcuChain(3, 1, 0))
    remote = (
        msgs.RemoteEvidence(6, 5, "button", "stove", "turns on", "button|turns on|stove", 0.8, 0.9, 0.8),
    )
    dropped = (msgs.DroppedDetection(12, "knob", "too few points"),)
    return msgs.ObservationSet(i, stamp, i // 5, i % 5 == 0, cam, obs, evidence, chains, remote, dropped)


def _association(i: int, stamp: int, rng: np.random.Generator) -> msgs.AssociationSet:
    blocks = []
    records = []
    n, m = 4, 10

    def mat() -> np.ndarray:
        return rng.random((n, m)).astype(np.float32)

    for role in (msgs.Role.O, msgs.Role.C, msgs.Role.U):
        dets = np.arange(n, dtype=np.int32)
        nodes = tuple(f"{role.value}-{j:06d}-{j % 4:02d}" for j in range(m))
        blocks.append(
            msgs.AssociationBlock(
                role=role,
                stage=1,
                obs_det_ids=dets,
                node_ids=nodes,
                overlap=mat(),
                dist_m=mat(),
                tau_m=mat(),
                dist_term=mat(),
                label_term=mat(),
                subtype_term=mat(),
                parent_term=mat(),
                penalty=mat(),
                adjust=mat(),
                score=mat(),
                gate=rng.integers(0, 10, (n, m)).astype(np.int8),
                assigned=np.arange(n, dtype=np.int32),
            )
        )
        for d in range(n):
            records.append(
                msgs.AssociationRecord(
                    d,
                    role,
                    _LABELS[d],
                    msgs.AssociationOutcome.MATCHED,
                    nodes[d],
                    1,
                    0.9,
                    nodes[d + 1],
                    0.4,
                    "stage1",
                )
            )
    return msgs.AssociationSet(i, stamp, tuple(blocks), tuple(records))


def _events(i: int, stamp: int) -> msgs.MapEvents:
    nodes = tuple(
        msgs.NodeEvent(
            f"U-{i:06d}-{j:02d}", msgs.NodeEventKind.BIRTH, "no match", j, i // 5, "", "handle", msgs.Role.U
        )
        for j in range(3)
    )
    edges = tuple(
        msgs.EdgeEvent(
            f"E-{i:06d}-{j:02d}",
            f"U-{i:06d}-{j:02d}",
            "O-000000-00",
            msgs.EdgeType.OU,
            msgs.EdgeEventKind.TENTATIVE,
            msgs.EdgeStatus.TENTATIVE,
            msgs.EdgeRetention.TTL,
            "tentative_posterior",
            1.2,
            0.4,
            "pull to open",
        )
        for j in range(2)
    )
    return msgs.MapEvents(i, stamp, i // 5, nodes, edges)


def _posteriors(i: int, stamp: int, rng: np.random.Generator) -> msgs.EdgePosteriorSet:
    ups = tuple(
        msgs.LocalPosteriorUpdate(
            f"U-000000-{j:02d}",
            ("C-000000-01", "O-000000-00"),
            rng.random(2),
            rng.random(2),
            np.array([3, 1], dtype=np.int32),
            "C-000000-01",
            "O-000000-00",
            0.3,
            0.1,
            "C-000000-01",
            True,
            True,
            0,
            0,
        )
        for j in range(4)
    )
    return msgs.EdgePosteriorSet(i, stamp, ups)


def _snapshot(i: int, stamp: int, rng: np.random.Generator, *, final: bool = False) -> msgs.GraphSnapshot:
    nodes = []
    for j in range(40):
        k = j % len(_LABELS)
        anchored = j % 4 != 3
        c = rng.standard_normal(3)
        lo, hi = c - 0.1, c + 0.1
        nodes.append(
            msgs.SnapshotNode(
                node_id=f"{_ROLES[k].value}-{j:06d}-{j % 12:02d}",
                label=_LABELS[k],
                role=_ROLES[k],
                anchor_kf=j % 7 if anchored else -1,
                geom_source=msgs.GeomSource.STABLE_ANCHOR if anchored else msgs.GeomSource.WORLD_BBOX,
                centroid_anchor=_t3(c) if anchored else _NAN3,
                box_min_anchor=_t3(lo) if anchored else _NAN3,
                box_max_anchor=_t3(hi) if anchored else _NAN3,
                centroid_world=_t3(c),
                box_min_world=_t3(lo),
                box_max_world=_t3(hi),
                n_obs=j + 1,
                stable=anchored,
                first_frame=j,
                last_frame=i,
            )
        )
    edges = tuple(
        msgs.SnapshotEdge(
            f"E-{j:06d}-00",
            nodes[j].node_id,
            nodes[0].node_id,
            msgs.EdgeType.OU,
            msgs.EdgeStatus.COMMITTED,
            msgs.EdgeRetention.UNTIL_CONTRADICTED,
            2.0,
            0.5,
            "pull to open",
            j // 5,
            j,
            i,
            "",
        )
        for j in range(1, 30)
    )
    return msgs.GraphSnapshot(i, stamp, i // 5, final, tuple(nodes), edges)


def _signature(i: int, stamp: int, rng: np.random.Generator) -> msgs.KeyframeSignature:
    n = 12
    return msgs.KeyframeSignature(
        i,
        stamp,
        i // 5,
        tuple(f"U-{j:06d}-00" for j in range(n)),
        tuple(_LABELS[j % len(_LABELS)] for j in range(n)),
        tuple(_ROLES[j % len(_ROLES)] for j in range(n)),
        rng.standard_normal((n, 3)),
        tuple(msgs.SignatureEdge(j, 0, msgs.EdgeType.OU) for j in range(1, 6)),
        np.stack([np.arange(n), (np.arange(n) + 1) % n, (np.arange(n) + 2) % n], axis=1).astype(np.int32),
        rng.random((n, 3)),
    )


def stage_messages(
    i: int, stamp: int, rng: np.random.Generator, h: int = 480, w: int = 640
) -> list[tuple[str, Any]]:
    """Realistic stage messages of one frame: (logical topic, message); the tick comes last."""
    T = np.eye(4)
    T[:3, 3] = rng.standard_normal(3)
    kf = i % 5 == 0
    cam = msgs.CameraIntrinsics(w, h, 525.0, 525.0, 319.5, 239.5)
    out: list[tuple[str, Any]] = [
        (
            "/track/result",
            msgs.TrackingResult(
                i, stamp, i // 5, i // 5 if kf else -1, kf, T, T, msgs.TrackStatus.OK, 800, 600, 0.7, -1, ""
            ),
        ),
        (
            "/track/pointmap",
            msgs.PointMap(i, stamp, msgs.PointMapSource.DEPTH, None, None, 0.1, 10.0, 0.003, 0.002, 1.0),
        ),
    ]
    if kf:
        out.append(
            (
                "/track/features",
                msgs.KeyframeFeatures(
                    i,
                    stamp,
                    i // 5,
                    (rng.random((1000, 2)) * [w, h]).astype(np.float32),
                    rng.integers(0, 256, (1000, 32)).astype(np.uint8),
                    rng.standard_normal((1000, 3)).astype(np.float32),
                    cam,
                    "orb",
                ),
            )
        )
    dets = tuple(
        msgs.Detection(
            d,
            _LABELS[d % len(_LABELS)],
            _LABELS[d % len(_LABELS)],
            _ROLES[d % len(_ROLES)],
            float(rng.random()),
            tuple(float(v) for v in rng.random(4) * 400),  # type: ignore[arg-type]
            _rect_mask(rng, h, w),
            False,
            1,
        )
        for d in range(12)
    )
    result = {
        "present": [{"object": "cabinet", "carriers": [{"carrier": "drawer", "units": ["handle"]}]}] * 6
    }
    out += [
        ("/perceive/tags", msgs.Tags(i, stamp, _LABELS, tuple([0.9] * len(_LABELS)), "sim")),
        ("/perceive/frame_result", msgs.FrameResult(i, stamp, "kitchen", i > 0, json.dumps(result))),
        ("/perceive/detections", msgs.DetectionSet(i, stamp, w, h, "kitchen", dets, (), ())),
        ("/lift/observations", _observations(i, stamp, rng, cam)),
        ("/map/association", _association(i, stamp, rng)),
        ("/map/events", _events(i, stamp)),
        ("/map/edge_posterior", _posteriors(i, stamp, rng)),
    ]
    if kf:
        out.append(("/map/graph", _snapshot(i, stamp, rng)))
        out.append(("/map/signature", _signature(i, stamp, rng)))
        cands = tuple(
            msgs.LoopCandidate(j, msgs.CandidateStream.VISUAL, 0.1, float("nan"), float("nan"), j)
            for j in range(8)
        )
        out.append(("/loop/candidates", msgs.LoopCandidates(i, stamp, i // 5, cands)))
        ver = tuple(
            msgs.Verification(i // 5, j, False, 40, 5, 0.12, np.eye(4), "low_inliers", "5 inliers < 40")
            for j in range(3)
        )
        out.append(("/loop/verification", msgs.VerificationResult(i, stamp, i // 5, ver)))
        k = i // 5 + 1
        out.append(
            (
                "/optimize/poses",
                msgs.PoseUpdate(
                    i,
                    stamp,
                    i + 1,
                    tuple(range(k)),
                    np.tile(np.eye(4), (k, 1, 1)),
                    np.ones(k),
                    1,
                    np.array([[k - 1, 0]], dtype=np.int64),
                    np.ones(1),
                    4,
                    1.0,
                    0.5,
                ),
            )
        )
    if i % 10 == 0:
        req = '{"messages":[{"role":"user","content":"' + "tags " * 100 + '"}],"model":"deepseek"}'
        ex = msgs.LlmExchange(
            i, stamp, msgs.LlmCallKind.INCREMENTAL, "deepseek", "ab" * 32, 0, req, "{}" * 400, "{}", "ok", 1
        )
        out.append(("/perceive/llm", msgs.LlmExchangeSet(i, stamp, (ex,))))
    for stage in ("track", "perceive", "lift", "map", "loop", "optimize"):
        out.append(
            (f"/{stage}/timing", msgs.StageTiming(i, stamp, stage, int(rng.integers(1e6, 3e7)), False))
        )
    out.append(("/source/frame", msgs.FrameTick(i, stamp)))
    return out


def _frames(n: int, seed: int = 0) -> list[msgs.Frame]:
    src = BuiltinSource(BuiltinConfig(frames=n, width=640, height=480, fps=30.0), seed)
    return list(src.frames())


def _write(
    path: Path, frames: list[msgs.Frame], cfg: LogConfig, *, with_frames: bool = True
) -> dict[str, float]:
    rng = np.random.default_rng(0)
    per_frame = [stage_messages(f.frame, f.stamp_ns, rng) for f in frames]
    call_ns: list[int] = []
    t0 = time.perf_counter()
    w = LogWriter(path, _INFO, cfg)
    for f, items in zip(frames, per_frame, strict=True):
        s = time.perf_counter_ns()
        if with_frames:
            w.write("/sensor", f, stage="source")
        for topic, m in items:
            w.write(topic, m, stage=topic.split("/")[1])
        w.end_frame(f.frame)
        call_ns.append(time.perf_counter_ns() - s)
    w.close()
    wall = time.perf_counter() - t0
    return {
        "wall_s": wall,
        "stage_call_ms_mean": statistics.fmean(call_ns) / 1e6,
        "stage_call_ms_p95": sorted(call_ns)[int(0.95 * (len(call_ns) - 1))] / 1e6,
        "messages_per_frame": float(len(per_frame[0]) + (5 if with_frames else 0)),
    }


def _payload_bytes(path: Path) -> int:
    lf = LogFile(path)
    return sum(len(m.data) for m in lf.iter_raw())


def _read_all(path: Path) -> float:
    t0 = time.perf_counter()
    for _ in open_log(path).iter_raw():
        pass
    return time.perf_counter() - t0


def _read_small(path: Path, *, decode: bool) -> tuple[float, int]:
    log = open_log(path)
    t0 = time.perf_counter()
    n = 0
    if decode:
        for b in log.iter_frames(list(_SMALL_TOPICS)):
            n += len(b.messages)
    else:
        phys = [c.topic for c in log.channels() if c.logical_topic in _SMALL_TOPICS and c.role == "primary"]
        for _ in log.iter_raw(phys):
            n += 1
    return time.perf_counter() - t0, n


def chunk_selection(path: Path, logical_topics: tuple[str, ...]) -> dict[str, float]:
    """Chunks (and their uncompressed bytes) a read of ``logical_topics`` must decompress, vs the file.

    The reader decompresses exactly the chunks whose message indexes list a requested channel.
    """
    lf = LogFile(path)
    ids = {
        c.id for c in lf.channels_by_id.values() if c.metadata.get("fslam.topic", c.topic) in logical_topics
    }
    read = [ci for ci in lf.chunk_indexes if ids & ci.message_index_offsets.keys()]
    return {
        "chunks_read": len(read),
        "chunks_total": len(lf.chunk_indexes),
        "mb_decompressed": sum(ci.uncompressed_size for ci in read) / 1e6,
        "mb_total": sum(ci.uncompressed_size for ci in lf.chunk_indexes) / 1e6,
    }


def log_bytes(path: Path) -> dict[str, Any]:
    """Bytes per frame of a log: the file, and per channel group (:data:`BYTE_GROUPS`).

    Per group: ``payload_kb_per_frame`` (message bytes before chunk compression) and
    ``zstd_kb_per_frame`` (the group's messages compressed on their own, in bulk-chunk-sized runs at
    the writer's zstd level). Chunks mix a lane's channels, so the groups' compressed sizes are an
    attribution, not an exact split of the file; their sum is close to the file's chunk bytes.
    Frames are counted by ``/source/frame`` ticks. ``attachments_mb`` is the attachments' data as
    stored (the config and the source's ground truth, written once per run; large ones compressed),
    part of the file but of no group; ``attachments_uncompressed_mb`` their size as attached.
    """
    import zstandard

    lf = LogFile(path)
    group_of = {t: g for g, ts in BYTE_GROUPS.items() for t in ts}
    payload: dict[str, int] = {}
    runs: dict[str, list[bytes]] = {}
    run_bytes: dict[str, int] = {}
    packed: dict[str, int] = {}
    z = zstandard.ZstdCompressor(level=_GROUP_ZSTD_LEVEL)
    frames = 0
    for m in lf.iter_raw():
        if m.topic == "/source/frame":
            frames += 1
        g = group_of.get(m.topic, "small")
        payload[g] = payload.get(g, 0) + len(m.data)
        runs.setdefault(g, []).append(m.data)
        run_bytes[g] = run_bytes.get(g, 0) + len(m.data)
        if run_bytes[g] >= _GROUP_CHUNK_BYTES:
            packed[g] = packed.get(g, 0) + len(z.compress(b"".join(runs[g])))
            runs[g], run_bytes[g] = [], 0
    for g, rest in runs.items():
        if rest:
            packed[g] = packed.get(g, 0) + len(z.compress(b"".join(rest)))
    n = max(frames, 1)
    size = path.stat().st_size
    from mcap.reader import SeekingReader

    with open(path, "rb") as f:  # the attachments as stored (large ones zstd-compressed)
        stored = sum(len(a.data) for a in SeekingReader(f).iter_attachments())
    attached = sum(len(a.data) for a in lf.attachments())
    return {
        "frames": frames,
        "file_mb": size / 1e6,
        "file_mb_per_frame": size / n / 1e6,
        "attachments_mb": stored / 1e6,
        "attachments_uncompressed_mb": attached / 1e6,
        "frames_mb_per_frame": (size - stored) / n / 1e6,
        "groups": {
            g: {
                "payload_kb_per_frame": payload.get(g, 0) / n / 1e3,
                "zstd_kb_per_frame": packed.get(g, 0) / n / 1e3,
            }
            for g in (*BYTE_GROUPS, "small")
        },
    }


def _kitchen_bytes(tmp: Path, frames: int) -> dict[str, Any]:
    """Record ``frames`` frames of the synthetic kitchen with the default settings and measure its bytes."""
    from fslam.pipeline import find_preset, load_recipe, record

    preset = find_preset("synthetic-kitchen")
    recipes = [load_recipe(preset)] if preset is not None else []
    path = tmp / "kitchen.mcap"
    record(
        pipeline_name="functional-slam",
        source_name="synthetic",
        recipes=recipes,
        sets=[f"run.max_frames={frames}"],
        out=path,
    )
    out = log_bytes(path)
    path.unlink()
    return out


def _read_map_inputs(path: Path) -> tuple[float, int]:
    log = open_log(path)
    t0 = time.perf_counter()
    n = sum(len(b.messages) for b in log.iter_frames(list(MAP_REPLAY_TOPICS)))
    return time.perf_counter() - t0, n


_WORK = np.random.default_rng(0).standard_normal(200_000).astype(np.float32)


def _busy(ms: float, kind: str) -> None:
    """A stand-in stage workload of ``ms`` milliseconds.

    ``cpu``: single-threaded numpy ufuncs on one core (they release the GIL, like OpenCV and numpy
    stages); ``wait``: the stage thread waits (a GPU kernel or an HTTP call).
    """
    end = time.perf_counter() + ms / 1000.0
    if kind == "wait":
        time.sleep(ms / 1000.0)
        return
    a = _WORK
    while time.perf_counter() < end:
        a = np.tanh(a * np.float32(0.999))


def _overhead(
    tmp: Path, frames: list[msgs.Frame], cfg: LogConfig, work_ms: float, kind: str, repeats: int
) -> dict[str, float]:
    """Per-frame wall time of a stage loop without and with recording, interleaved A/B, medians."""
    rng = np.random.default_rng(0)
    per_frame = [stage_messages(f.frame, f.stamp_ns, rng) for f in frames]

    def loop(writer: LogWriter | None) -> float:
        t0 = time.perf_counter()
        for f, items in zip(frames, per_frame, strict=True):
            _busy(work_ms, kind)
            if writer is not None:
                writer.write("/sensor", f, stage="source")
                for topic, m in items:
                    writer.write(topic, m, stage=topic.split("/")[1])
                writer.end_frame(f.frame)
        if writer is not None:
            writer.close()
        return (time.perf_counter() - t0) / len(frames) * 1000.0

    base, with_log = [], []
    for r in range(repeats):
        base.append(loop(None))
        with_log.append(loop(LogWriter(tmp / f"overhead-{kind}-{r}.mcap", _INFO, cfg)))
        (tmp / f"overhead-{kind}-{r}.mcap").unlink()
    b, w = statistics.median(base), statistics.median(with_log)
    return {
        "work_ms_per_frame": b,
        "with_log_ms_per_frame": w,
        "overhead_ms_per_frame": w - b,
        "repeats": repeats,
    }


PARTS = ("all", "bytes")


def run(
    out_dir: Path, *, quick: bool = False, say: Callable[[str], None] = lambda _s: None, part: str = "all"
) -> Path:
    """Run the suite and write ``README.md`` and ``results.json`` into ``out_dir``.

    ``part``: ``all``, or ``bytes`` (only the kitchen recording's bytes per frame; the other sections
    are kept from the ``results.json`` already in ``out_dir``, with the environment they were
    measured in under ``config.kept_from``).
    """
    if part not in PARTS:
        raise BenchError(f"bench log: part {part!r} is not one of {', '.join(PARTS)}")
    if part == "bytes":
        return _run_bytes(out_dir, quick=quick, say=say)
    n = 30 if quick else 150
    frames = _frames(n)
    results: dict[str, Any] = {"frames": n, "resolution": [640, 480], "write": [], "small_read": {}}
    with tempfile.TemporaryDirectory() as tmpd:
        tmp = Path(tmpd)
        for comp in (Compression.NONE, Compression.LZ4, Compression.ZSTD):
            for fmt in (ImageFormat.PNG, ImageFormat.RAW):
                path = tmp / f"w-{comp.value}-{fmt.value}.mcap"
                cfg = LogConfig(compression=comp, image_format=fmt)
                w = _write(path, frames, cfg)
                size = path.stat().st_size
                payload = _payload_bytes(path)
                read_s = min(_read_all(path) for _ in range(2))
                row = {
                    "compression": comp.value,
                    "image_format": fmt.value,
                    "file_mb": size / 1e6,
                    "payload_mb": payload / 1e6,
                    "write_s": w["wall_s"],
                    "write_fps": n / w["wall_s"],
                    "write_payload_mb_s": payload / 1e6 / w["wall_s"],
                    "read_s": read_s,
                    "read_payload_mb_s": payload / 1e6 / read_s,
                    "stage_call_ms_mean": w["stage_call_ms_mean"],
                    "stage_call_ms_p95": w["stage_call_ms_p95"],
                }
                results["write"].append(row)
                say(
                    f"write {comp.value}/{fmt.value}: {row['write_fps']:.1f} frames/s, read {row['read_payload_mb_s']:.0f} MB/s"
                )
        cfg = LogConfig()
        results["overhead"] = {
            kind: _overhead(tmp, frames, cfg, 33.0, kind, 2 if quick else 5) for kind in ("cpu", "wait")
        }
        for kind, o in results["overhead"].items():
            say(f"overhead ({kind}): {o['overhead_ms_per_frame']:.2f} ms/frame")
        # Small-channel replay: a file with only the stage messages vs one that also holds the images.
        long_frames = [
            msgs.Frame(i, i * 33_333_333, f.rgb, f.depth, f.depth_units_per_m, f.camera, f.T_world_cam_gt)
            for i, f in enumerate(frames * (2 if quick else 6))
        ]
        for label, with_frames in (("small_only", False), ("with_images", True)):
            path = tmp / f"small-{label}.mcap"
            _write(path, long_frames, cfg, with_frames=with_frames)
            raw_s, raw_n = min(_read_small(path, decode=False) for _ in range(2))
            dec_s, dec_n = min(_read_small(path, decode=True) for _ in range(2))
            results["small_read"][label] = {
                "file_mb": path.stat().st_size / 1e6,
                "messages": raw_n,
                "raw_msgs_per_s": raw_n / raw_s,
                "decoded_msgs_per_s": dec_n / dec_s,
            }
            say(f"small read ({label}): {raw_n / raw_s:,.0f} raw msg/s, {dec_n / dec_s:,.0f} decoded msg/s")
            if with_frames:
                map_s, map_n = min(_read_map_inputs(path) for _ in range(2))
                results["map_replay_read"] = {
                    "messages": map_n,
                    "decoded_msgs_per_s": map_n / map_s,
                    "read_s": map_s,
                    **chunk_selection(path, MAP_REPLAY_TOPICS),
                }
                m = results["map_replay_read"]
                say(
                    f"map-replay read: {m['chunks_read']} of {m['chunks_total']} chunks, "
                    f"{m['mb_decompressed']:.1f} of {m['mb_total']:.1f} MB decompressed"
                )
        kitchen_frames = 10 if quick else 100
        results["kitchen_bytes"] = _kitchen_bytes(tmp, kitchen_frames)
        kb = results["kitchen_bytes"]
        say(f"kitchen log ({kb['frames']} frames): {kb['file_mb_per_frame']:.3f} MB/frame")
    config = {
        "quick": quick,
        "frames": n,
        "kitchen_frames": kitchen_frames,
        "resolution": [640, 480],
        "compressions": [c.value for c in (Compression.NONE, Compression.LZ4, Compression.ZSTD)],
        "image_formats": [f.value for f in (ImageFormat.PNG, ImageFormat.RAW)],
        "overhead_repeats": 2 if quick else 5,
    }
    return write_results(out_dir, "log", results, _markdown(results), config=config)


def _run_bytes(out_dir: Path, *, quick: bool, say: Callable[[str], None]) -> Path:
    previous: dict[str, Any] = {}
    path = out_dir / "results.json"
    if path.is_file():
        try:
            previous = json.loads(path.read_text())
        except (OSError, ValueError) as exc:
            raise BenchError(f"{path}: cannot keep its sections ({exc})") from None
    results = {k: v for k, v in previous.get("results", {}).items() if k != "kitchen_bytes"}
    kitchen_frames = 10 if quick else 100
    with tempfile.TemporaryDirectory() as tmpd:
        results["kitchen_bytes"] = _kitchen_bytes(Path(tmpd), kitchen_frames)
    kb = results["kitchen_bytes"]
    say(f"kitchen log ({kb['frames']} frames): {kb['file_mb_per_frame']:.3f} MB/frame")
    config = {**previous.get("config", {}), "part": "bytes", "quick": quick, "kitchen_frames": kitchen_frames}
    if previous.get("environment") and "kept_from" not in config:  # kept twice: still the first run's
        config["kept_from"] = previous["environment"]
    return write_results(out_dir, "log", results, _markdown(results, kept="write" in results), config=config)


def _markdown(r: dict[str, Any], *, kept: bool = False) -> str:
    if "write" not in r:
        return _bytes_markdown(r)
    lines = [
        *(
            [
                "The sections before the kitchen's log bytes were kept from an earlier run "
                "(`--part bytes`; its environment is `config.kept_from` in results.json).",
                "",
            ]
            if kept
            else []
        ),
        f"Workload: {r['frames']} frames of 640×480 RGB (built-in source) + uint16 depth + "
        "the stage messages of a full pipeline per frame.",
        "",
        "## Write and read throughput",
        "",
        "| compression | rgb | file MB | payload MB | write frames/s | write payload MB/s | read payload MB/s | write calls ms/frame, flat out (mean / p95) |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for w in r["write"]:
        lines.append(
            f"| {w['compression']} | {w['image_format']} | {w['file_mb']:.1f} | {w['payload_mb']:.1f} | "
            f"{w['write_fps']:.1f} | {w['write_payload_mb_s']:.0f} | {w['read_payload_mb_s']:.0f} | "
            f"{w['stage_call_ms_mean']:.3f} / {w['stage_call_ms_p95']:.3f} |"
        )
    lines += [
        "",
        "## Recording overhead on the stage thread (default settings: zstd, raw rgb)",
        "",
        "The last column is the time the producer spends in the write calls when it writes as fast as it can, so "
        "it includes waiting on a full writer queue (PNG encoding cannot keep up with 30 Hz; raw can). ",
        "",
        "A stand-in stage spends 33 ms per frame, either computing on one core with numpy (`cpu`) or waiting "
        "(`wait`, like a GPU kernel or an HTTP call); the same loop then also records every frame. Runs "
        "alternate without / with recording and the medians are shown. The "
        "write calls themselves only enqueue (stage-thread column above); encoding and compression run on "
        "the writer thread.",
        "",
        "| stage workload | ms/frame without log | ms/frame while recording | overhead ms/frame | % of 33 ms |",
        "|---|---|---|---|---|",
    ]
    for kind, o in r["overhead"].items():
        lines.append(
            f"| {kind} | {o['work_ms_per_frame']:.2f} | {o['with_log_ms_per_frame']:.2f} | "
            f"{o['overhead_ms_per_frame']:.2f} | {100 * o['overhead_ms_per_frame'] / 33.0:.1f} % |"
        )
    lines += [
        "",
        "Target: ≤ 5 % of a 33 ms frame.",
        "",
        "## Replay read rate of the small stage channels",
        "",
        "| file | file MB | small messages | raw msgs/s | decoded msgs/s |",
        "|---|---|---|---|---|",
    ]
    for label, s in r["small_read"].items():
        lines.append(
            f"| {label.replace('_', ' ')} | {s['file_mb']:.1f} | {s['messages']} | {s['raw_msgs_per_s']:,.0f} | "
            f"{s['decoded_msgs_per_s']:,.0f} |"
        )
    lines += ["", "Target: ≥ 50,000 messages/s, also when the file holds the image chunks.", ""]
    m = r.get("map_replay_read")
    if m:
        lines += [
            "## What a replay from the mapper reads",
            "",
            f"Topics {', '.join(f'`{t}`' for t in MAP_REPLAY_TOPICS)} of the file with images: the "
            "observations are in the mid lane, so only small- and mid-lane chunks are decompressed.",
            "",
            "| chunks read | chunks in file | MB decompressed | MB in file (uncompressed) | decoded msgs/s |",
            "|---|---|---|---|---|",
            f"| {m['chunks_read']} | {m['chunks_total']} | {m['mb_decompressed']:.1f} | {m['mb_total']:.1f} | "
            f"{m['decoded_msgs_per_s']:,.0f} |",
            "",
        ]
    return "\n".join(lines) + "\n" + _bytes_markdown(r)


def _bytes_markdown(r: dict[str, Any]) -> str:
    lines: list[str] = []
    kb = r.get("kitchen_bytes")
    if kb:
        lines += [
            "## Log bytes per frame of a synthetic-kitchen recording",
            "",
            f"`synthetic-kitchen` (640×480), {kb['frames']} frames, default settings: "
            f"**{kb['file_mb_per_frame']:.3f} MB per frame** ({kb['file_mb']:.1f} MB, of which "
            f"{kb['attachments_mb']:.1f} MB attachments written once per run"
            + (
                f" ({kb['attachments_uncompressed_mb']:.1f} MB uncompressed)"
                if "attachments_uncompressed_mb" in kb
                else ""
            )
            + "; without them "
            f"{kb.get('frames_mb_per_frame', kb['file_mb_per_frame']):.3f} MB per frame). Per channel group: the "
            "message bytes before chunk compression, and the group's messages compressed on their own "
            "(zstd, writer level, bulk-chunk-sized runs), an attribution of the file's bytes.",
            "",
            "| group | channels | payload kB/frame | zstd kB/frame |",
            "|---|---|---|---|",
        ]
        for g, v in kb["groups"].items():
            chans = ", ".join(f"`{t}`" for t in BYTE_GROUPS.get(g, ())) or "everything else"
            lines.append(
                f"| {g} | {chans} | {v['payload_kb_per_frame']:.1f} | {v['zstd_kb_per_frame']:.1f} |"
            )
        lines.append("")
    return "\n".join(lines)

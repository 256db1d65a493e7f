"""``fslam bench log``: write/read throughput, stage-thread overhead, small-channel replay read rate.

The workload is a run-like log: per frame one 640×480 RGB + depth frame from the built-in source,
and the stage messages a full pipeline writes (tracking, pointmap rule, keyframe features, a
detection set with full-resolution masks, observations with 3D support, association decisions,
graph update, loop candidates and verification, pose update, LLM exchange, cassette, timings).
"""

from __future__ import annotations

import statistics
import tempfile
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from fslam import __version__, msgs
from fslam.bench.suites import write_results
from fslam.log import Compression, ImageFormat, LogConfig, LogWriter, RunInfo, StageMode, StageRun, open_log
from fslam.log.reader import LogFile
from fslam.sources.builtin import BuiltinConfig, BuiltinSource

__all__ = ["run", "stage_messages"]

_INFO = RunInfo(
    __version__, "bench", "bench", {}, 0, {"kind": "bench"}, (StageRun("source", StageMode.LIVE),), {}
)
_SMALL_TOPICS = (
    "/source/frame",
    "/track/result",
    "/map/associations",
    "/map/graph_update",
    "/perceive/tags",
    "/perceive/llm",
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


def _rect_mask(rng: np.random.Generator, h: int, w: int) -> msgs.Mask:
    m = np.zeros((h, w), dtype=bool)
    x0, y0 = int(rng.integers(0, w - 60)), int(rng.integers(0, h - 60))
    m[y0 : y0 + int(rng.integers(8, 60)), x0 : x0 + int(rng.integers(8, 60))] = True
    return msgs.Mask.from_bool(m)


def stage_messages(
    i: int, stamp: int, rng: np.random.Generator, h: int = 480, w: int = 640
) -> list[tuple[str, Any]]:
    """Realistic stage messages of one frame: (logical topic, message)."""
    T = np.eye(4)
    T[:3, 3] = rng.standard_normal(3)
    out: list[tuple[str, Any]] = [
        ("/source/frame", msgs.FrameTick(i, stamp)),
        (
            "/track/result",
            msgs.TrackingResult(
                i,
                stamp,
                i // 5,
                i // 5 if i % 5 == 0 else -1,
                i % 5 == 0,
                T,
                T,
                msgs.TrackStatus.OK,
                800,
                600,
                0.7,
                -1,
                "",
            ),
        ),
        (
            "/track/pointmap",
            msgs.PointMap(i, stamp, msgs.PointMapSource.DEPTH, None, None, 0.1, 10.0, 0.003, 0.002, 1.0),
        ),
    ]
    if i % 5 == 0:
        cam = msgs.CameraIntrinsics(w, h, 525.0, 525.0, 319.5, 239.5)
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
    labels = ["cabinet", "drawer", "handle", "knob", "door", "stove", "button", "fridge"]
    roles = [
        msgs.Role.O,
        msgs.Role.C,
        msgs.Role.U,
        msgs.Role.U,
        msgs.Role.C,
        msgs.Role.O,
        msgs.Role.U,
        msgs.Role.O,
    ]
    dets = []
    obs = []
    decisions = []
    for d in range(12):
        k = d % len(labels)
        box = tuple(float(v) for v in rng.random(4) * 400)
        dets.append(
            msgs.Detection(
                d, labels[k], labels[k], roles[k], float(rng.random()), box, _rect_mask(rng, h, w), False, 1
            )
        )
        pts = rng.standard_normal((int(rng.integers(50, 400)), 3)).astype(np.float32)
        c = tuple(float(v) for v in pts.mean(0))
        obs.append(
            msgs.NodeObservation(d, labels[k], roles[k], 0.8, pts, c, c, c, 500, 0.9, 0.01, False)  # type: ignore[arg-type]
        )
        cands = tuple(
            msgs.AssociationCandidate(f"U{j:04d}", float(rng.random()), 0.5, 0.3, 0.1, 0.4, 0.05, True)
            for j in range(3)
        )
        decisions.append(
            msgs.AssociationDecision(
                d, roles[k], labels[k], msgs.AssociationOutcome.MATCHED, "U0001", 0.9, cands, ""
            )
        )
    out.append(("/perceive/detections", msgs.DetectionSet(i, stamp, w, h, "kitchen", tuple(dets), (), ())))
    out.append(("/perceive/tags", msgs.Tags(i, stamp, tuple(labels), tuple([0.9] * len(labels)), "sim")))
    out.append(("/lift/observations", msgs.ObservationSet(i, stamp, i // 5, tuple(obs), ())))
    out.append(("/map/associations", msgs.AssociationSet(i, stamp, tuple(decisions))))
    nodes = tuple(
        msgs.NodeUpdate(
            f"U{j:04d}",
            msgs.GraphOp.UPDATE,
            "handle",
            msgs.Role.U,
            3,
            (0.0, 0.0, 1.0),
            (0.0, 0.0, 1.0),
            (0.1, 0.1, 1.1),
            5,
            True,
            "",
        )
        for j in range(6)
    )
    edges = tuple(
        msgs.EdgeUpdate(
            f"U{j:04d}",
            "O0001",
            msgs.EdgeType.OU,
            msgs.GraphOp.UPDATE,
            msgs.EdgeStatus.TENTATIVE,
            1.2,
            0.4,
            0.5,
            "pull to open",
        )
        for j in range(4)
    )
    out.append(("/map/graph_update", msgs.GraphUpdate(i, stamp, i // 5, nodes, edges)))
    if i % 5 == 0:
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
        out.append(
            (
                "/perceive/llm",
                msgs.LlmExchange(
                    i,
                    stamp,
                    msgs.LlmCallKind.INCREMENTAL,
                    "deepseek",
                    "ab" * 32,
                    0,
                    req,
                    "{}" * 400,
                    "{}",
                    "ok",
                    1,
                ),
            )
        )
    for stage in ("track", "perceive", "lift", "map", "loop", "optimize"):
        out.append(
            (f"/{stage}/timing", msgs.StageTiming(i, stamp, stage, int(rng.integers(1e6, 3e7)), False))
        )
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


def run(out_dir: Path, *, quick: bool = False, say: Callable[[str], None] = lambda _s: None) -> Path:
    """Run the suite and write ``README.md`` and ``results.json`` into ``out_dir``."""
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
    return write_results(out_dir, "log", results, _markdown(results))


def _markdown(r: dict[str, Any]) -> str:
    lines = [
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
    return "\n".join(lines)

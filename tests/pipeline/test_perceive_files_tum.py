"""A real RGB-D sequence without /gt masks: detections from files build a graph, and replay byte-identically."""

from __future__ import annotations

import json
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest
from pycocotools import mask as coco_mask

from fslam.log import open_log
from tests.conftest import CliResult, shared_data

FRAMES = 4
H, W = 480, 640


@pytest.fixture(scope="module")
def tum() -> Path:
    return shared_data("tum_fr3_cabinet")


def _rle(mask: np.ndarray) -> dict[str, object]:
    enc = coco_mask.encode(np.asfortranarray(mask.astype(np.uint8)))
    return {"size": [H, W], "counts": enc["counts"].decode()}


def _write_files(tum: Path, folder: Path) -> dict[int, list[tuple[str, float, np.ndarray]]]:
    """Per frame: the cabinet as CubeSLAM's YOLO box, one drawer band inside it, a handle on the drawer."""
    folder.mkdir()
    out = {}
    for i in range(FRAMES):
        x, y, w, h, _ = np.loadtxt(tum / f"detections_2d/{i:04d}_yolo2_0.15.txt")
        x0, y0, x1, y1 = int(x), int(y), int(min(x + w, W) - 1), int(min(y + h, H) - 1)
        band = (y1 - y0) // 4
        cab = np.zeros((H, W), bool)
        cab[y0 : y1 + 1, x0 : x1 + 1] = True
        drawer = np.zeros((H, W), bool)
        drawer[y0 + band : y0 + 2 * band, x0 + 10 : x1 - 10] = True
        handle = np.zeros((H, W), bool)
        cy, cx = y0 + band + band // 2, (x0 + x1) // 2
        handle[cy - 4 : cy + 4, cx - 20 : cx + 20] = True
        scene = [("cabinet", 0.9, cab), ("drawer", 0.8, drawer), ("handle", 0.75, handle)]
        dets = [{"label": lab, "score": s, "rle": _rle(m)} for lab, s, m in scene]
        (folder / f"{i:06d}.json").write_text(json.dumps({"image_size": [H, W], "detections": dets}))
        out[i] = scene
    return out


def _preset(path: Path, tum: Path, extra: str) -> Path:
    path.write_text(
        f'[preset]\npipeline = "functional-slam"\nsource = "tum"\n\n[source]\npath = "{tum}"\n\n{extra}\n'
    )
    return path


def _perceive_bytes(path: Path) -> dict[str, list[bytes]]:
    log = open_log(path)
    topics = sorted(
        c.topic for c in log.channels() if c.topic.startswith("/perceive/") and "timing" not in c.topic
    )
    out: dict[str, list[bytes]] = {t: [] for t in topics}
    for m in log.iter_raw(topics):
        out[m.topic].append(m.data)
    return out


def test_files_on_tum_build_a_graph_and_replay_identically(
    tmp_path: Path, tum: Path, cli: Callable[..., CliResult]
) -> None:
    """record (no /gt/masks in the source) → detections equal the files, a cabinet graph; replay is identical."""
    scenes = _write_files(tum, tmp_path / "dets")
    preset = _preset(
        tmp_path / "tum-files.toml",
        tum,
        f'[perceive]\ntagger = "files"\nsegmenter = "files"\n\n[perceive.files]\npath = "{tmp_path / "dets"}"',
    )
    run = tmp_path / "run.mcap"
    r = cli("record", preset, "-o", run, "--frames", str(FRAMES))
    assert r.exit_code == 0, r.stderr
    assert "perceive (live; files tagger, segmenter; simulated LLM)" in r.stdout, r.stdout
    log = open_log(run)
    assert not any(c.topic.startswith("/gt/masks") or c.topic.startswith("/gt/scene") for c in log.channels())
    dsets = log.read_topic("/perceive/detections")
    assert [d.frame for d in dsets] == list(range(FRAMES))
    for ds in dsets:
        scene = scenes[ds.frame]
        assert [(d.label, d.score) for d in ds.detections] == [(lab, s) for lab, s, _ in scene]
        for d, (_, _, mask) in zip(ds.detections, scene, strict=True):
            assert np.array_equal(d.mask.to_bool(), mask)
    graph = log.read_topic("/map/graph")[-1]
    by_id = {n.node_id: n for n in graph.nodes}
    labels = sorted({n.label for n in graph.nodes})
    assert labels == ["cabinet", "drawer", "handle"], labels
    parents = {(by_id[e.src].label, by_id[e.dst].label) for e in graph.edges}
    assert ("drawer", "cabinet") in parents and ("handle", "drawer") in parents, parents

    data = json.loads(cli("info", run, "--json").stdout)
    assert data["backends"]["perceive"] == {"tagger": "files", "LLM": "simulated", "segmenter": "files"}
    assert data["simulated"] == {"perceive": ["LLM"]}

    rep = tmp_path / "rep.mcap"
    r = cli("replay", run, "--from", "perceive", "-o", rep)
    assert r.exit_code == 0, r.stderr
    assert "perceive (replayed; files tagger, segmenter; simulated LLM)" in cli("info", rep).stdout
    a, b = _perceive_bytes(run), _perceive_bytes(rep)
    assert set(a) >= {"/perceive/detections", "/perceive/tags", "/perceive/cassette"}
    assert a == b


def test_simulated_perception_on_tum_says_it_needs_ground_truth(
    tmp_path: Path, tum: Path, cli: Callable[..., CliResult]
) -> None:
    """The default (simulated) back ends on a source without /gt fail in one line naming the key to set."""
    preset = _preset(tmp_path / "tum-sim.toml", tum, "")
    r = cli("record", preset, "-o", tmp_path / "x.mcap", "--frames", "2")
    assert r.exit_code == 1
    err = r.stderr.strip()
    assert len(err.splitlines()) == 1, err
    assert "simulated tagger needs the source's ground truth (/gt/masks and /gt/scene" in err
    assert "perceive.tagger" in err and "frame 0" in err

"""Detections from files: COCO RLE and PNG instance maps round-trip to detections; bad files fail in one line."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import pytest
from pycocotools import mask as coco_mask

from fslam.msgs.base import Role
from fslam.perceive.files_segmenter import (
    DetectionFiles,
    FilesConfig,
    FilesError,
    file_tags,
    label_matches,
    segment_files,
    write_detections,
)
from fslam.perceive.relations2d import PromptSet, Rules2DConfig
from fslam.perceive.rle import RleError, decode_rle, encode_rle, rle_counts

H, W = 96, 128


def _rect(x0: int, y0: int, x1: int, y1: int) -> np.ndarray:
    m = np.zeros((H, W), bool)
    m[y0 : y1 + 1, x0 : x1 + 1] = True
    return m


def _blob(rng: np.random.Generator, x0: int, y0: int, x1: int, y1: int) -> np.ndarray:
    """A ragged mask inside a box that reaches all four box edges."""
    m = _rect(x0, y0, x1, y1) & (rng.random((H, W)) < 0.7)
    m[y0, x0 : x1 + 1] = True
    m[y0 : y1 + 1, x0] = True
    m[y1, x0] = m[y0, x1] = True
    return m


def _coco_rle(mask: np.ndarray) -> dict[str, Any]:
    enc = coco_mask.encode(np.asfortranarray(mask.astype(np.uint8)))
    return {"size": [int(v) for v in enc["size"]], "counts": enc["counts"].decode()}


def _truth_box(mask: np.ndarray) -> tuple[float, float, float, float]:
    ys, xs = np.nonzero(mask)
    return (float(xs.min()), float(ys.min()), float(xs.max()), float(ys.max()))


def _scene(seed: int = 0) -> list[tuple[str, float, np.ndarray]]:
    """A cabinet with two drawers, each with a handle (the structure the 2D rules keep whole)."""
    rng = np.random.default_rng(seed)
    return [
        ("Cabinet", 0.91, _blob(rng, 20, 10, 100, 85)),
        ("drawer", 0.83, _blob(rng, 26, 16, 94, 44)),
        ("drawer", 0.78, _blob(rng, 26, 50, 94, 80)),
        ("handle", 0.74, _rect(52, 26, 68, 31)),
        ("handle", 0.88, _rect(50, 62, 70, 66)),
    ]


PROMPTS = PromptSet(
    prompts=(("cabinet", Role.O), ("drawer", Role.C), ("handle", Role.U)),
    u_to_allowed_parents={"handle": frozenset({"drawer", "cabinet"})},
    c_to_allowed_parents={"drawer": frozenset({"cabinet"})},
)


def _files(tmp_path: Path, name: str = "{frame:06d}") -> DetectionFiles:
    return DetectionFiles(FilesConfig(path=str(tmp_path), name=name))


def _write(tmp_path: Path, frame: int, doc: dict[str, Any]) -> Path:
    p = tmp_path / f"{frame:06d}.json"
    p.write_text(json.dumps(doc))
    return p


def _check_detections(got: Any, scene: list[tuple[str, float, np.ndarray]]) -> None:
    assert len(got.detections) == len(scene)
    for det, (label, score, mask) in zip(got.detections, scene, strict=True):
        assert det.raw_label == label and det.label == label.lower()
        assert det.score == score
        assert np.array_equal(det.mask.to_bool(), mask)
        assert det.box_xyxy == _truth_box(mask)


@pytest.mark.parametrize("counts", ["string", "list"])
def test_rle_files_round_trip_to_detections(tmp_path: Path, counts: str) -> None:
    """COCO RLE (compressed or list counts) → the same masks, labels, scores and mask boxes, with relations."""
    scene = _scene()
    dets = []
    for label, score, mask in scene:
        rle = _coco_rle(mask)
        if counts == "list":  # uncompressed RLE: the column-major run lengths, background first
            flat = mask.T.reshape(-1)
            edges = np.flatnonzero(np.diff(np.r_[0, flat.astype(np.int8), 1 - flat[-1]]))
            rle["counts"] = np.diff(np.r_[0, edges]).tolist()
        dets.append({"label": label, "score": score, "rle": rle})
    _write(tmp_path, 3, {"format": "fslam.detections/1", "image_size": [H, W], "detections": dets})
    loaded = _files(tmp_path).load(3, 0, width=W, height=H)
    for fd, (label, score, mask) in zip(loaded.detections, scene, strict=True):
        assert (fd.label, fd.score, fd.box_xyxy) == (label, score, _truth_box(mask))
        assert np.array_equal(fd.mask, mask)
    got = segment_files(loaded, PROMPTS, width=W, height=H, rules=Rules2DConfig(), frame=3, stamp_ns=7)
    assert (got.frame, got.stamp_ns, got.image_width, got.image_height) == (3, 7, W, H)
    _check_detections(got, scene)
    assert [d.role for d in got.detections] == [Role.O, Role.C, Role.C, Role.U, Role.U]
    assert [d.prompt_stage for d in got.detections] == [1, 1, 1, 2, 2]
    # each handle hangs off the drawer whose box holds it, each drawer off the cabinet
    pairs = {(r.child_det, r.parent_det) for r in got.relations if r.selected}
    assert {(1, 0), (2, 0), (3, 1), (4, 2)} <= pairs


def test_png_instance_map_round_trips_with_given_boxes(tmp_path: Path) -> None:
    """A 16-bit PNG instance map → the same masks; a box the file gives is kept as given."""
    scene = [(lab, s, m) for lab, s, m in _scene(1)]
    inst = np.zeros((H, W), np.uint16)
    ids = [300, 7, 8, 1000, 9]  # any positive ids, above 255 too
    for (_, _, m), iid in zip(scene, ids, strict=True):
        inst[m] = iid  # later masks paint over earlier ones, as in any instance map
    truth = [(lab, s, inst == iid) for (lab, s, _), iid in zip(scene, ids, strict=True)]
    assert cv2.imwrite(str(tmp_path / "000000.png"), inst)
    given = [21.0, 11.0, 99.0, 84.0]
    dets = [
        {"label": lab, "score": s, "instance": iid, **({"box_xyxy": given} if i == 0 else {})}
        for i, ((lab, s, _), iid) in enumerate(zip(scene, ids, strict=True))
    ]
    _write(tmp_path, 0, {"instance_map": "000000.png", "detections": dets})
    loaded = _files(tmp_path).load(0, 0, width=W, height=H)
    assert loaded.detections[0].box_xyxy == tuple(given)
    for fd, (label, score, mask) in zip(loaded.detections[1:], truth[1:], strict=True):
        assert (fd.label, fd.score, fd.box_xyxy) == (label, score, _truth_box(mask))
        assert np.array_equal(fd.mask, mask)
    assert np.array_equal(loaded.detections[0].mask, truth[0][2])
    got = segment_files(loaded, PROMPTS, width=W, height=H, rules=Rules2DConfig())
    assert got.detections[0].box_xyxy == tuple(given)
    assert [(d.raw_label, d.score) for d in got.detections] == [(lab, s) for lab, s, _ in truth]
    for det, (_, _, mask) in zip(got.detections, truth, strict=True):
        assert np.array_equal(det.mask.to_bool(), mask)


def test_categories_give_labels_and_the_tagger_lists_them(tmp_path: Path) -> None:
    """COCO-style category ids name the labels; the files tagger gives each label once with its best score."""
    scene = _scene()
    cats = [{"id": 4, "name": "Cabinet"}, {"id": 9, "name": "drawer"}, {"id": 2, "name": "handle"}]
    by_name = {c["name"]: c["id"] for c in cats}
    dets = [{"category_id": by_name[lab], "score": s, "rle": _coco_rle(m)} for lab, s, m in scene]
    _write(tmp_path, 0, {"categories": cats, "detections": dets})
    loaded = _files(tmp_path).load(0, 0, width=W, height=H)
    assert [d.label for d in loaded.detections] == [lab for lab, _, _ in scene]
    assert file_tags(loaded) == (("cabinet", "drawer", "handle"), (0.91, 0.83, 0.88))


def test_the_rules_and_prompts_decide_what_is_kept(tmp_path: Path) -> None:
    """Detections answer prompts: an unprompted label is not returned, a low score is cut, a synonym answers."""
    scene = _scene()
    extra = [
        ("mug", 0.95, _rect(2, 2, 12, 9)),  # no prompt asks for it
        ("drawer", 0.2, _rect(30, 86, 40, 90)),  # under perceive.rules.confidence_thr = 0.3
    ]
    dets = [{"label": lab, "score": s, "rle": _coco_rle(m)} for lab, s, m in scene + extra]
    _write(tmp_path, 0, {"detections": dets})
    loaded = _files(tmp_path).load(0, 0, width=W, height=H)
    got = segment_files(loaded, PROMPTS, width=W, height=H, rules=Rules2DConfig())
    _check_detections(got, scene)
    # without any unit prompt, stage 2 asks nothing: the handles are not returned, and r2 (a parent needs a
    # unit) does not apply to a frame that prompts no units
    only_o_c = PromptSet(
        prompts=(("cabinet", Role.O), ("drawer", Role.C)), c_to_allowed_parents=PROMPTS.c_to_allowed_parents
    )
    got2 = segment_files(loaded, only_o_c, width=W, height=H, rules=Rules2DConfig())
    assert "handle" not in {d.label for d in got2.detections}
    assert label_matches("Kitchen_Cabinet", "kitchen cabinet") and label_matches("tv-stand", "tv stand")
    assert not label_matches("handle", "handlebar")


def test_rle_codec_checks_the_counts() -> None:
    """rle_counts parses COCO strings to the column-major runs; runs that do not cover the mask are refused."""
    m = np.zeros((4, 5), bool)
    m[1:3, 2:4] = True  # columns 2 and 3, rows 1-2
    # column-major: 9 background, 2 fg, 2 bg, 2 fg, 5 bg
    assert rle_counts(encode_rle(m)) == (4, 5, [9, 2, 2, 2, 5])
    assert np.array_equal(decode_rle({"size": [4, 5], "counts": [9, 2, 2, 2, 5]}), m)
    assert np.array_equal(decode_rle(encode_rle(m)), m)
    for bad, why in [
        ({"size": [4, 5], "counts": [9, 2, 2, 2, 4]}, "cover 19 pixels"),
        ({"size": [4, 5], "counts": "9"}, "cover 9 pixels"),
        ({"size": [4, 5], "counts": ""}, "cover 0 pixels"),
        ({"size": [4, 5], "counts": "9\x7f"}, "character"),
        ({"size": [4, 5], "counts": "Y"}, "ends inside"),
        ({"size": [4, 5], "counts": [25, -5]}, "negative"),
        ({"size": [4], "counts": [20]}, "'size'"),
    ]:
        with pytest.raises(RleError, match=why):
            rle_counts(bad)


def _bad_cases(tmp_path: Path) -> dict[str, tuple[dict[str, Any] | None, str]]:
    good = _coco_rle(_rect(10, 10, 20, 20))
    small = _coco_rle(np.ones((H // 2, W), bool))
    inst = np.zeros((H, W), np.uint8)
    inst[5:9, 5:9] = 1
    inst[30:40, 30:40] = 2
    cv2.imwrite(str(tmp_path / "inst.png"), inst)
    cv2.imwrite(str(tmp_path / "small.png"), inst[: H // 2])
    return {
        "missing frame": (None, "frame 0 has no detections file"),
        "wrong-size rle": (
            {"detections": [{"label": "drawer", "score": 0.9, "rle": small}]},
            f"'detections[0].rle.size' is [{H // 2}, {W}], but the frame is [{H}, {W}]",
        ),
        "wrong-size png": (
            {"instance_map": "small.png", "detections": [{"label": "a", "score": 0.9, "instance": 1}]},
            f"instance map is {H // 2}x{W}, but the frame is {H}x{W}",
        ),
        "bad rle": (
            {"detections": [{"label": "drawer", "score": 0.9, "rle": {"size": [H, W], "counts": "0000"}}]},
            "'detections[0].rle' is a bad RLE: 'counts' cover 0 pixels",
        ),
        "unknown category": (
            {
                "categories": [{"id": 1, "name": "drawer"}],
                "detections": [{"category_id": 5, "score": 0.9, "rle": good}],
            },
            "'detections[0].category_id' 5 is an unknown label (categories: 1)",
        ),
        "empty label": (
            {"detections": [{"label": " _ ", "score": 0.9, "rle": good}]},
            "'detections[0].label' ' _ ' is an unknown label",
        ),
        "unlabelled instance": (
            {"instance_map": "inst.png", "detections": [{"label": "a", "score": 0.9, "instance": 1}]},
            "instance 2 has no label",
        ),
        "score": ({"detections": [{"label": "a", "score": 1.5, "rle": good}]}, "'detections[0].score'"),
        "two masks": (
            {
                "instance_map": "inst.png",
                "detections": [{"label": "a", "score": 0.9, "rle": good, "instance": 1}],
            },
            "'detections[0]' needs exactly one of 'rle' and 'instance'",
        ),
        "frame mismatch": ({"frame": 4, "detections": []}, "'frame' is 4, but the file was read for frame 0"),
        "unknown key": (
            {"detections": [{"label": "a", "score": 0.9, "rle": good, "mask": 1}]},
            "'detections[0].mask'",
        ),
    }


CASES = [
    "missing frame",
    "wrong-size rle",
    "wrong-size png",
    "bad rle",
    "unknown category",
    "empty label",
    "unlabelled instance",
    "score",
    "two masks",
    "frame mismatch",
    "unknown key",
]


@pytest.mark.parametrize("case", CASES)
def test_bad_files_give_one_line_errors(tmp_path: Path, case: str) -> None:
    """Each bad input is a one-line FilesError naming the file, the frame and the key."""
    doc, needle = _bad_cases(tmp_path)[case]
    if doc is not None:
        _write(tmp_path, 0, doc)
    with pytest.raises(FilesError) as exc:
        _files(tmp_path).load(0, 0, width=W, height=H)
    msg = str(exc.value)
    assert needle in msg and "frame 0" in msg and "\n" not in msg, msg
    named = (
        "small.png"
        if case == "wrong-size png"
        else "inst.png"
        if case == "unlabelled instance"
        else "000000.json"
    )
    assert str(tmp_path / named) in msg, msg


def test_folder_and_name_are_checked(tmp_path: Path) -> None:
    """An empty or missing folder names perceive.files.path; the name pattern may use the stamp."""
    with pytest.raises(FilesError, match=r"perceive\.files\.path is empty"):
        DetectionFiles(FilesConfig())
    with pytest.raises(FilesError, match=r"perceive\.files\.path = .*: not a folder"):
        DetectionFiles(FilesConfig(path=str(tmp_path / "nope")))
    with pytest.raises(Exception, match=r"perceive\.files\.name"):
        FilesConfig(path=str(tmp_path), name="{index}")
    (tmp_path / "f_1500.json").write_text(json.dumps({"detections": []}))
    files = _files(tmp_path, name="f_{stamp_ns}")
    assert files.read(0, 1500).path == tmp_path / "f_1500.json"
    assert files.load(0, 1500, width=W, height=H).detections == ()


@pytest.mark.parametrize("instance_map", [False, True])
def test_write_detections_reads_back(tmp_path: Path, instance_map: bool) -> None:
    """write_detections (RLE or instance map) gives a file that loads to the same labels, scores and masks."""
    rng = np.random.default_rng(5)
    scene = [("cabinet", 0.9, _blob(rng, 5, 5, 40, 40)), ("drawer", 0.6, _blob(rng, 60, 10, 120, 50))]
    path = write_detections(tmp_path, 2, scene, instance_map=instance_map)
    assert path == tmp_path / "000002.json" and (tmp_path / "000002.png").exists() == instance_map
    loaded = _files(tmp_path).load(2, 0, width=W, height=H)
    assert [(d.label, d.score) for d in loaded.detections] == [(lab, s) for lab, s, _ in scene]
    for d, (_, _, m) in zip(loaded.detections, scene, strict=True):
        assert np.array_equal(d.mask, m)
    overlapping = [("a", 0.9, _rect(0, 0, 10, 10)), ("b", 0.9, _rect(5, 5, 20, 20))]
    if instance_map:
        with pytest.raises(FilesError, match="overlapping masks"):
            write_detections(tmp_path, 3, overlapping, instance_map=True)

"""Detections from files: any model's per-frame masks, labels and scores, read instead of a segmenter.

A folder (``perceive.files.path``) holds one JSON file per frame, named by ``perceive.files.name``
(default ``{frame:06d}`` → ``000012.json``). Each lists the frame's detections with a label, a score and
a mask, given as a COCO RLE object or as an instance id in a PNG instance map next to it. The format is
in ``docs/perceive-files.md``.

The detections answer the prompts of the LLM reasoning: a detection answers the first prompt whose label
it names (:func:`label_matches`); detections that answer no prompt are not returned, as a segmenter that
was not asked for them would not find them. The answers go through the same two-stage runtime as every
segmenter's (:func:`~fslam.perceive.two_stage.run_two_stage`: role thresholds, NMS, post-filters and the
2D relation rules of ``perceive.rules``). The files tagger (:func:`file_tags`) tags a frame with the labels
of its file.

Every problem with a file is a :class:`FilesError` naming the file, the frame and the key.
"""

from __future__ import annotations

import hashlib
import json
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from fslam.config import setting
from fslam.errors import ConfigError
from fslam.msgs.base import Role
from fslam.msgs.perceive import DetectionSet
from fslam.perceive.errors import PerceiveError
from fslam.perceive.knowledge import canonical_label
from fslam.perceive.labels import match_key, normalize_label
from fslam.perceive.relations2d import Det2D, PromptSet, Rules2DConfig, mask_box
from fslam.perceive.rle import RleError, decode_rle, encode_rle, rle_counts
from fslam.perceive.two_stage import RawDetection, run_two_stage

__all__ = [
    "FORMAT",
    "DetectionFiles",
    "FileDetection",
    "FilesConfig",
    "FilesError",
    "FrameDetections",
    "FrameFile",
    "file_tags",
    "label_matches",
    "segment_files",
    "write_detections",
]

#: The ``format`` value of a detections file (optional in the file; another value is refused).
FORMAT = "fslam.detections/1"

_DET_KEYS = frozenset({"label", "category_id", "score", "rle", "instance", "box_xyxy"})
_TOP_KEYS = frozenset({"format", "frame", "image_size", "categories", "instance_map", "detections"})


class FilesError(PerceiveError):
    """A detections file is missing or malformed (names the file, the frame and the key)."""


@dataclass(frozen=True)
class FilesConfig:
    """Where ``perceive.segmenter = "files"`` and ``perceive.tagger = "files"`` read detections."""

    path: str = setting("", "Folder of the per-frame detection files (docs/perceive-files.md).")
    name: str = setting(
        "{frame:06d}",
        "File name of a frame's JSON without .json; {frame} is the frame index, {stamp_ns} its source stamp.",
    )

    def __post_init__(self) -> None:
        try:
            self.name.format(frame=0, stamp_ns=0)
        except (KeyError, IndexError, ValueError) as exc:
            raise ConfigError(
                f"perceive.files.name = {self.name!r}: not a format string of {{frame}} and {{stamp_ns}} ({exc})"
            ) from None


@dataclass(frozen=True)
class FrameFile:
    """The files of one frame, read but not parsed beyond what their hash needs.

    Attributes:
        path: The frame's JSON file.
        data: Its bytes.
        doc: Its parsed top-level object.
        instance_map: The PNG instance map it names, or None.
        instance_map_data: The PNG's bytes (empty when there is none).
    """

    path: Path
    data: bytes
    doc: Mapping[str, Any]
    instance_map: Path | None
    instance_map_data: bytes

    def digest(self) -> dict[str, str]:
        """Content hashes of the files (a cassette request's key changes when either file changes)."""
        out = {"file_sha256": hashlib.sha256(self.data).hexdigest()}
        if self.instance_map is not None:
            out["instance_map_sha256"] = hashlib.sha256(self.instance_map_data).hexdigest()
        return out


@dataclass(frozen=True, eq=False)
class FileDetection:
    """One detection of a file.

    Attributes:
        label: The label as the file gives it (or its category's name).
        score: Detector score in [0, 1].
        mask: H×W boolean mask.
        box_xyxy: Inclusive pixel box (the file's ``box_xyxy``, else the mask's bounding box).
    """

    label: str
    score: float
    mask: np.ndarray
    box_xyxy: tuple[float, float, float, float]


@dataclass(frozen=True, eq=False)
class FrameDetections:
    """The parsed, checked detections of one frame's file."""

    file: FrameFile
    detections: tuple[FileDetection, ...]


def label_matches(file_label: str, prompt: str) -> bool:
    """A file's label answers a prompt: same words (spaces and hyphens aside) or the same canonical label."""
    a = normalize_label(file_label)
    b = normalize_label(prompt)
    return match_key(a) == match_key(b) or canonical_label(a) == canonical_label(b)


class DetectionFiles:
    """Reads and checks a folder of per-frame detection files (the last frame read is cached)."""

    def __init__(self, cfg: FilesConfig) -> None:
        """Open the folder.

        Raises:
            FilesError: ``perceive.files.path`` is empty or is not a folder.
        """
        if not cfg.path:
            raise FilesError(
                "perceive.files.path is empty: set it to the folder of per-frame detection files "
                "(docs/perceive-files.md)"
            )
        self.root = Path(cfg.path)
        if not self.root.is_dir():
            raise FilesError(f"perceive.files.path = {cfg.path}: not a folder")
        self.cfg = cfg
        self._file: tuple[int, FrameFile] | None = None
        self._dets: tuple[int, tuple[int, int], FrameDetections] | None = None

    def path_of(self, frame: int, stamp_ns: int) -> Path:
        """The JSON file of a frame."""
        return self.root / (self.cfg.name.format(frame=frame, stamp_ns=stamp_ns) + ".json")

    def read(self, frame: int, stamp_ns: int) -> FrameFile:
        """The files of a frame, read and hashed.

        Raises:
            FilesError: The JSON file or the instance map it names is missing, or the JSON is malformed.
        """
        if self._file is not None and self._file[0] == frame:
            return self._file[1]
        path = self.path_of(frame, stamp_ns)
        try:
            data = path.read_bytes()
        except FileNotFoundError:
            raise FilesError(
                f"{path}: frame {frame} has no detections file (perceive.files.path = {self.cfg.path}, "
                f"perceive.files.name = {self.cfg.name!r})"
            ) from None
        try:
            doc = json.loads(data)
        except (json.JSONDecodeError, UnicodeDecodeError) as exc:
            raise FilesError(f"{path}: frame {frame}: not JSON ({exc})") from None
        if not isinstance(doc, dict):
            raise FilesError(f"{path}: frame {frame}: the top level must be an object")
        unknown = sorted(set(doc) - _TOP_KEYS)
        if unknown:
            raise FilesError(
                f"{path}: frame {frame}: unknown key '{unknown[0]}' (known: {', '.join(sorted(_TOP_KEYS))})"
            )
        fmt = doc.get("format", FORMAT)
        if fmt != FORMAT:
            raise FilesError(f"{path}: frame {frame}: 'format' is {fmt!r}; this fslam reads {FORMAT!r}")
        inst = doc.get("instance_map")
        inst_path: Path | None = None
        inst_data = b""
        if inst is not None:
            if not isinstance(inst, str) or not inst:
                raise FilesError(f"{path}: frame {frame}: 'instance_map' must be a PNG file name")
            inst_path = path.parent / inst
            try:
                inst_data = inst_path.read_bytes()
            except FileNotFoundError:
                raise FilesError(
                    f"{inst_path}: frame {frame}: the instance map named by {path.name} 'instance_map' is missing"
                ) from None
        ff = FrameFile(path, data, doc, inst_path, inst_data)
        self._file = (frame, ff)
        return ff

    def load(self, frame: int, stamp_ns: int, *, width: int, height: int) -> FrameDetections:
        """The checked detections of a frame whose image is ``width`` × ``height``.

        Raises:
            FilesError: A missing file, a mask of the wrong size, a bad RLE, an unknown label (a
                ``category_id`` not in ``categories``, an empty label, an instance without an entry), a
                score outside [0, 1], a bad box, an empty mask.
        """
        if self._dets is not None and self._dets[0] == frame and self._dets[1] == (width, height):
            return self._dets[2]
        ff = self.read(frame, stamp_ns)
        dets = _parse(ff, frame, width, height)
        self._dets = (frame, (width, height), dets)
        return dets


def _parse(ff: FrameFile, frame: int, width: int, height: int) -> FrameDetections:
    where = f"{ff.path}: frame {frame}"
    doc = ff.doc
    if "frame" in doc and doc["frame"] != frame:
        raise FilesError(f"{where}: 'frame' is {doc['frame']!r}, but the file was read for frame {frame}")
    if "image_size" in doc and list(doc["image_size"]) != [height, width]:
        raise FilesError(
            f"{where}: 'image_size' is {doc['image_size']!r}, but the frame is [{height}, {width}]"
        )
    categories = _categories(doc.get("categories"), where)
    raw = doc.get("detections")
    if not isinstance(raw, list):
        raise FilesError(f"{where}: 'detections' must be a list")
    instance = _instance_map(ff, frame, width, height)
    used: set[int] = set()
    out = []
    for i, d in enumerate(raw):
        key = f"detections[{i}]"
        if not isinstance(d, dict):
            raise FilesError(f"{where}: '{key}' must be an object")
        unknown = sorted(set(d) - _DET_KEYS)
        if unknown:
            raise FilesError(
                f"{where}: '{key}.{unknown[0]}' is not a detection key (known: {', '.join(sorted(_DET_KEYS))})"
            )
        label = _label(d, categories, where, key)
        score = d.get("score")
        if not isinstance(score, int | float) or isinstance(score, bool) or not 0.0 <= float(score) <= 1.0:
            raise FilesError(f"{where}: '{key}.score' must be a number in [0, 1], got {score!r}")
        if ("rle" in d) == ("instance" in d):
            raise FilesError(f"{where}: '{key}' needs exactly one of 'rle' and 'instance'")
        if "rle" in d:
            mask = _rle_mask(d["rle"], where, f"{key}.rle", width, height)
        else:
            iid = d["instance"]
            if instance is None:
                raise FilesError(f"{where}: '{key}.instance' needs the file's 'instance_map'")
            if not isinstance(iid, int) or isinstance(iid, bool) or iid <= 0:
                raise FilesError(f"{where}: '{key}.instance' must be a positive int, got {iid!r}")
            if iid in used:
                raise FilesError(f"{where}: '{key}.instance' {iid} is named by two detections")
            used.add(iid)
            mask = instance == iid
        box_m = mask_box(mask)
        if box_m is None:
            raise FilesError(f"{where}: '{key}' has an empty mask")
        box = _box(d["box_xyxy"], where, f"{key}.box_xyxy", width, height) if "box_xyxy" in d else box_m
        out.append(FileDetection(label, float(score), mask, box))
    if instance is not None:
        present = {int(v) for v in np.unique(instance) if v != 0}
        orphans = sorted(present - used)
        if orphans:
            raise FilesError(
                f"{ff.instance_map}: frame {frame}: instance {orphans[0]} has no label (no '{ff.path.name}' "
                "detections entry names it)"
            )
    return FrameDetections(ff, tuple(out))


def _categories(raw: Any, where: str) -> dict[int, str]:
    if raw is None:
        return {}
    if not isinstance(raw, list):
        raise FilesError(f"{where}: 'categories' must be a list of {{id, name}}")
    out: dict[int, str] = {}
    for i, c in enumerate(raw):
        if (
            not isinstance(c, dict)
            or not isinstance(c.get("id"), int)
            or not isinstance(c.get("name"), str)
            or not normalize_label(c["name"])
        ):
            raise FilesError(f'{where}: \'categories[{i}]\' must be {{"id": int, "name": non-empty str}}')
        if c["id"] in out:
            raise FilesError(f"{where}: 'categories[{i}].id' {c['id']} is listed twice")
        out[c["id"]] = c["name"]
    return out


def _label(d: Mapping[str, Any], categories: Mapping[int, str], where: str, key: str) -> str:
    if ("label" in d) == ("category_id" in d):
        raise FilesError(f"{where}: '{key}' needs exactly one of 'label' and 'category_id'")
    if "category_id" in d:
        cid = d["category_id"]
        if cid not in categories or isinstance(cid, bool):
            known = ", ".join(str(k) for k in sorted(categories)) or "none"
            raise FilesError(
                f"{where}: '{key}.category_id' {cid!r} is an unknown label (categories: {known})"
            )
        return categories[cid]
    label = d["label"]
    if not isinstance(label, str) or not normalize_label(label):
        raise FilesError(
            f"{where}: '{key}.label' {label!r} is an unknown label (it must be a non-empty name)"
        )
    return label


def _rle_mask(rle: Any, where: str, key: str, width: int, height: int) -> np.ndarray:
    try:
        h, w, _ = rle_counts(rle)
        if (h, w) != (height, width):
            raise FilesError(
                f"{where}: '{key}.size' is [{h}, {w}], but the frame is [{height}, {width}] (height, width)"
            )
        return decode_rle(rle)
    except RleError as exc:
        raise FilesError(f"{where}: '{key}' is a bad RLE: {exc}") from None


def _instance_map(ff: FrameFile, frame: int, width: int, height: int) -> np.ndarray | None:
    if ff.instance_map is None:
        return None
    import cv2

    where = f"{ff.instance_map}: frame {frame}"
    img = cv2.imdecode(np.frombuffer(ff.instance_map_data, np.uint8), cv2.IMREAD_UNCHANGED)
    if img is None or not ff.instance_map_data.startswith(b"\x89PNG"):
        raise FilesError(f"{where}: not a PNG file")
    if img.ndim != 2 or img.dtype not in (np.uint8, np.uint16):
        raise FilesError(
            f"{where}: an instance map must be a single-channel 8- or 16-bit PNG, got {img.dtype} {img.shape}"
        )
    if img.shape != (height, width):
        raise FilesError(
            f"{where}: the instance map is {img.shape[0]}x{img.shape[1]}, but the frame is {height}x{width} "
            "(height x width)"
        )
    return img


def _box(raw: Any, where: str, key: str, width: int, height: int) -> tuple[float, float, float, float]:
    if (
        not isinstance(raw, list)
        or len(raw) != 4
        or not all(isinstance(v, int | float) and not isinstance(v, bool) and math.isfinite(v) for v in raw)
    ):
        raise FilesError(f"{where}: '{key}' must be [x0, y0, x1, y1] (numbers), got {raw!r}")
    x0, y0, x1, y1 = (float(v) for v in raw)
    if not (0 <= x0 <= x1 <= width - 1 and 0 <= y0 <= y1 <= height - 1):
        raise FilesError(
            f"{where}: '{key}' {raw!r} is not an inclusive box inside the {width}x{height} image"
        )
    return (x0, y0, x1, y1)


def file_tags(dets: FrameDetections) -> tuple[tuple[str, ...], tuple[float, ...]]:
    """The files tagger: each label of the file once (normalised, in file order), with its best score."""
    best: dict[str, float] = {}
    for d in dets.detections:
        tag = normalize_label(d.label)
        best[tag] = max(best.get(tag, 0.0), d.score)
    return tuple(best), tuple(best.values())


def segment_files(
    dets: FrameDetections,
    prompts: PromptSet,
    *,
    width: int,
    height: int,
    rules: Rules2DConfig,
    frame: int = 0,
    stamp_ns: int = 0,
) -> DetectionSet:
    """Answer the prompts from a frame's file, through the shared two-stage runtime.

    Each file detection answers the first prompt (in prompt order) whose label it names; it is returned
    in that prompt's stage, with the prompt's label and role and the file's label as ``raw_label``.
    """
    answers: dict[str, list[FileDetection]] = {}
    for d in dets.detections:
        for label, _ in prompts.prompts:
            if label_matches(d.label, label):
                answers.setdefault(label, []).append(d)
                break

    def detect(stage: int, stage_prompts: Sequence[tuple[str, Role]]) -> list[RawDetection]:
        return [
            RawDetection(Det2D(label, role, d.score, d.box_xyxy, d.mask), d.label)
            for label, role in stage_prompts
            for d in answers.get(label, ())
        ]

    return run_two_stage(
        prompts, detect, width=width, height=height, rules=rules, frame=frame, stamp_ns=stamp_ns
    ).detections


def write_detections(
    folder: str | Path,
    frame: int,
    detections: Sequence[tuple[str, float, np.ndarray]],
    *,
    stamp_ns: int = 0,
    name: str = "{frame:06d}",
    instance_map: bool = False,
) -> Path:
    """Write one frame's detections file, for converting a model's output (see docs/perceive-files.md).

    Args:
        folder: The folder (``perceive.files.path``); created if missing.
        frame: Frame index.
        detections: ``(label, score, H×W boolean mask)`` per detection.
        stamp_ns: Source stamp, for a ``name`` that uses ``{stamp_ns}``.
        name: ``perceive.files.name``.
        instance_map: Write the masks as a 16-bit PNG instance map (ids 1, 2, … in order) instead of
            COCO RLE; the masks must not overlap.

    Returns:
        The JSON file written.

    Raises:
        FilesError: Masks of different sizes, overlapping masks for an instance map, or more than
            65535 of them.
    """
    root = Path(folder)
    root.mkdir(parents=True, exist_ok=True)
    stem = name.format(frame=frame, stamp_ns=stamp_ns)
    path = root / f"{stem}.json"
    masks = [np.asarray(m, dtype=bool) for _, _, m in detections]
    shapes = {m.shape for m in masks}
    if len(shapes) > 1:
        raise FilesError(f"{path}: frame {frame}: the masks have different sizes {sorted(shapes)}")
    doc: dict[str, Any] = {"format": FORMAT, "frame": frame}
    if shapes:
        doc["image_size"] = list(next(iter(shapes)))
    if instance_map and masks:
        import cv2

        if len(masks) > 65535:
            raise FilesError(f"{path}: frame {frame}: {len(masks)} masks do not fit a 16-bit instance map")
        if (np.sum(masks, axis=0) > 1).any():
            raise FilesError(
                f"{path}: frame {frame}: overlapping masks cannot share an instance map; use RLE"
            )
        inst = np.zeros(masks[0].shape, np.uint16)
        for i, m in enumerate(masks, start=1):
            inst[m] = i
        ok, png = cv2.imencode(".png", inst)
        if not ok:
            raise FilesError(f"{path}: frame {frame}: could not encode the instance map")
        (root / f"{stem}.png").write_bytes(png.tobytes())
        doc["instance_map"] = f"{stem}.png"
        doc["detections"] = [
            {"label": lab, "score": float(s), "instance": i}
            for i, (lab, s, _) in enumerate(detections, start=1)
        ]
    else:
        doc["detections"] = [
            {"label": lab, "score": float(s), "rle": encode_rle(m)}
            for (lab, s, _), m in zip(detections, masks, strict=True)
        ]
    path.write_text(json.dumps(doc, indent=1) + "\n")
    return path

"""Detection-level relation evidence η (paper Eq. 1), O-C-U chains, and remote 2D evidence.

For a child detection u (carrier or unit) and a parent detection o (object or carrier):

    η = δ · min(s_o, s_u) · |m_u ∩ m_o| / |m_u|

with δ the label-level gate of the frame's hierarchy (:class:`~fslam.lift.structure.FrameStructure`),
s the detection scores and m the full-resolution masks. Alongside η each record carries the 2D relation
rules' signals for the pair when the perceive stage produced a ``RelationHint`` for it (box and mask
containment, pass_thr, selection, status), and the assignment strength the mapper's evidence uses
(mapper.md §7.1).
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass

import numpy as np

from fslam.lift.config import LiftConfig
from fslam.lift.structure import FrameStructure, edge_type_for, normalize_label
from fslam.msgs import (
    EdgeType,
    OcuChain,
    RelationEvidence,
    RelationHint,
    RelationStatus,
    RemoteEvidence,
    Role,
)

__all__ = [
    "Box",
    "MaskedDet",
    "assign_strength",
    "box_contain",
    "boxes_overlap",
    "chosen_parent",
    "frame_evidence",
    "is_strong",
    "mask_overlap",
    "ocu_chains",
    "parents_of",
    "relation_key",
    "remote_evidence",
]

Box = tuple[float, float, float, float]

_POPCOUNT = np.array([bin(i).count("1") for i in range(256)], dtype=np.uint8)


def _popcount(a: np.ndarray) -> int:
    """Set bits of a uint8 array (``numpy.bitwise_count`` where numpy has it, else a byte table)."""
    if _BITWISE_COUNT is not None:
        return int(_BITWISE_COUNT(a).sum(dtype=np.int64))
    return int(_POPCOUNT[a].sum(dtype=np.int64))


_BITWISE_COUNT = getattr(np, "bitwise_count", None)


@dataclass(frozen=True, eq=False)
class MaskedDet:
    """A detection with its mask's pixels, as the evidence rules see it.

    Attributes:
        det_id: Detection id.
        label: Normalised label.
        role: Role.
        score: Detection score s.
        box_xyxy: Inclusive pixel box.
        bits: The mask bit-packed row-major (``numpy.packbits``), full resolution.
        pixels: Flat indices (row-major, ascending) of the mask's set pixels (|m| = ``len(pixels)``).
        mask_box: Inclusive bounding box of the set pixels (None for an empty mask).
    """

    det_id: int
    label: str
    role: Role
    score: float
    box_xyxy: Box
    bits: np.ndarray
    pixels: np.ndarray
    mask_box: Box | None

    @staticmethod
    def build(
        det_id: int,
        label: str,
        role: Role,
        score: float,
        box_xyxy: Box,
        bits: np.ndarray,
        width: int,
        height: int,
    ) -> MaskedDet:
        """From a bit-packed mask of a ``width`` × ``height`` image; only the bytes that hold set bits are
        unpacked."""
        set_bytes = np.flatnonzero(bits != 0)  # (a bool array: numpy's fast nonzero path)
        if not set_bytes.size:
            return MaskedDet(det_id, label, role, score, box_xyxy, bits, np.zeros(0, np.int64), None)
        b0, b1 = int(set_bytes[0]), int(set_bytes[-1]) + 1
        pixels = np.flatnonzero(np.unpackbits(bits[b0:b1]).view(bool)) + 8 * b0
        if pixels[-1] >= width * height:  # set padding bits of a malformed mask
            pixels = pixels[pixels < width * height]
            if not pixels.size:
                return MaskedDet(det_id, label, role, score, box_xyxy, bits, np.zeros(0, np.int64), None)
        cols = pixels % width
        first, last = int(pixels[0]), int(pixels[-1])
        mbox = (float(cols.min()), float(first // width), float(cols.max()), float(last // width))
        return MaskedDet(det_id, label, role, score, box_xyxy, bits, pixels, mbox)

    def contains(self, pixels: np.ndarray) -> np.ndarray:
        """Which of these flat pixel indices are set in the mask."""
        shift = (7 - (pixels & 7)).astype(np.uint8)
        return ((self.bits[pixels >> 3] >> shift) & 1).astype(bool)

    def overlap_count(self, child: MaskedDet) -> int:
        """|m_child ∩ m_self| in pixels, from the AND of both packed masks (one byte per 8 pixels).

        Only the bytes between the later first pixel and the earlier last pixel L of the two masks can
        hold a common pixel; bits after L in L's byte are masked off (they can only be padding bits of
        a malformed mask, never a pixel of both).
        """
        if not child.pixels.size or not self.pixels.size:
            return 0
        last = min(int(child.pixels[-1]), int(self.pixels[-1]))
        lo = max(int(child.pixels[0]), int(self.pixels[0])) >> 3
        hi = (last >> 3) + 1
        if lo >= hi:
            return 0
        both = np.bitwise_and(child.bits[lo:hi], self.bits[lo:hi])
        both[-1] &= np.uint8((0xFF << (7 - (last & 7))) & 0xFF)
        return _popcount(both)

    @property
    def area(self) -> int:
        """|m| in pixels."""
        return int(self.pixels.size)


def _inter(a: Box, b: Box) -> float:
    w = min(a[2], b[2]) - max(a[0], b[0]) + 1.0
    h = min(a[3], b[3]) - max(a[1], b[1]) + 1.0
    return max(0.0, w) * max(0.0, h)


def boxes_overlap(a: Box, b: Box) -> bool:
    """Inclusive pixel boxes share at least one pixel."""
    return _inter(a, b) > 0.0


def box_contain(child: Box, parent: Box) -> float:
    """Fraction of the child box inside the parent box (inclusive +1 convention, no padding)."""
    area = max(0.0, child[2] - child[0] + 1.0) * max(0.0, child[3] - child[1] + 1.0)
    return _inter(child, parent) / area if area > 0 else 0.0


def mask_overlap(child: MaskedDet, parent: MaskedDet) -> int:
    """|m_child ∩ m_parent| in pixels, gathered over the child's pixels only (no full-image pass)."""
    if (
        child.mask_box is None
        or parent.mask_box is None
        or not boxes_overlap(child.mask_box, parent.mask_box)
    ):
        return 0
    return parent.overlap_count(child)


def assign_strength(selected: bool, status: RelationStatus, cfg: LiftConfig) -> float:
    """Strength of the chosen edge of an assignment group (mapper.md §5.4, §7.1).

    0 unless the edge is selected; then ``strength_confirmed`` (0.85) for a ``confirmed`` decision and
    ``strength_selected`` (1.0) otherwise (``confirmed_mask``, or a selection by a later rule).
    """
    if not selected:
        return 0.0
    return cfg.strength_confirmed if status is RelationStatus.CONFIRMED else cfg.strength_selected


def is_strong(ev: RelationEvidence, cfg: LiftConfig) -> bool:
    """A strong parent edge: selected, or mask containment ≥ 0.6, or box containment ≥ 0.5 (mapper.md §3)."""
    mc = ev.mask_contain
    return (
        ev.selected
        or (not math.isnan(mc) and mc >= cfg.strong_mask_contain)
        or ev.contain >= cfg.strong_contain
    )


def frame_evidence(
    dets: Sequence[MaskedDet],
    hints: Iterable[RelationHint],
    structure: FrameStructure,
    cfg: LiftConfig,
) -> list[RelationEvidence]:
    """B_t: evidence for every role-fitting, δ-allowed pair of ``dets`` with overlapping masks or boxes.

    Args:
        dets: The frame's observations (only detections that were lifted take part).
        hints: The 2D relation rules' candidates of the frame; their fields are attached to the pair.
        structure: The frame's hierarchy (δ and relation texts).
        cfg: Lift settings (``evidence_include_gated`` also lists δ = 0 pairs with η = 0).

    Returns:
        Records sorted by (child, edge type, parent).
    """
    by_pair: dict[tuple[int, int], RelationHint] = {(h.child_det, h.parent_det): h for h in hints}
    n = len(dets)
    if n == 0:
        return []
    # Candidate pairs, vectorised over all (child, parent): roles that make an edge, δ (unless gated pairs
    # are listed too) and overlapping detection boxes or mask boxes; masks are compared only for these.
    role_code = {Role.O: 0, Role.C: 1, Role.U: 2}
    roles = np.array([role_code[d.role] for d in dets])
    fits = ((roles[:, None] == 1) & (roles[None, :] == 0)) | ((roles[:, None] == 2) & (roles[None, :] < 2))
    names = sorted({d.label for d in dets})
    lab = np.array([names.index(d.label) for d in dets])
    allowed_rows = {}
    for d in dets:
        if (d.label, d.role) not in allowed_rows:
            allowed = structure.allowed_parents(d.label, d.role)
            allowed_rows[(d.label, d.role)] = np.array([name in allowed for name in names], dtype=bool)
    gates = np.stack([allowed_rows[(d.label, d.role)][lab] for d in dets])
    boxes = np.array([d.box_xyxy for d in dets], dtype=np.float64)
    mboxes = np.array(
        [d.mask_box if d.mask_box is not None else (np.nan,) * 4 for d in dets], dtype=np.float64
    )

    def overlapping(b: np.ndarray) -> np.ndarray:
        w = np.minimum(b[:, None, 2], b[None, :, 2]) - np.maximum(b[:, None, 0], b[None, :, 0]) + 1.0
        h = np.minimum(b[:, None, 3], b[None, :, 3]) - np.maximum(b[:, None, 1], b[None, :, 1]) + 1.0
        return (w > 0) & (h > 0)

    box_ov = overlapping(boxes)
    mask_ov = overlapping(mboxes)
    cand = fits & (gates | cfg.evidence_include_gated) & (box_ov | mask_ov)
    np.fill_diagonal(cand, False)
    out: list[RelationEvidence] = []
    for ci, pi in zip(*np.nonzero(cand), strict=True):
        c, p = dets[ci], dets[pi]
        kind = edge_type_for(c.role, p.role)
        if kind is None:
            continue
        gate = int(gates[ci, pi])
        inter = p.overlap_count(c) if mask_ov[ci, pi] else 0
        if inter == 0 and not box_ov[ci, pi]:
            continue
        overlap = inter / c.area if c.area else 0.0
        min_score = min(c.score, p.score)
        hint = by_pair.get((c.det_id, p.det_id))
        if hint is not None:
            contain, mask_contain = hint.contain, hint.mask_contain
            selected, status = hint.selected, hint.status
        else:
            contain, mask_contain = box_contain(c.box_xyxy, p.box_xyxy), math.nan
            selected, status = False, RelationStatus.NONE
        out.append(
            RelationEvidence(
                child_det=c.det_id,
                parent_det=p.det_id,
                edge_type=kind,
                gate=gate,
                min_score=min_score,
                mask_overlap=overlap,
                eta=gate * min_score * overlap,
                contain=contain,
                mask_contain=mask_contain,
                pass_thr=contain >= cfg.contain_thr,
                selected=selected,
                status=status,
                assign_strength=assign_strength(selected, status, cfg),
                relation_text=structure.relation_text(kind, c.label, p.label),
            )
        )
    out.sort(key=lambda e: (e.child_det, e.edge_type.value, e.parent_det))
    return out


def chosen_parent(
    evidence: Iterable[RelationEvidence], child: int, kind: EdgeType
) -> RelationEvidence | None:
    """The chosen (selected, δ = 1) edge of a child's assignment group, lowest parent id first."""
    best: RelationEvidence | None = None
    for e in evidence:
        if (
            e.child_det == child
            and e.edge_type is kind
            and e.selected
            and e.gate
            and (best is None or e.parent_det < best.parent_det)
        ):
            best = e
    return best


def ocu_chains(evidence: Sequence[RelationEvidence]) -> list[OcuChain]:
    """O-C-U chains: a unit's chosen C-U carrier whose own chosen O-C edge names an object."""
    oc: dict[int, int] = {}
    for e in evidence:
        if e.edge_type is EdgeType.OC and e.selected and e.gate and e.child_det not in oc:
            oc[e.child_det] = e.parent_det
    chains = {
        (e.child_det, e.parent_det, oc[e.parent_det])
        for e in evidence
        if e.edge_type is EdgeType.CU and e.selected and e.gate and e.parent_det in oc
    }
    return [OcuChain(u, c, o) for u, c, o in sorted(chains)]


def relation_key(src: str, relation: str, dst: str) -> str:
    """``src|relation|dst`` with every part normalised (lower case, separators as spaces)."""
    return "|".join(normalize_label(s) for s in (src, relation, dst))


def remote_evidence(
    dets: Sequence[tuple[int, str, float]], remote: Sequence[tuple[str, str, str]]
) -> list[RemoteEvidence]:
    """Remote 2D evidence (mapper.md §2.4).

    One best-scoring detection per label (ties: the lower id); every remote candidate (source, target,
    relation) whose two labels are both detected gives one record with evidence = min of the two scores.

    Args:
        dets: ``(det_id, label, score)`` of the frame's observations.
        remote: The hierarchy's remote candidates.
    """
    best: dict[str, tuple[int, float]] = {}
    for det_id, label, score in sorted(dets):
        cur = best.get(label)
        if cur is None or score > cur[1]:
            best[label] = (det_id, score)
    out: list[RemoteEvidence] = []
    for a, b, text in remote:
        if a in best and b in best:
            (ia, sa), (ib, sb) = best[a], best[b]
            out.append(RemoteEvidence(ia, ib, a, b, text, relation_key(a, text, b), sa, sb, min(sa, sb)))
    return out


def parents_of(
    evidence: Iterable[RelationEvidence], cfg: LiftConfig
) -> Mapping[int, tuple[list[int], list[int]]]:
    """Child det → (local parent dets, strong parent dets), both sorted, δ = 1 edges only."""
    out: dict[int, tuple[list[int], list[int]]] = {}
    for e in evidence:
        if not e.gate:
            continue
        local, strong = out.setdefault(e.child_det, ([], []))
        local.append(e.parent_det)
        if is_strong(e, cfg):
            strong.append(e.parent_det)
    for local, strong in out.values():
        local.sort()
        strong.sort()
    return out

"""The loop panel: candidates by stream, verification, the consistency gate, and the pose corrections.

On a query keyframe's frame every candidate is drawn as a line between the two keyframes (displayed
world): accepted pairs green, rejected ones red (verification or gate), unverified candidates grey, each
labelled with its streams and reason; the lines are cleared on the next frame without loop messages.
Loops the gate added stay drawn (``loops/closures``) and follow the keyframes at every pose update.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import numpy as np

if TYPE_CHECKING:
    from fslam.msgs import LoopCandidates, LoopGateSet, PoseUpdate, TopologyRetrieval, VerificationResult
    from fslam.viz.columns import Columns
    from fslam.viz.trajectories import DisplayFrame, PoseBook

__all__ = ["LoopPanel", "loop_markdown"]

_ACCEPTED = (40, 200, 90)
_REJECTED = (230, 50, 50)
_UNVERIFIED = (160, 160, 160)
_CLOSURE = (255, 60, 200)
_CORRECTION = (200, 60, 200)


def _streams(streams: tuple[Any, ...]) -> str:
    return "+".join(s.value for s in streams) or "visual"


def loop_markdown(
    f: int,
    cands: LoopCandidates | None,
    ver: VerificationResult | None,
    gate: LoopGateSet | None,
    topo: TopologyRetrieval | None = None,
) -> str:
    """The frame's loop decisions as markdown tables (with ``/loop/topology``: S_F and graphlet matches)."""
    q = next((m.query_kf for m in (cands, ver, topo) if m is not None), None)
    lines = [f"## Loop, frame {f}" + (f", query keyframe {q}" if q is not None else ""), ""]
    by_kf = {t.kf_id: t for t in topo.candidates} if topo is not None else {}
    if cands is not None and cands.candidates:
        lines += [
            "### Candidates",
            "",
            "| stream | kf | score | S_G | S_F | S_FT | rank |",
            "|---|---|---|---|---|---|---|",
        ]
        for c in cands.candidates:
            t = by_kf.get(c.kf_id) if c.stream.value != "visual" else None
            s_f = f"{t.s_f:.3f}" if t is not None else "—"
            lines.append(
                f"| {c.stream.value} | {c.kf_id} | {c.score:.4f} | {c.s_g:.3f} | {s_f} | {c.s_ft:.3f} | {c.rank} |"
            )
        lines.append("")
    if topo is not None:
        lines.append(
            f"Functional-topology retrieval skipped: {topo.skipped}"
            if topo.skipped
            else f"Functional-topology retrieval: {topo.n_query_graphlets} query graphlets, "
            f"{topo.n_scored} of {topo.n_keyframes} keyframes scored."
        )
        lines.append("")
        for t in topo.candidates:
            if not t.matches:
                continue
            lines += [
                f"### Graphlet matches, kf {t.kf_id} ({_streams(t.streams)}; verification: {t.verification})",
                "",
                "| g | h_g | query nodes | matched nodes | w | S_sem | S_shape | ψ |",
                "|---|---|---|---|---|---|---|---|",
            ]
            for g in t.matches:
                psi = f"{g.psi:.2f}" if g.n_edges else "—"
                lines.append(
                    f"| {g.query_graphlet} | {g.match_graphlet} | {' '.join(g.query_nodes)} "
                    f"| {' '.join(g.match_nodes)} | {g.w:.3f} | {g.s_sem:.3f} | {g.s_shape:.3f} | {psi} |"
                )
            lines.append("")
    if ver is not None and ver.results:
        lines += [
            "### Verification",
            "",
            "| pair | streams | accepted | inliers / matches | reason | detail |",
            "|---|---|---|---|---|---|",
        ]
        for v in ver.results:
            lines.append(
                f"| {v.kf_query}↔{v.kf_match} | {_streams(v.streams)} | {v.accepted} | {v.n_inliers}/{v.n_matches} "
                f"| {v.reason} | {v.detail} |"
            )
        lines.append("")
    if gate is not None and gate.decisions:
        lines += [
            "### Consistency gate",
            "",
            "| pair | added | reason | Δt (m) | Δr (rad) | path (m) |",
            "|---|---|---|---|---|---|",
        ]
        for d in gate.decisions:
            lines.append(
                f"| {d.kf_query}↔{d.kf_match} | {d.added} | {d.reason} | {d.trans_discrepancy_m:.3f} "
                f"| {d.rot_discrepancy_rad:.3f} | {d.path_m:.2f} |"
            )
        lines.append("")
    return "\n".join(lines)


@dataclass
class LoopPanel:
    """Loop lines and texts of one run (``prefix``)."""

    prefix: str
    closures: list[tuple[int, int, str]] = field(default_factory=list)
    _shown: bool = False

    def _lines(
        self, pairs: list[tuple[int, int, str]], book: PoseBook, view: DisplayFrame
    ) -> tuple[list[Any], list[str]]:
        strips, labels = [], []
        for a, b, label in pairs:
            pa, pb = book.position(a), book.position(b)
            if pa is None or pb is None:
                continue
            strips.append(view.points(np.stack([pa, pb])).tolist())
            labels.append(label)
        return strips, labels

    def _draw(
        self,
        rr: Any,
        rec: Any,
        path: str,
        pairs: list[tuple[int, int, str]],
        color: Any,
        book: PoseBook,
        view: DisplayFrame,
        radius: float,
    ) -> None:
        strips, labels = self._lines(pairs, book, view)
        if strips:
            rec.log(path, rr.LineStrips3D(strips, labels=labels, colors=[color], radii=radius))
        else:
            rec.log(path, rr.Clear(recursive=False))

    def frame(
        self,
        rr: Any,
        rec: Any,
        m: dict[str, Any],
        f: int,
        stamp_ns: int,
        book: PoseBook,
        view: DisplayFrame,
        cols: Columns,
    ) -> None:
        """Draw and describe this frame's loop decisions (or clear the previous frame's lines)."""
        cands = m.get("/loop/candidates")
        ver = m.get("/loop/verification")
        gate = m.get("/optimize/loops")
        topo = m.get("/loop/topology")
        base = f"{self.prefix}/world/loops/candidates"
        if cands is None and ver is None and gate is None:
            if self._shown:
                rec.log(base, rr.Clear(recursive=True))
                self._shown = False
            return
        q = next((x.query_kf for x in (cands, ver) if x is not None), None)
        verified = {(v.kf_query, v.kf_match): v for v in (ver.results if ver is not None else ())}
        gated = {(d.kf_query, d.kf_match): d for d in (gate.decisions if gate is not None else ())}
        accepted, rejected, unverified = [], [], []
        for (a, b), v in verified.items():
            label = f"{_streams(v.streams)}: {v.reason} ({v.n_inliers}/{v.n_matches})"
            d = gated.get((a, b))
            if v.accepted and (d is None or d.added):
                accepted.append((a, b, label + (" → added" if d is not None else "")))
            else:
                rejected.append((a, b, label if d is None else f"{_streams(v.streams)}: gate {d.reason}"))
        if cands is not None and q is not None:
            for c in cands.candidates:
                if (q, c.kf_id) not in verified:
                    unverified.append((q, c.kf_id, f"{c.stream.value} #{c.rank} {c.score:.3f}"))
        self._draw(rr, rec, f"{base}/accepted", accepted, _ACCEPTED, book, view, 0.004)
        self._draw(rr, rec, f"{base}/rejected", rejected, _REJECTED, book, view, 0.003)
        self._draw(rr, rec, f"{base}/unverified", unverified, _UNVERIFIED, book, view, 0.0015)
        self._shown = True
        rec.log(
            f"{self.prefix}/decisions/loop",
            rr.TextDocument(loop_markdown(f, cands, ver, gate, topo), media_type="text/markdown"),
        )
        if cands is not None and cands.candidates:
            text = ", ".join(f"kf {c.kf_id} {c.stream.value} {c.score:.3f}" for c in cands.candidates)
            cols.add(
                "text",
                f"{self.prefix}/logs/loop/candidates",
                f,
                stamp_ns,
                (f"frame {f}: keyframe {cands.query_kf}: {text}", "DEBUG"),
            )
        for v in verified.values():
            cols.add(
                "text",
                f"{self.prefix}/logs/loop/verification",
                f,
                stamp_ns,
                (
                    f"frame {f}: kf {v.kf_query} ↔ kf {v.kf_match} [{_streams(v.streams)}]: {v.reason} "
                    f"({v.n_inliers}/{v.n_matches} inliers) {v.detail}",
                    "INFO" if v.accepted else "DEBUG",
                ),
            )
        added = False
        for d in gated.values():
            cols.add(
                "text",
                f"{self.prefix}/logs/optimize/loop_gate",
                f,
                stamp_ns,
                (
                    f"frame {f}: loop kf {d.kf_query} ↔ kf {d.kf_match} [{_streams(d.streams)}]: {d.reason}",
                    "INFO" if d.added else "WARN",
                ),
            )
            if d.added:
                self.closures.append(
                    (d.kf_query, d.kf_match, f"loop {d.kf_query}↔{d.kf_match} {_streams(d.streams)}")
                )
                added = True
        if added:
            self.draw_closures(rr, rec, book, view)

    def draw_closures(self, rr: Any, rec: Any, book: PoseBook, view: DisplayFrame) -> None:
        """The loops the gate added, between the keyframes' current positions."""
        if self.closures:
            self._draw(
                rr, rec, f"{self.prefix}/world/loops/closures", self.closures, _CLOSURE, book, view, 0.005
            )

    def pose_update(
        self,
        rr: Any,
        rec: Any,
        u: PoseUpdate,
        before: dict[int, np.ndarray],
        book: PoseBook,
        view: DisplayFrame,
        cols: Columns,
        stamp_ns: int,
    ) -> None:
        """The optimised keyframes, the correction of each (old → new position), and the loop lines."""
        ks = [int(k) for k in u.kf_ids]
        new = view.points(np.stack([book.poses[k].t for k in ks])) if ks else np.zeros((0, 3))
        world = f"{self.prefix}/world/keyframes"
        rec.log(
            f"{world}/optimized",
            rr.Points3D(new, labels=[f"kf {k}" for k in ks], colors=[_CORRECTION], radii=0.008),
        )
        moved = [(i, k) for i, k in enumerate(ks) if k in before]
        if moved:
            origins = view.points(np.stack([before[k] for _, k in moved]))
            rec.log(
                f"{world}/corrections",
                rr.Arrows3D(
                    origins=origins,
                    vectors=new[[i for i, _ in moved]] - origins,
                    colors=[_CORRECTION],
                    radii=0.002,
                ),
            )
        cols.add(
            "text",
            f"{self.prefix}/logs/optimize/poses",
            u.frame,
            stamp_ns,
            (
                f"frame {u.frame}: {len(ks)} keyframes, {u.n_loop_factors} loop factors, {u.iterations} iterations, "
                f"error {u.error_before:.4g} → {u.error_after:.4g} (applies at frame {u.apply_at_frame})",
                "INFO",
            ),
        )
        cols.add(
            "scalar", f"{self.prefix}/plots/optimize/error_before", u.frame, stamp_ns, float(u.error_before)
        )
        cols.add(
            "scalar", f"{self.prefix}/plots/optimize/error_after", u.frame, stamp_ns, float(u.error_after)
        )
        self.draw_closures(rr, rec, book, view)

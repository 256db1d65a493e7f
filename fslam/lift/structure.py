"""The frame's functional structure: the gate δ, owner modes, preferred and fallback parents.

Everything here is derived from the frame's ``FrameResult`` hierarchy (``present``: objects →
functional carriers → interactive units, plus direct units; ``remote_relation_candidates``) through
:meth:`fslam.perceive.relations2d.PromptSet.from_present`, so a recipe that changes the hierarchy
changes δ (mapper.md §2.1) and the owner priors (§7.2). Labels are normalised with
:func:`normalize_label` (mapper.md §3 step 1) on both sides.
"""

from __future__ import annotations

import functools
import json
import re
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

from fslam.lift.errors import LiftError
from fslam.msgs import EdgeType, FrameResult, Role
from fslam.perceive.relations2d import PromptSet

__all__ = [
    "PREFER_CARRIER",
    "PREFER_OBJECT",
    "FrameStructure",
    "OwnerContext",
    "edge_type_for",
    "normalize_label",
]

PREFER_CARRIER = "prefer_carrier"
PREFER_OBJECT = "prefer_object"

_SEP = re.compile(r"[_\-\s]+")


class _MalformedError(ValueError):
    """A frame_result JSON that is not the hierarchy (the caller names the frame)."""


def normalize_label(text: str) -> str:
    """Lower case, ``_`` and ``-`` as spaces, whitespace collapsed (the reference's label key)."""
    return _SEP.sub(" ", text.lower()).strip()


def edge_type_for(child: Role, parent: Role) -> EdgeType | None:
    """The local edge type of a (child, parent) role pair: O-C, C-U or O-U; None if none fits."""
    if child is Role.C and parent is Role.O:
        return EdgeType.OC
    if child is Role.U and parent is Role.C:
        return EdgeType.CU
    if child is Role.U and parent is Role.O:
        return EdgeType.OU
    return None


@dataclass(frozen=True)
class OwnerContext:
    """Owner prior of a child label (mapper.md §7.2).

    Attributes:
        mode: ``prefer_carrier``, ``prefer_object`` or empty (carriers, objects, unlisted units).
        preferred: Preferred parent labels (sorted).
        fallback: Fallback parent labels (sorted).
        preferred_role: ``C``, ``O`` or empty.
        is_direct_unit: The unit is listed directly on an object.
    """

    mode: str
    preferred: tuple[str, ...]
    fallback: tuple[str, ...]
    preferred_role: str
    is_direct_unit: bool


_NO_OWNER = OwnerContext("", (), (), "", False)


def _renorm(mapping: Mapping[str, Iterable[str]], skip: frozenset[str]) -> dict[str, frozenset[str]]:
    out: dict[str, set[str]] = {}
    for k, v in mapping.items():
        out.setdefault(normalize_label(k), set()).update(normalize_label(p) for p in v)
    return {k: frozenset(v - skip) for k, v in out.items()}


@dataclass(frozen=True)
class FrameStructure:
    """Label-level functional structure of one frame.

    Attributes:
        u_parents: Unit label → allowed parent labels (its carriers, their objects, its direct objects).
        c_parents: Carrier label → allowed parent labels (its objects).
        unit_carriers: Unit label → carriers listing it.
        direct_objects: Unit label → objects listing it as a direct unit.
        carrier_objects: Carrier label → its objects.
        relation_texts: ``(edge type value, child, parent)`` → relation text.
        remote: Remote candidates ``(source, target, relation text)``, both ends present.
    """

    u_parents: Mapping[str, frozenset[str]] = field(default_factory=dict)
    c_parents: Mapping[str, frozenset[str]] = field(default_factory=dict)
    unit_carriers: Mapping[str, frozenset[str]] = field(default_factory=dict)
    direct_objects: Mapping[str, frozenset[str]] = field(default_factory=dict)
    carrier_objects: Mapping[str, frozenset[str]] = field(default_factory=dict)
    relation_texts: Mapping[tuple[str, str, str], str] = field(default_factory=dict)
    remote: tuple[tuple[str, str, str], ...] = ()

    @staticmethod
    def from_present(
        present: Sequence[Mapping[str, Any]],
        remote: Sequence[Mapping[str, Any]] = (),
        *,
        skip_labels: Iterable[str] = (),
    ) -> FrameStructure:
        """Build the structure from a ``present`` list and its remote candidates.

        Skipped labels (``lift.skip_labels``) never become observations, so they are removed from every
        parent set.
        """
        skip = frozenset(normalize_label(s) for s in skip_labels)
        prompts = PromptSet.from_present(present, remote)
        carriers: dict[str, set[str]] = {}
        direct: dict[str, set[str]] = {}
        for entry in present:
            obj = normalize_label(str(entry.get("object", "")))
            if not obj:
                continue
            for car in entry.get("functional_carriers", ()) or ():
                cname = normalize_label(str(car.get("carrier", "")))
                if not cname:
                    continue
                for unit in car.get("interactive_units", ()) or ():
                    uname = normalize_label(str(unit.get("unit", "")))
                    if uname:
                        carriers.setdefault(uname, set()).add(cname)
            for unit in entry.get("direct_interactive_units", ()) or ():
                uname = normalize_label(str(unit.get("unit", "")))
                if uname:
                    direct.setdefault(uname, set()).add(obj)
        texts: dict[tuple[str, str, str], str] = {}
        for (kind, child, parent), text in sorted(prompts.relation_texts.items()):
            texts.setdefault((kind, normalize_label(child), normalize_label(parent)), text)
        rem = tuple(
            (normalize_label(a), normalize_label(b), t)
            for a, b, t in prompts.remote
            if normalize_label(a) not in skip and normalize_label(b) not in skip
        )
        return FrameStructure(
            u_parents=_renorm(prompts.u_to_allowed_parents, skip),
            c_parents=_renorm(prompts.c_to_allowed_parents, skip),
            unit_carriers=_renorm(carriers, skip),
            direct_objects=_renorm(direct, skip),
            carrier_objects=_renorm(prompts.c_to_allowed_parents, skip),
            relation_texts=texts,
            remote=rem,
        )

    @staticmethod
    def from_json(result_json: str, *, skip_labels: Iterable[str] = ()) -> FrameStructure:
        """Parse a ``FrameResult``'s canonical JSON (``present``, ``remote_relation_candidates``).

        Results are memoised per (JSON, skip labels), and per parsed hierarchy (``present`` and the
        remote candidates): consecutive frames usually share it.

        Raises:
            LiftError: The text is not a hierarchy.
        """
        try:
            return _from_json(result_json, tuple(skip_labels))
        except _MalformedError as exc:
            raise LiftError(f"lift: frame_result {exc}") from None

    @staticmethod
    def from_frame_result(fr: FrameResult, *, skip_labels: Iterable[str] = ()) -> FrameStructure:
        """The structure of a ``FrameResult`` (see :meth:`from_json`); errors name the frame."""
        try:
            return _from_json(fr.result_json, tuple(skip_labels))
        except _MalformedError as exc:
            raise LiftError(f"lift, frame {fr.frame}: /perceive/frame_result {exc}") from None

    def allowed_parents(self, label: str, role: Role) -> frozenset[str]:
        """Labels δ allows as parents of a child label in this role (empty for objects)."""
        if role is Role.U:
            return self.u_parents.get(label, frozenset())
        if role is Role.C:
            return self.c_parents.get(label, frozenset())
        return frozenset()

    def gate(self, child_label: str, child_role: Role, parent_label: str) -> int:
        """The functional-structure gate δ ∈ {0, 1}: the parent label is an allowed parent of the child."""
        return int(parent_label in self.allowed_parents(child_label, child_role))

    def relation_text(self, edge_type: EdgeType, child: str, parent: str) -> str:
        """The hierarchy's relation text for an edge (empty when it has none)."""
        return self.relation_texts.get((edge_type.value, child, parent), "")

    def owner_context(self, label: str, role: Role) -> OwnerContext:
        """The label-level owner prior (mapper.md §7.2).

        A unit listed under a carrier is ``prefer_carrier``: its carriers are preferred, the carriers'
        objects (and any object listing it directly) are the fallback. A direct unit that is not under a
        carrier is ``prefer_object`` with its objects preferred. A carrier prefers all its objects.
        """
        if role is Role.C:
            parents = tuple(sorted(self.c_parents.get(label, frozenset())))
            return OwnerContext("", parents, (), "O" if parents else "", False)
        if role is not Role.U:
            return _NO_OWNER
        carriers = self.unit_carriers.get(label, frozenset())
        direct = self.direct_objects.get(label, frozenset())
        if carriers:
            objs: set[str] = set(direct)
            for c in carriers:
                objs |= self.carrier_objects.get(c, frozenset())
            return OwnerContext(
                PREFER_CARRIER, tuple(sorted(carriers)), tuple(sorted(objs - carriers)), "C", bool(direct)
            )
        if direct:
            return OwnerContext(PREFER_OBJECT, tuple(sorted(direct)), (), "O", True)
        return _NO_OWNER

    def override_owner(
        self, label: str, base: OwnerContext, strong_ou: str | None, strong_cu: str | None
    ) -> OwnerContext:
        """The per-detection override of a unit's owner prior by its own strong edges (mapper.md §7.2).

        A strong O-U edge to an object that lists the unit directly makes it ``prefer_object`` with only
        that object; a strong C-U edge to a carrier that lists it makes it ``prefer_carrier`` with that
        carrier preferred and the carrier's objects as fallback. The C-U override is applied last, so it
        wins when both hold.

        Args:
            label: The unit's label.
            base: Its label-level context.
            strong_ou: Label of the parent of its best strong O-U edge, or None.
            strong_cu: Label of the parent of its best strong C-U edge, or None.
        """
        ctx = base
        if strong_ou is not None and strong_ou in self.direct_objects.get(label, frozenset()):
            ctx = OwnerContext(PREFER_OBJECT, (strong_ou,), (), "O", True)
        if strong_cu is not None and strong_cu in self.unit_carriers.get(label, frozenset()):
            objs = tuple(sorted(self.carrier_objects.get(strong_cu, frozenset()) - {strong_cu}))
            ctx = OwnerContext(PREFER_CARRIER, (strong_cu,), objs, "C", base.is_direct_unit)
        return ctx


@functools.lru_cache(maxsize=64)
def _from_json(result_json: str, skip_labels: tuple[str, ...]) -> FrameStructure:
    try:
        data = json.loads(result_json) if result_json else {}
    except json.JSONDecodeError as exc:
        raise _MalformedError(f"is not valid JSON ({exc})") from None
    if not isinstance(data, dict):
        raise _MalformedError("JSON is not an object")
    present = data.get("present") or []
    remote = data.get("remote_relation_candidates") or []
    if not isinstance(present, list) or not all(isinstance(e, dict) for e in present):
        raise _MalformedError("'present' must be a list of objects")
    if not isinstance(remote, list) or not all(isinstance(e, dict) for e in remote):
        raise _MalformedError("'remote_relation_candidates' must be a list of objects")
    # Frames that differ only in fields the structure does not read (e.g. the observed tags) share it.
    return _from_hierarchy(json.dumps([present, remote]), skip_labels)


@functools.lru_cache(maxsize=64)
def _from_hierarchy(hierarchy_json: str, skip_labels: tuple[str, ...]) -> FrameStructure:
    present, remote = json.loads(hierarchy_json)
    return FrameStructure.from_present(present, remote, skip_labels=skip_labels)

"""The O-C-U structures the LLM front end exchanges, as frozen dataclasses with their JSON forms.

JSON keys follow the prompt schemas (pipeline.md §8): an object has ``object``, ``roles``,
``functional_carriers`` (``carrier``, ``oc_relation``, ``interactive_units`` with ``unit``,
``cu_relation``, ``ou_relation``) and ``direct_interactive_units`` (``unit``, ``ou_relation``); a remote
candidate has ``from_object`` (the controller), ``to_object`` (the target) and ``relation``.

An entry whose ``roles`` is ``["U"]`` is a *standalone unit*: an interaction element with no local
parent whose only relations are remote (a light switch, an electric outlet, a remote control, which
OpenFunGraph counts as interactive elements). It has no carriers and no units of its own.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from fslam.msgs.base import Role
from fslam.perceive.errors import PerceiveError

__all__ = [
    "Atlas",
    "CarrierEntry",
    "DirectUnitEntry",
    "ObjectEntry",
    "OcuStructure",
    "RemoteCandidate",
    "SceneVote",
    "UnitEntry",
]


@dataclass(frozen=True)
class UnitEntry:
    """An interaction unit (U) on a carrier, with its carrier-unit and object-unit relation texts."""

    name: str
    cu_relation: str = ""
    ou_relation: str = ""

    def to_json(self) -> dict[str, Any]:
        """The schema form."""
        return {"unit": self.name, "cu_relation": self.cu_relation, "ou_relation": self.ou_relation}


@dataclass(frozen=True)
class DirectUnitEntry:
    """An interaction unit (U) directly on an object."""

    name: str
    ou_relation: str = ""

    def to_json(self) -> dict[str, Any]:
        """The schema form."""
        return {"unit": self.name, "ou_relation": self.ou_relation}


@dataclass(frozen=True)
class CarrierEntry:
    """A functional carrier (C) of an object with its units."""

    name: str
    oc_relation: str = ""
    units: tuple[UnitEntry, ...] = ()

    def to_json(self) -> dict[str, Any]:
        """The schema form."""
        return {
            "carrier": self.name,
            "oc_relation": self.oc_relation,
            "interactive_units": [u.to_json() for u in self.units],
        }


@dataclass(frozen=True)
class ObjectEntry:
    """An operable object (O) with its carriers and direct units, or a standalone unit (U).

    Attributes:
        name: The label.
        carriers: Functional carriers (always empty for a standalone unit).
        direct_units: Units directly on the object (always empty for a standalone unit).
        role: ``O`` for an object; ``U`` for a standalone unit, an interaction element whose relations
            are all remote (light switch, electric outlet, remote control).
    """

    name: str
    carriers: tuple[CarrierEntry, ...] = ()
    direct_units: tuple[DirectUnitEntry, ...] = ()
    role: Role = Role.O

    def __post_init__(self) -> None:
        if self.role is Role.C:
            raise PerceiveError(
                f"object entry {self.name!r}: a top-level entry is an object (O) or a unit (U)"
            )
        if self.role is Role.U and (self.carriers or self.direct_units):
            raise PerceiveError(f"standalone unit {self.name!r} cannot have carriers or units")

    @property
    def standalone_unit(self) -> bool:
        """The entry is a standalone unit (role U, no local parent)."""
        return self.role is Role.U

    def to_json(self) -> dict[str, Any]:
        """The schema form."""
        return {
            "object": self.name,
            "roles": [self.role.value],
            "functional_carriers": [c.to_json() for c in self.carriers],
            "direct_interactive_units": [u.to_json() for u in self.direct_units],
        }


@dataclass(frozen=True)
class RemoteCandidate:
    """A directed remote relation: ``source`` (controller) operates ``target``."""

    source: str
    target: str
    relation: str = ""

    def to_json(self) -> dict[str, Any]:
        """The schema form."""
        return {"from_object": self.source, "to_object": self.target, "relation": self.relation}


@dataclass(frozen=True)
class OcuStructure:
    """Objects and remote candidates (the incremental reply, or the body of an atlas)."""

    objects: tuple[ObjectEntry, ...] = ()
    remote: tuple[RemoteCandidate, ...] = ()

    def to_json(self) -> dict[str, Any]:
        """The schema form."""
        return {
            "objects": [o.to_json() for o in self.objects],
            "remote_relation_candidates": [r.to_json() for r in self.remote],
        }


@dataclass(frozen=True)
class Atlas:
    """The scene-level prior of one scene type: its operable objects and remote relations."""

    scene_type: str
    objects: tuple[ObjectEntry, ...] = ()
    remote: tuple[RemoteCandidate, ...] = ()

    def to_json(self) -> dict[str, Any]:
        """The schema form."""
        return {"scene_type": self.scene_type, **OcuStructure(self.objects, self.remote).to_json()}

    def object_names(self) -> tuple[str, ...]:
        """Object names in atlas order."""
        return tuple(o.name for o in self.objects)

    def carrier_names(self) -> tuple[str, ...]:
        """Carrier names in atlas order, without repeats."""
        return tuple(dict.fromkeys(c.name for o in self.objects for c in o.carriers))

    def remote_endpoints(self) -> tuple[str, ...]:
        """Sources and targets of the remote candidates, in order, without repeats."""
        return tuple(dict.fromkeys(n for r in self.remote for n in (r.source, r.target)))


@dataclass(frozen=True)
class SceneVote:
    """A sanitised scene-classification reply.

    Attributes:
        scene_type: One of the scene types or ``unknown``.
        confidence: In [0, 1]; 0 for ``unknown``.
        evidence: Per scene type, the cue tags the reply gave.
        reason: Why the sanitiser changed the reply (empty when it did not).
    """

    scene_type: str
    confidence: float
    evidence: tuple[tuple[str, tuple[str, ...]], ...] = ()
    reason: str = ""

    def to_json(self) -> dict[str, Any]:
        """The schema form (plus ``reason``)."""
        return {
            "scene_type": self.scene_type,
            "confidence": self.confidence,
            "evidence": {k: list(v) for k, v in self.evidence},
            "reason": self.reason,
        }

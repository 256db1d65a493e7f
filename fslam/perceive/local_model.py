"""Shared plumbing of the model back ends that load local weights (SAM3, CLIP): paths, identity, devices.

Weights are never downloaded. A back end names its weights folder in its config (``perceive.sam3.model_path``,
``perceive.clip.model_path``); :func:`weights_folder` checks it and raises one line naming that key.

A model's identity is part of every cassette request it answers, so that answers of different weights
never mix. It is :func:`weights_fingerprint`: a hash of the folder's ``config.json`` and of its file
listing (names and sizes; the weights are not read, which would take minutes for a large checkpoint).
A replay must not need the weights, so :func:`resolve_identity` obtains the identity through the cassette
itself: one call (the service's ``identity`` request, keyed by the back end, the configured path and its
settings) whose live answer is the fingerprint. A recording computes it; a replay reads it back, with
the weights folder gone.
"""

from __future__ import annotations

import hashlib
import importlib
import json
from collections.abc import Callable, Mapping
from pathlib import Path
from types import ModuleType
from typing import Any

from fslam.errors import ConfigError
from fslam.external import CallServer, canonical_json
from fslam.perceive.errors import PerceiveError

__all__ = [
    "IDENTITY_MEDIA_TYPE",
    "LocalWeights",
    "check_device",
    "import_optional",
    "resolve_identity",
    "torch_device",
    "weights_fingerprint",
    "weights_folder",
]

#: Media type of an identity answer in the cassette.
IDENTITY_MEDIA_TYPE = "application/vnd.fslam.model-identity+json"


def import_optional(module: str, extra: str, key: str) -> ModuleType:
    """Import a heavy optional dependency, or raise one line naming the package and the config key.

    Args:
        module: Module to import (``transformers``).
        extra: What to install (``pip install transformers``).
        key: The config key that selected the back end.
    """
    try:
        return importlib.import_module(module)
    except ImportError as exc:
        raise ConfigError(
            f"'{key}' needs the Python package '{module}' ({exc}); install it: {extra}"
        ) from None


def weights_folder(path: str, key: str, required: tuple[str, ...] = ("config.json",)) -> Path:
    """The weights folder ``path`` names, checked to exist and to hold ``required`` files.

    Raises:
        ConfigError: One line naming ``key``: the path is empty, missing, not a folder, or lacks a file.
    """
    if not path.strip():
        raise ConfigError(
            f"'{key}' is not set: it must name a local folder holding the model's weights "
            "(weights are never downloaded)"
        )
    folder = Path(path).expanduser()
    if not folder.is_dir():
        raise ConfigError(f"'{key}' = {path!r}: no such folder (weights are never downloaded)")
    for name in required:
        if not (folder / name).is_file():
            raise ConfigError(f"'{key}' = {path!r}: the folder has no {name}")
    return folder


def weights_fingerprint(folder: Path) -> str:
    """SHA-256 of the folder's ``config.json`` (parsed, canonical) and its listing (relative names, sizes)."""
    try:
        config = json.loads((folder / "config.json").read_text(encoding="utf-8"))
    except (OSError, ValueError) as exc:
        raise PerceiveError(f"{folder / 'config.json'}: cannot read the model config ({exc})") from None
    listing = sorted(
        [p.relative_to(folder).as_posix(), p.stat().st_size] for p in folder.rglob("*") if p.is_file()
    )
    blob = canonical_json({"config": config, "files": listing})
    return hashlib.sha256(blob.encode()).hexdigest()


class LocalWeights:
    """A model whose weights lie in a local folder named by a config key; its fingerprint is computed once.

    Args:
        model_path: The configured folder.
        key: The dotted config key that names it, for the one-line errors.
    """

    def __init__(self, model_path: str, key: str) -> None:
        self._model_path = model_path
        self._key = key
        self._fingerprint: str | None = None

    def weights_folder(self) -> Path:
        """The checked weights folder (raises the missing-weights ConfigError naming the key)."""
        return weights_folder(self._model_path, self._key)

    def fingerprint(self) -> str:
        """The weights folder's fingerprint, computed once (raises the missing-weights ConfigError)."""
        if self._fingerprint is None:
            self._fingerprint = weights_fingerprint(self.weights_folder())
        return self._fingerprint


def resolve_identity(
    server: CallServer,
    service: str,
    backend: str,
    settings: Mapping[str, Any],
    fingerprint: Callable[[], str],
) -> str:
    """The model identity, through the cassette (computed live when recording, read back in a replay).

    Args:
        server: The stage's call server (its context).
        service: Cassette service (``segmenter``, ``tagger``).
        backend: Back-end name (``sam3``, ``clip``).
        settings: The configured path and settings; the request's key.
        fingerprint: Computes the fingerprint live (checks the weights folder; raises its ConfigError).

    Raises:
        PerceiveError: The recorded answer is not an identity.
    """
    request = {"backend": backend, "request": "identity", "settings": dict(settings)}

    def live() -> tuple[bytes, str]:
        return canonical_json({"identity": fingerprint()}).encode(), IDENTITY_MEDIA_TYPE

    resp = server.call(service, request, live)
    try:
        identity = json.loads(resp.text())["identity"] if resp.ok else None
    except (ValueError, KeyError, TypeError):
        identity = None
    if not isinstance(identity, str) or not identity:
        why = resp.error or f"not an identity answer ({resp.media_type})"
        raise PerceiveError(f"{service} ({backend}): no model identity: {why}")
    return identity


def check_device(device: str, key: str) -> str:
    """``cpu``, ``cuda`` or ``cuda:N``, else a ConfigError naming ``key``."""
    d = device.strip()
    if d in ("cpu", "cuda") or (d.startswith("cuda:") and d[5:].isdigit()):
        return d
    raise ConfigError(f"'{key}' = {device!r} is not one of cpu, cuda, cuda:N")


def torch_device(device: str, key: str) -> Any:
    """A ``torch.device`` for ``device``; CUDA that is not available is a ConfigError naming ``key``."""
    import torch

    d = check_device(device, key)
    if d.startswith("cuda") and not torch.cuda.is_available():
        raise ConfigError(f"'{key}' = {device!r}, but this torch build sees no CUDA device; use cpu")
    return torch.device(d)

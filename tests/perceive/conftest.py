"""Fixtures: the simulated LLM server on 127.0.0.1 and a sleep recorder."""

from __future__ import annotations

from collections.abc import Iterator

import pytest

from fslam.perceive import SimulatedLlmServer
from tests.perceive.helpers import Sleeps


@pytest.fixture()
def server() -> Iterator[SimulatedLlmServer]:
    """A running simulated LLM server (no faults; push them with ``server.push_faults``)."""
    with SimulatedLlmServer() as s:
        yield s


@pytest.fixture()
def sleeps() -> Sleeps:
    """A sleep recorder to inject into clients."""
    return Sleeps()

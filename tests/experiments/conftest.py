"""Fixtures shared by the experiment tests: the main job's short loopback flight
(:mod:`.shared_flight`), flown once per worker."""

from __future__ import annotations

import pytest

from .shared_flight import LoopbackRun, fly_loopback


@pytest.fixture(scope="session")
def loopback_flight(tmp_path_factory) -> LoopbackRun:
    return fly_loopback(tmp_path_factory.mktemp("loopback_flight") / "run")

"""Fixtures for the SITL tests: nominal and randomised non-nominal vehicles, SITL parameter sets."""

from __future__ import annotations

import warnings

import numpy as np
import pytest

from dsam_companion.config.core import ParameterWarning
from dsam_companion.config.sitl import load_sitl
from dsam_companion.config.vehicle import load_vehicle

# the random non-nominal vehicles and states have one home, shared with the model tests
from tests.model.conftest import random_inertia, random_rotation, random_state, random_vehicle  # noqa: F401


def nominal_vehicle():
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ParameterWarning)
        return load_vehicle("sim_nominal")


def sitl(name: str = "default", **changes):
    from dsam_companion.config.core import vary as _vary

    p = load_sitl(name)
    return _vary(p, **changes) if changes else p


@pytest.fixture(scope="session")
def nominal():
    return nominal_vehicle()


VEHICLE_SEEDS = [11, 12, 13, 14, 15]


@pytest.fixture(scope="session", params=VEHICLE_SEEDS)
def random_vehicle_fixture(request):
    return random_vehicle(np.random.default_rng(request.param))

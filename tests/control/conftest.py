"""Fixtures shared by the controller tests: the nominal simulation vehicle and tuning."""

from __future__ import annotations

import warnings

import pytest

from dsam_companion.config.controller import load_controller
from dsam_companion.config.core import ParameterWarning
from dsam_companion.config.vehicle import load_vehicle


@pytest.fixture(scope="module")
def vehicle():
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ParameterWarning)
        return load_vehicle("sim_nominal")


@pytest.fixture(scope="module")
def controller():
    return load_controller("sim")

"""Shared fixtures for the model tests: nominal and randomised, non-nominal vehicles."""

from __future__ import annotations

import warnings

import numpy as np
import pytest

from dsam_companion.config import ParameterWarning, load_vehicle, vary


def nominal():
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ParameterWarning)
        return load_vehicle("sim_nominal")


def random_rotation(rng: np.random.Generator) -> np.ndarray:
    q = rng.normal(size=4)
    q /= np.linalg.norm(q)
    w, x, y, z = q
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
            [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
            [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
        ]
    )


def random_inertia(rng: np.random.Generator, scale: float) -> np.ndarray:
    """A full, anisotropic, physically valid inertia tensor (triangle inequality holds)."""
    while True:
        d = scale * rng.uniform(0.3, 1.0, size=3)
        s = np.sort(d)
        if s[0] + s[1] > s[2] * 1.05:  # a margin inside the triangle inequality
            break
    R = random_rotation(rng)
    inertia = R @ np.diag(d) @ R.T
    return 0.5 * (inertia + inertia.T)


def random_vehicle(rng: np.random.Generator):
    """Off-axis offsets, anisotropic full inertias, other masses."""
    return vary(
        nominal(),
        **{
            "base.mass_kg": rng.uniform(0.5, 1.5),
            "base.inertia_body_kgm2": random_inertia(rng, 0.006),
            "arm.mass_kg": rng.uniform(0.05, 0.5),
            "arm.inertia_arm_kgm2": random_inertia(rng, 0.002),
            "arm.p_br_body_m": rng.uniform(-0.08, 0.08, size=3),
            "arm.p_ra_arm_m": rng.uniform(-0.1, 0.2, size=3),
            "arm.p_re_arm_m": rng.uniform(0.1, 0.3, size=3) * np.array([1.0, 0.3, 0.3]),
        },
    )


def random_state(rng: np.random.Generator, speed: float = 1.0):
    quat = rng.normal(size=4)
    quat /= np.linalg.norm(quat)
    q = np.r_[rng.uniform(-1, 1, size=3), quat, rng.uniform(-1.5, 1.5, size=2)]
    v = speed * rng.normal(size=8)
    return q, v


@pytest.fixture(scope="session")
def nominal_vehicle():
    return nominal()


VEHICLE_SEEDS = [0, 1, 2, 3]


@pytest.fixture(scope="session", params=["nominal", *[f"random{s}" for s in VEHICLE_SEEDS]])
def vehicle(request):
    if request.param == "nominal":
        return nominal()
    return random_vehicle(np.random.default_rng(1000 + int(request.param[6:])))

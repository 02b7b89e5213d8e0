"""The SITL's servo (``sitl/servos.py``) on a free joint of the arm's inertia (no gravity),
stepped as the plant steps it: two 1 ms torque substeps per 2 ms frame. For the tests of the
servo model and the servo-inverse goal."""

from __future__ import annotations

import warnings
from collections.abc import Callable

import numpy as np

from dsam_companion.config.core import ParameterWarning
from dsam_companion.config.vehicle import load_vehicle

SUBSTEP_S = 1e-3  # the plant's servo torque step
FRAME_S = 2e-3  # one 500 Hz frame: two substeps


def quiet_vehicle(name: str = "sim_nominal"):
    """The vehicle file without its inertia warning (the tests do not judge it)."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ParameterWarning)
        return load_vehicle(name)


def servo_frame(
    servo,
    eta: np.ndarray,
    eta_dot: np.ndarray,
    inertia_kgm2: np.ndarray,
    before_substep: Callable[[int, np.ndarray], None] | None = None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """One frame of ``servo`` (its goal already set) on the free joints at ``eta`` [rad],
    ``eta_dot`` [rad/s]: (angles, rates, the frame's mean joint acceleration [rad/s^2]).
    ``before_substep(i, eta)`` sees each substep's angles first (an encoder sample)."""
    h = SUBSTEP_S
    acc = np.zeros(2)
    for i in range(round(FRAME_S / h)):
        if before_substep is not None:
            before_substep(i, eta)
        servo.control(eta)
        servo.advance_torque(h)
        a = np.array(servo.joint_torque(eta, eta_dot)) / inertia_kgm2
        eta, eta_dot = eta + h * eta_dot + 0.5 * h * h * a, eta_dot + h * a
        acc += a * (h / FRAME_S)
    return eta, eta_dot, acc

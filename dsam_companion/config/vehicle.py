"""Vehicle parameter set: masses, inertias, arm geometry, rotors, joint limits.

Frames (thesis 2-1): I world (z up, gravity along -z), B base body frame (origin at the base
CoG, x forward), R arm root (fixed in B at ``p_br_body_m``), A arm frame (rotated by
R_BA(eta) = R_y(eta1) R_x(eta2), origin at the root), E end effector (translated along A by
``p_re_arm_m``, same orientation as A).

Rotor convention (thesis 2-4, with erratum 10 of docs/thesis-deviations.md): rotor i's thrust axis in B
is R_x(theta_i) e3 = [0, sin theta_i, cos theta_i]; ``spin_dir`` n_i is the sign of the rotor's
drag (and spin-up) reaction torque on the base along its thrust axis. A rotor turning
counter-clockwise seen from above (angular velocity along +axis) pushes the base the other way:
n_i = -1 for the thesis's 'CCW' rotors 1, 2 and +1 for its 'CW' rotors 3, 4. (Eq. 2-19 prints
n_i = +1 for CCW; with the thrust moment arms included, that sign would make the tilt-induced
yaw torque cancel most of the drag yaw torque instead of adding to it, which defeats the purpose
of tilting for heading authority — see the vehicle files' assumptions.)
"""

from __future__ import annotations

import json
import os
import re
import warnings
from dataclasses import dataclass
from pathlib import Path
from typing import ClassVar

import numpy as np

from .core import ParameterWarning, ParamsBase, load_params, param_error, param_warning, section, spec
from .search import resolve_param_file


def _check_inertia(key: str, inertia: np.ndarray) -> None:
    if not np.allclose(inertia, inertia.T, rtol=1e-9, atol=1e-15):
        raise param_error(key, "inertia tensor must be symmetric")
    eig = np.linalg.eigvalsh(inertia)
    if np.min(eig) <= 0.0:
        raise param_error(
            key, f"inertia tensor must be positive definite (eigenvalues {np.round(eig, 8).tolist()})"
        )
    a, b, c = np.sort(eig)
    if a + b < c * (1.0 - 1e-12):
        param_warning(
            key,
            f"principal moments {eig.tolist()} break the triangle inequality (I1 + I2 >= I3): "
            "no rigid body has this inertia; kept as given",
        )


@dataclass(frozen=True)
class BaseParams(ParamsBase):
    _section: ClassVar[str] = "base"
    mass_kg: float = spec("float", gt=0.0, unit="kg", doc="quadrotor base mass m_B")
    inertia_body_kgm2: np.ndarray = spec(
        "array", shape=(3, 3), unit="kg m^2", doc="base inertia about its CoG, in B"
    )

    def check(self) -> None:
        _check_inertia(self.key("inertia_body_kgm2"), self.inertia_body_kgm2)


@dataclass(frozen=True)
class ArmParams(ParamsBase):
    _section: ClassVar[str] = "arm"
    mass_kg: float = spec("float", gt=0.0, unit="kg", doc="arm link mass m_A")
    inertia_arm_kgm2: np.ndarray = spec(
        "array", shape=(3, 3), unit="kg m^2", doc="arm inertia about its CoG, in A"
    )
    p_br_body_m: np.ndarray = spec("array", shape=(3,), unit="m", doc="base CoG -> arm root, in B")
    p_ra_arm_m: np.ndarray = spec("array", shape=(3,), unit="m", doc="arm root -> arm CoG, in A")
    p_re_arm_m: np.ndarray = spec("array", shape=(3,), unit="m", doc="arm root -> end effector, in A")
    joint_min_rad: np.ndarray = spec("array", shape=(2,), unit="rad", doc="lower joint limits [eta1, eta2]")
    joint_max_rad: np.ndarray = spec("array", shape=(2,), unit="rad", doc="upper joint limits [eta1, eta2]")

    def check(self) -> None:
        _check_inertia(self.key("inertia_arm_kgm2"), self.inertia_arm_kgm2)
        if np.any(self.joint_min_rad >= self.joint_max_rad):
            raise param_error(self.key("joint_max_rad"), "each upper joint limit must exceed the lower one")
        if np.linalg.norm(self.p_re_arm_m) <= 0.0:
            raise param_error(self.key("p_re_arm_m"), "the end effector must be away from the arm root")


@dataclass(frozen=True)
class RotorParams(ParamsBase):
    _section: ClassVar[str] = "rotors"
    position_body_m: np.ndarray = spec("array", shape=(4, 3), unit="m", doc="rotor hub positions in B")
    tilt_deg: np.ndarray = spec("array", shape=(4,), ge=-60.0, le=60.0, unit="deg", doc="tilt about body x")
    spin_dir: np.ndarray = spec(
        "array", shape=(4,), choices=(-1.0, 1.0), doc="n_i: reaction-torque sign along the axis"
    )
    thrust_coeff_n_per_rad2_s2: np.ndarray = spec("array", shape=(4,), gt=0.0, unit="N/(rad/s)^2", doc="b_i")
    drag_coeff_nm_per_rad2_s2: np.ndarray = spec("array", shape=(4,), gt=0.0, unit="N m/(rad/s)^2", doc="d_i")
    inertia_kgm2: np.ndarray = spec(
        "array", shape=(4,), ge=0.0, unit="kg m^2", doc="rotor + motor bell, about spin axis"
    )
    time_constant_s: np.ndarray = spec(
        "array", shape=(4,), gt=0.0, unit="s", doc="first-order motor time constant"
    )
    speed_min_rad_s: float = spec("float", ge=0.0, unit="rad/s")
    speed_max_rad_s: float = spec("float", gt=0.0, unit="rad/s")

    @property
    def tilt_rad(self) -> np.ndarray:
        return np.deg2rad(self.tilt_deg)

    def check(self) -> None:
        if self.speed_min_rad_s >= self.speed_max_rad_s:
            raise param_error(self.key("speed_max_rad_s"), "must exceed speed_min_rad_s")


@dataclass(frozen=True)
class VehicleParams(ParamsBase):
    """A complete vehicle. Vary it with :func:`dsam_companion.config.vary` or
    ``dataclasses.replace`` (validated the same way)."""

    name: str = spec("str")
    description: str = spec("str")
    gravity_mps2: float = spec("float", gt=0.0, unit="m/s^2")
    base: BaseParams = section()
    arm: ArmParams = section()
    rotors: RotorParams = section()

    @property
    def total_mass_kg(self) -> float:
        return self.base.mass_kg + self.arm.mass_kg

    def check(self) -> None:
        r = self.rotors
        max_lift_n = float(np.sum(r.thrust_coeff_n_per_rad2_s2 * np.cos(r.tilt_rad)) * r.speed_max_rad_s**2)
        weight_n = self.total_mass_kg * self.gravity_mps2
        if max_lift_n <= weight_n:
            raise param_error(
                "rotors.speed_max_rad_s",
                f"the rotors cannot hover the vehicle: maximum vertical thrust {max_lift_n:.3f} N at "
                f"{r.speed_max_rad_s:g} rad/s is not above the weight {weight_n:.3f} N",
            )
        min_lift_n = float(np.sum(r.thrust_coeff_n_per_rad2_s2 * np.cos(r.tilt_rad)) * r.speed_min_rad_s**2)
        if min_lift_n >= weight_n:
            raise param_error(
                "rotors.speed_min_rad_s",
                f"the rotors cannot hover the vehicle: minimum thrust {min_lift_n:.3f} N exceeds the weight {weight_n:.3f} N",
            )


# The vehicle warnings a parent process has shown already (JSON list of their texts): a command
# that starts other processes which load the same vehicle (``dsam-sim loopback``: the SITL and
# the companion) passes them on (:func:`shown_warnings_env`), so the user reads each warning once.
SHOWN_WARNINGS_ENV = "DSAM_SHOWN_PARAMETER_WARNINGS"


def _inherited_warnings() -> set[str]:
    try:
        return {str(t) for t in json.loads(os.environ.get(SHOWN_WARNINGS_ENV, "[]"))}
    except (ValueError, TypeError):
        return set()


def shown_warnings_env(name_or_path: str | Path) -> dict[str, str]:
    """The environment entry for a child process that loads vehicle ``name_or_path`` after this
    process has (its warnings shown here): the child does not issue them again. Use as
    ``env={**os.environ, **shown_warnings_env(vehicle)}``."""
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        load_params(VehicleParams, resolve_param_file("vehicle", name_or_path))
    texts = {str(w.message) for w in caught if isinstance(w.message, ParameterWarning)}
    return {SHOWN_WARNINGS_ENV: json.dumps(sorted(texts | _inherited_warnings()))}


def load_vehicle(name_or_path: str | Path) -> VehicleParams:
    """Load ``params/vehicle/<name>.toml`` (or a path). Its :class:`ParameterWarning`\\ s are
    issued (by :func:`load_params`) unless the parent process has shown them already (see
    :func:`shown_warnings_env`)."""
    path = resolve_param_file("vehicle", name_or_path)
    inherited = _inherited_warnings()
    if not inherited:
        return load_params(VehicleParams, path)
    with warnings.catch_warnings():
        for text in inherited:
            warnings.filterwarnings("ignore", message=re.escape(text) + "$", category=ParameterWarning)
        return load_params(VehicleParams, path)

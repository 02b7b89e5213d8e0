"""The SITL's world parameters: physics rate and integrator, servos, model mismatch, surfaces
(contact, friction), disturbances and the ground; part of :class:`~.sitl.SitlParams` (loaded
from ``params/sitl/<name>.toml``, see :mod:`.sitl` for the frames and sign conventions).

Lists of tables (``[[world.surfaces]]``, ``[[disturbances.force_pulses]]``,
``[[disturbances.torque_pulses]]``) are parsed here; an error names the element, e.g.
``world.surfaces[1].normal``.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field, fields
from typing import Any, ClassVar

import numpy as np

from .core import (
    ParameterError,
    ParamsBase,
    param_error,
    spec,
)

# ----------------------------------------------------------------------------------------------
# helpers for lists of tables
# ----------------------------------------------------------------------------------------------


def _parse_table_list(cls: type[ParamsBase], data: Any, key: str) -> tuple:
    if not isinstance(data, (list, tuple)):
        raise param_error(key, "must be a list of tables ([[...]] in TOML), possibly empty")
    out = []
    for i, item in enumerate(data):
        if isinstance(item, cls):
            out.append(item)
            continue
        try:
            out.append(cls.from_mapping(item, f"{key}[{i}]"))
        except ParameterError as exc:
            k = exc.key
            if k.startswith(key + ".") or k == key:
                k = f"{key}[{i}]" + k[len(key) :]
            raise ParameterError(exc.file, k, exc.rule) from None
    return tuple(out)


def _mapping_with_lists(obj: ParamsBase, list_fields: tuple[str, ...]) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for f in fields(obj):
        if not f.init:
            continue
        v = getattr(obj, f.name)
        if f.name in list_fields:
            out[f.name] = [x.to_mapping() for x in v]
        elif isinstance(v, ParamsBase):
            out[f.name] = v.to_mapping()
        elif isinstance(v, np.ndarray):
            out[f.name] = v.tolist()
        else:
            out[f.name] = v
    return out


def _from_mapping_with_lists(
    cls: type, data: Mapping[str, Any], prefix: str, list_fields: dict[str, type[ParamsBase]]
) -> Any:
    if not isinstance(data, Mapping):
        raise param_error(prefix or "<top>", "must be a table")
    plain = {k: v for k, v in data.items() if k not in list_fields}
    lists = {}
    for name, item_cls in list_fields.items():
        key = f"{prefix}.{name}" if prefix else name
        if name not in data:
            raise param_error(key, "missing key (required; an empty list [] is allowed)")
        lists[name] = _parse_table_list(item_cls, data[name], key)
    # Let ParamsBase check unknown/missing plain keys: build with a temporary subclass-free path.
    known = {f.name for f in fields(cls) if f.init}
    for k in plain:
        if k not in known:
            kk = f"{prefix}.{k}" if prefix else k
            raise param_error(kk, f"unknown key (allowed here: {', '.join(sorted(known))})")
    kwargs: dict[str, Any] = dict(lists)
    for f in fields(cls):
        if not f.init or f.name in list_fields:
            continue
        kk = f"{prefix}.{f.name}" if prefix else f.name
        if f.name not in plain:
            raise param_error(kk, "missing key (required)")
        kwargs[f.name] = plain[f.name]
    return cls(**kwargs)


def _check_list(obj: ParamsBase, name: str, item_cls: type) -> None:
    v = getattr(obj, name)
    if isinstance(v, list):
        v = tuple(v)
        object.__setattr__(obj, name, v)
    if not isinstance(v, tuple) or not all(isinstance(x, item_cls) for x in v):
        raise param_error(obj.key(name), f"must be a tuple of {item_cls.__name__}")


# ----------------------------------------------------------------------------------------------
# physics, rotors, servos
# ----------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class PhysicsParams(ParamsBase):
    _section: ClassVar[str] = "physics"
    rate_hz: float = spec("float", ge=1000.0, le=100000.0, unit="Hz", doc="fixed physics step rate")
    integrator: str = spec(
        "str",
        choices=("semi_implicit", "rk4"),
        doc="semi_implicit: symplectic Euler with a linearly implicit contact force (stable for stiff "
        "contact, fast); rk4: classical 4th order, explicit (accuracy checks, no stiff contact)",
    )
    rotor_gyroscopic: bool = spec("bool", doc="include the rotors' gyroscopic torque -omega x h_rotors (G3)")


@dataclass(frozen=True)
class ServoParams(ParamsBase):
    """Dynamixel-like position servo per joint: profile (velocity-limited set point) -> position P
    loop -> velocity PI loop on the encoder-derived velocity -> current (torque) limit -> first
    order torque lag; plus gearbox viscous friction and joint end stops."""

    _section: ClassVar[str] = "servos"
    control_rate_hz: float = spec("float", gt=0.0, unit="Hz", doc="servo firmware loop rate")
    encoder_ticks_per_rev: int = spec("int", ge=16, doc="output-shaft encoder resolution")
    profile_velocity_rad_s: float = spec("float", gt=0.0, unit="rad/s", doc="set-point slew limit")
    position_gain_per_s: float = spec("float", gt=0.0, unit="1/s", doc="position error -> velocity command")
    velocity_limit_rad_s: float = spec("float", gt=0.0, unit="rad/s", doc="velocity command limit")
    velocity_filter_cutoff_hz: float = spec("float", gt=0.0, unit="Hz", doc="encoder velocity low-pass")
    velocity_gain_nm_s_per_rad: np.ndarray = spec("array", shape=(2,), gt=0.0, unit="N m s/rad", doc="vel P")
    velocity_integral_gain_nm_per_rad: np.ndarray = spec(
        "array", shape=(2,), ge=0.0, unit="N m/rad", doc="vel I"
    )
    torque_limit_nm: np.ndarray = spec("array", shape=(2,), gt=0.0, unit="N m", doc="current/torque limit")
    torque_time_constant_s: float = spec("float", gt=0.0, unit="s", doc="current loop lag")
    viscous_friction_nm_s_per_rad: np.ndarray = spec("array", shape=(2,), ge=0.0, unit="N m s/rad")
    joint_stop_stiffness_nm_per_rad: float = spec("float", ge=0.0, unit="N m/rad", doc="beyond joint limits")
    joint_stop_damping_nm_s_per_rad: float = spec("float", ge=0.0, unit="N m s/rad")
    model: str = spec(
        "str",
        choices=("dynamixel", "pd_model"),
        doc="'dynamixel': the servo above; 'pd_model': an ideal joint that follows the PD arm "
        "model 4-13 exactly, eta_ddot = kp (goal - eta) - kd eta_dot (computed torque from the plant's "
        "own dynamics, no limits, friction or encoder): the thesis's simulated arm",
    )
    pd_model_kp_per_s2: float = spec("float", gt=0.0, unit="1/s^2", doc="'pd_model': kp of 4-13")
    pd_model_kd_per_s: float = spec("float", ge=0.0, unit="1/s", doc="'pd_model': kd of 4-13")

    @property
    def tick_rad(self) -> float:
        return 2.0 * math.pi / self.encoder_ticks_per_rev


@dataclass(frozen=True)
class MismatchParams(ParamsBase):
    """The plant's true vehicle differs from the vehicle file by these factors (5-1-2: arm mass
    0.25 kg = 1.25 x 0.2 kg, arm inertia x 1.1, thrust coefficients x 1.1)."""

    _section: ClassVar[str] = "mismatch"
    arm_mass_scale: float = spec("float", gt=0.0, le=10.0)
    arm_inertia_scale: float = spec("float", gt=0.0, le=10.0)
    thrust_coeff_scale: np.ndarray = spec("array", shape=(4,), gt=0.0, le=10.0)
    drag_coeff_scale: np.ndarray = spec("array", shape=(4,), gt=0.0, le=10.0)
    rotor_time_constant_scale: np.ndarray = spec("array", shape=(4,), gt=0.0, le=10.0)

    @property
    def is_nominal(self) -> bool:
        return (
            self.arm_mass_scale == 1.0
            and self.arm_inertia_scale == 1.0
            and bool(np.all(self.thrust_coeff_scale == 1.0))
            and bool(np.all(self.drag_coeff_scale == 1.0))
            and bool(np.all(self.rotor_time_constant_scale == 1.0))
        )


# ----------------------------------------------------------------------------------------------
# world
# ----------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class SurfaceParams(ParamsBase):
    """A finite planar surface: a rectangle through ``point_m`` with outward ``normal`` (towards the
    vehicle), in-plane axis ``tangent_u`` (projected onto the plane), half sizes along u and
    v = n x u, and a slab ``thickness_m`` behind it (deeper end-effector points get no force)."""

    _section: ClassVar[str] = "world.surfaces"
    name: str = spec("str")
    point_m: np.ndarray = spec("array", shape=(3,), unit="m", doc="a point on the surface (world)")
    normal: np.ndarray = spec("array", shape=(3,), doc="outward normal e_n, towards the vehicle (world)")
    tangent_u: np.ndarray = spec("array", shape=(3,), doc="in-plane axis for the extent (world)")
    half_extent_m: np.ndarray = spec("array", shape=(2,), gt=0.0, unit="m", doc="half sizes along u, v")
    thickness_m: float = spec("float", gt=0.0, unit="m", doc="contact active for 0 < d < thickness")
    stiffness_n_per_m: float = spec("float", gt=0.0, unit="N/m", doc="k_P of 2-30")
    damping_n_s_per_m: float = spec("float", ge=0.0, unit="N s/m", doc="k_D of 2-30")
    transition_width_m: float = spec("float", gt=0.0, unit="m", doc="w of s(d, w) in 2-30")
    mu_static: float = spec("float", ge=0.0, le=5.0, doc="mu_s of 2-31")
    mu_kinetic: float = spec("float", ge=0.0, le=5.0, doc="mu_d (kinetic) of 2-31")
    v_crit_mps: float = spec("float", gt=0.0, unit="m/s", doc="v_crit of 2-31")
    friction_eps_mps: float = spec("float", gt=0.0, unit="m/s", doc="epsilon of 2-32")

    def check(self) -> None:
        n = float(np.linalg.norm(self.normal))
        if n < 1e-9:
            raise param_error(self.key("normal"), "must be a non-zero vector")
        u = self.tangent_u - (self.tangent_u @ self.normal) / n**2 * self.normal
        if np.linalg.norm(u) < 1e-6 * max(1.0, float(np.linalg.norm(self.tangent_u))):
            raise param_error(self.key("tangent_u"), "must not be parallel to the normal")
        if self.mu_kinetic > self.mu_static:
            raise param_error(self.key("mu_kinetic"), "kinetic friction must not exceed static friction")
        if self.friction_eps_mps >= self.v_crit_mps:
            raise param_error(self.key("friction_eps_mps"), "must be below v_crit_mps")
        if self.transition_width_m >= self.thickness_m:
            raise param_error(self.key("transition_width_m"), "must be below thickness_m")

    @property
    def unit_normal(self) -> np.ndarray:
        return self.normal / np.linalg.norm(self.normal)

    @property
    def unit_u(self) -> np.ndarray:
        n = self.unit_normal
        u = self.tangent_u - (self.tangent_u @ n) * n
        return u / np.linalg.norm(u)

    @property
    def unit_v(self) -> np.ndarray:
        return np.cross(self.unit_normal, self.unit_u)


@dataclass(frozen=True)
class WorldParams(ParamsBase):
    _section: ClassVar[str] = "world"
    surfaces: tuple[SurfaceParams, ...] = field(default=())

    def check(self) -> None:
        _check_list(self, "surfaces", SurfaceParams)

    @classmethod
    def from_mapping(cls, data: Mapping[str, Any], prefix: str = "") -> WorldParams:
        return _from_mapping_with_lists(cls, data, prefix, {"surfaces": SurfaceParams})

    def to_mapping(self) -> dict[str, Any]:
        return _mapping_with_lists(self, ("surfaces",))


@dataclass(frozen=True)
class ForcePulseParams(ParamsBase):
    """A force on the base CoG (world vector) from t_start_s for duration_s; ``shape`` "rect" is a
    step on and off, "smooth" a raised-cosine (Hann) pulse with the same peak."""

    _section: ClassVar[str] = "disturbances.force_pulses"
    t_start_s: float = spec("float", ge=0.0, unit="s")
    duration_s: float = spec("float", gt=0.0, unit="s")
    force_world_n: np.ndarray = spec("array", shape=(3,), unit="N")
    shape: str = spec("str", choices=("rect", "smooth"))


@dataclass(frozen=True)
class TorquePulseParams(ParamsBase):
    _section: ClassVar[str] = "disturbances.torque_pulses"
    t_start_s: float = spec("float", ge=0.0, unit="s")
    duration_s: float = spec("float", gt=0.0, unit="s")
    torque_body_nm: np.ndarray = spec("array", shape=(3,), unit="N m", doc="torque on the base, in B")
    shape: str = spec("str", choices=("rect", "smooth"))


@dataclass(frozen=True)
class DisturbanceParams(ParamsBase):
    """Wind as a force on the base: constant + gust (a first-order Gauss-Markov process per world
    axis with stationary std ``gust_std_n`` and correlation time ``gust_time_constant_s``),
    a constant body torque, and lists of force and torque pulses."""

    _section: ClassVar[str] = "disturbances"
    wind_force_world_n: np.ndarray = spec("array", shape=(3,), unit="N")
    gust_std_n: np.ndarray = spec("array", shape=(3,), ge=0.0, unit="N")
    gust_time_constant_s: float = spec("float", gt=0.0, unit="s")
    constant_torque_body_nm: np.ndarray = spec("array", shape=(3,), unit="N m")
    force_pulses: tuple[ForcePulseParams, ...] = field(default=())
    torque_pulses: tuple[TorquePulseParams, ...] = field(default=())

    def check(self) -> None:
        _check_list(self, "force_pulses", ForcePulseParams)
        _check_list(self, "torque_pulses", TorquePulseParams)

    @classmethod
    def from_mapping(cls, data: Mapping[str, Any], prefix: str = "") -> DisturbanceParams:
        return _from_mapping_with_lists(
            cls, data, prefix, {"force_pulses": ForcePulseParams, "torque_pulses": TorquePulseParams}
        )

    def to_mapping(self) -> dict[str, Any]:
        return _mapping_with_lists(self, ("force_pulses", "torque_pulses"))


@dataclass(frozen=True)
class GroundParams(ParamsBase):
    """A horizontal floor at world z = ``height_m`` touched by the base's landing-gear feet.

    Each foot (a point fixed in B) gets a spring-damper normal force along +z when it is below
    the floor: F_n = max(0, k d + s(d) c d_dot) with penetration d = height - z_foot and the
    damping faded in over ``damping_transition_m`` (s = min(1, d / w), no impulse at first touch);
    and a Coulomb friction force from a tangential anchor spring ("bristle" model): the foot is
    tied to the point where it touched down by ``tangential_stiffness`` and
    ``tangential_damping``; when that force exceeds ``friction_mu`` F_n the foot slides (the
    anchor follows) with |F_t| = mu F_n. Sticking is exact (no creep under a load below mu F_n).
    The forces are explicit in the step; the defaults keep every gear mode well inside the
    stability limit of the 1 kHz symplectic step (omega h ~ 0.1, damping c h / m ~ 0.2).

    The end effector does not touch the floor through this section; add a ``world.surfaces``
    entry at the same height for that (``params/sitl/ground.toml`` does). Off by default."""

    _section: ClassVar[str] = "ground"
    enabled: bool = spec("bool", doc="false: no floor (free flight as before)")
    height_m: float = spec("float", unit="m", doc="floor height, world z")
    feet_body_m: np.ndarray = spec(
        "array", unit="m", doc="landing-gear contact points in B, [[x, y, z], ...]"
    )
    stiffness_n_per_m: float = spec("float", gt=0.0, unit="N/m", doc="normal stiffness per foot")
    damping_n_s_per_m: float = spec("float", ge=0.0, unit="N s/m", doc="normal damping per foot")
    damping_transition_m: float = spec("float", gt=0.0, unit="m", doc="damping fades in over this depth")
    friction_mu: float = spec("float", ge=0.0, le=5.0, doc="Coulomb friction coefficient (static = kinetic)")
    tangential_stiffness_n_per_m: float = spec("float", gt=0.0, unit="N/m", doc="anchor spring per foot")
    tangential_damping_n_s_per_m: float = spec("float", ge=0.0, unit="N s/m", doc="anchor damper per foot")

    def check(self) -> None:
        f = self.feet_body_m
        if f.ndim != 2 or f.shape[1] != 3 or f.shape[0] < 3:
            raise param_error(
                self.key("feet_body_m"), f"must be a list of at least 3 [x, y, z] points, got shape {f.shape}"
            )

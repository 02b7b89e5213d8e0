"""The NMPC's per-horizon reference (:class:`NmpcReference`) and its stage-parameter layout.

One solve of the NMPC takes a reference for each of its N + 1 stages, stage first, world frame,
packed into an (N+1, 38) stage matrix whose columns are :data:`STAGE_SLICES`:

    x_ref (17), u_ref (6), p_E_ref (3), n_E_ref (3), F_ref (3), p_c (3), e_n (3)

(the 17-state x of :mod:`dsam_companion.model.state`; the NMPC input u = [omega_p (4, rad/s),
eta_r (2, rad)]). :class:`StageTable` packs a sampled :class:`~dsam_companion.reference.
ReferenceTable` once in that layout, so each horizon window is one interpolation.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Protocol

import numpy as np

from ..model.state import NX, X_ETA

NU = 6  # the NMPC's inputs u = [omega_p (4, rad/s), eta_r (2, rad)]
NP = 38  # per-stage parameters, see STAGE_SLICES
STAGE_SLICES = {
    "x_ref": slice(0, 17),
    "u_ref": slice(17, 23),
    "p_E_ref": slice(23, 26),
    "n_E_ref": slice(26, 29),
    "F_ref": slice(29, 32),
    "p_c": slice(32, 35),
    "e_n": slice(35, 38),
}
# the NmpcReference arrays and the ReferenceWindow fields they are taken from
WINDOW_FIELDS = {
    "x_ref": "x_ref",
    "u_ref": "u_ref",
    "p_E_ref": "p_e_ref_world_m",
    "n_E_ref": "n_e_ref_world",
    "F_ref": "f_ref_world_n",
    "p_c": "p_c_world_m",
    "e_n": "e_n_world",
}
STAGE_QUAT = slice(STAGE_SLICES["x_ref"].start + 6, STAGE_SLICES["x_ref"].start + 10)  # q_IB,r in x_ref
UNIT_COLUMNS = (STAGE_QUAT, STAGE_SLICES["n_E_ref"], STAGE_SLICES["e_n"])  # renormalised after interpolation


class HorizonModel(Protocol):
    """What :meth:`NmpcReference.stationary` needs of the NMPC (``NmpcFF`` provides it)."""

    N: int

    def hover_input(self, eta_rad) -> np.ndarray: ...

    def ee_position_direction(self, x) -> tuple[np.ndarray, np.ndarray]: ...


@dataclass
class NmpcReference:
    """Per-stage references of one solve, stage first (N + 1 rows), world frame.

    x_ref (N+1, 17) state reference (4-11: v world, unit quaternion q_IB,r [w,x,y,z], omega in
    the reference body frame B_r); u_ref (N+1, 6) input reference (rotor speeds for e_u, eta_r
    for the reference joint acceleration; the first N rows are the initial guess of a cold start,
    the last row is unused); p_E_ref (N+1, 3) end-effector position; n_E_ref (N+1, 3) unit
    end-effector x axis; F_ref (N+1, 3) reference contact force on the vehicle (N, along e_n for
    a push); p_c (N+1, 3) a point of the contact surface; e_n (N+1, 3) the unit surface normal
    pointing out of the surface, towards the vehicle; F_hat (3,) the current external force
    estimate (N, world, on the vehicle), one per solve, used in the force cost 4-6 only;
    F_dist (3,) (N, world) and M_dist (3,) (N m, body) the constant disturbance wrench on the base
    that the prediction model carries over the whole horizon (the offset-free model of
    :mod:`~dsam_companion.control.nmpc`; zero: the thesis's model), one per solve. Stage k is at
    time k * step_s from now.
    """

    x_ref: np.ndarray
    u_ref: np.ndarray
    p_E_ref: np.ndarray
    n_E_ref: np.ndarray
    F_ref: np.ndarray
    p_c: np.ndarray
    e_n: np.ndarray
    F_hat: np.ndarray = field(default_factory=lambda: np.zeros(3))
    F_dist: np.ndarray = field(default_factory=lambda: np.zeros(3))
    M_dist: np.ndarray = field(default_factory=lambda: np.zeros(3))

    # the stage matrix this reference was built from (:meth:`from_stage_matrix`), or None
    _stage: np.ndarray | None = field(default=None, repr=False, compare=False)

    @classmethod
    def from_window(cls, w) -> NmpcReference:
        """From a :class:`~dsam_companion.reference.ReferenceWindow` (stage-first arrays)."""
        return cls(**{name: getattr(w, src) for name, src in WINDOW_FIELDS.items()})

    @classmethod
    def from_stage_matrix(cls, P: np.ndarray) -> NmpcReference:
        """The reference whose arrays are the columns of a stage matrix (N+1, 38) already in
        the layout :meth:`stage_matrix` produces (finite, unit quaternions and normals): its
        ``stage_matrix`` is then a copy of ``P``, not a re-validation (as long as every array
        is still that view of ``P``; one replaced by another array is packed and checked)."""
        P = np.ascontiguousarray(P, dtype=float)
        if P.ndim != 2 or P.shape[1] != NP:
            raise ValueError(f"a stage matrix has shape (N+1, {NP}), got {P.shape}")
        return cls(**{name: P[:, sl] for name, sl in STAGE_SLICES.items()}, _stage=P)

    @classmethod
    def stationary(
        cls,
        nmpc: HorizonModel,
        x_ref,
        u_ref=None,
        *,
        p_E_ref=None,
        n_E_ref=None,
        F_ref=(0.0, 0.0, 0.0),
        p_c=(0.0, 0.0, -1.0e3),
        e_n=(0.0, 0.0, 1.0),
        F_hat=(0.0, 0.0, 0.0),
        F_dist=(0.0, 0.0, 0.0),
        M_dist=(0.0, 0.0, 0.0),
    ) -> NmpcReference:
        """The same reference at every stage. Defaults: hover inputs for the reference joint
        angles, the end-effector pose of ``x_ref``, no force and a surface far below (no contact)."""
        x_ref = np.asarray(x_ref, dtype=float).reshape(NX)
        if u_ref is None:
            u_ref = nmpc.hover_input(x_ref[X_ETA])
        p_e, n_e = nmpc.ee_position_direction(x_ref)
        rows = nmpc.N + 1

        def tile(a, n):
            return np.tile(np.asarray(a, dtype=float).reshape(1, n), (rows, 1))

        return cls(
            x_ref=tile(x_ref, NX),
            u_ref=tile(u_ref, NU),
            p_E_ref=tile(p_e if p_E_ref is None else p_E_ref, 3),
            n_E_ref=tile(n_e if n_E_ref is None else n_E_ref, 3),
            F_ref=tile(F_ref, 3),
            p_c=tile(p_c, 3),
            e_n=tile(e_n, 3),
            F_hat=np.asarray(F_hat, dtype=float).reshape(3).copy(),
            F_dist=np.asarray(F_dist, dtype=float).reshape(3).copy(),
            M_dist=np.asarray(M_dist, dtype=float).reshape(3).copy(),
        )

    def stage_matrix(self, N: int, out: np.ndarray | None = None) -> np.ndarray:
        """Validate and pack into the (N+1, 38) parameter matrix of the compiled step (into
        ``out`` if given); quaternions and normals within 1e-3 of unit length are normalised."""
        rows = N + 1
        S = self._stage
        if S is not None and S.shape[0] == rows and all(getattr(self, n).base is S for n in STAGE_SLICES):
            if out is None:
                return S.copy()
            out[:] = S
            return out
        P = np.empty((rows, NP)) if out is None else out
        for name, sl in STAGE_SLICES.items():
            a = getattr(self, name)
            if not isinstance(a, np.ndarray):
                a = np.asarray(a, dtype=float)
            if a.shape != (rows, sl.stop - sl.start):
                raise ValueError(
                    f"NmpcReference.{name}: shape {a.shape}, expected ({rows}, {sl.stop - sl.start})"
                )
            P[:, sl] = a
        if not np.isfinite(P).all():
            bad = [n for n, sl in STAGE_SLICES.items() if not np.isfinite(P[:, sl]).all()]
            raise ValueError(f"NmpcReference: non-finite values in {', '.join(bad)}")
        # unit vectors: rounding (e.g. interpolated quaternions) is normalised away, anything
        # further than 1e-3 from unit length is a caller bug
        for sl, what in (
            (STAGE_SLICES["e_n"], "e_n: every surface normal"),
            (STAGE_QUAT, "x_ref: every quaternion"),
        ):
            v = P[:, sl]
            n2 = np.einsum("ij,ij->i", v, v)
            if np.abs(n2 - 1.0).max() > 2e-3:
                raise ValueError(f"NmpcReference.{what} must have unit length (norms {np.sqrt(n2).round(6)})")
            v /= np.sqrt(n2)[:, None]
        return P


class StageTable:
    """A :class:`~dsam_companion.reference.ReferenceTable` packed once in the NMPC's
    stage-parameter layout: ``window(t0_s, n, step_s)`` is ``NmpcReference.from_window(
    table.window(t0_s, n, step_s))`` as one interpolation of the packed rows (the table's own
    lerp, :meth:`ReferenceTable.interpolate`) with the quaternions and unit vectors
    renormalised, and a reference whose stage matrix needs no re-validation
    (:meth:`NmpcReference.from_stage_matrix`). The table is checked finite once, here."""

    def __init__(self, table):
        self.table = table
        K = len(table.t_s)
        P = np.empty((K, NP))
        for name, src in WINDOW_FIELDS.items():
            P[:, STAGE_SLICES[name]] = getattr(table, src)
        if not np.isfinite(P).all():
            raise ValueError("the reference table has non-finite values")
        self._P = P

    def window(self, t0_s: float, n_stages: int, step_s: float) -> NmpcReference:
        P = self.table.interpolate(self._P, t0_s + step_s * np.arange(n_stages))
        for sl in UNIT_COLUMNS:
            v = P[:, sl]
            v /= np.sqrt(np.einsum("ij,ij->i", v, v))[:, None]
        return NmpcReference.from_stage_matrix(P)

"""The DSAM's state layouts, defined once.

Generalised coordinates ``q`` (9) and velocities ``v`` (8), the multibody model's (eq. 2-1):

    q = [p_b (3, m, world), q_IB (4, [w, x, y, z], body -> world), eta (2, rad)]
    v = [v_b (3, m/s, world), omega_b (3, rad/s, body), eta_dot (2, rad/s)]

The controllers' 17-state ``x`` (the NMPC's, INDI's and the references'):

    x = [p_b (3), v_b (3), q_IB (4), omega_b (3), eta (2), eta_dot (2)]

Every module takes its sizes and slices from here, and converts (q, v) <-> x with
:func:`x_from_qv` / :func:`qv_from_x` (numpy; the same element order in CasADi through the
slices).
"""

from __future__ import annotations

import numpy as np

NQ = 9  # generalised coordinates
NV = 8  # generalised velocities
NX = 17  # the controllers' state

# q and v
Q_POS, Q_QUAT, Q_ETA = slice(0, 3), slice(3, 7), slice(7, 9)
V_LIN, V_OMEGA, V_ETA_DOT = slice(0, 3), slice(3, 6), slice(6, 8)

# x
X_POS = slice(0, 3)
X_VEL = slice(3, 6)
X_QUAT = slice(6, 10)
X_OMEGA = slice(10, 13)
X_ETA = slice(13, 15)
X_ETA_DOT = slice(15, 17)


def x_from_qv(q: np.ndarray, v: np.ndarray) -> np.ndarray:
    """The 17-state x of generalised coordinates q (9,) and velocities v (8,)."""
    return np.concatenate((q[0:3], v[0:3], q[3:7], v[3:6], q[7:9], v[6:8]))


def qv_from_x(x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(q (9,), v (8,)) of the 17-state x."""
    q = np.concatenate((x[X_POS], x[X_QUAT], x[X_ETA]))
    v = np.concatenate((x[X_VEL], x[X_OMEGA], x[X_ETA_DOT]))
    return q, v


def q_of_x(x: np.ndarray) -> np.ndarray:
    """The generalised coordinates q (9,) of the 17-state x (the model's pose functions take q)."""
    return np.concatenate((x[X_POS], x[X_QUAT], x[X_ETA]))

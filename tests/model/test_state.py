"""The one state layout: x <-> (q, v) round trips, and the slices tile x, q and v exactly."""

from __future__ import annotations

import numpy as np

from dsam_companion.model import state as S


def test_round_trip_and_element_order():
    rng = np.random.default_rng(0)
    q, v = rng.normal(size=S.NQ), rng.normal(size=S.NV)
    x = S.x_from_qv(q, v)
    assert x.shape == (S.NX,)
    np.testing.assert_array_equal(x[S.X_POS], q[S.Q_POS])
    np.testing.assert_array_equal(x[S.X_QUAT], q[S.Q_QUAT])
    np.testing.assert_array_equal(x[S.X_ETA], q[S.Q_ETA])
    np.testing.assert_array_equal(x[S.X_VEL], v[S.V_LIN])
    np.testing.assert_array_equal(x[S.X_OMEGA], v[S.V_OMEGA])
    np.testing.assert_array_equal(x[S.X_ETA_DOT], v[S.V_ETA_DOT])
    q2, v2 = S.qv_from_x(x)
    np.testing.assert_array_equal(q2, q)
    np.testing.assert_array_equal(v2, v)
    np.testing.assert_array_equal(S.q_of_x(x), q)


def test_slices_tile_each_vector():
    for n, slices in (
        (S.NX, (S.X_POS, S.X_VEL, S.X_QUAT, S.X_OMEGA, S.X_ETA, S.X_ETA_DOT)),
        (S.NQ, (S.Q_POS, S.Q_QUAT, S.Q_ETA)),
        (S.NV, (S.V_LIN, S.V_OMEGA, S.V_ETA_DOT)),
    ):
        covered = np.concatenate([np.arange(n)[s] for s in slices])
        np.testing.assert_array_equal(covered, np.arange(n))

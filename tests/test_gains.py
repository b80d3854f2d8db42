"""Gains: Table 2 from LQR on system (16), closed-form checks, yaw gains."""

from __future__ import annotations

import control
import numpy as np
import pytest

from quadfl.control.gains import CG1, CG2, error_system, lqr_position_gains, yaw_gains
from quadfl.studies.claims import TABLE2, table2_claims


def test_table2_to_printed_digits():
    np.testing.assert_allclose(np.round(CG1.K[:, 0], 4), TABLE2["CG1"][2:], atol=1e-12)
    assert CG1.k_psi == (9.0, 6.0)
    # The paper prints CG2 K1 = 1.0001; LQR gives sqrt(q1 / r) = 1.0000. The rest match.
    np.testing.assert_allclose(np.round(CG2.K[1:, 0], 4), TABLE2["CG2"][3:], atol=1e-12)
    assert CG2.K[0, 0] == pytest.approx(1.0, abs=1e-12)
    assert CG2.k_psi == (0.25, 1.0)
    for g in (CG1, CG2):
        np.testing.assert_allclose(g.K, np.repeat(g.K[:, :1], 3, axis=1), rtol=1e-12)  # K_i diagonal, equal axes
    assert all(c.holds for c in table2_claims())


def test_lqr_closed_forms_and_poles():
    # K1 = sqrt(q1 / r) for the chain of integrators (first row of the Riccati solution)
    for q1, r in ((1.0, 0.001), (1.0, 1.0), (4.0, 0.25)):
        K = lqr_position_gains((q1, 0.0, 0.5, 0.0), r)
        assert K[0, 0] == pytest.approx(np.sqrt(q1 / r), rel=1e-9)
    A, B = error_system()
    poles = np.linalg.eigvals(A - B @ CG1.K_matrix)
    expected = np.array([-3.34 + 3.34j, -3.34 - 3.34j, -0.842 + 0.842j, -0.842 - 0.842j])
    for p in expected:  # each designed pole appears 3 times (x, y, z)
        assert np.sum(np.abs(poles - p) < 0.01) == 3
    # LQR optimality: the Riccati residual vanishes
    Q = np.kron(np.diag([1.0, 0.0, 0.5, 0.0]), np.eye(3))
    R = 0.001 * np.eye(3)
    _, S, _ = control.lqr(A, B, Q, R)
    residual = A.T @ S + S @ A - S @ B @ np.linalg.solve(R, B.T) @ S + Q
    assert np.abs(residual).max() < 1e-6 * np.abs(S).max()


def test_yaw_gains_standard_form():
    assert yaw_gains(3.0, 1.0) == (9.0, 6.0)
    assert yaw_gains(0.5, 1.0) == (0.25, 1.0)


def test_bad_weights():
    with pytest.raises(ValueError):
        lqr_position_gains((1.0, 0.0, 0.5, 0.0), 0.0)


def test_stored_gains_equal_a_fresh_design():
    """The paper's gains are stored (no python-control import at start-up); they equal the design."""
    from quadfl.control.gains import CG1_WEIGHTS, CG2_WEIGHTS, position_gain_diagonals

    for w, g in ((CG1_WEIGHTS, CG1), (CG2_WEIGHTS, CG2)):
        fresh = position_gain_diagonals(w.q, w.r, cached=False)
        np.testing.assert_allclose(g.K, fresh, rtol=1e-12, atol=0)


def test_extreme_weights_fail_as_one_value_error_without_warnings():
    """q = 1e300: scipy's Riccati solver overflows; its RuntimeWarnings are caught in lqr_position_gains,
    and the failure is one ValueError, not a warning printed before the user's line."""
    import warnings

    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        with pytest.raises(ValueError):
            lqr_position_gains((1e300, 0.0, 0.5, 0.0), 1.0)
    assert not caught, [str(w.message) for w in caught]

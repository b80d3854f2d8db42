"""Reference trajectories: exact sympy derivatives, rejection of non-smooth or broken input."""

from __future__ import annotations

import numpy as np
import pytest

from quadfl.errors import ReferenceError_
from quadfl.trajectory.reference import Trajectory

SIM1 = ("cos(t)", "sin(t)", "sqrt(t + 0.1)", "sin(t + 0.1)/(t + 0.1)")


def test_derivatives_against_finite_differences():
    tr = Trajectory.from_strings(*SIM1)
    t = np.linspace(0.2, 10.0, 50)
    h = 1e-4
    s, sp, sm = tr.sample(t), tr.sample(t + h), tr.sample(t - h)
    # central difference error = h^2/6 |f'''| + eps |f| / h. The 4th derivative of sqrt(t + 0.1) is
    # bounded by 15/16 (0.3)^-3.5 ~ 63 on [0.2, 10]; its derivative (5th) ~ 740 -> error ~ 1.2e-6.
    for k in range(4):
        fd = (sp.position[:, k] - sm.position[:, k]) / (2 * h)
        np.testing.assert_allclose(fd, s.position[:, k + 1], rtol=0, atol=5e-6 * 10**k)
    for k in range(2):
        fd = (sp.yaw[:, k] - sm.yaw[:, k]) / (2 * h)
        np.testing.assert_allclose(fd, s.yaw[:, k + 1], rtol=0, atol=1e-7)


def test_exact_values_sim1_at_zero():
    s = Trajectory.from_strings(*SIM1).sample(0.0)
    z = np.sqrt(0.1)
    np.testing.assert_allclose(s.position[:, 2], [z, 0.5 / z, -0.25 / z**3, 0.375 / z**5, -0.9375 / z**7], rtol=1e-12)
    np.testing.assert_allclose(s.position[:, 0], [1, 0, -1, 0, 1], atol=1e-15)
    assert s.yaw[0] == pytest.approx(np.sin(0.1) / 0.1)


def test_constant_reference_broadcasts():
    s = Trajectory.from_strings("5", "10", "15", "1").sample(np.arange(4.0))
    assert s.position.shape == (4, 5, 3) and s.yaw.shape == (4, 3)
    np.testing.assert_array_equal(s.position[:, 0], [[5, 10, 15]] * 4)
    np.testing.assert_array_equal(s.position[:, 1:], 0.0)


@pytest.mark.parametrize(
    "axis, expr, needle",
    [
        ("x", "abs(t - 1)", "Abs"),
        ("y", "sign(t)", "sign"),
        ("z", "Heaviside(t - 2)", "Heaviside"),
        ("yaw", "Piecewise((t, t < 1), (1, True))", "Piecewise"),
        ("x", "floor(t)", "floor"),
        ("y", "Max(t, 1)", "Max"),
        ("z", "sqrt((t - 1)**2)", "not smooth"),  # becomes Abs(t - 1) for real t
    ],
)
def test_non_smooth_rejected_naming_axis(axis, expr, needle):
    texts = dict(zip(("x", "y", "z", "yaw"), ("0", "0", "1", "0")))
    texts[axis] = expr
    with pytest.raises(ReferenceError_, match=rf"^reference\.{axis}: .*{needle}"):
        Trajectory.from_strings(**texts)


@pytest.mark.parametrize(
    "expr, needle",
    [
        ("t +", "cannot parse"),
        ("sin(q)", "unknown symbol"),
        ("cos(t", "cannot parse"),
        ("[1, 2]", "not a scalar|cannot parse"),
    ],
)
def test_unparsable_rejected(expr, needle):
    with pytest.raises(ReferenceError_, match=rf"^reference\.yaw: .*({needle})"):
        Trajectory.from_strings("0", "0", "0", expr)


def test_non_finite_on_horizon_named():
    tr = Trajectory.from_strings("1/(t - 1)", "0", "0", "0")
    with pytest.raises(ReferenceError_, match=r"reference\.x: .*not finite at t = 1"):
        tr.check_finite(np.linspace(0, 2, 5))

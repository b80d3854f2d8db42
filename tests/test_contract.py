"""The observation and action contract (quadfl.control.contract): layout, frames, scaling, the TOML
round trip and the refusal of a mismatch.

Exact comparisons where the map is a few products of exactly representable numbers; elsewhere the
tolerance is float64 rounding of a 4 x 4 solve (1e-12 relative on forces of order 1..10 N).
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from quadfl.control.contract import (
    ActionMap,
    ContractError,
    PolicyContract,
    Scaling,
    action_to_rotor_forces,
    observation_size,
    observation_slices,
    observe,
)
from quadfl.model.params import QuadParams

PAPER = QuadParams()
X = QuadParams(frame="x", mass=0.5, Ixx=2e-3, Iyy=3e-3, Izz=4e-3, arm_length=0.1, c=0.02, name="x-quad")


def test_layout_sizes_and_slices():
    assert observation_size("rotation") == 22 and observation_size("quaternion") == 17
    s = observation_slices("rotation")
    assert list(s) == ["position_error", "velocity_error", "attitude", "body_rate", "previous_action"]
    assert (s["attitude"].start, s["attitude"].stop, s["previous_action"].stop) == (6, 15, 22)
    with pytest.raises(ContractError, match="attitude: unknown attitude encoding 'euler'"):
        observation_size("euler")


def test_observe_frames_and_order():
    # A yaw of +90 deg: body x points along world y, so R_WB's first column is (0, 1, 0).
    R = np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])
    p, v, w = np.array([1.0, 2.0, 3.0]), np.array([0.5, 0.0, -0.5]), np.array([0.1, 0.2, 0.3])
    pr, vr = np.array([1.0, 1.0, 1.0]), np.array([0.0, 0.25, 0.0])
    prev = np.array([0.5, -2.0, 0.0, 1.0])  # -2 is clipped to -1
    o = observe(p, v, R, w, pr, vr, prev)
    assert o.dtype == np.float32 and o.shape == (22,)
    np.testing.assert_array_equal(o[0:3], [0.0, 1.0, 2.0])
    np.testing.assert_array_equal(o[3:6], [0.5, -0.25, -0.5])
    np.testing.assert_array_equal(o[6:15], [0.0, -1.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 1.0])  # row-major
    np.testing.assert_array_equal(o[15:18], np.float32([0.1, 0.2, 0.3]))
    np.testing.assert_array_equal(o[18:22], [0.5, -1.0, 0.0, 1.0])
    # The quaternion of the same rotation, w first; its negative (the same rotation) is given w >= 0.
    q = np.array([math.cos(math.pi / 4), 0.0, 0.0, math.sin(math.pi / 4)])
    oq = observe(p, v, -q, w, pr, vr, prev, encoding="quaternion")
    assert oq.shape == (17,)
    np.testing.assert_array_equal(oq[6:10], np.float32(q))


def test_observe_rows_equal_single():
    rng = np.random.default_rng(3)
    args = [rng.normal(size=(5, 3)), rng.normal(size=(5, 3)), rng.normal(size=(5, 3, 3)), rng.normal(size=(5, 3))]
    args += [rng.normal(size=(5, 3)), rng.normal(size=(5, 3)), rng.uniform(-1, 1, (5, 4))]
    full = observe(*args)
    for i in range(5):
        np.testing.assert_array_equal(full[i], observe(*(a[i] for a in args)))


@pytest.mark.parametrize("params", [PAPER, X], ids=["paper", "x"])
def test_zero_action_is_hover_in_every_mode(params):
    for mode in ("thrusts", "ctbr", "wrench"):
        f = action_to_rotor_forces(np.zeros(4), mode, params, body_rate_B=np.zeros(3))
        np.testing.assert_allclose(f, params.hover_forces, rtol=1e-12)
        np.testing.assert_allclose(params.wrench(f), [params.hover_thrust, 0, 0, 0], atol=1e-12 * params.hover_thrust)


def test_thrusts_scaling_and_limits():
    fh = PAPER.hover_forces  # 4.905 N each
    f = action_to_rotor_forces(np.array([1.0, -1.0, 0.5, 3.0]), "thrusts", PAPER)
    np.testing.assert_allclose(f, fh * np.array([2.0, 0.0, 1.5, 2.0]), rtol=1e-15)  # 3.0 clipped to 1
    amap = ActionMap.build("thrusts", PAPER, Scaling(thrust_scale=0.5), limits=(1.0, 6.0))
    f, sat = amap.forces(np.array([[1.0, -1.0, 0.0, 0.0], [0.1, 0.0, 0.0, 0.0]]))
    np.testing.assert_allclose(f[0], [6.0, 2.4525, 4.905, 4.905], rtol=1e-15)  # 7.3575 -> 6
    assert sat.tolist() == [True, False]


def test_wrench_mode_is_thrust_and_torque():
    amap = ActionMap.build("wrench", X)
    a = np.array([0.2, 0.3, -0.1, 0.05])
    f, sat = amap.forces(a)
    assert not sat
    # tau_auth: the torque of the rotors at 0 and 2 f_hover about each axis.
    B, fh = X.mixer, X.hover_forces
    auth = np.abs(B[1:]) @ fh
    np.testing.assert_allclose(X.wrench(f), [X.hover_thrust * 1.2, *(a[1:] * auth)], rtol=1e-12, atol=1e-15)
    # The '+' layout at a = (0, 1, 0, 0): rotor 4 (+y) at 2 f_hover, rotor 2 (-y) at 0.
    f = action_to_rotor_forces(np.array([0.0, 1.0, 0.0, 0.0]), "wrench", PAPER)
    np.testing.assert_allclose(f, [4.905, 0.0, 4.905, 9.81], atol=1e-12)


def test_ctbr_rate_loop():
    J = X.inertia
    sc = Scaling(rate_max=(4.0, 4.0, 2.0), rate_gain=(10.0, 10.0, 5.0))
    amap = ActionMap.build("ctbr", X, sc)
    # At rest, a small roll-rate command: tau = J K (omega_cmd - 0), inside the authority.
    a = np.array([0.0, 0.01, 0.0, 0.0])
    f, sat = amap.forces(a, np.zeros(3))
    np.testing.assert_allclose(X.wrench(f)[1:], J @ np.array([10.0 * 0.04, 0.0, 0.0]), rtol=1e-12, atol=1e-18)
    # Commanding the rate it has: only the gyroscopic term omega x J omega remains.
    w = np.array([0.4, -0.2, 0.1])
    a = np.array([0.0, 0.1, -0.05, 0.05])
    np.testing.assert_allclose(amap.wrench(a, w)[1:], np.cross(w, J @ w), rtol=1e-12)
    # A command the vehicle cannot follow (the paper's: J K omega_max = 49.7 N m, tau_auth = 1.96 N m)
    # asks for its hover authority, and says so.
    amap = ActionMap.build("ctbr", PAPER, sc)
    _, sat = amap.forces(np.array([0.0, 1.0, 0.0, 0.0]), np.zeros(3))
    wr = amap.wrench(np.array([0.0, 1.0, 0.0, 0.0]), np.zeros(3))
    assert sat and wr[1] == pytest.approx(amap.torque_authority[0], rel=1e-15)
    with pytest.raises(ContractError, match="body rate"):
        amap.forces(a)


@pytest.mark.parametrize("mode", ["thrusts", "ctbr", "wrench"])
def test_action_rows_equal_single(mode):
    rng = np.random.default_rng(1)
    A, W = rng.uniform(-1, 1, (40, 4)), rng.normal(size=(40, 3))
    amap = ActionMap.build(mode, X, limits=(0.0, 5.0))
    F, S = amap.forces(A, W)
    for i in range(40):
        f, s = amap.forces(A[i], W[i])
        np.testing.assert_array_equal(f, F[i])
        assert s == S[i]


def test_contract_toml_round_trip_and_mismatch(tmp_path):
    c = PolicyContract(action="ctbr", attitude="quaternion", control_rate=50, vehicle="crazyflie")
    path = c.write(tmp_path / "policy.contract.toml")
    back = PolicyContract.read(path)
    assert back == c and back.mismatch(c) is None
    env = c.with_changes(scaling={"rate_max": (6.0, 6.0, 3.0)}, action="ctbr")
    assert env.scaling.rate_max == (6.0, 6.0, 3.0)
    for changes, field in [
        ({"action": "thrusts"}, "action"),
        ({"attitude": "rotation"}, "attitude"),
        ({"control_rate": 100.0}, "control_rate"),
        ({"vehicle": "paper"}, "vehicle"),
        ({"observation_version": 2}, "observation_version"),
        ({"scaling": {"thrust_scale": 0.5}}, "scaling.thrust_scale"),
    ]:
        with pytest.raises(ContractError, match=rf"^{path}: policy contract mismatch: {field}: ") as e:
            back.check(c.with_changes(**changes), where=str(path))
        assert "\n" not in str(e.value)


def test_contract_file_errors(tmp_path):
    p = tmp_path / "c.toml"
    p.write_text('[contract]\naction = "ctbr"\nrate = 100\n')
    with pytest.raises(ContractError, match=r"c.toml: contract.rate: unknown key"):
        PolicyContract.read(p)
    p.write_text('[contract]\naction = "rpm"\n')
    with pytest.raises(ContractError, match=r"c.toml: contract.action: unknown action mode 'rpm'"):
        PolicyContract.read(p)
    p.write_text("[contract]\n[contract.scaling]\nrate_max = [1.0, 2.0]\n")
    with pytest.raises(ContractError, match=r"contract.scaling.rate_max: expected 3 positive"):
        PolicyContract.read(p)
    p.write_text("x = \n")
    with pytest.raises(ContractError, match="not valid TOML"):
        PolicyContract.read(p)

"""quadfl.model.rotor: the rotor-speed and aerodynamic formulas of RotorPy.

Part (a) checks closed forms and symmetries that need nothing but numpy and scipy. Part (b) evaluates
RotorPy's own ``Multirotor`` (rotorpy 3.0.0, in the ``test`` extra) on the same states and
compares force, moment, state derivative and command map; it is skipped with a reason when rotorpy is
not installed.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from quadfl.errors import VehicleError
from quadfl.model.kinematics import quat_from_euler, rotation_matrix
from quadfl.model.rotor import (
    HUMMINGBIRD_AERO,
    HUMMINGBIRD_PARAMS,
    HUMMINGBIRD_ROTOR,
    AeroModel,
    RotorModel,
    body_wrench_B,
    commanded_rotor_speeds,
    flapping_moments_B,
    hub_airspeeds_B,
    motor_speed_derivative,
    parasitic_drag_B,
    rotor_drag_B,
    rotor_thrusts,
    translational_lift,
)

EPS = np.finfo(float).eps
ROTOR = HUMMINGBIRD_ROTOR
# Hummingbird aero with a non-zero flapping coefficient, so that the flap term is exercised
# (RotorPy's hummingbird has k_flap = 0); 1e-6 kg m/rad gives a moment ~1e-2 N m at 1000 rad/s, 10 m/s.
AERO = dataclasses.replace(HUMMINGBIRD_AERO, k_flap=1.0e-6)
R_B = HUMMINGBIRD_PARAMS.rotor_positions
SIGNS = HUMMINGBIRD_PARAMS.rotor_yaw_signs


def random_states(n: int, seed: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """n states: air velocity in B (|.| up to ~26 m/s), body rates (up to ~17 rad/s), rotor speeds in range."""
    rng = np.random.default_rng(seed)
    v_air = rng.uniform(-15.0, 15.0, (n, 3))
    omega = rng.uniform(-10.0, 10.0, (n, 3))
    speeds = rng.uniform(ROTOR.rotor_speed_min, ROTOR.rotor_speed_max, (n, 4))
    return v_air, omega, speeds


def rel(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Norm-wise relative difference of vectors along the last axis."""
    return np.linalg.norm(a - b, axis=-1) / np.linalg.norm(b, axis=-1)


# ---------------------------------------------------------------- (a) analytic checks


def test_hover_speed_from_weight():
    m, g = HUMMINGBIRD_PARAMS.mass, HUMMINGBIRD_PARAMS.g
    f_hover = np.full(4, m * g / 4)
    w = commanded_rotor_speeds(ROTOR, f_hover)
    np.testing.assert_allclose(w, np.sqrt(m * g / (4 * ROTOR.k_eta)), rtol=4 * EPS)
    assert 469.0 < w[0] < 469.5  # sqrt(0.5 * 9.81 / (4 * 5.57e-6)) = 469.2 rad/s
    np.testing.assert_allclose(rotor_thrusts(ROTOR, w), f_hover, rtol=4 * EPS)
    # At rest in still air the wrench is the weight's opposite, and the X layout with alternating spins
    # cancels every moment (to rounding of ~|r| f ~ 0.15 N m, times a few eps).
    force, moment = body_wrench_B(ROTOR, AERO, R_B, SIGNS, np.zeros(3), np.zeros(3), w)
    np.testing.assert_allclose(force, [0.0, 0.0, m * g], rtol=8 * EPS, atol=8 * EPS * m * g)
    np.testing.assert_allclose(moment, 0.0, atol=8 * EPS * m * g)


def test_command_map_clips_to_the_speed_limits():
    f_max = ROTOR.k_eta * ROTOR.rotor_speed_max**2  # 12.53 N
    w = commanded_rotor_speeds(ROTOR, [-1.0, 0.0, f_max * 4.0, f_max / 4.0])
    np.testing.assert_allclose(w, [0.0, 0.0, ROTOR.rotor_speed_max, ROTOR.rotor_speed_max / 2], rtol=4 * EPS)
    lifted = dataclasses.replace(ROTOR, rotor_speed_min=200.0)
    assert commanded_rotor_speeds(lifted, [-1.0])[0] == pytest.approx(200.0, rel=4 * EPS)


def test_motor_first_order_response():
    # omega(t) = w_cmd + (w0 - w_cmd) exp(-t / tau_m) for a held command; DOP853 at rtol 1e-12 is
    # accurate to ~1e-10 rad/s here, far below a wrong tau (a 1% error moves omega by ~1 rad/s).
    w0 = np.array([0.0, 300.0, 900.0, 1500.0])
    w_cmd = np.array([1000.0, 300.0, 100.0, 0.0])
    t = np.linspace(0.0, 5 * ROTOR.tau_m, 11)
    sol = solve_ivp(
        lambda _t, w: motor_speed_derivative(ROTOR, w, w_cmd),
        (0, t[-1]),
        w0,
        method="DOP853",
        rtol=1e-12,
        atol=1e-9,
        t_eval=t,
    )
    exact = w_cmd + (w0 - w_cmd) * np.exp(-t / ROTOR.tau_m)[:, None]
    np.testing.assert_allclose(sol.y.T, exact, rtol=0, atol=1e-7)
    # batched: (2, 4) speeds and commands give (2, 4) derivatives
    assert motor_speed_derivative(ROTOR, np.stack([w0, w_cmd]), np.stack([w_cmd, w0])).shape == (2, 4)


def test_still_air_and_no_rotation_give_no_aero():
    w = np.array([400.0, 800.0, 1200.0, 1500.0])
    hub = hub_airspeeds_B(np.zeros(3), np.zeros(3), R_B)
    assert hub.shape == (4, 3)
    np.testing.assert_array_equal(parasitic_drag_B(AERO, np.zeros(3)), 0.0)
    np.testing.assert_array_equal(rotor_drag_B(AERO, w, hub), 0.0)
    np.testing.assert_array_equal(flapping_moments_B(AERO, w, hub), 0.0)
    np.testing.assert_array_equal(translational_lift(AERO, hub), 0.0)
    on = body_wrench_B(ROTOR, AERO, R_B, SIGNS, np.zeros(3), np.zeros(3), w)
    off = body_wrench_B(ROTOR, None, R_B, SIGNS, np.zeros(3), np.zeros(3), w)
    np.testing.assert_array_equal(on[0], off[0])
    np.testing.assert_array_equal(on[1], off[1])
    # a body rate alone moves the hubs through the air: omega x r_i, and then the H-force is non-zero
    hub = hub_airspeeds_B(np.zeros(3), [0.0, 0.0, 2.0], [[0.1, 0.0, 0.0]])
    np.testing.assert_allclose(hub, [[0.0, 0.2, 0.0]], rtol=EPS)
    np.testing.assert_allclose(rotor_drag_B(AERO, [1000.0], hub), [[0.0, -1000.0 * AERO.k_d * 0.2, 0.0]], rtol=EPS)


def test_each_term_on_a_hand_case():
    v = np.array([3.0, 4.0, 12.0])  # |v| = 13
    np.testing.assert_allclose(
        parasitic_drag_B(AERO, v), -13.0 * np.array([AERO.c_Dx * 3, AERO.c_Dy * 4, AERO.c_Dz * 12]), rtol=EPS
    )
    hub = np.array([[1.0, 2.0, 3.0]])
    np.testing.assert_allclose(
        rotor_drag_B(AERO, [100.0], hub), -100.0 * np.array([[AERO.k_d, 2 * AERO.k_d, 3 * AERO.k_z]])
    )
    # v x e3 = (v_y, -v_x, 0): a forward airspeed gives a +y (nose-up) flapping moment
    np.testing.assert_allclose(
        flapping_moments_B(AERO, [100.0], hub), -AERO.k_flap * 100.0 * np.array([[2.0, -1.0, 0.0]])
    )
    np.testing.assert_allclose(translational_lift(AERO, hub), [AERO.k_h * 5.0])


def test_wrench_closed_forms():
    w = np.full(4, 1000.0)
    thrust_only = body_wrench_B(ROTOR, None, R_B, SIGNS, np.zeros(3), [0.0, 0.0, 3.0], w)
    # Yaw rate r in still air: each hub moves at r e3 x r_i, its H-force -w k_d r (e3 x r_i) has the
    # moment r_i x H_i = -w k_d r |r_i|^2 e3 (rotor drag damps yaw), and the forces cancel (X frame).
    only_kd = AeroModel(k_d=AERO.k_d)
    force, moment = body_wrench_B(ROTOR, only_kd, R_B, SIGNS, np.zeros(3), [0.0, 0.0, 3.0], w)
    r2 = float(np.sum(R_B[0] ** 2))  # 0.17^2 m^2
    scale = np.abs(thrust_only[0]).max()  # rounding of a few eps of the thrust (~22 N)
    np.testing.assert_allclose(force - thrust_only[0], 0.0, atol=16 * EPS * scale)
    np.testing.assert_allclose(
        moment - thrust_only[1], [0.0, 0.0, -4 * 1000.0 * AERO.k_d * 3.0 * r2], rtol=1e-13, atol=16 * EPS * scale
    )
    # Forward airspeed V with flapping only: M = -k_flap sum_i w_i (V e1 x e3) = +k_flap V sum_i w_i e2
    only_flap = AeroModel(k_flap=AERO.k_flap)
    base = body_wrench_B(ROTOR, None, R_B, SIGNS, [5.0, 0.0, 0.0], np.zeros(3), w)
    force, moment = body_wrench_B(ROTOR, only_flap, R_B, SIGNS, [5.0, 0.0, 0.0], np.zeros(3), w)
    np.testing.assert_array_equal(force, base[0])
    np.testing.assert_allclose(moment - base[1], [0.0, AERO.k_flap * 5.0 * 4000.0, 0.0], rtol=1e-13, atol=1e-15)


@pytest.mark.parametrize(("axis", "perm"), [(0, [3, 2, 1, 0]), (1, [1, 0, 3, 2])])
def test_mirrored_airspeed_gives_mirrored_wrench(axis, perm):
    # Reflecting the hummingbird's X frame in its body y-z plane (axis 0) maps rotor 1 <-> 4 and
    # 2 <-> 3; in its x-z plane (axis 1), 1 <-> 2 and 3 <-> 4. Paired rotors spin oppositely, so the
    # reflected vehicle is the same one. Velocities and forces are vectors (v -> S v), rates and
    # moments pseudovectors (w -> -S w).
    S = np.ones(3)
    S[axis] = -1.0
    np.testing.assert_array_equal(R_B[perm] * S, R_B)
    np.testing.assert_array_equal(SIGNS[perm], -SIGNS)
    v, w, speeds = random_states(64, seed=5)
    force, moment = body_wrench_B(ROTOR, AERO, R_B, SIGNS, v, w, speeds)
    force_m, moment_m = body_wrench_B(ROTOR, AERO, R_B, SIGNS, S * v, -S * w, speeds[:, perm])
    # Same terms summed in another rotor order: rounding of a few eps of the largest term (~50 N, ~5 N m).
    np.testing.assert_allclose(force_m, S * force, rtol=0, atol=1e-13 * np.abs(force).max())
    np.testing.assert_allclose(moment_m, -S * moment, rtol=0, atol=1e-13 * np.abs(force).max())
    # and the aerodynamic part is not trivially symmetric: it is a sizeable share of the wrench
    force_off, _ = body_wrench_B(ROTOR, None, R_B, SIGNS, v, w, speeds)
    assert np.median(rel(force_off, force)) > 0.05


def test_batched_equals_one_at_a_time():
    v, w, speeds = random_states(8, seed=2)
    force, moment = body_wrench_B(ROTOR, AERO, R_B, SIGNS, v, w, speeds)
    for k in range(8):
        f_k, m_k = body_wrench_B(ROTOR, AERO, R_B, SIGNS, v[k], w[k], speeds[k])
        np.testing.assert_array_equal(f_k, force[k])
        np.testing.assert_array_equal(m_k, moment[k])
    f2, m2 = body_wrench_B(ROTOR, AERO, R_B, SIGNS, v.reshape(2, 4, 3), w.reshape(2, 4, 3), speeds.reshape(2, 4, 4))
    np.testing.assert_array_equal(f2.reshape(8, 3), force)
    np.testing.assert_array_equal(m2.reshape(8, 3), moment)


@pytest.mark.parametrize(
    ("model", "kw", "key"),
    [
        (RotorModel, dict(k_eta=0.0, k_m=1e-7, tau_m=0.01, rotor_speed_min=0, rotor_speed_max=10), "k_eta"),
        (RotorModel, dict(k_eta=1e-6, k_m=1e-7, tau_m=-1, rotor_speed_min=0, rotor_speed_max=10), "tau_m"),
        (RotorModel, dict(k_eta=1e-6, k_m=1e-7, tau_m=0.01, rotor_speed_min=-1, rotor_speed_max=10), "rotor_speed_min"),
        (RotorModel, dict(k_eta=1e-6, k_m=1e-7, tau_m=0.01, rotor_speed_min=20, rotor_speed_max=10), "rotor_speed_max"),
        (AeroModel, dict(k_d=float("nan")), "k_d"),
        (AeroModel, dict(c_Dz=-1.0), "c_Dz"),
        (AeroModel, dict(k_h=10**400), "k_h"),  # a TOML integer beyond float: once an OverflowError traceback
        (AeroModel, dict(k_flap="1e-6"), "k_flap"),
    ],
)
def test_bad_constants_name_their_key(model, kw, key):
    with pytest.raises(VehicleError, match=f"^{key}: ") as err:
        model(**kw)
    assert err.value.key == key and "\n" not in str(err.value)


# ---------------------------------------------------------------- (b) against RotorPy's own code


@pytest.fixture(scope="module")
def rotorpy_params() -> dict:
    pytest.importorskip(
        "rotorpy", reason="rotorpy, the oracle of this cross-check, is not installed (pip install -e '.[test]')"
    )
    from rotorpy.vehicles.hummingbird_params import quad_params

    return quad_params


def multirotor(params: dict, **kw):
    from rotorpy.vehicles.multirotor import Multirotor

    return Multirotor(params, **kw)


def test_hummingbird_constants_are_rotorpys(rotorpy_params):
    p = rotorpy_params
    for f in dataclasses.fields(RotorModel):
        assert getattr(HUMMINGBIRD_ROTOR, f.name) == p[f.name], f.name
    for f in dataclasses.fields(AeroModel):
        assert getattr(HUMMINGBIRD_AERO, f.name) == p[f.name], f.name
    hb = HUMMINGBIRD_PARAMS
    assert (hb.mass, hb.Ixx, hb.Iyy, hb.Izz, hb.Ixy, hb.Ixz, hb.Iyz) == tuple(
        p[k] for k in ("mass", "Ixx", "Iyy", "Izz", "Ixy", "Ixz", "Iyz")
    )
    np.testing.assert_array_equal(hb.rotor_positions, np.array([p["rotor_pos"][f"r{i}"] for i in range(1, 5)]))
    np.testing.assert_array_equal(hb.rotor_yaw_signs, p["rotor_directions"])
    assert hb.c == p["k_m"] / p["k_eta"] and hb.g == multirotor(p).g


N_STATES = 500


def test_body_wrench_matches_rotorpy(rotorpy_params):
    # RotorPy's Multirotor.compute_body_wrench(body_rates, rotor_speeds, body_airspeed_vector), one
    # state at a time, against quadfl's batched evaluation; the same operations in another order
    # differ by a few eps of the largest term, and 1e-12 of the total is ~100x above that.
    params = dict(rotorpy_params, k_flap=AERO.k_flap)
    quad = multirotor(params, aero=True)
    v, w, speeds = random_states(N_STATES, seed=18)
    force, moment = body_wrench_B(ROTOR, AERO, R_B, SIGNS, v, w, speeds)
    ref = [quad.compute_body_wrench(w[k], speeds[k], v[k]) for k in range(N_STATES)]
    f_ref = np.array([r[0] for r in ref])
    m_ref = np.array([r[1] for r in ref])
    worst = max(rel(force, f_ref).max(), rel(moment, m_ref).max())
    print(f"body wrench vs RotorPy: largest relative difference {worst:.2e} over {N_STATES} states")
    assert worst <= 1e-12


@pytest.mark.parametrize("term", ["c_D", "k_d", "k_z", "k_flap", "k_h"])
def test_each_aero_term_matches_rotorpy(rotorpy_params, term):
    # One term on at a time (the others zero in both codes); compare the aerodynamic part, wrench(aero
    # on) - wrench(aero off). Its rounding is ~eps of the whole wrench, hence the atol term.
    names = {"c_D": ("c_Dx", "c_Dy", "c_Dz")}.get(term, (term,))
    zero = {f.name: 0.0 for f in dataclasses.fields(AeroModel)}
    kw = dict(zero, **{k: getattr(AERO, k) for k in names})
    aero = AeroModel(**kw)
    quad_on = multirotor(dict(rotorpy_params, **kw), aero=True)
    quad_off = multirotor(dict(rotorpy_params, **kw), aero=False)
    v, w, speeds = random_states(100, seed=7)
    on = body_wrench_B(ROTOR, aero, R_B, SIGNS, v, w, speeds)
    off = body_wrench_B(ROTOR, None, R_B, SIGNS, v, w, speeds)
    for part in (0, 1):
        ours = on[part] - off[part]
        theirs = np.array(
            [
                quad_on.compute_body_wrench(w[k], speeds[k], v[k])[part]
                - quad_off.compute_body_wrench(w[k], speeds[k], v[k])[part]
                for k in range(len(v))
            ]
        )
        scale = np.linalg.norm(off[part], axis=-1)
        if (term, part) in (("c_D", 1), ("k_flap", 0)):
            # parasitic drag acts at the COM (no moment); the flapping moment is a pure moment (no force)
            np.testing.assert_array_equal(ours, 0.0)
            np.testing.assert_array_equal(theirs, 0.0)
            continue
        assert np.linalg.norm(theirs, axis=-1).min() > 1e-6 * scale.max()  # the term is really on
        err = np.linalg.norm(ours - theirs, axis=-1)
        assert np.all(err <= 1e-12 * np.linalg.norm(theirs, axis=-1) + 16 * EPS * scale), (term, part, err.max())


def test_state_derivative_matches_rotorpy(rotorpy_params):
    # RotorPy's whole ODE right-hand side, Multirotor._s_dot_fn, from a world-frame state with wind and
    # a quaternion in RotorPy's (x, y, z, w) order; quadfl's side rotates with its own R(alpha) of the
    # XYZ Euler angles, forms v_air_B = R^T (v_W - wind_W), and applies Newton-Euler by hand.
    params = dict(rotorpy_params, k_flap=AERO.k_flap)
    quad = multirotor(params, aero=True)
    hb = HUMMINGBIRD_PARAMS
    rng = np.random.default_rng(11)
    worst = 0.0
    for _ in range(50):
        alpha = rng.uniform([-1.2, -1.2, -np.pi], [1.2, 1.2, np.pi])
        q_wxyz = quat_from_euler(alpha)
        state = {
            "x": rng.normal(size=3),
            "v": rng.uniform(-10, 10, 3),
            "q": np.r_[q_wxyz[1:], q_wxyz[0]],
            "w": rng.uniform(-8, 8, 3),
            "wind": rng.uniform(-6, 6, 3),
            "rotor_speeds": rng.uniform(0, 1500, 4),
        }
        w_cmd = rng.uniform(0, 1500, 4)
        s = np.concatenate([state[k] for k in ("x", "v", "q", "w", "wind", "rotor_speeds")])
        s_dot = quad._s_dot_fn(0.0, s, w_cmd)
        R = rotation_matrix(alpha)
        v_air_B = R.T @ (state["v"] - state["wind"])
        force_B, moment_B = body_wrench_B(ROTOR, AERO, R_B, SIGNS, v_air_B, state["w"], state["rotor_speeds"])
        v_dot = (np.array([0.0, 0.0, -hb.mass * hb.g]) + R @ force_B) / hb.mass
        I = hb.inertia
        w_dot = np.linalg.solve(I, moment_B - np.cross(state["w"], I @ state["w"]))
        w_rot_dot = motor_speed_derivative(ROTOR, state["rotor_speeds"], w_cmd)
        for ours, theirs in ((v_dot, s_dot[3:6]), (w_dot, s_dot[10:13]), (w_rot_dot, s_dot[16:20])):
            worst = max(worst, float(rel(ours, theirs)))
    print(f"state derivative vs RotorPy: largest relative difference {worst:.2e} over 50 states")
    # R from the Euler angles and RotorPy's R from the quaternion differ by ~eps; the acceleration
    # sums terms ~10x its size, so ~1e-14 is expected; 1e-12 leaves margin and catches any frame slip.
    assert worst <= 1e-12


def test_command_map_matches_rotorpy(rotorpy_params):
    # RotorPy 'cmd_motor_thrusts': sign(f/k_eta) sqrt(|f/k_eta|) (get_cmd_motor_speeds), then the clip
    # to [rotor_speed_min, rotor_speed_max] of Multirotor.step.
    quad = multirotor(rotorpy_params, control_abstraction="cmd_motor_thrusts")
    f = np.random.default_rng(3).uniform(-2.0, 16.0, (200, 4))  # below 0 and above k_eta w_max^2 = 12.5 N
    theirs = np.array(
        [
            np.clip(
                quad.get_cmd_motor_speeds({}, {"cmd_motor_thrusts": fk}), quad.rotor_speed_min, quad.rotor_speed_max
            )
            for fk in f
        ]
    )
    np.testing.assert_allclose(commanded_rotor_speeds(ROTOR, f), theirs, rtol=4 * EPS)

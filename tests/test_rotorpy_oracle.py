"""The external check: quadfl's rotor and aerodynamics plant against RotorPy's ``Multirotor``.

RotorPy (J. Folk, C. Paulos and V. Kumar, 2023; rotorpy 3.0.0, the ``test`` extra) is the oracle. On its
hummingbird parameters, from one non-trivial start (tilted, moving, spinning, rotor speeds off their
command) in a constant wind, both simulators fly the same piecewise-constant motor-speed commands for
2 s, and every 1 ms sample of position, velocity, attitude (as R_WB), body rate and rotor speed is
compared. Each aerodynamic term runs on its own (the others zero, in both codes), then all together.

* RotorPy side: ``Multirotor._s_dot_fn`` (its whole ODE: rigid body, quaternion, wind as a held state,
  motor speeds as states) integrated by DOP853 at rtol 1e-12 over each 0.2 s command segment in one
  ``solve_ivp`` call, sampled at 1 ms. :func:`test_segment_reference_is_multirotor_step` shows that this
  is what ``Multirotor.step`` (renormalised quaternion, the clip, motor noise 0) gives step by step.
* quadfl side: :class:`quadfl.sim.plant.AnalyticPlant` with effects (RK4 on (x, omega), the wrench of
  :func:`quadfl.model.rotor.body_wrench_B` in every stage), commanded by the forces f = k_eta w_cmd^2,
  so that its command map gives back w_cmd. :class:`~quadfl.sim.plant.MujocoPlant` with effects flies the
  same runs when :mod:`quadfl.sim.plant.mujoco_effects` is usable.

What the gap is. With the rotors steady (no command change) both plants agree with RotorPy to ~3e-14 m
over 2 s, every term on (:func:`test_steady_rotors_agree_to_reference_precision`). Each command step
Delta_w starts a motor transient with time constant tau_m = 5 ms, which RK4 at h = 1 ms (h / tau_m = 0.2)
integrates with a truncation error of order (h / tau_m)^4: that error, fed through the thrust into the
attitude and the position, is the whole gap, it shrinks ~16x (18x measured) per halving of h, and the
tolerances below are bounds on it (:func:`lag_error_bounds`). It grows with Delta_w^2: with these
steps of up to 3 % of hover, 1.0e-8 m (everything on) to 2.8e-8 m (flapping) at 1 ms, so the
"<= 1e-8 m" holds for steps of ~2 % and less.
"""

from __future__ import annotations

import contextlib
import dataclasses
import functools
from dataclasses import dataclass

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from quadfl.model.kinematics import euler_rates_from_body_rates, quat_from_euler
from quadfl.model.rotor import HUMMINGBIRD_AERO, HUMMINGBIRD_PARAMS, HUMMINGBIRD_ROTOR, AeroModel
from quadfl.model.state import QuadState
from quadfl.sim.plant import AnalyticPlant, PlantEffects, make_mujoco_plant

rotorpy = pytest.importorskip(
    "rotorpy", reason="rotorpy, the oracle of this external check, is not installed (pip install -e '.[test]')"
)
from rotorpy.vehicles.hummingbird_params import quad_params as RP_PARAMS  # noqa: E402
from rotorpy.vehicles.multirotor import Multirotor  # noqa: E402
from scipy.spatial.transform import Rotation  # noqa: E402

PARAMS = HUMMINGBIRD_PARAMS
ROTOR = HUMMINGBIRD_ROTOR
# RotorPy's hummingbird has k_flap = 0 and no RotorPy preset sets it; 2e-7 kg m/rad gives
# 4 k_flap w |v_a| ~ 1e-3 N m at hover speed (469 rad/s) and 3 m/s of air: about the moment of a 1 %
# thrust difference on one arm, so the term visibly tilts the vehicle in 2 s without flipping it.
K_FLAP = 2.0e-7
EVERYTHING = dataclasses.replace(HUMMINGBIRD_AERO, k_flap=K_FLAP)
CASES: dict[str, AeroModel | None] = {
    "aero_off": None,  # rotor dynamics only (RotorPy's aero=False)
    "parasitic_drag": AeroModel(c_Dx=EVERYTHING.c_Dx, c_Dy=EVERYTHING.c_Dy, c_Dz=EVERYTHING.c_Dz),
    "rotor_drag": AeroModel(k_d=EVERYTHING.k_d, k_z=EVERYTHING.k_z),  # the H-force and induced inflow
    "translational_lift": AeroModel(k_h=EVERYTHING.k_h),
    "flapping": AeroModel(k_flap=K_FLAP),
    "everything": EVERYTHING,
}

T_END = 2.0  # horizon [s]
T_SEGMENT = 0.2  # the commands change every 0.2 s
DT_SAMPLE = 1e-3  # the comparison grid [s] (and the finest plant step)
WIND_W = np.array([2.0, -1.0, 0.5])  # constant wind [m/s], world frame
P0_W = np.array([0.1, -0.2, 1.0])  # [m]
V0_W = np.array([1.0, 0.5, -0.3])  # [m/s]
ALPHA0 = np.array([0.12, -0.08, 0.4])  # tilted and yawed [rad]
OMEGA0_B = np.array([0.1, -0.1, 0.6])  # spinning, mostly about body z [rad/s]
W_HOVER = float(np.sqrt(PARAMS.mass * PARAMS.g / (4 * ROTOR.k_eta)))  # 469.2 rad/s
ROTORS0 = W_HOVER * np.array([1.02, 0.98, 1.01, 0.99])  # off the first command: a transient at t = 0


def _commands() -> np.ndarray:
    """Held motor-speed commands (10, 4) [rad/s]: a collective within +-1.5 % of hover per segment and a
    +-0.2 % differential whose sign alternates, so the vehicle climbs, sinks, rolls and pitches to and fro."""
    rng = np.random.default_rng(18)
    n = round(T_END / T_SEGMENT)
    collective = rng.uniform(-0.015, 0.015, (n, 1))
    sign = (-1.0) ** np.arange(n)[:, None]
    differential = sign * rng.uniform(0.0, 0.002, (1, 4)) * np.array([1.0, -1.0, 1.0, -1.0])
    return W_HOVER * (1.0 + collective + differential)


COMMANDS = _commands()
STEADY = np.tile(COMMANDS[:1], (len(COMMANDS), 1))  # one command throughout, the rotors at it from t = 0


@dataclass(frozen=True)
class Trajectory:
    """Samples every ``DT_SAMPLE`` (or every plant step) of one run, world frame unless named _B."""

    position_W: np.ndarray  # (n, 3) [m]
    velocity_W: np.ndarray  # (n, 3) [m/s]
    rotation_WB: np.ndarray  # (n, 3, 3) body -> world
    omega_B: np.ndarray  # (n, 3) body rates [rad/s]
    rotor_speeds: np.ndarray  # (n, 4) [rad/s]

    def every(self, k: int) -> Trajectory:
        return Trajectory(*(getattr(self, f.name)[::k] for f in dataclasses.fields(self)))

    def gaps(self, other: Trajectory) -> dict[str, float]:
        """Largest absolute difference of each quantity over the run."""
        return {
            f.name: float(np.abs(getattr(self, f.name) - getattr(other, f.name)).max())
            for f in dataclasses.fields(self)
        }


def _rotorpy_params(aero: AeroModel | None) -> dict:
    """RotorPy's hummingbird with the case's aerodynamic coefficients (all others zero) and no motor noise."""
    coefficients = {f.name: 0.0 for f in dataclasses.fields(AeroModel)}
    if aero is not None:
        coefficients = dataclasses.asdict(aero)
    return dict(RP_PARAMS, **coefficients, motor_noise_std=0.0)


def _rotorpy_start() -> np.ndarray:
    """RotorPy's state vector (x, v, q = (x, y, z, w) body -> world, w_B, wind, rotor speeds) of the start."""
    q_wxyz = quat_from_euler(ALPHA0)
    return np.concatenate([P0_W, V0_W, q_wxyz[1:], q_wxyz[:1], OMEGA0_B, WIND_W, ROTORS0])


def _from_rotorpy(s: np.ndarray) -> Trajectory:
    return Trajectory(s[:, 0:3], s[:, 3:6], Rotation.from_quat(s[:, 6:10]).as_matrix(), s[:, 10:13], s[:, 16:20])


# DOP853's largest step. Once a motor transient has died out, the error estimate lets the step grow to
# ~0.04 s = 8 tau_m, past DOP853's stability interval for the lag (h lambda >= ~-6): the rotor speeds then
# drift by ~3e-8 rad/s at the solver's own steps and its dense output by ~6e-6 rad/s between them
# (measured). 10 ms (h / tau_m = 2) keeps the lag stable; the rotor speeds then match the exponential
# to ~2e-9 rad/s, at the same cost (~5400 evaluations per run).
MAX_STEP = 0.01


@functools.cache
def rotorpy_run(case: str, steady: bool = False) -> Trajectory:
    """RotorPy's trajectory: DOP853 at rtol 1e-12 (atol 1e-12: positions ~1 m, the quaternion ~1), steps up
    to ``MAX_STEP``, one call per command segment, its dense output sampled at 1 ms. The wind is a state
    with zero derivative in ``_s_dot_fn``, so it is held; the quaternion is renormalised when read
    (``Rotation.from_quat``), its norm drifting by ~rtol only, as ``quat_dot`` is tangent to the sphere."""
    quad = Multirotor(_rotorpy_params(CASES[case]), aero=CASES[case] is not None)
    n = round(T_SEGMENT / DT_SAMPLE)
    s = _rotorpy_start()
    if steady:
        s[16:20] = STEADY[0]
    samples = [s]
    for w_cmd in STEADY if steady else COMMANDS:
        sol = solve_ivp(
            lambda t, y, w=w_cmd: quad._s_dot_fn(t, y, w),
            (0.0, T_SEGMENT),
            s,
            method="DOP853",
            rtol=1e-12,
            atol=1e-12,
            max_step=MAX_STEP,
            t_eval=np.linspace(0.0, T_SEGMENT, n + 1),
        )
        assert sol.success, sol.message
        samples.extend(sol.y.T[1:])
        s = sol.y[:, -1]
    return _from_rotorpy(np.array(samples))


def _quadfl_start() -> QuadState:
    return QuadState(P0_W, V0_W, ALPHA0, euler_rates_from_body_rates(ALPHA0, OMEGA0_B))


def _record(plant, commands: np.ndarray, dt: float) -> Trajectory:
    """Fly ``plant`` (reset already) through the held commands; a sample after every step."""
    n = round(T_SEGMENT / dt)
    states = [plant.measure()]
    speeds = [plant.rotor_speeds]
    for w_cmd in commands:
        forces = ROTOR.k_eta * w_cmd**2  # the command map sqrt(f / k_eta) gives w_cmd back (to an ulp or two)
        for _ in range(n):
            plant.step(forces)
            states.append(plant.measure())
            speeds.append(plant.rotor_speeds)
    # QuadState.rotation is R = Rx(phi) Ry(theta) Rz(psi) and body_rate omega_B = J(alpha) alpha' of the
    # Euler angles and rates (the MuJoCo plant's come from its quaternion and body-frame qvel directly).
    return Trajectory(
        np.array([s.position for s in states]),
        np.array([s.velocity for s in states]),
        np.array([s.rotation for s in states]),
        np.array([s.body_rate for s in states]),
        np.array(speeds),
    )


def _hummingbird_vehicle():
    """The ``hummingbird`` preset with its rotor model, as a scenario's ``[vehicle.rotor]`` gives it."""
    from quadfl.model.vehicle import parse_vehicle

    return parse_vehicle({"preset": "hummingbird", "rotor": {}})


def _make_plant(plant: str, case: str, dt: float):
    effects = PlantEffects(rotor=ROTOR, aero=CASES[case])
    if plant == "analytic":
        return AnalyticPlant(dt, PARAMS, effects=effects), None
    mujoco_effects = pytest.importorskip(
        "quadfl.sim.plant.mujoco_effects",
        reason="quadfl.sim.plant.mujoco_effects (the MuJoCo effects callback) is absent",
    )
    vehicle = _hummingbird_vehicle()
    return make_mujoco_plant(dt, vehicle, vehicle.params, effects=effects), mujoco_effects.effects_callback()


@functools.cache
def quadfl_run(plant: str, case: str, dt: float, steady: bool = False) -> Trajectory:
    """quadfl's ``plant`` ("analytic" or "mujoco") on the same start, wind and commands, sampled every step.
    The MuJoCo plant runs inside ``mujoco_effects.effects_callback()``, which installs its passive-force
    callback for the run only."""
    model, callback = _make_plant(plant, case, dt)
    with callback if callback is not None else contextlib.nullcontext():
        model.reset(_quadfl_start(), STEADY[0] if steady else ROTORS0)
        model.set_wind(WIND_W)
        return _record(model, STEADY if steady else COMMANDS, dt)


def _rk4_factor(z: float) -> float:
    """RK4's one-step factor for y' = lambda y, z = lambda h: the Taylor polynomial of e^z to degree 4."""
    return 1.0 + z + z**2 / 2 + z**3 / 6 + z**4 / 24


def lag_transient_errors(dt: float) -> tuple[float, float, float, float]:
    """RK4 at step dt against the exact solution, for a unit step of the motor lag e' = -e / tau_m, e(0) = 1.

    Returns the largest error of e itself, of its integral J = int e and of its double integral K = int J
    (the chain that takes a rotor speed to a body rate and an attitude, or to a velocity and a position),
    and the persistent error of int e^2 [s]. For the linear chain every error dies out with the transient:
    RK4 integrates the chain's zero-eigenvalue (polynomial) part exactly, and its decaying mode R(z)^n as
    well as e^(n z) goes to zero. The quadratic thrust k_eta (w_cmd + e)^2 leaves the e^2 part, whose
    stages RK4 integrates with a local error ~dt^5: summed over the transient, a persistent impulse
    q = dt (Q(z) / (6 (1 - R(z)^2)) + 1 / (2 z)) - an O(dt^4) error against the exact tau_m / 2, where
    Q(z) = sum of the four stages' e^2 (e, e (1 + z/2), e (1 + z/2 + z^2/4), e (1 + z + z^2/2 + z^3/4)),
    weighted 1, 2, 2, 1.
    """
    tau = ROTOR.tau_m
    z = -dt / tau
    step = np.eye(3)
    term = np.eye(3)
    a_h = np.array([[z, 0.0, 0.0], [dt, 0.0, 0.0], [0.0, dt, 0.0]])  # (e, J, K)' = A (e, J, K), times dt
    for k in range(1, 5):
        term = term @ a_h / k
        step = step + term
    x = np.array([1.0, 0.0, 0.0])
    worst = np.zeros(3)
    for k in range(1, round(T_SEGMENT / dt) + 1):
        x = step @ x
        t = k * dt
        decay = np.exp(-t / tau)
        exact = np.array([decay, tau * (1.0 - decay), tau * t - tau**2 * (1.0 - decay)])
        worst = np.maximum(worst, np.abs(x - exact))
    r = _rk4_factor(z)
    stages = 1.0 + 2 * (1 + z / 2) ** 2 + 2 * (1 + z / 2 + z**2 / 4) ** 2 + (1 + z + z**2 / 2 + z**3 / 4) ** 2
    q = dt * (stages / (6.0 * (1.0 - r**2)) + 1.0 / (2.0 * z))
    return float(worst[0]), float(worst[1]), float(worst[2]), float(abs(q))


def lag_error_bounds(dt: float) -> dict[str, float]:
    """Bounds on RK4's error at step dt for this module's commands, all of it from the motor transients
    (the rigid body's own error is ~1e-12 m here: the steady test).

    Every command change Delta_w (and the start, off the first command) starts a transient of
    :func:`lag_transient_errors`. With the thrust slope 2 k_eta w, the arms r_i, the yaw factor c and the
    inertia, a change of the rotor speeds gives a body-rate error that dies out (J), and a persistent
    one from the e^2 impulse k_eta Delta_w^2 q: d_omega_p, the sum over the changes. The attitude then
    drifts by d_omega_p t and tilts the thrust, g d_omega_p t^2 / 2 of velocity and g d_omega_p t^3 / 6
    of position by t = T; the collective e^2 impulse adds dv_p and dv_p T. Every error is taken with one
    sign and at the end of the run: a worst case, 1.1x (body rate) to 4x above what is measured at 1 ms.
    """
    e_max, j_max, k_max, q = lag_transient_errors(dt)
    p = PARAMS
    steps = np.diff(np.vstack([ROTORS0, COMMANDS]), axis=0)  # (10, 4) [rad/s], each transient starts at rest

    def body_rates(per_rotor: np.ndarray) -> np.ndarray:
        """Body-rate change (..., 3) [rad/s] of a per-rotor thrust impulse (..., 4) [N s]."""
        r = p.rotor_positions
        return np.stack(
            [per_rotor @ r[:, 1] / p.Ixx, per_rotor @ r[:, 0] / p.Iyy, per_rotor @ p.rotor_yaw_signs * p.c / p.Izz],
            axis=-1,
        )

    slope = 2.0 * ROTOR.k_eta * float(COMMANDS.max())  # d(thrust)/d(w) [N s/rad]
    impulse = ROTOR.k_eta * steps**2 * q  # persistent e^2 impulse of each change [N s]
    dv_p = float(np.abs(impulse.sum(axis=1)).sum()) / p.mass
    domega_p = float(np.linalg.norm(np.abs(body_rates(impulse)).sum(axis=0)))
    transient = slope * np.linalg.norm(body_rates(steps), axis=1).max()  # per unit of J or K
    collective = slope * np.abs(steps.sum(axis=1)).max() / p.mass
    t, g = T_END, p.g
    return {
        "position_W": collective * k_max + dv_p * t + g * domega_p * t**3 / 6,
        "velocity_W": collective * j_max + dv_p + g * domega_p * t**2 / 2,
        "rotation_WB": transient * k_max + domega_p * t,
        "omega_B": transient * j_max + domega_p,
        "rotor_speeds": float(np.abs(steps).max()) * e_max,
    }


# What a gap holds besides RK4's lag error: the reference's own error (DOP853 at rtol 1e-12 on values
# ~1 m, ~1 m/s; its rotor speeds, ~470 rad/s, to ~2e-9 rad/s, measured) and 2000 steps of rounding.
# The steady runs, which have nothing else, measure <= 4e-14: 1e-12 is their tolerance, 1e-10 the floor
# of the runs with transients (whose rotor speeds feed the body through the thrust slope).
REFERENCE_TOL = 1e-12
FLOOR = {"position_W": 1e-10, "velocity_W": 1e-10, "rotation_WB": 1e-10, "omega_B": 1e-10, "rotor_speeds": 1e-8}


# lag_error_bounds counts the thrust and the reaction torque only. The aerodynamic terms linear in w add
# to the force and moment per rad/s: the H-force k_d |v_a| (~11 % of the thrust slope at |v_a| = 5 m/s),
# its moment about the COM k_d |v_a| |r_i| (~16 % of the thrust's) and flapping k_flap |v_a| (~0.2 %);
# and the bounds leave out the transients' couplings through the attitude. A factor 2 covers both.
MARGIN = 2.0


def test_segment_reference_is_multirotor_step():
    # The reference integrates RotorPy's ODE a segment at a time; Multirotor.step integrates it one step at
    # a time, renormalises the quaternion, adds motor noise (std 0 here) and clips the rotor speeds. Over
    # the first 0.25 s (a command change at 0.2 s), at DOP853 rtol 1e-12, the two differ by the
    # integrator's tolerance, ~1e-12 relative; 1e-10 absolute leaves margin and is far below the RK4 gap.
    case = "everything"
    quad = Multirotor(
        _rotorpy_params(CASES[case]),
        control_abstraction="cmd_motor_speeds",
        aero=True,
        integrator_kwargs={"method": "DOP853", "rtol": 1e-12, "atol": 1e-12},
    )
    s = _rotorpy_start()
    state = {"x": s[0:3], "v": s[3:6], "q": s[6:10], "w": s[10:13], "wind": s[13:16], "rotor_speeds": s[16:20]}
    steps = [state]
    n_segment = round(T_SEGMENT / DT_SAMPLE)
    for k in range(250):
        state = quad.step(state, {"cmd_motor_speeds": COMMANDS[k // n_segment]}, DT_SAMPLE)
        np.testing.assert_array_equal(state["wind"], WIND_W)  # the wind is held, as in the reference
        steps.append(state)
    stepped = _from_rotorpy(
        np.array([np.concatenate([st[k] for k in ("x", "v", "q", "w", "wind", "rotor_speeds")]) for st in steps])
    )
    reference = rotorpy_run(case)
    ref = Trajectory(*(getattr(reference, f.name)[:251] for f in dataclasses.fields(reference)))
    gaps = stepped.gaps(ref)
    print("Multirotor.step vs segment reference:", {k: f"{v:.1e}" for k, v in gaps.items()})
    for name, gap in gaps.items():  # rotor speeds: rtol 1e-12 of ~470 rad/s, over 250 calls
        assert gap <= (1e-8 if name == "rotor_speeds" else 1e-10), (name, gap)


PLANTS = ["analytic", "mujoco"]


def test_mujoco_vehicle_is_rotorpys_hummingbird():
    # The MuJoCo plant flies the preset's generated model: its mass, inertia and rotor layout must be
    # RotorPy's (the analytic plant's HUMMINGBIRD_PARAMS are checked in tests/test_rotor_aero.py).
    vehicle = _hummingbird_vehicle()
    p = vehicle.params
    assert vehicle.rotor == ROTOR
    assert (p.mass, p.Ixx, p.Iyy, p.Izz, p.Ixy, p.Ixz, p.Iyz) == tuple(
        RP_PARAMS[k] for k in ("mass", "Ixx", "Iyy", "Izz", "Ixy", "Ixz", "Iyz")
    )
    np.testing.assert_array_equal(p.rotor_positions, [RP_PARAMS["rotor_pos"][f"r{i}"] for i in range(1, 5)])
    np.testing.assert_array_equal(p.com, 0.0)
    np.testing.assert_array_equal(p.rotor_yaw_signs, RP_PARAMS["rotor_directions"])
    assert p.c == RP_PARAMS["k_m"] / RP_PARAMS["k_eta"] and p.g == Multirotor(RP_PARAMS).g


@pytest.mark.parametrize("plant", PLANTS)
def test_steady_rotors_agree_to_reference_precision(plant):
    # Every aerodynamic term on, in wind, from the tilted spinning start, but the rotors at their held
    # command from t = 0: no motor transient, so what is left is the rigid body's RK4 error, of order
    # (|omega| dt)^4 / 120 ~ 1e-14 at rates <= 1 rad/s (the exponential's z^5 / 120 per step, summed), and
    # the reference's tolerance, 1e-12. Measured: ~3e-14 m, 4e-14 m/s on both plants. A wrong term,
    # frame or sign would show at ~1e-3 m and more.
    ours = quadfl_run(plant, "everything", DT_SAMPLE, steady=True)
    gaps = ours.gaps(rotorpy_run("everything", steady=True))
    print(f"{plant}, steady rotors, everything on, dt = 1 ms:", {k: f"{v:.1e}" for k, v in gaps.items()})
    for name, gap in gaps.items():
        assert gap <= REFERENCE_TOL, (name, gap)


@pytest.mark.parametrize("case", list(CASES))
@pytest.mark.parametrize("plant", PLANTS)
def test_plant_matches_rotorpy(plant, case):
    reference = rotorpy_run(case)
    ours = quadfl_run(plant, case, DT_SAMPLE)
    gaps = ours.gaps(reference)
    bounds = lag_error_bounds(DT_SAMPLE)
    print(f"{plant}, {case}, dt = 1 ms:", {k: f"{v:.2e} (bound {bounds[k]:.1e})" for k, v in gaps.items()})
    for name, gap in gaps.items():
        margin = 1.0 if name == "rotor_speeds" else MARGIN  # the rotor speeds' bound is exact
        assert gap <= margin * bounds[name] + FLOOR[name], (name, gap, bounds[name])
    # The rotor speeds are exactly RK4's solution of the lag (decoupled from the body), and RotorPy's
    # the exponential: quadfl's to rounding (2000 steps of eps * 470 rad/s), RotorPy's to its tolerance.
    z = -DT_SAMPLE / ROTOR.tau_m
    n = round(T_SEGMENT / DT_SAMPLE)
    w_rk4, w_exact = [ROTORS0], [ROTORS0]
    for w_cmd in COMMANDS:
        for _ in range(n):
            w_rk4.append(w_cmd + _rk4_factor(z) * (w_rk4[-1] - w_cmd))
            w_exact.append(w_cmd + np.exp(z) * (w_exact[-1] - w_cmd))
    np.testing.assert_allclose(ours.rotor_speeds, w_rk4, rtol=0, atol=1e-9)
    np.testing.assert_allclose(reference.rotor_speeds, w_exact, rtol=0, atol=1e-8)
    if CASES[case] is not None:
        # The term is really on: it moves the vehicle by far more than the tolerance.
        moved = np.abs(reference.position_W - rotorpy_run("aero_off").position_W).max()
        print(f"{case} moves the vehicle by {moved:.2e} m")
        assert moved > 1e4 * MARGIN * bounds["position_W"], (case, moved)
    # The manoeuvre stays sane: a few metres, tilts below ~1 rad (body z keeps pointing up).
    assert np.abs(reference.position_W - P0_W).max() < 5.0
    assert reference.rotation_WB[:, 2, 2].min() > 0.5


@pytest.mark.parametrize("case", list(CASES))
@pytest.mark.parametrize("plant", PLANTS)
def test_gap_converges_at_rk4_order(plant, case):
    # RK4's error is C dt^4: halving dt from 2 ms to 1 ms divides the gap by ~16; the persistent impulse
    # q of lag_transient_errors, which dominates, by 18.3 (its next term, z^5, at dt / tau_m = 0.4), and
    # 18.2-18.6 is measured. A modelling difference would not shrink. Checked wherever the 1 ms gap is
    # above the reference's floor.
    reference = rotorpy_run(case)
    fine = quadfl_run(plant, case, DT_SAMPLE).gaps(reference)
    coarse = quadfl_run(plant, case, 2 * DT_SAMPLE).gaps(reference.every(2))
    ratios = {k: coarse[k] / fine[k] for k in fine}
    print(f"{plant}, {case}: gap 2 ms / 1 ms", {k: f"{coarse[k]:.2e} / {fine[k]:.2e} = {ratios[k]:.1f}" for k in fine})
    checked = [k for k in fine if fine[k] > FLOOR[k]]
    assert "position_W" in checked and "rotor_speeds" in checked  # the motor transients make a measurable gap
    for name in checked:
        assert ratios[name] > 10.0, (name, ratios[name])

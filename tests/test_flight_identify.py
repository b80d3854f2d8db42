"""Identification on flights quadfl simulates with known coefficients (always run), the flight-set
format, the vehicle TOML a scenario accepts, and the shared Neural-Fly flights (skipped without them)."""

from __future__ import annotations

import tomllib
from pathlib import Path

import numpy as np
import pytest

from quadfl.errors import ScenarioError
from quadfl.flight.flightset import load_flight_set, parse_wind
from quadfl.flight.identify import (
    BaseVehicle,
    FlightData,
    _force_B,
    _force_jacobian_B,
    _prepare,
    derivative,
    fit_force,
    fit_motor_inertia,
    hover_command,
    identify,
    lag_commands,
    vehicle_toml,
)
from quadfl.model.kinematics import rotation_matrix
from quadfl.model.rotor import HUMMINGBIRD_AERO, HUMMINGBIRD_PARAMS, HUMMINGBIRD_ROTOR, body_wrench_B

SHARED = Path(__file__).resolve().parents[2] / "shared" / "flightdata" / "neural-fly"
WINDS = ((3.0, -1.0, 0.0), (0.0, 2.0, 0.0), (-2.0, -2.0, 0.0))
TAU_M = 0.03  # s: the simulated motors' time constant (hummingbird's 5 ms is shorter than the 5 ms sample)


def _simulate(i: int, wind) -> dict:
    from quadfl.scenario.format import parse_scenario
    from quadfl.sim.run.simulate import simulate

    d = {
        "name": f"syn{i}",
        "duration": 4.0,
        "dt": 0.005,
        "gains": "CG1",
        "engine": "analytic",
        "vehicle": {"preset": "hummingbird", "aero": {}, "rotor": {"tau_m": TAU_M}},
        "initial": {"position": [0, 0, 1]},
        "reference": {
            "x": f"1.5*sin({1.3 + 0.2 * i}*t)",
            "y": f"1.0*sin({2.0 - 0.2 * i}*t)",
            "z": "1 + 0.4*sin(1.2*t)",
            "yaw": "0.3*sin(0.7*t)",
        },
        "realism": {"wind": {"velocity": list(wind)}},
    }
    return simulate(parse_scenario(d)).arrays


@pytest.fixture(scope="module")
def synthetic():
    """Three simulated hummingbird flights with RotorPy's aerodynamics in three winds: motor commands
    x = omega_cmd / omega_max (so f = k_eta omega_max^2 x^2 in steady state), an accelerometer with
    0.05 m/s^2 white noise (seeded)."""
    rng = np.random.default_rng(7)
    flights = []
    for i, w in enumerate(WINDS):
        a = _simulate(i, w)
        t = a["t"]
        acc = derivative(t, a["velocity"], 0.03) + 0.05 * rng.standard_normal((len(t), 3))
        R = np.stack([rotation_matrix(x) for x in a["attitude"]])
        f = np.clip(a["rotor_forces"], *HUMMINGBIRD_ROTOR.thrust_limits)
        x = np.sqrt(f / HUMMINGBIRD_ROTOR.k_eta) / HUMMINGBIRD_ROTOR.rotor_speed_max
        wind = np.broadcast_to(np.asarray(w, float), (len(t), 3))
        flights.append(FlightData(f"f{i}", t, a["velocity"], acc, R, a["body_rate"], x, wind))
    P = HUMMINGBIRD_PARAMS
    base = BaseVehicle(
        mass=P.mass,
        g=P.g,
        rotor_positions_B=np.asarray(P.rotor_positions) - np.asarray(P.com),
        yaw_signs=np.asarray(P.rotor_yaw_signs, float),
        c=P.c,
        inertia=np.asarray(P.inertia),
        k_eta=HUMMINGBIRD_ROTOR.k_eta,
        tau_m=TAU_M,
        mass_source="test",
    )
    return flights, base


def test_force_model_is_rotorpys(synthetic):
    """The fit's force equals quadfl.model.rotor.body_wrench_B's (RotorPy's) to rounding."""
    flights, base = synthetic
    f = flights[0]
    coef = {"c": HUMMINGBIRD_ROTOR.k_eta * HUMMINGBIRD_ROTOR.rotor_speed_max**2}
    coef.update({k: getattr(HUMMINGBIRD_AERO, k) for k in ("c_Dx", "c_Dy", "c_Dz", "k_d", "k_z", "k_h")})
    p = _prepare([f], base, TAU_M)[0]
    F, _ = _force_B(p, base, "square", coef, f.wind_W)
    v_a = np.einsum("nji,nj->ni", f.R_WB, f.velocity_W - f.wind_W)
    speeds = p.x * HUMMINGBIRD_ROTOR.rotor_speed_max
    F_ref, _ = body_wrench_B(
        HUMMINGBIRD_ROTOR, HUMMINGBIRD_AERO, base.rotor_positions_B, base.yaw_signs, v_a, f.omega_B, speeds
    )
    np.testing.assert_allclose(F, F_ref, rtol=1e-12, atol=1e-12)


def test_analytic_jacobian_is_the_derivative_of_the_force(synthetic):
    """_force_jacobian_B against central differences of _force_B, every coefficient of the quadratic map
    and of RotorPy's force plus the horizontal wind. A central difference errs by O(h^2) times the third
    derivative plus the rounding eps |F| / h: with h = 1e-6 of each value, both below 1e-7 of a column."""
    flights, base = synthetic
    f = flights[1]
    p = _prepare([f], base, TAU_M)[0]
    coef = {"a": 0.05, "b": 0.3, "c": HUMMINGBIRD_ROTOR.k_eta * HUMMINGBIRD_ROTOR.rotor_speed_max**2}
    coef.update({k: getattr(HUMMINGBIRD_AERO, k) for k in ("c_Dx", "c_Dy", "c_Dz", "k_d", "k_z", "k_h")})
    names = list(coef)
    wind = np.array([1.5, -0.7, 0.0])
    _, J = _force_jacobian_B(p, base, coef, np.broadcast_to(wind, (f.n, 3)), names, True)
    assert J.shape == (f.n, 3, len(names) + 2)
    for j, k in enumerate([*names, "w_x", "w_y"]):
        if k.startswith("w_"):
            h = 1e-6
            dw = np.zeros(3)
            dw[j - len(names)] = h
            hi, _ = _force_B(p, base, "quadratic", coef, np.broadcast_to(wind + dw, (f.n, 3)))
            lo, _ = _force_B(p, base, "quadratic", coef, np.broadcast_to(wind - dw, (f.n, 3)))
        else:
            h = 1e-6 * abs(coef[k])
            hi, _ = _force_B(p, base, "quadratic", {**coef, k: coef[k] + h}, np.broadcast_to(wind, (f.n, 3)))
            lo, _ = _force_B(p, base, "quadratic", {**coef, k: coef[k] - h}, np.broadcast_to(wind, (f.n, 3)))
        fd = (hi - lo) / (2 * h)
        scale = max(np.abs(fd).max(), 1e-30)
        assert np.abs(J[:, :, j] - fd).max() <= 1e-7 * scale, (k, np.abs(J[:, :, j] - fd).max(), scale)


def test_analytic_and_finite_difference_fits_agree(synthetic):
    """The analytic Jacobian changes the solver's path, not the optimum: both fits (wind unknown, the
    hardest case) agree to 1e-3 of a standard error, and their standard errors to 1e-3 relative (the
    Jacobians differ by the forward differences' truncation, ~1e-8, and both stop at 1e-10 tolerances)."""
    flights, base = synthetic
    from dataclasses import replace

    unknown = [replace(f, wind_W=None) for f in flights]
    a = fit_force(unknown, base, "quadratic", "rotorpy")
    b = fit_force(unknown, base, "quadratic", "rotorpy", jacobian="finite-difference")
    assert a.coef.keys() == b.coef.keys() and a.dropped.keys() == b.dropped.keys()
    for k in b.coef:
        assert abs(a.coef[k] - b.coef[k]) <= 1e-3 * b.stderr[k], (k, a.coef[k], b.coef[k], b.stderr[k])
        assert a.stderr[k] == pytest.approx(b.stderr[k], rel=1e-3)
    for name in b.winds:
        for i in range(2):
            assert abs(a.winds[name][i] - b.winds[name][i]) <= 1e-3 * b.wind_stderr[name][i]


def test_gauss_newton_and_minpack_fits_agree(synthetic):
    """The warm-started Gauss-Newton fit (winds given) reaches MINPACK's optimum from a cold start: the
    same drops, coefficients to 1e-3 of a standard error and standard errors to 1e-3 relative (both stop
    far below that: Gauss-Newton at steps under 1e-6 standard errors, MINPACK at 1e-10 tolerances);
    started from a fit on two of the flights it lands on the same optimum too."""
    flights, base = synthetic
    b = fit_force(flights, base, "quadratic", "rotorpy", jacobian="analytic")
    two = fit_force(flights[:2], base, "quadratic", "rotorpy")
    for a in (
        fit_force(flights, base, "quadratic", "rotorpy"),
        fit_force(flights, base, "quadratic", "rotorpy", start=two),
    ):
        assert a.coef.keys() == b.coef.keys() and a.dropped.keys() == b.dropped.keys()
        for k in b.coef:
            assert abs(a.coef[k] - b.coef[k]) <= 1e-3 * b.stderr[k], (k, a.coef[k], b.coef[k], b.stderr[k])
            assert a.stderr[k] == pytest.approx(b.stderr[k], rel=1e-3)


def test_aero_coefficients_come_back_within_their_standard_errors(synthetic):
    """The strongest test: every coefficient of the simulated vehicle is recovered within 3 standard
    errors, and each standard error is below 25 % of its coefficient (so the test has teeth)."""
    flights, base = synthetic
    fit = fit_force(flights, base, "square", "rotorpy")
    assert not fit.dropped
    truth = {k: getattr(HUMMINGBIRD_AERO, k) for k in ("c_Dx", "c_Dy", "c_Dz", "k_d", "k_z", "k_h")}
    truth["c"] = HUMMINGBIRD_ROTOR.k_eta * HUMMINGBIRD_ROTOR.rotor_speed_max**2
    for k, v in truth.items():
        se = fit.stderr[k]
        assert abs(fit.coef[k] - v) <= 3 * se, (k, fit.coef[k], v, se)
        assert se < 0.25 * abs(v), (k, se, v)
    # hover command of f = c x^2: x_h = sqrt(m g / (4 c))
    x_h = hover_command("square", fit.coef, base.mass, base.g)
    assert x_h == pytest.approx(np.sqrt(base.mass * base.g / (4 * truth["c"])), rel=3 * fit.stderr["c"] / truth["c"])


def test_unknown_wind_is_recovered(synthetic):
    """With the wind unknown, each flight's horizontal wind comes back within 4 standard errors and 0.1 m/s."""
    flights, base = synthetic
    from dataclasses import replace

    unknown = [replace(f, wind_W=None) for f in flights]
    fit = fit_force(unknown, base, "square", "rotorpy")
    for f, w in zip(unknown, WINDS):
        got, se = fit.winds[f.name], fit.wind_stderr[f.name]
        for k in range(2):
            assert abs(got[k] - w[k]) <= max(4 * se[k], 0.1), (f.name, got, w, se)


def test_motor_time_constant_and_inertia(synthetic):
    """tau_m within 3 standard errors of the simulated 30 ms; roll and pitch inertia ratios near 1."""
    flights, base = synthetic
    fit = fit_force(flights, base, "square", "rotorpy")
    m = fit_motor_inertia(flights, base, fit)
    assert m.accepted, m.reason
    assert abs(m.tau_m - TAU_M) <= 3 * m.tau_m_se + 1e-3, (m.tau_m, m.tau_m_se)
    for g, se in zip(m.inertia_ratio, m.inertia_ratio_se):
        assert abs(g - 1.0) <= max(3 * se, 0.01), (g, se)


def test_motor_fit_projection_agrees_with_the_full_search(synthetic):
    """Variable projection (tau searched alone, the gains and biases solved linearly at each tau) reaches
    the optimum of scipy's search over every unknown at once: tau_m and the gains to 1e-2 of their
    standard errors (both stop at least_squares' default 1e-8 tolerances)."""
    flights, base = synthetic
    fit = fit_force(flights, base, "square", "rotorpy")
    a = fit_motor_inertia(flights, base, fit)
    b = fit_motor_inertia(flights, base, fit, jacobian="finite-difference")
    assert a.accepted and b.accepted
    assert abs(a.tau_m - b.tau_m) <= 1e-2 * b.tau_m_se, (a.tau_m, b.tau_m, b.tau_m_se)
    for x, y, se in zip(a.inertia_ratio, b.inertia_ratio, b.inertia_ratio_se):
        assert abs(x - y) <= 1e-2 * se, (x, y, se)


def test_motor_fit_refused_without_excitation(synthetic):
    """A hover with constant commands cannot separate tau_m and the inertia: refused, with the reason."""
    flights, base = synthetic
    f = flights[0]
    from dataclasses import replace

    n = f.n
    still = replace(
        f,
        omega_B=np.zeros((n, 3)) + 1e-3 * np.random.default_rng(1).standard_normal((n, 3)),
        commands=np.full((n, 4), 0.4),
    )
    fit = fit_force(flights, base, "square", "rotorpy")
    m = fit_motor_inertia([still], base, fit)
    assert not m.accepted and m.reason


def test_lag_commands_matches_the_loop():
    t = np.arange(50) * 0.01
    x = np.random.default_rng(2).random((50, 4))
    fast = lag_commands(t, x, 0.02)
    t2 = t.copy()
    t2[-1] += 1e-6  # non-uniform: the explicit loop
    slow = lag_commands(t2, x, 0.02)
    np.testing.assert_allclose(fast[:-1], slow[:-1], rtol=0, atol=1e-14)


def test_written_vehicle_runs_in_a_scenario(synthetic, tmp_path):
    """identify on the simulated flights, write the TOML, and fly a short scenario with its [vehicle]."""
    from quadfl.model.vehicle import parse_vehicle
    from quadfl.scenario.format import parse_scenario
    from quadfl.sim.run.simulate import simulate

    flights, base = synthetic
    vehicle = parse_vehicle({"preset": "hummingbird", "aero": {}})
    result = identify(flights, base, models=(("square", "none"), ("square", "rotorpy")))
    assert result.force.aero_model == "rotorpy"  # the held-out flights choose the true model
    none, rotorpy = result.scores
    assert rotorpy.rmse < 0.5 * none.rmse
    text = vehicle_toml(result, vehicle)
    data = tomllib.loads(text)
    sc = parse_scenario(
        {
            "name": "identified",
            "duration": 0.5,
            "dt": 0.005,
            "gains": "CG1",
            "engine": "analytic",
            "vehicle": data["vehicle"],
            "initial": {"position": [0, 0, 1]},
            "reference": {"x": "0", "y": "0", "z": "1", "yaw": "0"},
        }
    )
    log = simulate(sc)
    assert log.status.value == "completed"
    assert np.abs(log.arrays["position"][-1] - [0, 0, 1]).max() < 0.05


def test_written_vehicle_file_is_accepted_by_quadfl_run(synthetic, tmp_path, capsys):
    """The file identify writes, appended unchanged to a scenario's own keys, is a scenario that quadfl
    run flies (exit 0); its commented identification block reads back (the thrust map replay needs)."""
    from quadfl.cli import main
    from quadfl.flight.replay import read_identification
    from quadfl.model.vehicle import parse_vehicle

    flights, base = synthetic
    result = identify(flights[:2], base, models=(("square", "none"), ("square", "rotorpy")))
    text = vehicle_toml(result, parse_vehicle({"preset": "hummingbird", "aero": {}}))
    assert "[identification]" not in [ln.strip() for ln in text.splitlines()]  # only as a comment
    head = 'name = "identified"\nduration = 0.3\ndt = 0.005\ngains = "CG1"\nengine = "analytic"\n'
    head += '[reference]\nx = "0"\ny = "0"\nz = "1"\nyaw = "0"\n[initial]\nposition = [0, 0, 1]\n'
    (tmp_path / "run.toml").write_text(head + text)
    assert main(["run", str(tmp_path / "run.toml"), "--quiet"]) == 0, capsys.readouterr().err
    info = read_identification(text)
    assert info is not None and info["thrust_model"] == result.force.thrust_model
    assert info["thrust_map"] == [0.0, 0.0, result.force.coef["c"]]
    assert info["hover_command"] == pytest.approx(result.hover_command, rel=1e-15)


def test_flight_set(tmp_path):
    (tmp_path / "a.ulg").write_bytes(b"x")
    (tmp_path / "set.toml").write_text(
        '[[flight]]\nfile = "a.ulg"\nformat = "ulog"\nwind = ["-(8.5 + 2.4*sin(t))", "0", 0]\n'
    )
    (entry,) = load_flight_set(tmp_path / "set.toml")
    assert entry.file == tmp_path / "a.ulg"
    w = entry.wind.sample(np.array([0.0, np.pi / 2]))
    np.testing.assert_allclose(w, [[-8.5, 0, 0], [-10.9, 0, 0]])
    assert parse_wind([1, 2, 3], "w").constant == (1.0, 2.0, 3.0)
    for bad, word in (
        ('[[flight]]\nfile = "a.ulg"\nwnd = [0, 0, 0]\n', "flight[0].wnd"),
        ('[[flight]]\nfile = "b.ulg"\n', "flight[0].file"),
        ('[[flight]]\nfile = "a.ulg"\nwind = ["__import__(1)", "0", "0"]\n', "flight[0].wind[0]"),
        ('[[flight]]\nfile = "a.ulg"\nwind = [1, 2]\n', "flight[0].wind"),
        ('[[flight]]\nfile = "a.ulg"\nmotors = [1, 1, 2, 3]\n', "flight[0].motors"),
    ):
        (tmp_path / "bad.toml").write_text(bad)
        with pytest.raises(ScenarioError, match=word.replace("[", r"\[").replace("]", r"\]")):
            load_flight_set(tmp_path / "bad.toml")


@pytest.mark.skipif(not SHARED.is_dir(), reason="../shared/flightdata/neural-fly is absent (a newcomer's clone)")
def test_neural_fly_thrust_fit():
    """Two shared flights: the thrust map carries the weight at the recorded hover throttle's neighbourhood."""
    from quadfl.cli.identify import load_base_vehicle
    from quadfl.flight import read_flight
    from quadfl.flight.identify import base_vehicle, flight_data

    base = base_vehicle(load_base_vehicle("iris"), 2.645, "--mass")
    flights = []
    for name in ("baseline_nowind", "NF_nowind"):
        log = read_flight(SHARED / f"custom_figure8_{name}.csv.gz")
        flights.append(flight_data(log, name, base, parse_wind([0, 0, 0], "w")))
    fit = fit_force(flights, base, "quadratic", "none")
    x_h = hover_command("quadratic", fit.coef, base.mass, base.g)
    pwm = np.concatenate([(f.commands.mean(axis=1)) for f in flights])
    assert abs(x_h - np.median(pwm)) < 0.05  # the median command of a figure-8 is close to hover

"""quadfl replay on a flight quadfl simulates itself: replayed with the same vehicle, controller and wind,
closed and open loop reproduce it; the command writes its figures and tables; bad input is one line."""

from __future__ import annotations

import csv
import math

import numpy as np
import pytest

from quadfl.flight.flightset import parse_wind
from quadfl.flight.identify import base_vehicle, flight_data, identification_comments
from quadfl.flight.log import FlightLog
from quadfl.flight.replay import (
    ReplayVehicle,
    SampledReference,
    ThrustMap,
    load_replay_vehicle,
    replay_closed_loop,
    replay_open_loop,
)
from quadfl.model.rotor import HUMMINGBIRD_ROTOR

WIND = (2.0, -1.0, 0.0)  # m/s, world frame
DT = 0.005  # s: the simulated flight's step, the replay's too
DURATION = 3.0  # s
VEHICLE = {"preset": "hummingbird", "aero": {}, "rotor": {"tau_m": 0.02}}
OMEGA_MAX = HUMMINGBIRD_ROTOR.rotor_speed_max


@pytest.fixture(scope="module")
def flight():
    """A 3 s SE(3) flight of the hummingbird with RotorPy's aerodynamics in a constant wind (the analytic
    plant with rotor speeds), as a FlightLog: the state, the sampled reference, and motor commands
    x = omega_cmd / omega_max (so f = k_eta omega_max^2 x^2 is the commanded force exactly)."""
    from scipy.spatial.transform import Rotation

    from quadfl.control import resolve_controller
    from quadfl.model.kinematics import euler_jacobian
    from quadfl.scenario.format import parse_scenario
    from quadfl.sim.run.simulate import simulate

    sc = parse_scenario(
        {
            "name": "replayed",
            "duration": DURATION,
            "dt": DT,
            "gains": "CG1",
            "engine": "analytic",
            "vehicle": VEHICLE,
            "initial": {"position": [0.1, -0.1, 1.0]},
            "reference": {"x": "0.8*sin(1.2*t)", "y": "0.5*sin(0.9*t)", "z": "1 + 0.3*sin(1.5*t)", "yaw": "0"},
            "realism": {"wind": {"velocity": list(WIND)}},
        }
    )
    ctrl = resolve_controller("se3", sc.vehicle.params, sc.gains)
    a = simulate(sc, controller=ctrl).arrays
    att = a["attitude"]
    R = Rotation.from_euler("XYZ", att).as_matrix()  # R = Rx Ry Rz (quadfl's XYZ, intrinsic)
    q = Rotation.from_matrix(R).as_quat()[:, [3, 0, 1, 2]]
    q *= np.where(q[:, :1] < 0, -1.0, 1.0)
    omega_B = np.einsum("nij,nj->ni", np.stack([euler_jacobian(x) for x in att]), a["attitude_rate"])
    f = np.clip(a["rotor_forces"], *HUMMINGBIRD_ROTOR.thrust_limits)
    x = np.sqrt(f / HUMMINGBIRD_ROTOR.k_eta) / OMEGA_MAX
    log = FlightLog(
        t=a["t"],
        position=a["position"],
        velocity=a["velocity"],
        quaternion=q,
        body_rate=omega_B,
        attitude=att,
        attitude_rate=a["attitude_rate"],
        ref_position=a["ref_position"],
        ref_yaw=a["ref_yaw"],
        extras={"motor_commands": x},
        metadata={"flight": {"source": "synthetic"}},
    )
    rv = ReplayVehicle(sc.vehicle, ThrustMap("square", 0.0, 0.0, HUMMINGBIRD_ROTOR.k_eta * OMEGA_MAX**2))
    wind = parse_wind(list(WIND), "wind")
    data = flight_data(log, "synthetic", base_vehicle(sc.vehicle), wind, motors=(0, 1, 2, 3))
    return log, data, rv, wind


def test_spline_reference_follows_a_smooth_curve():
    """The least-squares quintic of samples of sin(w t) every 5 ms, knots 0.05 s apart: p and its four
    derivatives within the spline's error, ~(w h)^(6-k) / 720 w^k (w h = 0.06: 6e-11 of the value, and
    1e-4 relative at the fourth derivative; 1e-3 allowed, the boundary knots aside)."""
    t = np.arange(0.0, 3.0, 0.005)
    w = 1.2
    p = np.stack([np.sin(w * t), np.cos(w * t), 0 * t], axis=1)
    ref = SampledReference(t, p, 0.1 * t, knot_s=0.05)
    inside = t[(t > 0.3) & (t < 2.7)]
    s = ref.sample(inside)
    for k in range(5):
        exact = w**k * np.stack([np.sin(w * inside + k * np.pi / 2), np.cos(w * inside + k * np.pi / 2)], axis=1)
        assert np.abs(s.position[:, k, :2] - exact).max() <= 1e-3 * w**k, k
    assert np.allclose(s.yaw[:, 1], 0.1) and np.abs(s.yaw[:, 2]).max() < 1e-6
    assert ref.fit_max_m < 1e-9


def test_closed_loop_replay_reproduces_the_flight(flight):
    """Same vehicle, controller, wind, step and initial state: the replay differs from the flight only by
    the reference's spline. With knots 0.05 s apart the spline's acceleration errs by ~(w h)^4 / 720 w^2
    ~ 3e-9 m/s^2 (w = 1.5 rad/s, h = 0.05 s), its snap by ~1e-5 m/s^4 (3e-3 at the end knots); the SE(3)
    loop's position response to an acceleration error is ~1 / a0 ~ 0.7 s^2 (CG1's a0 = 1.42 s^-2). So
    1e-4 m bounds the position difference with margin, and the tracking RMS of both agree to 1e-4 m."""
    log, data, rv, wind = flight
    r = replay_closed_loop(log, data, rv, "se3", wind, DT, knot_s=0.05)
    assert r.status == "completed" and r.t[-1] == pytest.approx(DURATION)
    diff = np.abs(r.sim["position"] - r.real["position"]).max()
    assert diff < 1e-4, diff
    m = r.metrics()
    assert abs(m["tracking_rms_sim_m"] - m["tracking_rms_real_m"]) < 1e-4
    assert m["tracking_rms_real_m"] > 1e-2  # the flight does track with an error the comparison can see
    assert max(m["roll_rms_diff_deg"], m["pitch_rms_diff_deg"]) < 1e-2
    # thrust: the flight's is the thrust map of the lagged commands, the replay's k_eta w^2 of its rotors
    assert m["thrust_rms_diff_N"] < 1e-3 * m["thrust_mean_real_N"]
    # residual force: the flight's from the velocity's derivative (Savitzky-Golay, 0.1 s), the replay's the
    # plant's own air force; they agree to the derivative's smoothing (a few percent of the drag, 1 m/s^2
    # of the vehicle's ~0.5 N of drag at 2.2 m/s of wind) -- a sign or frame mistake would be 100 %.
    drag = np.abs(r.real["residual_force"]).mean()
    for a in "xyz":
        assert m[f"residual_{a}_rms_diff_N"] < 0.2 * max(drag, 1e-3), (a, m[f"residual_{a}_rms_diff_N"], drag)


def test_closed_loop_replay_sees_a_wrong_wind(flight):
    """The comparison has teeth: the same replay in calm air misses the flight by centimetres."""
    log, data, rv, _ = flight
    r = replay_closed_loop(log, data, rv, "se3", parse_wind([0, 0, 0], "w"), DT, knot_s=0.05)
    assert np.abs(r.sim["position"] - r.real["position"]).max() > 1e-2


def test_open_loop_replay_reproduces_the_flight(flight):
    """The recorded commands through the exact thrust map are the simulated forces (to rounding): the
    open-loop prediction, from the rotor speeds the simulation started with (the hover speeds), stays
    within 10 cm for the whole flight, and within 1e-6 m (rounding grows at the open loop's unstable
    rate, e^(lambda t) with lambda ~ a few 1/s over 3 s: far below 1e-6). 2 % more thrust leaves 10 cm."""
    from quadfl.model.rotor import commanded_rotor_speeds

    log, data, rv, wind = flight
    hover = commanded_rotor_speeds(rv.vehicle.rotor, rv.vehicle.params.hover_forces)
    o = replay_open_loop(log, data, rv, wind, DT, rotor_speeds=hover)
    assert o.status == "completed" and not o.left
    assert o.within_s == pytest.approx(DURATION)
    assert o.error.max() < 1e-6, o.error.max()
    wrong = ReplayVehicle(rv.vehicle, ThrustMap("square", 0.0, 0.0, 1.02 * rv.thrust.c))  # 2 % more thrust
    o2 = replay_open_loop(log, data, wrong, wind, DT, rotor_speeds=hover)
    assert o2.left and o2.within_s < DURATION


def _vehicle_file(tmp_path, rv, thrust=True):
    lines = []
    if thrust:
        lines += identification_comments({"thrust_model": "square", "thrust_map": [0.0, 0.0, rv.thrust.c]})
    lines += ["[vehicle]", 'preset = "hummingbird"', "[vehicle.aero]", "[vehicle.rotor]", "tau_m = 0.02"]
    path = tmp_path / ("vehicle.toml" if thrust else "plain.toml")
    path.write_text("\n".join(lines) + "\n")
    return path


def test_replay_command_writes_figures_and_tables(flight, tmp_path, capsys):
    """quadfl replay on a flight set (the saved flight with its wind): exit 0, one figure per signal, the
    per-flight and per-wind tables, sim beside real."""
    from quadfl.cli import main

    log, _, rv, _ = flight
    log.save(tmp_path / "f.npz")
    (tmp_path / "set.toml").write_text(f'[[flight]]\nfile = "f.npz"\nname = "syn"\nwind = {list(WIND)}\n')
    vehicle = _vehicle_file(tmp_path, rv)
    assert load_replay_vehicle(vehicle).thrust.c == rv.thrust.c
    out = tmp_path / "out"
    code = main(["replay", str(tmp_path / "set.toml"), "--vehicle", str(vehicle), "--out", str(out)])
    assert code == 0, capsys.readouterr().err
    for signal in ("tracking_error", "position", "attitude", "thrust", "residual_force"):
        assert (out / f"syn_se3_{signal}.png").stat().st_size > 1000
    with open(out / "by_wind.csv") as fh:
        (row,) = list(csv.DictReader(fh))
    assert float(row["wind_speed_m_s"]) == pytest.approx(math.hypot(*WIND), abs=0.05)
    assert row["controller"] == "se3"
    assert float(row["tracking_rms_sim_m"]) > 0 and float(row["tracking_rms_real_m"]) > 0
    assert "tracking_rms_sim_m" in (out / "summary.md").read_text()
    assert (
        main(["replay", str(tmp_path / "set.toml"), "--vehicle", str(vehicle), "--open-loop", "--out", str(out)]) == 0
    )
    assert (out / "syn_open_loop.png").is_file() and (out / "open_loop.csv").is_file()


def test_replay_command_refuses_bad_input_in_one_line(flight, tmp_path, capsys):
    from quadfl.cli import main

    log, _, rv, _ = flight
    log.save(tmp_path / "f.npz")
    plain = _vehicle_file(tmp_path, rv, thrust=False)
    (tmp_path / "norotor.toml").write_text('[vehicle]\npreset = "hummingbird"\n')
    cases = (
        (["--vehicle", str(plain), "--open-loop"], "no thrust map"),
        (["--vehicle", str(tmp_path / "norotor.toml")], "vehicle.rotor"),
        (["--vehicle", str(plain), "--controller", "nope"], "nope"),
        (["--vehicle", str(plain), "--gains", "CG9"], "--gains"),
    )
    for extra, word in cases:
        code = main(["replay", str(tmp_path / "f.npz"), *extra, "--out", str(tmp_path / "o")])
        err = capsys.readouterr().err.strip()
        assert code == 2 and err.startswith("quadfl: error:") and word in err and "\n" not in err, (extra, err)

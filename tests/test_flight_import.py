"""Flight import: the PX4 -> quadfl frame conversion on exact cases, the ULog and CSV readers on the
shipped synthetic flights (whose truth is known exactly) and on ../shared/flightdata where present,
the frame consistency report (a mis-signed log is refused), `quadfl import`, and bad input."""

from __future__ import annotations

import gzip
import importlib.util
import json
from pathlib import Path

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from quadfl.cli import main
from quadfl.flight import FlightLogError, consistency_report, load_flight, px4_to_quadfl, read_flight
from quadfl.log import load_log

DATA = Path(__file__).parent / "data" / "flights"
ULG = DATA / "synthetic.ulg"
CSV = DATA / "synthetic_neural_fly.csv.gz"
SHARED = Path(__file__).resolve().parents[2] / "shared" / "flightdata"

_spec = importlib.util.spec_from_file_location("make_flights", DATA / "make_flights.py")
assert _spec is not None and _spec.loader is not None
make_flights = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(make_flights)


def shared(pattern: str) -> list[Path]:
    files = sorted(SHARED.glob(pattern)) if SHARED.is_dir() else []
    if not files:
        pytest.skip(f"no shared flight logs {pattern} under {SHARED} (a clone without ../shared)")
    return files


# --- the one conversion, on exact cases -----------------------------------------------------------


def test_px4_vectors_exact():
    # NED: north, east, down -> quadfl: x north, y west, z up; FRD -> FLU the same way
    assert np.array_equal(px4_to_quadfl(np.array([1.0, 2.0, 3.0])), [1.0, -2.0, -3.0])
    # gravity as an accelerometer at rest reads it in FRD: (0, 0, -g) -> quadfl FLU (0, 0, +g)
    assert np.array_equal(px4_to_quadfl(np.array([0.0, 0.0, -9.81])), [0.0, 0.0, 9.81])


def test_px4_quaternions_exact():
    # identity: body FRD aligned with NED -> body FLU aligned with quadfl's world
    assert np.allclose(px4_to_quadfl(quaternion_wxyz=np.array([1.0, 0, 0, 0])), [1, 0, 0, 0], atol=1e-15)
    # PX4 yaw +90 deg (nose from north to east, about z down) -> quadfl yaw -90 deg (about z up: nose west is +90)
    c = np.sqrt(0.5)
    q = px4_to_quadfl(quaternion_wxyz=np.array([c, 0, 0, c]))
    assert np.allclose(q, [c, 0, 0, -c], atol=1e-15)
    # PX4 roll +30 deg (right wing down) -> quadfl roll +30 deg about x forward (y left goes up):
    # the body's y axis (left) in the world has a positive z component
    qr = Rotation.from_euler("x", 30, degrees=True).as_quat(scalar_first=True)
    rot = Rotation.from_quat(px4_to_quadfl(quaternion_wxyz=qr), scalar_first=True)
    left = rot.apply([0.0, 1.0, 0.0])
    assert left[2] == pytest.approx(np.sin(np.radians(30)), abs=1e-15)
    # a body vector converted then rotated equals the world vector converted (F R F^T (F v) = F R v)
    q_any = Rotation.from_euler("XYZ", [0.3, -0.2, 1.1]).as_quat(scalar_first=True)
    v_frd = np.array([0.4, -1.0, 2.0])
    lhs = Rotation.from_quat(px4_to_quadfl(quaternion_wxyz=q_any), scalar_first=True).apply(px4_to_quadfl(v_frd))
    rhs = px4_to_quadfl(Rotation.from_quat(q_any, scalar_first=True).apply(v_frd))
    assert np.allclose(lhs, rhs, atol=1e-14)


# --- the readers on the synthetic flights: the exact truth comes back --------------------------------


@pytest.mark.parametrize("path", [ULG, CSV], ids=["ulog", "csv"])
def test_synthetic_flight_matches_truth(path):
    log = read_flight(path)
    truth = make_flights.truth(log.t)
    # position noise 1 mm, velocity 5 mm/s (seeded, in make_flights); the ULog's position is also
    # interpolated linearly from 50 Hz: error <= a_max dt^2 / 8 = 1.6 * 0.02^2 / 8 = 0.08 mm
    assert np.max(np.abs(log.position - truth["position"])) < 5e-3
    assert np.max(np.abs(log.velocity - truth["velocity"])) < 2.5e-2
    # attitude: exact up to float32 (ULog) and slerp between 100 Hz samples (|omega| dt ~ 1e-2 rad;
    # the slerp error is ~|omega'| dt^2 / 8 < 1e-4 rad)
    err = Rotation.from_quat(log.quaternion, scalar_first=True).inv() * Rotation.from_quat(
        truth["quaternion"], scalar_first=True
    )
    assert np.max(err.magnitude()) < 1e-3
    # body rates: noise 2 mrad/s seeded; a sign or frame mistake would be ~0.1 rad/s
    assert np.max(np.abs(log.body_rate - truth["body_rate"])) < 1.5e-2
    assert np.all(log.quaternion[:, 0] >= 0)
    rep = consistency_report(log)
    assert rep.ok, rep.lines()
    judged = [c for c in rep.checks if c.passed]
    assert len(judged) >= 8, rep.lines()  # the synthetic flight excites every axis


def test_ulog_gravity_and_extras():
    log = read_flight(ULG)
    f = log["specific_force"]
    truth = make_flights.truth(log.t)
    # the accelerometer comes out FLU: +g along body z at near-hover (noise 0.05 m/s^2)
    assert np.mean(f[:, 2]) == pytest.approx(np.mean(truth["specific_force"][:, 2]), abs=0.02)
    assert np.mean(f[:, 2]) > 9.0
    assert log["motor_commands"].shape == (log.n, 4)  # CA_ROTOR_COUNT channels, the NaN ones dropped
    assert log.flight["time_base"] == "vehicle_angular_velocity"
    assert log.flight["parameters"]["MPC_THR_HOVER"] == pytest.approx(0.5)
    assert all(np.all(np.isfinite(a)) for a in log.extras.values())


def test_csv_world_rates_rotated_into_body():
    # the Neural-Fly map reads w as a world-frame rate: reading it as body rates would differ by
    # (R - I) omega, ~0.03 rad/s on this flight
    log = read_flight(CSV)
    truth = make_flights.truth(log.t)
    assert np.max(np.abs(log.body_rate - truth["body_rate"])) < 1.5e-2
    assert np.allclose(log["residual_force"], [-0.5, 0.0, 0.0])
    assert log.ref_position is not None


def test_save_roundtrip(tmp_path):
    log = read_flight(ULG)
    path = log.save(tmp_path / "f.npz")
    sim = load_log(path)  # the simulated log's schema: quadfl render and verify read it
    assert np.array_equal(sim.position, log.position)
    assert set(sim.metadata["flight"]["absent"]) >= {"thrust", "rotor_forces", "ref_position"}
    back = load_flight(path)
    assert set(back.extras) == set(log.extras)
    assert np.array_equal(back["specific_force"], log["specific_force"])
    assert back.metadata["flight"]["sha256"] == log.metadata["flight"]["sha256"]


# --- refusal of mis-signed logs ----------------------------------------------------------------------


@pytest.mark.parametrize(
    "kind,flip,check",
    [
        ("ulog", "vz", "velocity -> position z"),
        ("ulog", "accel", "specific force vs thrust axis"),
        ("ulog", "rates", "body rate -> attitude"),
        ("csv", "w", "body rate -> attitude"),
        ("csv", "vz", "velocity -> position z"),
    ],
)
def test_mis_signed_log_refused(tmp_path, capsys, kind, flip, check):
    path = tmp_path / ("bad.ulg" if kind == "ulog" else "bad.csv.gz")
    (make_flights.write_ulog if kind == "ulog" else make_flights.write_csv)(path, flip=flip)
    rep = consistency_report(read_flight(path))
    assert not rep.ok and any(c.name.startswith(check) for c in rep.failed), rep.lines()
    code = main(["import", str(path), "--out", str(tmp_path / "out.npz")])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and len(err) == 1 and err[0].startswith("quadfl: error:") and "frame check failed" in err[0]
    assert not (tmp_path / "out.npz").exists()


def test_wrong_world_in_map_refused(tmp_path):
    # a map declaring a z-up CSV NED: the vertical axis flips, which the thrust-vs-acceleration check sees
    m = tmp_path / "m.toml"
    text = (Path(__file__).parents[1] / "src/quadfl/flight/maps/neural-fly.toml").read_text()
    m.write_text(text.replace('world = "z-up"', 'world = "ned"').replace('body = "flu"', 'body = "frd"'))
    rep = consistency_report(read_flight(CSV, map=m))
    assert not rep.ok, rep.lines()


# --- the command ------------------------------------------------------------------------------------


def test_import_command(tmp_path, capsys):
    out = tmp_path / "flight.npz"
    assert main(["import", str(CSV), "--out", str(out)]) == 0
    text = capsys.readouterr().out
    assert "velocity -> position x" in text and "wrote" in text
    md = load_log(out).metadata["flight"]
    assert md["consistency"]["ok"] and md["format"] == "csv+gzip" and md["map"]["name"] == "neural-fly"


# --- bad input: one line naming the file and the field ------------------------------------------------


def _one_line(capsys, argv) -> str:
    assert main(argv) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("quadfl: error:"), err
    return err[0]


def test_truncated_ulog(tmp_path, capsys):
    data = ULG.read_bytes()
    for cut in (10, 200, len(data) // 2 + 3):
        p = tmp_path / f"cut{cut}.ulg"
        p.write_bytes(data[:cut])
        line = _one_line(capsys, ["import", str(p), "--out", str(tmp_path / "o.npz")])
        assert str(p) in line


def test_bad_csv_cells(tmp_path, capsys):
    rows = gzip.decompress(CSV.read_bytes()).decode().splitlines()
    bad = rows[:5] + [rows[5].replace('"[', "\"[__import__('os'), ", 1)] + rows[6:]
    p = tmp_path / "bad.csv"
    p.write_text("\n".join(bad))
    line = _one_line(capsys, ["import", str(p), "--out", str(tmp_path / "o.npz")])
    assert "row 6" in line and "'p'" in line and str(p) in line
    # a missing column names the column and the signal
    p2 = tmp_path / "nocol.csv"
    p2.write_text("\n".join([rows[0].replace(",w,", ",omega,")] + rows[1:]))
    line = _one_line(capsys, ["import", str(p2), "--out", str(tmp_path / "o.npz")])
    assert "'w'" in line and "body_rate" in line


def test_bad_map(tmp_path, capsys):
    m = tmp_path / "m.toml"
    m.write_text('[columns]\nt = "t"\nposition = "p"\nvelocity = "v"\nquaternion = "q"\nbody_rat = "w"\n')
    line = _one_line(capsys, ["import", str(CSV), "--map", str(m), "--out", str(tmp_path / "o.npz")])
    assert "body_rat" in line and "body_rate" in line
    # a value expression is the safe expression language in x: a call of anything else is refused
    m.write_text(
        '[columns]\nt = {column = "t", value = "__import__(x)"}\nposition = "p"\nvelocity = "v"\n'
        'quaternion = "q"\nbody_rate = "w"\n'
    )
    line = _one_line(capsys, ["import", str(CSV), "--map", str(m), "--out", str(tmp_path / "o.npz")])
    assert "columns.t.value" in line


def test_map_value_expression(tmp_path):
    # time in milliseconds, scaled back by the map's expression
    rows = gzip.decompress(CSV.read_bytes()).decode().splitlines()
    p = tmp_path / "ms.csv"
    out = [rows[0]]
    for r in rows[1:]:
        cells = r.split(",", 2)
        cells[1] = repr(float(cells[1]) * 1000.0)
        out.append(",".join(cells))
    p.write_text("\n".join(out))
    m = tmp_path / "m.toml"
    text = (Path(__file__).parents[1] / "src/quadfl/flight/maps/neural-fly.toml").read_text()
    m.write_text(text.replace('t = "t"', 't = {column = "t", value = "x / 1000"}'))
    a, b = read_flight(p, map=m), read_flight(CSV)
    assert np.allclose(a.t, b.t, atol=1e-12) and np.array_equal(a.position, b.position)


def test_file_too_large_refused_before_parsing(tmp_path, monkeypatch):
    import quadfl.flight.readers as readers

    monkeypatch.setattr(readers, "_available_bytes", lambda: 1000)
    with pytest.raises(FlightLogError, match="memory available"):
        read_flight(ULG)


# --- the shared flights ------------------------------------------------------------------------------


def test_shared_neural_fly_frames():
    for path in shared("neural-fly/*.csv.gz")[:2]:  # two of six: the suite stays short
        log = read_flight(path)
        rep = consistency_report(log)
        assert rep.ok, rep.lines()
        assert log.n > 2000 and np.mean(log.position[:, 2]) > 1.0  # z up: about 2.2 m above the floor
        by_name = {c.name: c for c in rep.checks}
        for ax in "xz":  # the figure-8 plane: strongly excited, small residuals
            assert by_name[f"velocity -> position {ax}"].passed


def test_shared_px4_gravity():
    for path in shared("px4/*.ulg"):
        log = read_flight(path)
        rep = consistency_report(log)
        assert rep.ok, rep.lines()
        # the accelerometer, converted to FLU, reads +g along body z (hover, |omega| <= 0.3 rad/s)
        assert np.mean(log["specific_force"][:, 2]) == pytest.approx(9.81, abs=0.3)
        assert json.dumps(log.metadata)  # the provenance is JSON

"""Requirements judged on recorded flights (quadfl verify's ``flights``): the robustness of a flight's
row against the same quantity computed here with numpy from the flight's own arrays, the one-line
refusal of a signal a log cannot give, the side-by-side campaign (a simulation and a flight) in the
verdict files and JUnit, absent flights and their fallback, an irregular time base, and the shared
Neural-Fly logs where ../shared exists.

Tolerances: a flight's robustness is min/max of the signal over the samples, computed by the monitor
from the same float arrays in a different order of operations (a norm of a difference, an arccos of a
quaternion's R33 here, the Euler angles there), so it agrees to a few ulp of values of order 1:
1e-12 is generous and would still catch a wrong sample, window edge or frame.
"""

from __future__ import annotations

import hashlib
import json
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np
import pytest

from conftest import ROOT
from quadfl.cli import main
from quadfl.flight import FlightLog, read_flight
from quadfl.verify.campaign import load_campaign, parse_campaign
from quadfl.verify.recorded import UNIFORM_TOLERANCE, judge_flights, read_campaign_flights
from quadfl.verify.search import run_campaign
from quadfl.verify.signals import SIGNAL_ARRAYS, SIGNALS, flight_arrays, missing_array

DATA = ROOT / "tests" / "data" / "flights"
CSV = DATA / "synthetic_neural_fly.csv.gz"
ULOG = DATA / "synthetic.ulg"
SHARED = ROOT.parent / "shared" / "flightdata"
HOVER = ROOT / "src" / "quadfl" / "verify" / "campaigns" / "scenarios" / "hover.toml"
TOL = 1e-12


def _campaign(requirements: dict[str, str], **keys):
    data = {"requirement": [{"name": k, "formula": v} for k, v in requirements.items()], **keys}
    return parse_campaign(data, DATA, "test campaign")


def _by(findings, requirement: str, scenario: str | None = None):
    (f,) = [x for x in findings if x.requirement == requirement and (scenario is None or x.scenario == scenario)]
    return f


def _one_line_error(capsys, *words: str) -> str:
    err = capsys.readouterr().err
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("quadfl: error: ") and "Traceback" not in err, err
    assert all(w in lines[0] for w in words), lines[0]
    return lines[0]


def _tilt(q: np.ndarray) -> np.ndarray:
    """Angle between body z and world z from the quaternion (w, x, y, z): R33 = 1 - 2 (x^2 + y^2)."""
    return np.arccos(np.clip(1.0 - 2.0 * (q[:, 1] ** 2 + q[:, 2] ** 2), -1.0, 1.0))


def test_every_signal_says_what_it_reads():
    assert set(SIGNAL_ARRAYS) == set(SIGNALS)
    log = read_flight(CSV)
    have = flight_arrays(log)
    assert missing_array("e_p", have) is None and missing_array("tilt", have) is None
    assert missing_array("u", have) == "thrust" and missing_array("f1", have) == "rotor_forces"
    assert missing_array("sat_time", have) == "saturated" and missing_array("e_yaw", have) == "ref_yaw"
    assert missing_array("e_p", flight_arrays(read_flight(ULOG))) == "ref_position"  # no trajectory_setpoint


def test_csv_flight_robustness_equals_numpy():
    reqs = {
        "track": "always (e_p <= 1 cm)",  # passes: the synthetic position noise is 1 mm
        "tight": "always (e_p <= 2 mm)",  # fails
        "window": "always[1, 3] (abs(e_z) <= 5 mm)",
        "tilt": "always (tilt <= 10 deg)",
        "fast": "eventually (speed >= 1.1)",
    }
    campaign = _campaign(reqs, flights=["synthetic_neural_fly.csv.gz"])
    (flight,) = read_campaign_flights(campaign)
    assert flight.label == "synthetic_neural_fly" and flight.dt == pytest.approx(0.02, abs=1e-15)
    assert flight.info["sha256"] == hashlib.sha256(CSV.read_bytes()).hexdigest()
    findings = judge_flights(campaign, [flight])
    log = read_flight(CSV)
    t = log.t
    e = np.linalg.norm(log.position - log.ref_position, axis=1)
    ez = np.abs(log.position[:, 2] - log.ref_position[:, 2])
    window = (t >= 1 - 1e-9) & (t <= 3 + 1e-9)
    assert window.sum() == 101  # samples 50 .. 150 at 50 Hz
    want = {
        "track": 0.01 - e.max(),
        "tight": 0.002 - e.max(),
        "window": 0.005 - ez[window].max(),
        "tilt": np.deg2rad(10) - _tilt(log.quaternion).max(),
        "fast": np.linalg.norm(log.velocity, axis=1).max() - 1.1,
    }
    for name, value in want.items():
        f = _by(findings, name)
        assert f.method == "recorded" and f.controller == "recorded" and f.simulations == 0
        assert abs(f.robustness - value) <= TOL, (name, f.robustness, value)
        assert f.passed == (value >= 0)
    assert _by(findings, "track").passed and not _by(findings, "tight").passed
    tight = _by(findings, "tight")
    assert tight.witness.index == int(np.argmax(e)) and tight.witness.time == pytest.approx(t[np.argmax(e)])


def test_ulog_flight_and_saved_flight(tmp_path):
    log = read_flight(ULOG)  # microsecond stamps: within 1e-3 steps of the grid, judged as recorded
    saved = log.save(tmp_path / "flight.npz")
    reqs = {"rates": "always (omega <= 1 rad/s)", "low": "always[0.5, 3.5] (z <= 1.3)"}
    campaign = _campaign(reqs, flights=[str(ULOG), str(saved)])
    flights = read_campaign_flights(campaign)
    assert [f.label for f in flights] == ["synthetic", "flight"]
    findings = judge_flights(campaign, flights)
    n = log.n
    dt = (log.t[-1] - log.t[0]) / (n - 1)
    grid = dt * np.arange(n)
    assert np.max(np.abs(log.t - grid)) <= UNIFORM_TOLERANCE * dt
    window = (grid >= 0.5 - 1e-9) & (grid <= 3.5 + 1e-9)
    for label in ("synthetic", "flight"):
        assert (
            abs(_by(findings, "rates", label).robustness - (1.0 - np.linalg.norm(log.body_rate, axis=1).max())) <= TOL
        )
        assert abs(_by(findings, "low", label).robustness - (1.3 - log.position[window, 2].max())) <= TOL
    info = flights[1].info
    assert info["sha256"] == hashlib.sha256(saved.read_bytes()).hexdigest()
    assert info["recorded_from"]["sha256"] == hashlib.sha256(ULOG.read_bytes()).hexdigest()


def test_irregular_time_base_is_resampled(tmp_path):
    log = read_flight(CSV)
    keep = np.ones(log.n, dtype=bool)
    keep[[7, 8, 40, 41, 42, 120]] = False  # dropped samples: steps of 0.06 and 0.08 s among 0.02 s
    cut = FlightLog(
        t=log.t[keep],
        position=log.position[keep],
        velocity=log.velocity[keep],
        quaternion=log.quaternion[keep],
        body_rate=log.body_rate[keep],
        attitude=log.attitude[keep],
        attitude_rate=log.attitude_rate[keep],
        ref_position=log.ref_position[keep],
        metadata={"flight": {"source": str(CSV)}},
    )
    path = cut.save(tmp_path / "gappy.npz")
    campaign = _campaign({"high": "always[0.5, end] (z >= 0.5)"}, flights=[str(path)])
    (flight,) = read_campaign_flights(campaign)
    assert flight.dt == pytest.approx(0.02, abs=1e-12) and "resampled" in flight.info["time_base"]
    grid = np.arange(len(flight.arrays["t"])) * flight.dt
    z = np.interp(grid, cut.t, cut.position[:, 2])
    (f,) = judge_flights(campaign, [flight])
    assert abs(f.robustness - (z[grid >= 0.5 - 1e-9].min() - 0.5)) <= TOL


def test_missing_signal_is_one_line(tmp_path, capsys):
    for flight, formula, words in (
        (CSV, "always (u >= 5)", ("'thrust'", "'u'", "collective thrust in newtons", "synthetic_neural_fly")),
        (CSV, "always (f_max <= 50)", ("'f_max'", "rotor forces")),
        (CSV, "always (sat_time <= 0.2 s)", ("'sat_time'", "saturation")),
        (ULOG, "always (e_p <= 1 m)", ("'e_p'", "position reference", "synthetic.ulg")),
    ):
        path = tmp_path / "c.toml"
        path.write_text(f'flights = ["{flight.as_posix()}"]\n[[requirement]]\nname = "thrust"\nformula = "{formula}"\n')
        assert main(["verify", str(path), "--out", str(tmp_path / "out")]) == 2
        _one_line_error(capsys, "requirement 'thrust'", *words)
    assert not (tmp_path / "out").exists()  # refused before anything was written


def test_flight_windows_and_names_refused(tmp_path, capsys):
    from quadfl.verify.verdict import dumps_toml

    csv = CSV.as_posix()
    ok = [{"name": "a", "formula": "always (z >= 0)"}]
    cases = [
        ({"flights": [], "requirement": ok}, "flights: expected a list"),
        ({"flights": [3], "requirement": ok}, "flights[0]: expected"),
        ({"flights": [{"file": csv, "mapp": "x"}], "requirement": ok}, "flights[0].mapp: unknown key"),
        ({"flights": [(DATA / "nope.csv.gz").as_posix()], "requirement": ok}, "no such flight log", "nope.csv.gz"),
        ({"flights": [csv, {"file": csv}], "requirement": ok}, "two flights are called 'synthetic_neural_fly'"),
        (
            {"flights": [csv], "requirement": [{"name": "late", "formula": "always[10, end] (z >= 0)"}]},
            "past the end 3.98 s of flight 'synthetic_neural_fly'",
        ),
        (
            {"flights": [csv], "requirement": [{"name": "thin", "formula": "always[1 ms, 2 ms] (z >= 0)"}]},
            "holds no sample at dt = 0.02 s",
            "flight 'synthetic_neural_fly'",
        ),
        ({"requirement": ok}, "scenarios: missing key", "flights"),
        ({"fallback-flights": [csv], "scenarios": ["sim1"], "requirement": ok}, "fallback-flights: given without"),
    ]
    for data, *words in cases:
        path = tmp_path / "c.toml"
        path.write_text(dumps_toml(data))
        assert main(["verify", str(path), "--out", str(tmp_path / "out")]) == 2, words
        _one_line_error(capsys, *words)


def test_absent_flights_fall_back(tmp_path, capsys):
    reqs = [{"name": "track", "formula": "always (e_p <= 1 cm)"}]
    data = {"flights": ["absent/one.csv.gz", "absent/two.ulg"], "requirement": reqs}
    with pytest.raises(Exception, match=r"flights: no such flight log .*one\.csv\.gz.*1 more absent"):
        parse_campaign(data, DATA, "t")
    campaign = parse_campaign({**data, "fallback-flights": [CSV.name]}, DATA, "t")
    assert [label for label, _ in campaign.flights] == ["synthetic_neural_fly"]
    assert "judged fallback-flights instead" in campaign.flights_note
    with pytest.raises(Exception, match="fallback-flights: no such flight log"):
        parse_campaign({**data, "fallback-flights": ["absent/three.npz"]}, DATA, "t")
    # --flights replaces the campaign's own (absent) flights
    path = tmp_path / "c.toml"
    path.write_text('flights = ["absent.csv.gz"]\n[[requirement]]\nname = "track"\nformula = "always (e_p <= 1 cm)"\n')
    assert main(["verify", str(path), "--flights", str(CSV), "--out", str(tmp_path / "o"), "--quiet"]) == 0
    assert "PASS  track | synthetic_neural_fly | recorded" in capsys.readouterr().out
    assert main(["verify", str(path), "--flights", str(tmp_path / "x.ulg"), "--out", str(tmp_path / "o")]) == 2
    _one_line_error(capsys, "--flights: no such file")


def test_side_by_side_campaign_verdict_and_junit(tmp_path, capsys):
    path = tmp_path / "side.toml"
    path.write_text(
        f"""name = "side"
controllers = ["paper"]
scenarios = ["{HOVER.as_posix()}"]
duration = 3.0
flights = ["{CSV.as_posix()}"]

[[requirement]]
name = "track"
formula = "always[1, end] (e_p <= 1 cm)"

[[requirement]]
name = "tight"
formula = "always (e_p <= 2 mm)"
"""
    )
    out = tmp_path / "out"
    junit = tmp_path / "junit.xml"
    rc = main(["verify", str(path), "--out", str(out), "--junit", str(junit), "--quiet"])
    text = capsys.readouterr().out
    assert rc == 1  # the flight's 'tight' fails: its position noise reaches 3.6 mm
    assert "FAIL  tight | synthetic_neural_fly | recorded:" in text and "(1 flight)" in text
    data = json.loads((out / "verdict.json").read_text())
    kinds = {(f["scenario"], f["method"]) for f in data["findings"]}
    assert kinds == {("hover", "nominal"), ("synthetic_neural_fly", "recorded")}
    assert data["counts"]["flights"] == 1 and data["counts"]["simulations"] == 1
    log = read_flight(CSV)
    e = np.linalg.norm(log.position - log.ref_position, axis=1)
    rows = {(f["requirement"], f["scenario"]): f for f in data["findings"]}
    tight = rows[("tight", "synthetic_neural_fly")]
    assert tight["verdict"] == "FAIL" and abs(tight["robustness"] - (0.002 - e.max())) <= TOL
    assert tight["counterexample"] is None and tight["flight"]["source"] == str(CSV)
    assert tight["flight"]["sha256"] == hashlib.sha256(CSV.read_bytes()).hexdigest()
    assert tight["simulations_text"] == "1 flight"
    assert rows[("tight", "hover")]["verdict"] == "PASS"  # the simulated hover sits on its reference
    assert not list(out.glob("counterexample-*"))  # nothing to rerun for a recorded flight
    md = (out / "verdict.md").read_text()
    assert "Side by side" in md and f"flight: {CSV}" in md
    assert "| tight | PASS" in md and "FAIL -1.625 mm" in md
    html = (out / "verdict.html").read_text()
    assert "Side by side" in html and "<svg" in html
    cases = ET.parse(junit).getroot().findall("./testsuite/testcase")
    assert len(cases) == 4
    flight_cases = [c for c in cases if c.get("classname") == "quadfl.side.synthetic_neural_fly.recorded"]
    assert sorted(c.get("name") for c in flight_cases) == ["tight", "track"]
    failure = [c for c in flight_cases if c.get("name") == "tight"][0].find("failure")
    assert (
        failure is not None
        and "recorded flight" in failure.get("message", "")
        and str(CSV) in failure.get("message", "")
    )
    assert json.loads(failure.text or "{}")["sha256"] == tight["flight"]["sha256"]


def test_builtin_figure8_real_parses():
    campaign = load_campaign("figure8-real")
    ((label, scenario),) = campaign.scenarios
    assert label == "figure8-neural-fly" and set(campaign.controllers) == {"paper", "se3"}
    t = np.linspace(0.0, 7.0, 8)
    p = np.array([np.asarray(scenario.reference.sample(x).position)[0] for x in t])  # p, p', p'', ...
    want = np.stack([0.25 + 1.25 * np.sin(t), 0 * t, 2.15 + 0.75 * np.sin(2 * t)], -1)  # about (0.25, 0, 2.15) m
    assert np.allclose(p, want, atol=1e-12)
    assert np.allclose(scenario.initial.velocity, [1.25, 0.0, 1.5])  # starts on the reference, at its speed
    files = [entry.file for _, entry in campaign.flights]
    if (SHARED / "neural-fly").is_dir():
        assert len(files) == 6 and all(f.parent == (SHARED / "neural-fly").resolve() for f in files)
        assert campaign.flights_note == ""
    else:
        assert files == [CSV.resolve()] and "fallback" in campaign.flights_note


def test_shared_neural_fly_flights():
    logs = sorted((SHARED / "neural-fly").glob("custom_figure8_*.csv.gz"))
    if not logs:
        pytest.skip(f"no shared Neural-Fly logs under {SHARED} (a clone without ../shared)")
    picked = [p for p in logs if p.name.endswith(("baseline_nowind.csv.gz", "baseline_70p20sint.csv.gz"))]
    campaign = load_campaign("figure8-real", flights=[str(p) for p in picked])
    findings = judge_flights(campaign)
    for path in picked:
        log = read_flight(path)
        e = np.linalg.norm(log.position - log.ref_position, axis=1)
        label = path.name[: -len(".csv.gz")]
        assert abs(_by(findings, "track", label).robustness - (0.30 - e.max())) <= TOL
        late = log.t >= 3 - 1e-9
        assert abs(_by(findings, "track-settled", label).robustness - (0.15 - e[late].max())) <= TOL
    # the wind costs tracking: 70p20sint (8.5 +- 2.4 m/s) misses by far more than the still-air flight
    assert _by(findings, "track", "custom_figure8_baseline_70p20sint").robustness < -0.4
    assert _by(findings, "track", "custom_figure8_baseline_nowind").passed


def test_run_campaign_orders_simulations_then_flights():
    campaign = parse_campaign(
        {
            "scenarios": [str(HOVER)],
            "duration": 1.0,
            "flights": [CSV.name],
            "requirement": [{"name": "low", "formula": "always (z <= 3)"}],
        },
        DATA,
        "t",
    )
    result = run_campaign(campaign, threads=1)
    assert [f.method for f in result.findings] == ["nominal", "recorded"]
    assert all(f.passed for f in result.findings)
    assert Path(result.findings[1].flight["source"]) == CSV

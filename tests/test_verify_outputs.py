"""The verdict of ``quadfl verify``: verdict.json / .md / .html, JUnit XML, counterexamples that
``quadfl run`` reproduces bit for bit, exit codes and one-line input errors.

The campaign result is built here from a small real batch (:func:`quadfl.sim.run.batch.simulate_batch`)
and the monitor, as :mod:`quadfl.verify.search` builds it, so these tests do not depend on the
search itself; one test runs the whole command end to end.
"""

from __future__ import annotations

import contextlib
import io
import json
import re
import xml.etree.ElementTree as ET
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from quadfl.cli import main
from quadfl.sim.run.batch import simulate_batch
from quadfl.verify.campaign import load_campaign
from quadfl.verify.monitor import explain, robustness
from quadfl.verify.signals import compute_signals
from quadfl.verify.stl import signals_of
from quadfl.verify.verdict import dumps_toml, predicate_unit, write_junit, write_verdict

# A hover 0.1 m below its reference with a 3 deg roll, in a drag field (wind acts through drag), 3 s at
# 10 ms: short enough for a batch of three.
HOVER = """name = "hover-test"
duration = 3.0
dt = 0.01
gains = "CG1"
engine = "mujoco"

[initial]
position = [0.0, 0.0, 0.9]
attitude_deg = [3.0, 0.0, 0.0]

[reference]
x = "0"
y = "0"
z = "1"
yaw = "0"

[realism.wind]
drag = 0.1
"""

CAMPAIGN = """name = "outputs-test"
scenarios = ["hover.toml"]

[envelope]
"realism.wind.velocity.x" = { uniform = [-3.0, 3.0] }
"initial.position.x" = { uniform = [-0.1, 0.1] }

[[requirement]]
name = "p-hold"
formula = "always[2, end](e_p <= 1 cm)"

[[requirement]]
name = "tilt"
formula = "always(tilt <= 35 deg)"

[search]
method = "random"
budget = 3
seed = 0
"""

try:  # the real result classes when helper "campaign"'s search module is there
    from quadfl.verify.search import CampaignResult, Finding
except ImportError:  # pragma: no cover - the same fields (the agreed interface)

    @dataclass
    class Finding:  # type: ignore[no-redef]
        requirement: str
        scenario: str
        controller: str
        passed: bool
        robustness: float
        witness: Any
        worst_parameters: dict
        simulations: int
        history: np.ndarray
        first_violation: int | None
        probability: tuple | None
        method: str
        seed: int
        worst_log: Any

    @dataclass
    class CampaignResult:  # type: ignore[no-redef]
        campaign: Any
        findings: list
        wall_time: float
        interrupted: bool


WINDS = (1.0, -2.0, 3.0)  # m/s: the paper's law (no integral action) keeps a steady offset against drag


@pytest.fixture(scope="module")
def made(tmp_path_factory):
    """A campaign, its result from a real batch of three, and the written verdict folder."""
    root = tmp_path_factory.mktemp("verify")
    (root / "hover.toml").write_text(HOVER)
    (root / "campaign.toml").write_text(CAMPAIGN)
    campaign = load_campaign(root / "campaign.toml")
    label, sc = campaign.scenarios[0]
    overrides = {
        "realism.wind.velocity.x": np.array(WINDS),
        "initial.position.x": np.array([0.0, 0.05, -0.1]),
    }
    res = simulate_batch(sc, 3, overrides, record="full")
    assert list(res.status) == ["completed"] * 3
    findings = []
    for req in campaign.requirements:
        sig = compute_signals(res.arrays, sc.dt, signals_of(req.tree))
        rho = robustness(req.tree, sig, sc.dt, res.rows)
        i = int(np.argmin(rho))
        violations = np.flatnonzero(rho <= 0)
        findings.append(
            Finding(
                requirement=req.name,
                scenario=label,
                controller="paper",
                passed=bool(rho[i] > 0),
                robustness=float(rho[i]),
                witness=explain(req.tree, sig, sc.dt, i, res.rows),
                worst_parameters={k: float(v[i]) for k, v in overrides.items()},
                simulations=3,
                history=np.minimum.accumulate(rho),
                first_violation=int(violations[0]) + 1 if len(violations) else None,
                probability=None,
                method="random",
                seed=0,
                worst_log=res.log(i),
            )
        )
    result = CampaignResult(campaign=campaign, findings=findings, wall_time=1.5, interrupted=False)
    out = root / "verdict"
    paths = write_verdict(result, out)
    junit = write_junit(result, out / "junit.xml")
    return {"root": root, "result": result, "out": out, "paths": paths, "junit": junit, "rho": findings}


def test_junit_parses_with_one_testcase_per_finding(made):
    tree = ET.parse(made["junit"])
    cases = tree.getroot().findall(".//testcase")
    assert [c.get("name") for c in cases] == ["p-hold", "tilt"]
    # p-hold fails (3 m/s against 0.1 N s^2/m^2 of drag is 0.9 N, and the law has no integral action:
    # a steady offset of centimetres at least, beyond 1 cm); tilt passes (3 deg initial roll, hover:
    # nowhere near 35 deg).
    failures = [c.get("name") for c in cases if c.find("failure") is not None]
    assert failures == ["p-hold"]
    suite = tree.getroot().find("testsuite")
    assert suite is not None and suite.get("tests") == "2" and suite.get("failures") == "1"
    message = cases[0].find("failure").get("message")  # type: ignore[union-attr]
    # in the formula's unit (cm), on the predicate as the formula wrote it
    assert "p-hold" in message and " cm " in message and "e_p <= 1 cm" in message


def test_verdict_json_fields(made):
    data = json.loads((made["out"] / "verdict.json").read_text())
    assert data["campaign"] == "outputs-test" and data["interrupted"] is False and data["passed"] is False
    assert isinstance(data["quadfl_version"], str) and data["wall_time_s"] == 1.5
    z, tilt = data["findings"]
    f = made["result"].findings[0]
    assert z["verdict"] == "FAIL" and tilt["verdict"] == "PASS"
    assert z["robustness"] == f.robustness  # JSON floats are repr: exact
    assert z["robustness"] < 0 < tilt["robustness"]
    assert z["unit"] == "m" and tilt["unit"] == "rad"  # from the deciding predicate's signals e_p, tilt
    # shown in the units the formulas wrote (1 cm, 35 deg), the exact SI value kept beside
    assert z["display"]["unit"] == "cm" and tilt["display"]["unit"] == "deg"
    assert z["display"]["value"] == pytest.approx(f.robustness / 0.01, rel=1e-15)
    assert tilt["display"]["value"] == pytest.approx(np.degrees(tilt["robustness"]), rel=1e-14)
    assert z["robustness_text"] == f"{f.robustness / 0.01:+#.4g} cm"
    assert z["witness"]["predicate_as_written"] == "e_p <= 1 cm"
    assert z["witness"]["signals"] == ["e_p"] and z["witness"]["violated"] is True
    assert 2.0 <= z["witness"]["time"] <= 3.0  # inside the requirement's window [2, end]
    assert z["simulations"] == 3 and z["method"] == "random" and z["seed"] == 0
    assert set(z["worst_parameters"]) == {"realism.wind.velocity.x", "initial.position.x"}
    assert z["counterexample"] == "counterexample-p-hold-hover-paper.toml" and tilt["counterexample"] is None
    assert "counterexample_note" not in z  # the file parsed back to exactly the batch's simulation
    md = (made["out"] / "verdict.md").read_text()
    assert md.count("| p-hold |") == 1 and "**FAIL**" in md and "**PASS**" in md
    assert "| 3 simulations judged; first violated at #" in md and "e_p <= 1 cm" in md
    assert "0.01" not in md.split("Requirements:")[0]  # no SI rewriting of the user's constants in the table


def test_counterexample_reproduces_bit_for_bit(made, tmp_path):
    """``quadfl run`` on the written file prints the batch's robustness exactly (repr)."""
    f = made["result"].findings[0]
    cex = made["out"] / "counterexample-p-hold-hover-paper.toml"
    buf = io.StringIO()
    with contextlib.redirect_stdout(buf):
        code = main(["run", str(cex), "--quiet"])
    assert code == 0, buf.getvalue()
    found = re.search(r"requirement p-hold: FAIL robustness (\S+) m", buf.getvalue())
    assert found, buf.getvalue()
    assert float(found.group(1)) == f.robustness  # bit for bit, not approximately
    tilt = re.search(r"requirement tilt: PASS robustness (\S+) rad", buf.getvalue())
    assert tilt and float(tilt.group(1)) == made["result"].findings[1].robustness
    # and not by luck at one sample: the whole trajectory is the batch's simulation, bit for bit
    from quadfl.scenario.format import load_scenario
    from quadfl.sim.run.simulate import simulate

    log = simulate(load_scenario(cex))
    for key in ("position", "attitude", "rotor_forces"):
        assert np.array_equal(log.arrays[key], f.worst_log.arrays[key]), key


def test_plant_counterexample_is_checked(tmp_path):
    """A plant.* worst case goes into [plant]; the file is rerun and verdict.json would say if it did not
    give the batch's robustness exactly (it does: a [plant] table that starts from [vehicle] runs on
    that vehicle's model with the parameters written in, the batch's own route)."""
    (tmp_path / "hover.toml").write_text(HOVER)
    text = CAMPAIGN.replace(
        '"realism.wind.velocity.x" = { uniform = [-3.0, 3.0] }', '"plant.mass" = { uniform = [1.6, 2.6] }'
    )
    (tmp_path / "c.toml").write_text(text)
    assert main(["verify", str(tmp_path / "c.toml"), "--out", str(tmp_path / "v"), "--quiet"]) == 1
    z = json.loads((tmp_path / "v" / "verdict.json").read_text())["findings"][0]
    assert z["verdict"] == "FAIL" and "plant.mass" in z["worst_parameters"]
    import tomllib

    cex = tomllib.loads((tmp_path / "v" / z["counterexample"]).read_text())
    assert cex["plant"]["mass"] == z["worst_parameters"]["plant.mass"]  # repr-exact
    buf = io.StringIO()
    with contextlib.redirect_stdout(buf):
        main(["run", str(tmp_path / "v" / z["counterexample"]), "--quiet"])
    got = float(re.search(r"requirement p-hold: FAIL robustness (\S+) m", buf.getvalue()).group(1))  # type: ignore[union-attr]
    # the [plant] table is simulated on the [vehicle]'s model with the parameters written in, as the
    # batch does (Vehicle.model_base): bit for bit, and the verdict's rerun found no difference
    assert got == z["robustness"] and not z.get("counterexample_note")


def test_html_embeds_its_figures(made):
    html = (made["out"] / "verdict.html").read_text()
    # per requirement, its failing finding (p-hold) or its tightest pass (tilt): the deciding signal
    # against its threshold, and the convergence of the search; inline SVG, each a well-formed document
    svgs = re.findall(r"<svg .*?</svg>", html, flags=re.S)
    assert len(svgs) == 4
    for svg in svgs:
        ET.fromstring(svg)
    assert "[cm]" in svgs[0] and "[deg]" in svgs[2]  # drawn in the formulas' units
    # the counterexample is a link to its file, which lies beside verdict.html
    links = re.findall(r"<a href='([^']+)'>", html)
    assert links == ["counterexample-p-hold-hover-paper.toml"]
    assert (made["out"] / links[0]).is_file()


def test_predicate_units():
    from quadfl.verify.stl import parse_formula

    assert predicate_unit(parse_formula("abs(e_z) - 0.5 * e_x <= 5 cm")) == "m"
    assert predicate_unit(parse_formula("omega <= 3 rad/s")) == "rad/s"
    assert predicate_unit(parse_formula("e_z * e_x <= 1")) is None  # m^2: no unit claimed
    assert predicate_unit(parse_formula("e_z <= tilt")) is None  # m against rad


def test_toml_writer_round_trips_floats_exactly():
    import tomllib

    values = [0.1, 1 / 3, -2.5e-300, 1e308, 5e-324, 0.0, -0.0, 123456789.123456789]
    data = {"a": values, "s": 'q"uo\\te\n', "t": {"k": [[1.0, 2.0]], "b": True, "n": 3}, "r": [{"name": "x"}]}
    back = tomllib.loads(dumps_toml(data, "header"))
    assert back == data
    assert [np.float64(x).tobytes() for x in back["a"]] == [np.float64(x).tobytes() for x in values]


def _write_campaign(tmp_path: Path, formula: str) -> Path:
    (tmp_path / "hover.toml").write_text(HOVER)
    text = CAMPAIGN.replace('"always[2, end](e_p <= 1 cm)"', json.dumps(formula))
    path = tmp_path / "c.toml"
    path.write_text(text)
    return path


@pytest.mark.parametrize(
    ("formula", "words"),
    [
        ("always[2, end](abs(e_z) <= 1 cm", ("p-hold",)),  # an unclosed parenthesis
        ("always(e_q <= 1 cm)", ("p-hold", "e_q")),  # an unknown signal
        ("always(e_z <= 1 furlong)", ("p-hold", "furlong")),  # an unknown unit
        ("__import__('os')", ("p-hold",)),  # never Python
    ],
)
def test_bad_formulas_one_line_exit_2(tmp_path, capsys, formula, words):
    path = _write_campaign(tmp_path, formula)
    code = main(["verify", str(path), "--out", str(tmp_path / "v"), "--quiet"])
    err = capsys.readouterr().err
    assert code == 2
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("quadfl: error: ") and "Traceback" not in err
    assert all(w in lines[0] for w in words), lines[0]
    assert not (tmp_path / "v" / "verdict.json").exists()


def test_bad_scenario_requirement_one_line(tmp_path, capsys):
    bad = HOVER + '\n[[requirement]]\nname = "r"\nformula = "always(e_zz <= 1)"\n'
    (tmp_path / "s.toml").write_text(bad)
    assert main(["run", str(tmp_path / "s.toml"), "--quiet"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "e_zz" in err[0] and "'r'" in err[0]
    (tmp_path / "t.toml").write_text(HOVER + "\n[[requirement]]\nname = 3\n")
    assert main(["run", str(tmp_path / "t.toml"), "--quiet"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "requirement[0].name" in err[0]


def _fake_run(result, interrupted=False, only_passed=None):
    only_passed = not interrupted if only_passed is None else only_passed

    def run_campaign(campaign, *, threads=None, progress=None, stop=None, scheduler=None, flights=None):
        if progress is not None:
            progress(3, 3)
        return CampaignResult(
            campaign=campaign,
            findings=[f for f in result.findings if f.passed] if only_passed else result.findings,
            wall_time=0.1,
            interrupted=interrupted,
        )

    return run_campaign


def test_exit_codes(made, tmp_path, monkeypatch, capsys):
    """0 when all pass, 1 when any fails (the verdict still written), JUnit on request."""
    import quadfl.verify.search as search

    campaign = made["root"] / "campaign.toml"
    monkeypatch.setattr(search, "run_campaign", _fake_run(made["result"]))
    assert main(["verify", str(campaign), "--out", str(tmp_path / "ok"), "--quiet"]) == 0
    monkeypatch.setattr(search, "run_campaign", _fake_run(made["result"], interrupted=True))
    junit = tmp_path / "j" / "junit.xml"
    code = main(["verify", str(campaign), "--out", str(tmp_path / "bad"), "--junit", str(junit), "--quiet"])
    assert code == 1
    data = json.loads((tmp_path / "bad" / "verdict.json").read_text())
    assert data["interrupted"] is True and data["counts"]["fail"] == 1
    assert len(ET.parse(junit).getroot().findall(".//failure")) == 1
    out = capsys.readouterr()
    assert "FAIL  p-hold" in out.out and "interrupted" in out.err
    monkeypatch.setattr(search, "run_campaign", _fake_run(made["result"], interrupted=True, only_passed=True))
    assert main(["verify", str(campaign), "--out", str(tmp_path / "int"), "--quiet"]) == 130  # incomplete, not a pass
    capsys.readouterr()
    (tmp_path / "file").write_text("")
    assert main(["verify", str(campaign), "--out", str(tmp_path / "file"), "--quiet"]) == 2
    assert capsys.readouterr().err.count("\n") == 1


def test_end_to_end_counterexample_reproduces(tmp_path, capsys):
    """The whole command on a real (random, 3 simulations) search: exit 1, the JUnit failure, and
    ``quadfl run`` on the counterexample printing the verdict's robustness exactly."""
    (tmp_path / "hover.toml").write_text(HOVER)
    (tmp_path / "campaign.toml").write_text(CAMPAIGN)
    out, junit = tmp_path / "v", tmp_path / "junit.xml"
    code = main(["verify", str(tmp_path / "campaign.toml"), "--out", str(out), "--junit", str(junit), "--quiet"])
    printed = capsys.readouterr().out
    assert code == 1, printed
    data = json.loads((out / "verdict.json").read_text())
    z = data["findings"][0]
    # up to 3 m/s of wind against drag and no integral action: an offset beyond 1 cm
    assert z["verdict"] == "FAIL" and z["simulations"] == 3 and z["method"] == "random"
    assert [c.get("name") for c in ET.parse(junit).getroot().iter("testcase") if c.find("failure") is not None] == [
        "p-hold"
    ]
    main(["run", str(out / z["counterexample"]), "--quiet"])
    found = re.search(r"requirement p-hold: FAIL robustness (\S+) m", capsys.readouterr().out)
    assert found and float(found.group(1)) == z["robustness"]

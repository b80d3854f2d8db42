"""Hostile and awkward inputs to ``quadfl verify`` and its formulas, and what a user reads back.

Numbers that overflow, constants that are not finite, windows that hold no sample, a division by zero
in a formula (the same NaN on every path: the verdict, the monitor, ``quadfl run`` of the
counterexample), a population that would not fit in memory, output paths that cannot be written,
requirement names that collide in a file name, relative controller files, the latency as simulated,
the campaign list, units and counts in the verdict's text.
"""

from __future__ import annotations

import contextlib
import io
import json
import math
import os
import re
import tomllib
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

from quadfl.cli import main
from quadfl.verify.campaign import MAX_POPULATION, builtin_campaign_names, load_campaign
from quadfl.verify.monitor import check_windows, explain, passes, robustness, window_samples
from quadfl.verify.stl import RequirementError, parse_formula, parse_requirement
from quadfl.verify.verdict import (
    counterexample_name,
    display_unit,
    figure_findings,
    predicate_text,
    robustness_text,
    simulations_text,
)

ROOT = Path(__file__).resolve().parents[1]

# A hover 0.1 m below its reference in a drag field, 3 s at 10 ms: cheap, and the paper's law (no
# integral action) keeps an offset, so e_p <= 1 mm fails.
HOVER = """name = "hover-test"
duration = 3.0
dt = 0.01
gains = "CG1"
engine = "mujoco"

[initial]
position = [0.0, 0.0, 0.9]

[reference]
x = "0"
y = "0"
z = "1"
yaw = "0"

[realism.wind]
drag = 0.1
"""


def _one_line_error(capsys, *words: str) -> str:
    err = capsys.readouterr().err
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("quadfl: error: ") and "Traceback" not in err, err
    assert all(w in lines[0] for w in words), lines[0]
    return lines[0]


# --- formulas -----------------------------------------------------------------------------------
@pytest.mark.parametrize(
    "formula",
    ["always(e_p <= 1 / 0)", "e_p <= 1e308 * 10", "e_p <= 0 / 0", "e_p <= -(2 / (1 - 1))", "e_p <= abs(1e308 + 1e308)"],
)
def test_non_finite_constants_are_refused(formula):
    """Constants folded to inf or NaN are refused as the literal 1e309 is, naming the requirement."""
    with pytest.raises(RequirementError, match=r"requirement 'r': the constant .* is not a finite number"):
        parse_formula(formula, "r")


def test_finite_constant_arithmetic_is_kept():
    f = parse_formula("e_p <= 2 * 3 cm - 1 cm")
    assert robustness(f, {"e_p": np.array([0.01])}, 0.01)[0] == pytest.approx(0.04, abs=1e-17)


def test_huge_time_bound_is_the_end_of_the_trace():
    """always[0, 1e308] is always[0, end]: no overflow computing the window's sample count."""
    n = 101
    assert window_samples(parse_formula("always[0, 1e308](e_p <= 1)").interval, 0.01, n) == (0, n - 1)
    e_p = np.linspace(0.0, 0.5, n)
    far = robustness(parse_formula("always[0, 1e308](e_p <= 1)"), {"e_p": e_p}, 0.01)
    assert far[0] == robustness(parse_formula("always[0, end](e_p <= 1)"), {"e_p": e_p}, 0.01)[0] == 0.5
    late = parse_formula("eventually[1e308, 1e308](e_p <= 1)")  # past the end: an empty window, no error
    assert window_samples(late.interval, 0.01, n)[0] > n - 1


def test_window_without_a_sample_is_refused():
    """[1 ms, 2 ms] holds no multiple of 10 ms wherever it stands; at 1 ms it holds two samples."""
    req = parse_requirement("tight", "always[1 ms, 2 ms](e_p <= 1 mm)")
    with pytest.raises(RequirementError, match=r"requirement 'tight': the window always\[1 ms, 2 ms\] holds no sample"):
        check_windows(req.tree, 0.01, req.name)
    check_windows(req.tree, 0.001, req.name)
    nested = parse_requirement("n", "always (eventually[0.031, 0.039] (e_p <= 1 mm))")  # nested windows too
    with pytest.raises(RequirementError, match=r"eventually\[0.031, 0.039\]"):
        check_windows(nested.tree, 0.01, nested.name)


def test_division_by_zero_is_nan_and_not_a_pass():
    """e_p / (t - t) is undefined on every sample: the robustness is NaN (never ±inf by the sign of
    e_p), a violation, and the witness points at the predicate at the first sample."""
    f = parse_formula("always(e_p / (t - t) <= 1)")
    t = np.arange(5) * 0.01
    for e_p in (np.zeros(5), np.full(5, 0.3), np.array([0.0, 0.1, 0.2, 0.0, 0.1])):
        rho = robustness(f, {"e_p": e_p, "t": t}, 0.01)
        assert np.isnan(rho[0])
        w = explain(f, {"e_p": e_p, "t": t}, 0.01)
        assert math.isnan(w.value) and w.index == 0 and w.predicate is not None
        assert predicate_text(w.predicate) == "e_p / (t - t) <= 1"
    assert not passes(math.nan) and not passes(math.inf) and not passes(-math.inf) and passes(0.0)


# --- what the verdict says -----------------------------------------------------------------------
def test_display_units_are_the_formulas():
    def unit(text: str):
        return display_unit(parse_formula(text))

    assert unit("e_p <= 5 cm") == ("cm", 0.01)
    assert unit("abs(e_yaw) <= 1 deg")[0] == "deg"
    assert unit("u >= 5") == ("N", 1.0)  # a bare number is SI
    assert unit("e_z <= 5 cm + 2 mm") == ("m", 1.0)  # two units written: SI
    assert unit("e_z * e_x <= 1") == (None, 1.0)  # no unit claimed
    tilt = parse_formula("tilt <= 60 deg")
    assert robustness_text(math.radians(3.66), tilt) == "+3.660 deg"
    assert robustness_text(-0.021674, parse_formula("e_z <= 1 cm")) == "-2.167 cm"
    assert robustness_text(0.2, parse_formula("sat_time <= 0.2 s")) == "+0.2000 s"


def test_simulation_counts_say_what_they_count():
    nominal = SimpleNamespace(simulations=1, passed=True, first_violation=None, worst_simulation=1)
    assert simulations_text(nominal) == "1 simulation"
    failed = SimpleNamespace(
        simulations=60, passed=False, first_violation=5, worst_simulation=37, search_simulations=20
    )
    assert simulations_text(failed) == "60 simulations judged, 20 by its own search; first violated at #5, worst at #37"


def test_counterexample_names_are_unique_and_say_controller():
    result = SimpleNamespace(campaign=SimpleNamespace(controllers=("paper", "/x/my_law.py:MyLaw")))
    taken: set[str] = set()
    names = [
        counterexample_name(result, SimpleNamespace(requirement=r, scenario="sim1", controller=c), taken)
        for r, c in [("a/b", "paper"), ("a_b", "paper"), ("a_b", "/x/my_law.py:MyLaw")]
    ]
    assert names == [
        "counterexample-a_b-sim1-paper.toml",
        "counterexample-a_b-sim1-paper-2.toml",
        "counterexample-a_b-sim1-my_law.MyLaw.toml",
    ]


def test_figures_for_failing_and_tightest_passing_findings():
    reqs = [SimpleNamespace(name="a"), SimpleNamespace(name="b")]
    F = SimpleNamespace
    findings = [
        F(requirement="a", passed=True, robustness=0.3),
        F(requirement="a", passed=True, robustness=0.1),  # a's tightest pass
        F(requirement="b", passed=False, robustness=-1.0),
        F(requirement="b", passed=True, robustness=0.5),
        F(requirement="b", passed=False, robustness=math.nan),  # undefined: the worst
        F(requirement="b", passed=False, robustness=-0.5),
        F(requirement="b", passed=False, robustness=-0.1),  # the fourth failure: in the table only
    ]
    assert figure_findings(SimpleNamespace(campaign=SimpleNamespace(requirements=reqs), findings=findings)) == [
        1,
        2,
        4,
        5,
    ]


# --- the command --------------------------------------------------------------------------------
def test_list_and_did_you_mean(capsys):
    assert main(["verify", "--list"]) == 0
    out = capsys.readouterr().out.strip().splitlines()
    assert [line.split()[0] for line in out] == builtin_campaign_names()
    assert {"paper-acceptance", "paper-envelope", "falsify-benchmark", "hummingbird-aero"} <= set(
        builtin_campaign_names()
    )
    assert all(len(line.split(None, 1)) == 2 for line in out)  # each with its description
    assert main(["verify", "paper-acceptanc"]) == 2
    _one_line_error(capsys, "did you mean 'paper-acceptance'?")
    assert main(["verify"]) == 2
    _one_line_error(capsys, "--list")


def _campaign(tmp_path: Path, body: str) -> Path:
    (tmp_path / "hover.toml").write_text(HOVER)
    path = tmp_path / "c.toml"
    path.write_text('name = "t"\nscenarios = ["hover.toml"]\n' + body)
    return path


REQ = '[[requirement]]\nname = "hold"\nformula = "always(e_p <= 1 m)"\n'


def test_population_is_bounded(tmp_path, capsys):
    envelope = '[envelope]\n"plant.mass" = { uniform = [1.9, 2.1] }\n'
    path = _campaign(tmp_path, envelope + REQ + '[search]\nmethod = "falsify"\nbudget = 10\npopulation = 1000000000\n')
    assert main(["verify", str(path), "--out", str(tmp_path / "v"), "--quiet"]) == 2
    _one_line_error(capsys, "search.population", str(MAX_POPULATION))


def test_unwritable_junit_before_the_search(tmp_path, capsys, monkeypatch):
    """/dev/full takes an open but no write: refused before any simulation, in one line."""
    if not os.path.exists("/dev/full"):
        pytest.skip("no /dev/full on this system")
    import quadfl.verify.search as search

    def no_search(*args, **kwargs):
        raise AssertionError("the search ran before the output path was checked")

    monkeypatch.setattr(search, "run_campaign", no_search)
    path = _campaign(tmp_path, REQ)
    assert main(["verify", str(path), "--out", str(tmp_path / "v"), "--junit", "/dev/full", "--quiet"]) == 2
    _one_line_error(capsys, "--junit", "/dev/full")


def test_write_error_after_the_search_is_one_line(tmp_path, capsys, monkeypatch):
    """A disk that fills during the writing: the findings were printed first, then one line, exit 2."""
    import errno

    import quadfl.verify.verdict as verdict

    def full(result, out, *args, **kwargs):
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC), str(Path(out) / "verdict.json"))

    monkeypatch.setattr(verdict, "write_verdict", full)
    path = _campaign(tmp_path, REQ)
    assert main(["verify", str(path), "--out", str(tmp_path / "v"), "--quiet"]) == 2
    captured = capsys.readouterr()
    assert "PASS  hold | hover | paper" in captured.out
    lines = captured.err.strip().splitlines()
    assert len(lines) == 1 and "--out" in lines[0] and "verdict.json" in lines[0] and "Traceback" not in captured.err


def test_counterexamples_reproduce_from_anywhere(tmp_path, monkeypatch, capsys):
    """A relative FILE.py:CLASS controller, two names that sanitise alike, a formula that divides by
    zero and a drawn latency: the verdict is written, both counterexamples are kept, each names its
    requirement, scenario and controller, and ``quadfl run`` of each from another folder gives the
    verdict's robustness (NaN for the undefined one), with the latency as simulated."""
    (tmp_path / "ctl.py").write_text((ROOT / "scripts" / "example_controller.py").read_text())
    body = (
        'controllers = ["ctl.py:ExamplePD"]\n'
        '[envelope]\n"realism.latency" = { uniform = [0.0, 0.1] }\n'
        '[[requirement]]\nname = "a/b"\nformula = "always(e_p / (t - t) <= 1)"\n'
        '[[requirement]]\nname = "a_b"\nformula = "always[2, end](e_p <= 1 mm)"\n'
        '[search]\nmethod = "random"\nbudget = 2\nseed = 3\n'
    )
    _campaign(tmp_path, body)
    monkeypatch.chdir(tmp_path)  # the campaign named relative to the working folder, as a user types it
    assert main(["verify", "c.toml", "--out", "v", "--quiet"]) == 1
    out = capsys.readouterr().out
    assert "FAIL  a/b | hover | ctl.ExamplePD: robustness nan (undefined) at t = 0 s on e_p / (t - t) <= 1" in out
    assert "(2 simulations judged; first violated at #1" in out
    data = json.loads((tmp_path / "v" / "verdict.json").read_text())
    undefined, hold = data["findings"]
    assert undefined["robustness"] == "nan" and undefined["verdict"] == "FAIL"
    assert undefined["counterexample"] != hold["counterexample"]
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    monkeypatch.chdir(elsewhere)
    for f in (undefined, hold):
        assert "counterexample_note" not in f, f.get("counterexample_note")  # the verdict's own rerun agreed
        latency = f["worst_parameters"]["realism.latency"]
        assert latency == round(latency / 0.01) * 0.01  # whole control periods, as simulated
        file = tmp_path / "v" / f["counterexample"]
        cex = tomllib.loads(file.read_text())
        assert cex["name"] == file.stem and cex["realism"]["latency"] == latency
        assert (
            f["requirement"].replace("/", "_") in cex["name"] and "hover" in cex["name"] and "ExamplePD" in cex["name"]
        )
        buf = io.StringIO()
        with contextlib.redirect_stdout(buf):
            assert main(["run", str(file), "--quiet"]) == 0
        line = re.search(rf"requirement {re.escape(f['requirement'])}: FAIL robustness (\S+)", buf.getvalue())
        assert line, buf.getvalue()
        got = float(line.group(1))
        assert (math.isnan(got) and f["robustness"] == "nan") or got == f["robustness"]


def test_windows_checked_in_run_and_verify(tmp_path, capsys):
    """The same window refused by both commands before any simulation."""
    formula = '"always[1 ms, 2 ms](e_p <= 1 mm)"'
    path = _campaign(tmp_path, f'[[requirement]]\nname = "tight"\nformula = {formula}\n')
    assert main(["verify", str(path), "--out", str(tmp_path / "v"), "--quiet"]) == 2
    _one_line_error(capsys, "'tight'", "[1 ms, 2 ms]", "dt = 0.01")
    (tmp_path / "s.toml").write_text(HOVER + f'\n[[requirement]]\nname = "tight"\nformula = {formula}\n')
    assert main(["run", str(tmp_path / "s.toml"), "--quiet"]) == 2
    _one_line_error(capsys, "'tight'", "[1 ms, 2 ms]")


def test_falsify_counts_each_requirements_own_search(tmp_path):
    """Two searches share the budget: the first stops at its first generation (violated at once: the
    hover starts 10 cm off), the second spends the rest; each row says both what it was judged on
    (all 8) and what its own search spent (4 each), not the other's budget as its own."""
    from quadfl.verify.search import run_campaign

    body = (
        '[envelope]\n"plant.mass" = { uniform = [1.9, 2.1] }\n'
        '[[requirement]]\nname = "first"\nformula = "always(e_p <= 1 mm)"\n'
        '[[requirement]]\nname = "second"\nformula = "always(tilt <= 35 deg)"\n'
        '[search]\nmethod = "falsify"\nbudget = 8\npopulation = 4\nseed = 1\n'
    )
    result = run_campaign(load_campaign(_campaign(tmp_path, body)), threads=1)
    first, second = result.findings
    assert (first.simulations, second.simulations) == (8, 8)
    assert (first.search_simulations, second.search_simulations) == (4, 4)
    assert not first.passed and first.first_violation is not None and first.first_violation <= 4
    assert second.passed and second.first_violation is None and 1 <= second.worst_simulation <= 8
    assert simulations_text(first).startswith("8 simulations judged, 4 by its own search; first violated at #")

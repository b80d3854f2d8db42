"""Output at the vehicle's own scale: the rotor-force figure of
``quadfl run --plot``, the numbers of ``quadfl compare``, the words of ``quadfl check``, and the
labels of runs that differ only in vehicle or controller.

A Crazyflie (28 g, rotors [0, 0.0879] N, hover m g / 4 = 0.0687 N) is the hard case: drawn or printed
at the paper's scale (+-100 N levels, forces as integers) its forces are a flat line and "0".
"""

from __future__ import annotations

import csv
import dataclasses

import numpy as np
import pytest

from conftest import run_main
from quadfl.errors import ScenarioError
from quadfl.log import SimLog
from quadfl.model.params import QuadParams
from quadfl.model.vehicle import PRESETS, Vehicle, vehicle_from_option
from quadfl.scenario.format import load_scenario
from quadfl.sim.run.simulate import simulate

CF = PRESETS["crazyflie"]
CF_MAX = CF["rotor_limits"][1]  # 0.0879 N
CF_WEIGHT = CF["mass"] * 9.81  # m g = 0.275 N


@pytest.fixture(scope="module")
def crazyflie_run():
    """crazyflie-step over 1.2 s: the law asks up to ~0.105 N, the rotors give 0.0879 N (saturated
    from t ~ 0.24 s for ~0.8 s, see the scenario file)."""
    return simulate(load_scenario("crazyflie-step").with_overrides(duration=1.2))


def _figures_of_run_plot(log, monkeypatch, tmp_path):
    """The figures ``quadfl run --plot`` makes of ``log`` (plots.run_figures), kept open, not written."""
    from quadfl.viz import plots

    made = {}

    def keep(fig, out_dir, stem):
        made[stem] = fig
        return []

    monkeypatch.setattr(plots, "save_figure", keep)
    plots.run_figures(log, tmp_path, "run")
    return made


def _levels(ax, prefix):
    """y values of the horizontal level lines (hlines) of ``ax`` whose label starts with ``prefix``."""
    from matplotlib.collections import LineCollection

    out = []
    for c in ax.collections:
        if isinstance(c, LineCollection) and str(c.get_label()).startswith(prefix):
            for seg in c.get_segments():
                out.append(float(seg[0][1]))
    return out


def test_thrust_figure_of_a_crazyflie_run_is_at_the_vehicles_scale(crazyflie_run, monkeypatch, tmp_path):
    import matplotlib.pyplot as plt

    log = crazyflie_run
    figs = _figures_of_run_plot(log, monkeypatch, tmp_path)
    try:
        fig = figs["run-thrusts"]
        top, bottom = fig.axes[:2]
        horizon = log.metadata["duration"]
        commanded_peak = float(np.abs(log.rotor_forces).max())
        assert CF_MAX < commanded_peak < 2 * CF_MAX  # the law asks more than the rotors give, at their scale
        hover = float(np.mean(QuadParams.from_dict(log.metadata["vehicle"]["params"]).hover_forces))
        assert hover == pytest.approx(CF_WEIGHT / 4, rel=0.02)  # an X frame with small products of inertia
        for ax in (top, bottom):
            assert ax.get_xlim() == pytest.approx((0.0, horizon), abs=1e-12)
            # the vehicle's own levels, exactly: f_max, f_min = 0 and the hover force per rotor
            assert _levels(ax, "f_max") == pytest.approx([CF_MAX], rel=1e-12)
            assert _levels(ax, "f_min") == pytest.approx([0.0], abs=1e-15)
            assert _levels(ax, "hover") and all(abs(v - hover) < 0.01 * hover for v in _levels(ax, "hover"))
            # nothing at the paper's +-100 N / +-50 N: every level and limit is within the vehicle's range
            lo, hi = ax.get_ylim()
            assert lo < 0.0 and hi > CF_MAX  # every level is in view ...
            # ... and the axis is no wider than the forces drawn and those levels plus the 8 % padding
            # each side (the panel's span is [0, max(peak, f_max)] widened by 2 x 8 %)
            span = (commanded_peak if ax is top else CF_MAX) - 0.0
            assert hi - lo <= 1.2 * span
        # the bottom panel is what the rotors gave: within the limits, saturated time shaded
        applied = np.asarray([ln.get_ydata() for ln in bottom.get_lines() if ln.get_label().startswith("f_")])
        assert (
            applied.shape[0] == 4
            and np.nanmax(applied) <= CF_MAX + 1e-12
            and np.nanmax(applied) == pytest.approx(CF_MAX)
        )
        bands = [p for p in bottom.patches if p.get_width() > 0]
        steps = int(np.count_nonzero(log.arrays["saturated"][:-1]))
        shaded = sum(p.get_width() for p in bands)
        # spans closer than horizon / 1000 are merged into one band (at most one step per gap each)
        assert steps > 100 and shaded == pytest.approx(steps * log.metadata["dt"], abs=len(bands) * 2e-3 + 1e-9)
        # the other time plots of --plot span the horizon too
        for name in ("run-tracking", "run-linear-prediction"):
            for ax in figs[name].axes:
                assert ax.get_xlim() == pytest.approx((0.0, horizon), abs=1e-12)
        # the legend names the vehicle (not only the gains)
        legend = [t.get_text() for t in figs["run-tracking"].axes[0].get_legend().get_texts()]
        assert any("crazyflie" in t for t in legend), legend
    finally:
        for fig in figs.values():
            plt.close(fig)


def test_thrust_figure_spans_the_horizon_of_a_run_that_stopped_early_and_the_paper_vehicle(crazyflie_run):
    """A run that stops midway (its log is shorter than its duration) is drawn over the horizon it was
    asked to fly; the paper's vehicle (no rotor limits) gets its hover level m g / 4 = 4.905 N only."""
    import matplotlib.pyplot as plt

    from quadfl.viz.plots import fig_rotor_forces

    log = crazyflie_run
    half = log.n // 2
    short = SimLog(arrays={k: v[:half] for k, v in log.arrays.items()}, metadata=dict(log.metadata, status="diverged"))
    fig = fig_rotor_forces(short)
    assert all(ax.get_xlim() == pytest.approx((0.0, log.metadata["duration"])) for ax in fig.axes[:2])
    plt.close(fig)
    paper = simulate(load_scenario("suite-step").with_overrides(duration=0.3))
    fig = fig_rotor_forces(paper)
    top = fig.axes[0]
    assert _levels(top, "f_max") == [] and _levels(top, "hover") == pytest.approx([2.0 * 9.81 / 4])
    assert top.get_xlim() == pytest.approx((0.0, 0.3))
    plt.close(fig)


def test_compare_prints_a_crazyflies_forces_with_significant_digits(tmp_path):
    from quadfl.studies.compare import format_markdown, run_comparison, write_csv

    comp = run_comparison(["paper"], ["crazyflie-step"], duration=0.6)
    row = comp.rows[0]
    assert 0.0 < row.peak_force < 1.0 and row.peak_applied_force == pytest.approx(CF_MAX)
    assert row.saturated_time > 0 and row.vehicle == "crazyflie"
    md = format_markdown(comp)
    header = next(ln for ln in md.splitlines() if ln.startswith("| controller"))
    line = next(ln for ln in md.splitlines() if ln.startswith("| paper |"))
    cells = dict(zip([c.strip() for c in header.split("|")[1:-1]], [c.strip() for c in line.split("|")[1:-1]]))
    for column, value in (
        ("peak rotor force [N]", row.peak_force),
        ("peak applied [N]", row.peak_applied_force),
        ("∫Σf_i² dt [N² s]", row.effort),
    ):
        text = cells[column].strip("*†")
        # 3 significant digits: the printed number is the value to within half a unit of the 3rd digit
        assert float(text) != 0.0 and float(text) == pytest.approx(value, rel=5e-3), (column, text)
    assert "Vehicle: crazyflie (m = 0.028 kg" in md and "rotor limits [0, 0.0879] N" in md
    # the CSV keeps every float at full precision (repr round-trips)
    rows = list(csv.DictReader(write_csv(comp, tmp_path / "c.csv").open()))
    assert float(rows[0]["peak_force"]) == row.peak_force and rows[0]["vehicle"] == "crazyflie"
    # the per-run progress line of the CLI
    assert f"peak f {row.peak_force:.3g} N" in row.brief() and not row.brief().endswith(" 0 N")


def test_check_names_a_vehicle_that_cannot_hover(tmp_path):
    """A Crazyflie on 0.05 N rotors: 4 x 0.05 = 0.2 N < m g = 0.275 N. Exit 1 (infeasible, as the
    command documents: 0 feasible, 1 infeasible, 2 bad input), the cause in words."""
    path = tmp_path / "weak.toml"
    path.write_text(
        'name = "weak"\nduration = 0.5\ndt = 0.01\ngains = "CG1"\n[vehicle]\npreset = "crazyflie"\n'
        "rotor_limits = [0.0, 0.05]\n[initial]\nposition = [0.0, 0.0, 1.0]\n"
        '[reference]\nx = "0"\ny = "0"\nz = "1"\nyaw = "0"\n'
    )
    proc = run_main("check", str(path))
    assert proc.returncode == 1, proc.stdout + proc.stderr
    assert "INFEASIBLE" in proc.stdout and "cannot hover: 4 x f_max = 0.2 N < m g = 0.275 N" in proc.stdout, proc.stdout
    assert "vehicle crazyflie (m g = 0.2747 N, hover 0.06" in proc.stdout.splitlines()[0]
    # run's one warning line says it too
    from quadfl.studies.check import warn_if_infeasible

    line = warn_if_infeasible(load_scenario(str(path)))
    assert line is not None and "cannot hover: 4 x f_max = 0.2 N < m g = 0.275 N" in line
    # the check's option gives the same words; limits that hold hover say nothing of it
    proc = run_main("check", "crazyflie-step", "--rotor-limits", "0,0.06")
    assert proc.returncode == 1 and "cannot hover: 4 x f_max = 0.24 N < m g = 0.275 N" in proc.stdout
    assert "(realism.rotor_limits)" in proc.stdout  # the option's limits, not "the vehicle's own"
    assert "cannot hover" not in run_main("check", "crazyflie-step").stdout


def test_hover_shortfall_words_for_unequal_limits_and_a_floor_above_the_weight():
    from quadfl.control.flatness import hover_shortfall

    p = QuadParams.from_dict(vehicle_from_option("crazyflie").params.as_dict())
    f_h = p.hover_forces
    assert hover_shortfall(p, np.array([0.0, CF_MAX])) is None
    # one weak rotor: the totals would hold the weight, rotor 2 cannot give its share
    lim = np.array([[0.0, 1.0], [0.0, 0.05], [0.0, 1.0], [0.0, 1.0]])
    text = hover_shortfall(p, lim)
    assert text.startswith("cannot hover: hover needs 0.0") and "on rotor 2 > its f_max = 0.05 N" in text
    assert f"{f_h[1]:.3g}" in text
    # a floor above the weight: 4 x 0.08 = 0.32 N > 0.275 N
    assert hover_shortfall(p, np.array([0.08, 0.2])) == (
        "cannot hover: 4 x f_min = 0.32 N > m g = 0.275 N (the rotors cannot push less than the weight)"
    )
    # digits are added until the two sides differ: 4 x f_max just below m g
    near = hover_shortfall(p, np.array([0.0, CF_WEIGHT / 4 * (1 - 1e-4)]))
    a, b = near.removeprefix("cannot hover: 4 x f_max = ").split(" N < m g = ")
    assert float(a) < float(b.removesuffix(" N"))


def test_check_never_calls_a_non_finite_vehicle_feasible(tmp_path, monkeypatch, capsys):
    """mass = 1.8e308 kg: m g overflows to inf and every force is nan. On the command line the vehicle
    is refused at the input (or, if it got through, by the check): one error line, exit 2, never
    'FEASIBLE ... nan'. A vehicle that slipped past the input checks (its mass set after validation,
    as a Python caller could) is refused by the check itself, naming the non-finite quantity."""
    path = tmp_path / "heavy.toml"
    path.write_text(
        'name = "heavy"\nduration = 0.5\ndt = 0.01\ngains = "CG1"\n[vehicle]\nmass = 1.7976931348623157e308\n'
        "inertia = [0.0075, 0.0075, 0.013]\narm_length = 0.23\nc = 0.01\n"
        '[reference]\nx = "0"\ny = "0"\nz = "0"\nyaw = "0"\n'
    )
    proc = run_main("check", str(path))
    err = [ln for ln in proc.stderr.splitlines() if ln.strip()]
    assert proc.returncode == 2 and len(err) == 1 and err[0].startswith("quadfl: error:"), proc.stdout + proc.stderr
    assert "FEASIBLE" not in proc.stdout and "nan" not in proc.stdout
    # past the input checks
    from quadfl.cli import main
    from quadfl.control.flatness import check_feasibility

    params = QuadParams()
    object.__setattr__(params, "mass", 1.7976931348623157e308)
    heavy = load_scenario("suite-step").with_vehicle(Vehicle(params=params, kind="parameters", name="heavy"))
    with pytest.raises(ScenarioError, match=r"m g = inf N is not finite \(mass 1.798e\+308 kg"):
        check_feasibility(heavy)
    monkeypatch.setattr("quadfl.scenario.format.load_scenario", lambda name: heavy)
    assert main(["check", "heavy"]) == 2
    out = capsys.readouterr()
    assert "FEASIBLE" not in out.out and out.err.count("\n") == 1 and "m g = inf N is not finite" in out.err
    # with rotor limits, run's warning says why it was not checked (and does not stop the run)
    from quadfl.studies.check import warn_if_infeasible

    line = warn_if_infeasible(
        dataclasses.replace(heavy, realism=dataclasses.replace(heavy.realism, rotor_limits=(0.0, 20.0)))
    )
    assert line.startswith("quadfl: warning: suite-step: feasibility not checked: the vehicle's weight m g = inf N")


def test_runs_differing_only_in_vehicle_or_controller_are_labelled_by_it(tmp_path):
    import matplotlib.pyplot as plt

    from quadfl.control import resolve_controller
    from quadfl.viz.plots import fig_compare_thrusts, run_labels

    sc = load_scenario("suite-step").with_overrides(duration=0.2)
    paper = simulate(sc)
    cf = simulate(sc.with_vehicle(vehicle_from_option("crazyflie")))
    se3 = simulate(sc, controller=resolve_controller("se3", sc.vehicle.params, sc.gains))
    assert run_labels([paper, cf]) == ["paper", "crazyflie"]
    assert run_labels([paper, se3]) == ["feedback-linearization", "se3"]
    assert run_labels([paper, paper]) == ["CG1 #1", "CG1 #2"]  # identical runs: their own label, numbered
    # the legend carries them; vehicles 100 x apart in weight share one axis as force over hover force
    fig = fig_compare_thrusts(dict(zip(run_labels([paper, cf]), [paper, cf])), "t")
    assert [t.get_text() for t in fig.axes[0].get_legend().get_texts()] == ["paper", "crazyflie"]
    assert fig.axes[0].get_ylabel() == "f / f_hover [-]"
    # The law's thrust starts at u = m g (its dynamic extension starts at hover) and both vehicles'
    # hover forces are m g / 4 each, so at t = 0 the four normalised forces of each run sum to 4.
    for j in range(2):
        first = sum(float(ax.get_lines()[j].get_ydata()[0]) for ax in fig.axes[:4])
        assert first == pytest.approx(4.0, rel=1e-9)
    plt.close(fig)
    # compare: two files of one stem on two vehicles, two classes of one name from two files
    from quadfl.studies.compare import _unique_labels, format_markdown, run_comparison

    assert _unique_labels(["a/one.py:Ctl", "b/two.py:Ctl", "paper", "paper"]) == [
        "one:Ctl",
        "two:Ctl",
        "paper",
        "paper-2",
    ]
    files = []
    for folder, preset in (("a", "crazyflie"), ("b", "iris")):
        (tmp_path / folder).mkdir()
        f = tmp_path / folder / "hover.toml"
        f.write_text(
            f'name = "hover"\nduration = 0.2\ndt = 0.001\ngains = "CG1"\n[vehicle]\npreset = "{preset}"\n'
            '[initial]\nposition = [0.0, 0.0, 1.0]\n[reference]\nx = "0"\ny = "0"\nz = "1"\nyaw = "0"\n'
        )
        files.append(str(f))
    comp = run_comparison(["paper"], files)
    assert comp.trajectories == ["hover-crazyflie", "hover-iris"]
    md = format_markdown(comp)
    assert "## hover-crazyflie (0.2 s)" in md and "Vehicle: iris (m = 1.5 kg" in md

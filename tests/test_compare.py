"""The comparison benchmark: the trajectory suite, the figures of a run, determinism, the
``quadfl compare`` command with a user controller, and its one-line errors."""

from __future__ import annotations

import math

import numpy as np
import pytest

from conftest import ROOT, run_main, run_script
from quadfl.cli import main
from quadfl.log import LOG_ARRAYS, SimLog
from quadfl.model.params import PAPER_PARAMS as P
from quadfl.scenario.format import builtin_names, load_scenario
from quadfl.studies.compare import DEFAULT_SUITE, LOST_TRACK_LIMIT, run_comparison, summarize_run, write_report

EXAMPLE = f"{ROOT / 'scripts' / 'example_controller.py'}:ExamplePD"
G = 9.81


def _required_tilt_deg(name: str, n: int = 4001) -> np.ndarray:
    """Flatness: the thrust axis of any exact tracker is along p_r'' + g k, so its tilt is the angle
    of that vector from vertical."""
    sc = load_scenario(name)
    r = sc.reference.sample(np.linspace(0.0, sc.duration, n))
    f = r.position[:, 2] + np.array([0.0, 0.0, G])
    return np.degrees(np.arccos(f[:, 2] / np.linalg.norm(f, axis=1)))


def test_suite_is_built_in_and_each_trajectory_does_its_job():
    assert set(DEFAULT_SUITE) <= set(builtin_names())
    assert {"sim1", "sim2-cg1"} <= set(DEFAULT_SUITE) and sum(n.startswith("suite-") for n in DEFAULT_SUITE) == 6
    fast = _required_tilt_deg("suite-fast-circle")
    assert fast.max() > 45.0  # atan(1.5) = 56.3 deg once omega has ramped up
    assert abs(fast.max() - math.degrees(math.atan(1.5))) < 0.1
    assert _required_tilt_deg("suite-loop").max() > 90.0  # passes theta = 90 deg: inverted at the top
    assert _required_tilt_deg("suite-helix").max() < 5.0 and _required_tilt_deg("suite-figure8").max() < 20.0
    assert _required_tilt_deg("suite-waypoints").max() < 10.0  # a gentle waypoint course
    step = load_scenario("suite-step").reference.sample(np.array([0.0, 10.0])).position
    assert np.linalg.norm(step[1, 0] - step[0, 0]) > 5.0  # several metres
    assert np.abs(step[:, 1:3]).max() < 0.1  # nearly at rest at both ends (0.5 % of the peak speed)


def _hover_log(n: int, dt: float, force: float) -> SimLog:
    arrays = {k: np.zeros((n, *shape)) for k, (shape, _) in LOG_ARRAYS.items()}
    arrays["t"] = np.arange(n) * dt
    arrays["rotor_forces"][:] = force
    return SimLog(arrays=arrays, metadata={"dt": dt, "status": "completed"})


def test_run_figures_on_a_synthetic_log():
    """Effort of held hover forces: 4 (m g / 4)^2 over the n - 1 applied steps, exactly; settling
    is the first sample after the last one outside the band."""
    log = _hover_log(101, 0.01, P.hover_thrust / 4)
    r = summarize_run("t", "c", log)
    assert r.effort == pytest.approx(4 * (P.hover_thrust / 4) ** 2 * 1.0, rel=1e-12)
    assert r.peak_force == P.hover_thrust / 4 and r.max_tilt == 0.0 and r.settling_time == 0.0
    log.arrays["position"][:50, 0] = np.linspace(1.0, 0.5, 50)  # outside 2 % of 1 m until row 49
    log.arrays["position"][50:, 0] = 0.01
    r = summarize_run("t", "c", log)
    assert r.settling_time == pytest.approx(0.50) and r.max_error == 1.0 and r.final_error == 0.01
    assert r.late_rms_error == pytest.approx(0.01, rel=1e-12)  # rows with t >= 0.5 s
    log.arrays["position"][-1, 0] = 0.5  # leaves the band at the end: not settled
    assert math.isnan(summarize_run("t", "c", log).settling_time)


def test_loop_reports_the_paper_singularity_and_se3_flies_through():
    comp = run_comparison(["paper", "se3"], ["suite-loop"], duration=2.0)
    paper, se3 = comp.row("suite-loop", "paper"), comp.row("suite-loop", "se3")
    assert paper.status == "singular" and "singular" in paper.failure and "cos(theta)" in paper.failure
    assert paper.max_abs_theta > 85.0
    assert se3.completed and se3.max_tilt > 90.0 and se3.max_error < 1.0
    # Same initial state for both.
    a, b = comp.logs[("suite-loop", "paper")], comp.logs[("suite-loop", "se3")]
    for k in ("position", "velocity", "attitude", "attitude_rate"):
        np.testing.assert_array_equal(a.arrays[k][0], b.arrays[k][0])


def test_comparison_is_deterministic(tmp_path):
    """Two runs give identical logs and byte-identical CSV, Markdown and PNG files."""
    kw = dict(controllers=["paper", "small-angle", "se3", "pid"], suite=["suite-step"], duration=0.5)
    first, second = run_comparison(**kw), run_comparison(**kw)
    for key, log in first.logs.items():
        for name, arr in log.arrays.items():
            np.testing.assert_array_equal(arr, second.logs[key].arrays[name])
    a = write_report(first, tmp_path / "a")
    b = write_report(second, tmp_path / "b")
    for kind in ("csv", "markdown"):
        assert a[kind].read_bytes() == b[kind].read_bytes()
    assert (tmp_path / "a/plots/suite-step.png").read_bytes() == (tmp_path / "b/plots/suite-step.png").read_bytes()


def test_compare_cli_with_a_user_controller(tmp_path):
    out = tmp_path / "cmp"
    proc = run_main(
        "compare",
        "--controllers",
        "paper",
        "pid",
        EXAMPLE,
        "--suite",
        "suite-step,sim2-cg1",
        "--duration",
        "1",
        "--out",
        str(out),
    )
    assert proc.returncode == 0, proc.stderr
    lines = (out / "comparison.csv").read_text().splitlines()
    assert lines[0].startswith(
        "trajectory,controller,status,end_time,rms_error,max_error,final_error,late_rms_error,yaw_rms"
    )
    rows = [ln.split(",")[:3] for ln in lines[1:]]
    assert rows == [[t, c, "completed"] for t in ("suite-step", "sim2-cg1") for c in ("paper", "pid", "ExamplePD")]
    md = (out / "comparison.md").read_text()
    assert "## suite-step (1 s)" in md and "| ExamplePD | completed |" in md and "![sim2-cg1](plots/sim2-cg1.png)" in md
    for traj in ("suite-step", "sim2-cg1"):
        assert (out / "plots" / f"{traj}.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


@pytest.mark.parametrize(
    "args, needle",
    [
        (["--controllers", "paper", "nope"], "unknown controller 'nope'"),
        (["--controllers", "missing.py:X"], "--controllers: no such file 'missing.py'"),
        (["--suite", "no-such-trajectory"], "no such file or built-in scenario"),
    ],
)
def test_compare_bad_input_is_one_line(tmp_path, capsys, args, needle):
    code = main(["compare", "--out", str(tmp_path / "o"), *args])
    err = [ln for ln in capsys.readouterr().err.splitlines() if ln.strip()]
    assert code == 2 and len(err) == 1 and needle in err[0], err
    assert not (tmp_path / "o" / "comparison.csv").exists()


def test_lost_track_is_a_failure_not_a_hang():
    """A controller that commands nothing falls; it is stopped once |e_p| > LOST_TRACK_LIMIT."""
    from quadfl import Command

    class Off:
        name = "off"

        def __init__(self, params, gains):
            pass

        def reset(self):
            pass

        def step(self, t, state, ref, dt):
            return Command(rotor_forces=np.zeros(4), thrust=0.0, torque=np.zeros(3))

    import quadfl.control as registry

    registry.REGISTRY["test-off"] = Off
    try:
        comp = run_comparison(["test-off"], ["suite-step"])
    finally:
        del registry.REGISTRY["test-off"]
    r = comp.row("suite-step", "test-off")
    assert r.status == "diverged" and "lost track" in r.failure and r.max_error > LOST_TRACK_LIMIT - 1
    # free fall: 50 m takes sqrt(2 * 50 / g) = 3.2 s
    assert 3.0 < r.end_time < 3.4


def test_small_angle_claim_script_checks_itself():
    """scripts/small_angle_claim.py: both findings PASS (exit 0) on the full-length trajectories."""
    proc = run_script("small_angle_claim.py")
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert proc.stdout.count("PASS") == 2 and "FAIL" not in proc.stdout
    bad = run_script("small_angle_claim.py", "--engine", "nope")
    assert bad.returncode == 2 and "Traceback" not in bad.stderr


def test_batched_comparison_equals_the_sequential_one(tmp_path):
    """compare as batches (one Batch per trajectory for the built-ins, a Batch of its own for a batched
    user controller, trajectories on 2 threads): every log and row equals the sequential run's, the CSV
    and Markdown byte for byte; a controller without a batch is named in one notice."""
    from quadfl.studies.compare import format_markdown, write_csv

    batched = f"{ROOT / 'scripts' / 'example_controller.py'}:ExamplePDBatched"
    kw = dict(
        controllers=["paper", "small-angle", "se3", "pid", batched, EXAMPLE],
        suite=["suite-step", "suite-loop"],
        duration=0.4,
    )
    notes: list[str] = []
    a = run_comparison(**kw, notice=notes.append)
    b = run_comparison(**kw, batch=False, notice=notes.append)
    assert notes == [
        "controller ExamplePD has no batched step (batched = True): it runs one simulation after "
        "another, slower than a batch"
    ]
    assert repr(a.rows) == repr(b.rows) and list(a.logs) == list(b.logs)  # repr: NaN figures compare equal
    for key, log in a.logs.items():
        assert log.metadata == b.logs[key].metadata, key
        assert set(log.arrays) == set(b.logs[key].arrays)
        for name, arr in log.arrays.items():
            np.testing.assert_array_equal(arr, b.logs[key].arrays[name], err_msg=f"{key}: {name}")
    assert write_csv(a, tmp_path / "a.csv").read_bytes() == write_csv(b, tmp_path / "b.csv").read_bytes()
    assert format_markdown(a) == format_markdown(b)


def test_comparison_plots_thinned_and_drawn_in_workers_equal_in_process(tmp_path):
    """The plot series keep each line's extremes and its last (failure) sample; the plots drawn by
    the worker processes are byte-identical to those drawn in this process."""
    from quadfl.studies.compare import plot_series, run_comparison, start_plot_workers, write_report

    comp = run_comparison(["paper", "pid"], ["suite-loop"], duration=3.0)
    for label, _, t, err, _tilt, failed in plot_series(comp, "suite-loop"):
        log = comp.logs[("suite-loop", label)]
        norm = np.linalg.norm(log.position_error, axis=1)
        full = np.maximum(norm, norm.max() * 1e-9)  # the log axis' floor: 9 decades below the largest error
        assert len(t) <= 3002 and err.max() == full.max() and err[-1] == full[-1] and t[-1] == log.t[-1]
        assert failed == (log.status.value != "completed")
    here = write_report(comp, tmp_path / "here")
    workers = start_plot_workers(2)
    assert workers is not None  # Linux forks them
    there = write_report(comp, tmp_path / "there", workers=workers)
    assert (tmp_path / "here" / "plots" / "suite-loop.png").read_bytes() == (
        tmp_path / "there" / "plots" / "suite-loop.png"
    ).read_bytes()
    assert here["csv"].read_bytes() == there["csv"].read_bytes()


def test_effort_is_of_the_applied_forces():
    """With rotor limits the log holds what the rotors gave (``applied_forces``) beside the commands:
    the effort integrates the applied forces, held over the n - 1 applied steps (the NaN last row,
    never applied, counts nothing)."""
    log = _hover_log(101, 0.01, 2.0)  # commanded 2 N per rotor
    log.arrays["applied_forces"] = np.full((101, 4), 1.5)  # clipped to 1.5 N
    log.arrays["applied_forces"][-1] = np.nan
    r = summarize_run("t", "c", log)
    assert r.effort == pytest.approx(4 * 1.5**2 * 1.0, rel=1e-12)  # not 4 * 2^2 * 1.0
    assert r.peak_force == 2.0 and r.peak_applied_force == 1.5


USER_CONTROLLER = '''
import numpy as np
from quadfl import command_from_wrench


class Hover:
    """Hover thrust, no torque; its name says the option it was built with."""

    def __init__(self, params, gains, tag="none"):
        self.params, self.name = params, f"hover-{tag}"

    def reset(self):
        pass

    def step(self, t, state, ref, dt):
        return command_from_wrench(self.params.mass * self.params.g, np.zeros(3), self.params)
'''


def test_controller_option_names_its_controller(tmp_path, capsys):
    """``--controller-option CONTROLLER:KEY=VALUE`` reaches that controller only, named by its spec
    (FILE.py:CLASS keeps its colon) or its label; the per-run lines carry no unexplained times."""
    from quadfl.cli.compare import controller_options

    (tmp_path / "ctl.py").write_text(USER_CONTROLLER)
    spec = f"{tmp_path / 'ctl.py'}:Hover"
    specs = [spec, "pid"]
    assert controller_options([f"{spec}:tag=a", "pid:integral_limit=0.5"], specs) == {
        spec: {"tag": "a"},
        "pid": {"integral_limit": 0.5},
    }
    assert controller_options(['Hover:tag="x:y"', "Hover:tag=b"], specs) == {spec: {"tag": "b"}}  # a later KEY wins
    comp = run_comparison(specs, ["suite-step"], duration=0.05, options={spec: {"tag": "a"}})
    assert comp.logs[("suite-step", "Hover")].metadata["controller"] == "hover-a"
    out = tmp_path / "cmp"
    code = main(
        ["compare", "--controllers", *specs, "--suite", "suite-step", "--duration", "0.05", "--out", str(out)]
        + ["--controller-option", "Hover:tag=b"]
    )
    stdout = capsys.readouterr().out
    assert code == 0
    runs = [ln for ln in stdout.splitlines() if ln.startswith("  suite-step")]
    assert len(runs) == 2 and not any(ln.rstrip().endswith(" s)") for ln in runs), runs
    assert "simulations " in stdout and "(wall clock)" in stdout
    for bad, needle in (
        ("tag=b", "expected CONTROLLER:KEY=VALUE"),
        ("se3:tag=b", "--controller-option se3: not among the compared controllers"),
        ("Hover:nope=1", "ctl.py:Hover:nope: Hover() takes no option 'nope'"),
    ):
        code = main(["compare", "--controllers", *specs, "--out", str(out), "--controller-option", bad])
        err = [ln for ln in capsys.readouterr().err.splitlines() if ln.strip()]
        assert code == 2 and len(err) == 1 and needle in err[0], (bad, err)


def test_plot_title_says_vehicle_and_controllers():
    from quadfl.studies.compare import plot_title

    assert plot_title("suite-loop", "paper", ["paper", "se3"]) == "suite-loop — vehicle: paper, controllers: paper, se3"

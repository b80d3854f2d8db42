"""What the user sees is what flew: saturation in the files and the summary, one settling
time, lost track, quaternion and body rate in the log, heading error, warnings after (never before)
the error line, no MUJOCO_LOG.TXT, non-finite logs never complete, and the memory bound."""

from __future__ import annotations

import csv
import json
import math
import re
import tracemalloc

import numpy as np
import pytest

from conftest import run_main
from quadfl.cli import main
from quadfl.errors import ScenarioError
from quadfl.log import ATTITUDE_ARRAYS, LOG_ARRAYS, ExitStatus, SimLog, load_log
from quadfl.model.kinematics import euler_jacobian, rotation_matrix
from quadfl.scenario.format import load_scenario
from quadfl.sim.metrics import LOST_TRACK_LIMIT, SETTLE_FLOOR, format_summary, position_settling_time, summarize
from quadfl.sim.run.simulate import RUN_BYTES_PER_ROW, check_run_memory, estimate_run_bytes, simulate
from quadfl.studies.compare import summarize_run

EPS = np.finfo(float).eps

WEAK_IRIS = """
name = "weak-iris"
description = "Iris whose rotors give at most 1 N each: 4 N < m g = 14.7 N, it cannot hover."
duration = 6.0
dt = 0.001
gains = "CG1"
engine = "mujoco"
[vehicle]
preset = "iris"
[realism]
rotor_limits = [0.0, 1.0]
[initial]
position = [0.0, 0.0, 2.0]
[reference]
x = "0"
y = "0"
z = "2"
yaw = "0"
"""

# A user controller (FILE.py:CLASS) that holds no gains, with a switch for each failure under test.
CONTROLLER = '''
import warnings
import numpy as np
from quadfl.control.api import Command


class Hover:
    """Commands the hover split; MODE picks a failure (see the tests)."""

    name = "hover"
    MODE = "ok"

    def __init__(self, params, gains):
        self.params = params
        if self.MODE == "warn-then-fail":
            np.float64(1e308) * 10.0  # numpy's RuntimeWarning: overflow
            warnings.warn("a user warning before the failure")
            raise RuntimeError("cannot build")
        if self.MODE == "warn":
            np.float64(1e308) * 10.0

    def reset(self):
        pass

    def step(self, t, state, ref, dt):
        f = np.array(self.params.hover_forces, float)
        thrust, torque = float(f.sum()), np.zeros(3)
        if t >= 0.05 and self.MODE == "huge":
            f[0] = 1e30  # finite, but MuJoCo's accelerations blow up (its CTRL/QACC warning)
        if t >= 0.05 and self.MODE == "nan-thrust":
            thrust = float("nan")
        if t >= 0.05 and self.MODE == "inf-torque":
            torque = np.array([0.0, np.inf, 0.0])
        return Command(rotor_forces=f, thrust=thrust, torque=torque)


class WarnThenFail(Hover):
    MODE = "warn-then-fail"


class Warn(Hover):
    MODE = "warn"


class Huge(Hover):
    MODE = "huge"


class NanThrust(Hover):
    MODE = "nan-thrust"


class InfTorque(Hover):
    MODE = "inf-torque"
'''


@pytest.fixture()
def ctrl_file(tmp_path):
    path = tmp_path / "ctrl.py"
    path.write_text(CONTROLLER)
    return path


def _main(capsys, *args: str) -> tuple[int, str, str]:
    code = main(list(args))
    out = capsys.readouterr()
    return code, out.out, out.err


# ---- saturation in the files and the summary ----------------------------------------------------


def test_applied_forces_and_saturated_round_trip_npz_and_csv(tmp_path, capsys):
    out, csv_path = tmp_path / "iris.npz", tmp_path / "iris.csv"
    code, stdout, err = _main(
        capsys, "run", "iris-step", "--duration", "1.0", "--quiet", "--out", str(out), "--csv", str(csv_path)
    )
    assert code == 0, err
    ref = simulate(load_scenario("iris-step").with_overrides(duration=1.0))  # what the run had in memory
    sat = ref.arrays["saturated"]
    assert sat.dtype == bool and 0 < sat.sum() < len(sat)  # the step saturates for ~0.7 s of this second
    # .npz: the same arrays, bit for bit, saturated as bool
    log = load_log(out)
    for name in (*LOG_ARRAYS, "applied_forces", "saturated", *ATTITUDE_ARRAYS):
        np.testing.assert_array_equal(log.arrays[name], ref.arrays[name], err_msg=name)
    assert log.arrays["saturated"].dtype == bool
    assert np.all(log.applied_forces <= 7.0664 + 1e-12) and np.all(log.applied_forces >= 0.0)
    assert np.any(log.rotor_forces > 7.0664)  # the command was beyond the limits, the rotors were not
    # CSV: one column per rotor and a saturated column; csv writes repr(float), which round-trips exactly
    lines = csv_path.read_text().splitlines()
    assert json.loads(lines[0][2:])["status"] == "completed"
    rows = list(csv.DictReader(lines[1:]))
    assert len(rows) == log.n
    applied = np.array([[float(r[f"applied_forces_{i}"]) for i in range(1, 5)] for r in rows])
    np.testing.assert_array_equal(applied, ref.arrays["applied_forces"])
    np.testing.assert_array_equal(np.array([float(r["saturated"]) for r in rows]) == 1.0, sat)
    quat = np.array([[float(r[f"quaternion_{c}"]) for c in "wxyz"] for r in rows])
    np.testing.assert_array_equal(quat, ref.arrays["quaternion"])


def test_old_logs_without_optional_arrays_still_load(tmp_path):
    """A log written before the optional arrays existed: read, and its quaternion/body rate derived."""
    log = simulate(load_scenario("sim1").with_overrides(duration=0.05, engine="analytic"))
    old = tmp_path / "old.npz"
    np.savez(old, metadata=np.array(json.dumps(log.metadata)), **{k: log.arrays[k] for k in LOG_ARRAYS})
    back = load_log(old)
    assert "applied_forces" not in back.arrays and "saturated" not in back.arrays
    np.testing.assert_array_equal(back.quaternion, log.quaternion)
    np.testing.assert_array_equal(back.body_rate, log.body_rate)
    bad = tmp_path / "bad.npz"  # a saturated array that is not bool is refused (one line)
    np.savez(
        bad,
        metadata=np.array(json.dumps(log.metadata)),
        saturated=np.zeros(log.n),
        **{k: log.arrays[k] for k in LOG_ARRAYS},
    )
    with pytest.raises(Exception, match="saturated.*not bool"):
        load_log(bad)


def test_summary_shows_applied_range_and_time_in_saturation(capsys):
    code, stdout, _ = _main(capsys, "run", "iris-step", "--duration", "1.0", "--quiet")
    assert code == 0
    log = simulate(load_scenario("iris-step").with_overrides(duration=1.0))
    steps = int(log.saturated[:-1].sum())  # row k is applied over [t_k, t_k + dt); the last row never
    assert steps > 0
    line = next(ln for ln in stdout.splitlines() if "rotor forces applied" in ln)
    lo, hi, t_sat, n_sat, n_all = re.search(
        r"applied:\s+(\S+) \.\. (\S+) N, saturated (\S+) s \((\d+) of (\d+) steps\)", line
    ).groups()
    assert float(lo) == pytest.approx(log.applied_forces.min(), abs=1e-12)
    assert float(hi) == pytest.approx(7.07, abs=0.005)  # the iris rotors' 7.0664 N, to 3 digits
    assert int(n_sat) == steps and int(n_all) == log.n - 1
    assert float(t_sat) == pytest.approx(steps * 0.001, rel=1e-3)
    cmd = next(ln for ln in stdout.splitlines() if "rotor forces commanded" in ln)
    assert float(re.search(r"\.\. (\S+) N", cmd).group(1)) == pytest.approx(log.rotor_forces.max(), rel=5e-3)


def test_forces_printed_to_significant_digits_on_a_crazyflie():
    """A 28 g vehicle hovers on 0.0687 N per rotor: the summary must not read 0.1 / 0.0."""
    log = simulate(load_scenario("crazyflie-circle").with_overrides(duration=0.2, engine="analytic"))
    text = format_summary(log)
    m = re.search(r"commanded: (\S+) \.\. (\S+) N", text)
    lo, hi = float(m.group(1)), float(m.group(2))
    assert lo == pytest.approx(log.rotor_forces.min(), rel=5e-3) and hi == pytest.approx(
        log.rotor_forces.max(), rel=5e-3
    )
    assert 0.01 < lo < 0.1 and "0.0 " not in text.split("commanded:")[1].split("\n")[0]


# ---- one settling time ----------------------------------------------------------------------------


def test_settling_time_of_a_run_starting_on_its_reference(capsys):
    """suite-helix starts on its reference (|e_p(0)| = 0): 2 % of 0 is no band, the floor is. Every
    command gives the same, finite value, the time after the last sample outside 2 cm."""
    sc = load_scenario("suite-helix").with_overrides(duration=8.0, engine="analytic")
    log = simulate(sc)
    err = np.linalg.norm(log.position_error, axis=1)
    assert err[0] == 0.0 and err.max() > 10 * SETTLE_FLOOR  # it leaves the band, then settles
    by_hand = log.t[np.nonzero(err > SETTLE_FLOOR)[0][-1] + 1]
    settle = position_settling_time(log)
    assert math.isfinite(settle) and settle == by_hand and 1.0 < settle < 8.0
    assert summarize_run("suite-helix", "paper", log).settling_time == settle  # compare
    assert summarize(log).settling_time == settle
    code, stdout, _ = _main(capsys, "run", "suite-helix", "--duration", "8", "--engine", "analytic", "--quiet")
    assert code == 0 and f"settling time (2 %, 2 cm floor) {settle:.2f} s" in stdout  # run
    # A failed run has no settling time (it settled only while it flew)
    failed = SimLog(arrays=dict(log.arrays), metadata=dict(log.metadata, status="diverged"))
    assert math.isnan(position_settling_time(failed))


def test_failed_run_summary_gives_one_failure_time_and_no_nan(capsys):
    """suite-loop: the paper's law goes singular as theta passes 90 deg. The summary's status line and
    the failure line name the same time, the step the law refused (one dt after the log's last row,
    which is the last state it could fly), and a run without a settling time says so in words."""
    code, stdout, stderr = _main(capsys, "run", "suite-loop", "--duration", "1.2", "--quiet")
    assert code == 1
    head = stdout.splitlines()[0]
    failed = [ln for ln in stderr.splitlines() if ln.startswith("quadfl: run failed: ")]
    assert len(failed) == 1
    t_head = re.search(r": singular at t = ([0-9.]+) s$", head).group(1)
    t_fail = re.search(r"singular control law at t = ([0-9.]+) s", failed[0]).group(1)
    assert t_head == t_fail
    log = simulate(load_scenario("suite-loop").with_overrides(duration=1.2))
    assert log.metadata["failure_time"] == pytest.approx(log.t[-1] + log.metadata["dt"], abs=1e-12)
    assert float(t_head) == pytest.approx(log.metadata["failure_time"], abs=5e-5)  # printed to 4 decimals
    assert "settling time (2 %, 2 cm floor) not settled" in stdout and "nan" not in stdout
    # A log without the key (written by a batch, or before it was recorded): the message's time
    del log.metadata["failure_time"]
    assert f"singular at t = {t_fail} s" in format_summary(log)


# ---- lost track ------------------------------------------------------------------------------------


def test_vehicle_that_cannot_hover_loses_track_exit_1_with_partial_log(tmp_path):
    path, out = tmp_path / "weak.toml", tmp_path / "weak.npz"
    path.write_text(WEAK_IRIS)
    proc = run_main("run", str(path), "--quiet", "--out", str(out))
    assert proc.returncode == 1, proc.stderr
    last = proc.stderr.strip().splitlines()[-1]
    assert last.startswith("quadfl: run failed: lost track at t = ")
    assert "the vehicle cannot hover" in last and "4 N" in last and "14.71 N" in last  # 4 x 1 N < 1.5 kg x 9.81
    log = load_log(out)
    assert log.status is ExitStatus.DIVERGED and "lost track" in log.message
    assert 1 < log.n < 6001  # partial: it stopped when |e_p| passed the limit, well before 6 s
    err = np.linalg.norm(log.position_error, axis=1)
    # The last row kept is the last within the limit; the next one (not recorded) is beyond it. In free
    # fall at ~7 m/s^2 for ~3.7 s the error grows ~26 mm per step, so the last kept is within 0.1 m.
    assert err.max() <= LOST_TRACK_LIMIT and err[-1] > LOST_TRACK_LIMIT - 0.1
    assert np.all(log.saturated[:-1])  # every rotor at its 1 N ceiling throughout


def test_lost_track_in_the_python_loop_matches_the_compiled_criterion(ctrl_file, tmp_path):
    """A user controller (the Python held loop) on the same weak vehicle stops by the same criterion."""
    from quadfl.control import resolve_controller

    path = tmp_path / "weak.toml"
    path.write_text(WEAK_IRIS)
    sc = load_scenario(path)
    ctrl = resolve_controller(f"{ctrl_file}:Hover", sc.vehicle.params, sc.gains)
    limit = 5.0  # [m] the criterion's code is the same at any limit; 5 m is reached in ~1.2 s (fast)
    log = simulate(sc, controller=ctrl, max_position_error=limit)
    assert log.status is ExitStatus.DIVERGED and log.message.startswith("lost track at t = ")
    assert "the vehicle cannot hover" in log.message
    err = np.linalg.norm(log.position_error, axis=1)
    assert err.max() <= limit < err[-1] + 0.1
    assert simulate(sc.with_overrides(duration=0.3), controller=ctrl).status is ExitStatus.COMPLETED  # no limit


# ---- quaternion and body rate ----------------------------------------------------------------------


def _quat_to_matrix(q: np.ndarray) -> np.ndarray:
    """R of a unit quaternion (w, x, y, z), written out here (not quadfl's code)."""
    w, x, y, z = np.moveaxis(q, -1, 0)
    return np.stack(
        [
            np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)], -1),
            np.stack([2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)], -1),
            np.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], -1),
        ],
        -2,
    )


@pytest.mark.parametrize("engine", ["analytic", "mujoco"])
def test_quaternion_and_body_rate_are_the_kinematics_of_the_attitude(engine):
    log = simulate(load_scenario("iris-step").with_overrides(duration=1.0, engine=engine))
    q, w = log.quaternion, log.body_rate
    assert q.shape == (log.n, 4) and w.shape == (log.n, 3)
    # A unit quaternion with w >= 0 whose rotation is R(alpha) = Rx Ry Rz: a handful of products of
    # sines and cosines per entry, each rounded once: 1e-14 is ~45 eps.
    np.testing.assert_allclose(np.linalg.norm(q, axis=1), 1.0, atol=1e-14)
    assert np.all(q[:, 0] >= 0)
    np.testing.assert_allclose(_quat_to_matrix(q), rotation_matrix(log.attitude), atol=1e-14)
    # omega_B = J(alpha) alpha' (eq. 2): three products per component, |alpha'| <= a few rad/s here.
    np.testing.assert_allclose(w, np.einsum("nij,nj->ni", euler_jacobian(log.attitude), log.attitude_rate), atol=1e-13)
    assert np.abs(w).max() > 0.5 and np.degrees(np.abs(log.attitude[:, :2]).max()) > 20  # a tilting run


def test_mujoco_log_quaternion_and_body_rate_match_mujoco_itself():
    """Replay the logged rotor forces on a fresh MuJoCo plant (deterministic: the same positions bit for
    bit) and read its free joint: qpos[3:7] and qvel[3:6] must equal the log's quaternion (up to
    sign: q and -q are one rotation) and body rate."""
    from quadfl.sim.plant import make_mujoco_plant

    sc = load_scenario("sim1").with_overrides(duration=0.5)
    log = simulate(sc, "mujoco")
    plant = make_mujoco_plant(sc.dt, sc.plant_vehicle)
    plant.reset(sc.initial)
    dq = dw = 0.0
    for k in range(log.n):
        np.testing.assert_array_equal(plant.data.qpos[:3], log.position[k])  # the replay is the run
        q, w = plant.data.qpos[3:7], plant.data.qvel[3:6]
        dq = max(dq, np.abs(np.sign(q @ log.quaternion[k]) * q - log.quaternion[k]).max())
        dw = max(dw, np.abs(w - log.body_rate[k]).max())
        plant.step(log.rotor_forces[k])
    # The log went quaternion -> Euler (atan2, asin) -> quaternion, and omega -> J^-1 omega -> J alpha':
    # ~10 roundings each, amplified by 1/cos(theta) ~ 1 (|theta| < 2 deg) and |omega| <= 1.4 rad/s:
    # ~10 eps ~ 2e-15. 1e-14 leaves a factor 5 and still fails for any real mistake (a sign, an axis).
    assert np.degrees(np.abs(log.attitude[:, :2]).max()) > 10 and np.abs(log.body_rate).max() > 1.0
    assert dq < 1e-14 and dw < 1e-14, (dq, dw)


# ---- heading error -------------------------------------------------------------------------------


def _log_with_attitude(attitude, ref_yaw) -> SimLog:
    n = len(attitude)
    arrays = {name: np.zeros((n, *shape)) for name, (shape, _) in LOG_ARRAYS.items()}
    arrays["t"] = np.arange(n) * 0.01
    arrays["attitude"] = np.asarray(attitude, float)
    arrays["ref_yaw"] = np.asarray(ref_yaw, float)
    return SimLog(arrays=arrays, metadata={"dt": 0.01})


def test_heading_error_equals_yaw_error_at_zero_tilt_and_differs_at_tilt():
    psi = np.array([0.3, -2.0, 3.0, math.pi, 1.0])
    ref = np.array([0.1, 2.0, -3.0, 0.0, 1.0 + math.pi])
    level = _log_with_attitude(np.stack([np.zeros(5), np.zeros(5), psi], -1), ref)
    # zero tilt: heading = psi, so the heading error is psi - psi_r wrapped to (-pi, pi]
    expected = np.array([0.2, -4.0 + 2 * math.pi, 6.0 - 2 * math.pi, math.pi, math.pi])
    np.testing.assert_allclose(level.heading_error, expected, atol=1e-12)
    assert level.heading_error[3] == pytest.approx(math.pi) and level.heading_error[4] == pytest.approx(math.pi)
    # phi = theta = 45 deg, psi = psi_r = 0: body x = R e_x = (cos th, sin th sin phi, -sin th cos phi)
    # = (1/sqrt 2, 1/2, -1/2); projected on the horizontal plane its angle is atan2(1/2, 1/sqrt 2)
    # = atan(1/sqrt 2) = 0.6154797 rad, while psi - psi_r = 0.
    tilted = _log_with_attitude([[math.pi / 4, math.pi / 4, 0.0]], [0.0])
    assert tilted.yaw_error[0] == 0.0
    assert tilted.heading_error[0] == pytest.approx(math.atan(1 / math.sqrt(2)), abs=1e-15)
    assert tilted.heading_error[0] == pytest.approx(0.6154797, abs=1e-7)
    # roll alone, R = Rx(phi) Rz(psi): body x = (cos psi, sin psi cos phi, sin psi sin phi), heading
    # atan2(sin psi cos phi, cos psi) = atan(tan(0.4) cos(0.7)) = 0.31276 rad, not psi = 0.4
    roll = _log_with_attitude([[0.7, 0.0, 0.4]], [0.1])
    assert roll.heading_error[0] == pytest.approx(math.atan(math.tan(0.4) * math.cos(0.7)) - 0.1, abs=1e-15)
    assert roll.heading_error[0] == pytest.approx(0.31276 - 0.1, abs=1e-5) and roll.yaw_error[0] == pytest.approx(0.3)


def test_summary_prints_heading_error_and_names_no_gains_for_a_controller_without_them(ctrl_file, capsys):
    code, stdout, err = _main(
        capsys,
        "run",
        "sim1",
        "--duration",
        "0.1",
        "--quiet",
        "--controller",
        f"{ctrl_file}:Hover",
        "--out",
        str(ctrl_file.parent / "h.npz"),
    )
    assert code == 0, err
    assert "heading error: final" in stdout and "controller hover" in stdout and "gains" not in stdout
    assert "gains" not in load_log(ctrl_file.parent / "h.npz").metadata
    code, stdout, _ = _main(capsys, "run", "sim1", "--duration", "0.1", "--quiet")
    assert code == 0 and "gains CG1" in stdout  # the paper's law flies with CG1


# ---- warnings and MuJoCo's log -------------------------------------------------------------------


def test_warnings_never_precede_the_error_line(ctrl_file, tmp_path):
    proc = run_main("run", "sim1", "--duration", "0.1", "--controller", f"{ctrl_file}:WarnThenFail", cwd=tmp_path)
    assert proc.returncode == 2, proc.stderr
    lines = [ln for ln in proc.stderr.splitlines() if ln.strip()]
    assert lines[0].startswith("quadfl: error:") and len(lines) == 1, proc.stderr
    assert "cannot build" in lines[0] and "RuntimeWarning" in lines[0]  # folded into the one line


def test_warnings_of_a_successful_run_follow_its_output(ctrl_file, capsys):
    code, stdout, err = _main(
        capsys, "run", "sim1", "--duration", "0.05", "--quiet", "--controller", f"{ctrl_file}:Warn"
    )
    assert code == 0 and stdout.startswith("paper-sim1 on mujoco")
    assert err.strip().splitlines()[-1].startswith("quadfl: warning: RuntimeWarning: overflow")


def test_diverging_mujoco_run_writes_no_mujoco_log_and_folds_its_warning(ctrl_file, tmp_path):
    proc = run_main(
        "run",
        "sim1",
        "--duration",
        "0.2",
        "--quiet",
        "--controller",
        f"{ctrl_file}:Huge",
        "--out",
        str(tmp_path / "h.npz"),
        cwd=tmp_path,
    )
    assert proc.returncode == 1, proc.stderr
    assert not (tmp_path / "MUJOCO_LOG.TXT").exists()
    lines = [ln for ln in proc.stderr.splitlines() if ln.strip()]
    assert all(ln.startswith("quadfl: ") for ln in lines), proc.stderr  # no bare "WARNING: ..." of MuJoCo
    assert (
        lines[-1].startswith("quadfl: run failed: diverged at t = ") and "MuJoCo: Nan, Inf or huge value" in lines[-1]
    )
    assert "MuJoCo: Nan, Inf or huge value" in load_log(tmp_path / "h.npz").message


# ---- non-finite logs never complete ------------------------------------------------------------------


@pytest.mark.parametrize("cls, name", [("NanThrust", "thrust"), ("InfTorque", "torque")])
def test_non_finite_commands_in_the_log_end_the_run(ctrl_file, capsys, cls, name):
    """Finite rotor forces with a NaN thrust or an inf torque: the run must not complete. simulate()
    checks its log itself (the controller here is the bare class, not wrapped by the CLI's loader)."""
    from quadfl.control.loader import load_controller_class
    from quadfl.model.params import PAPER_PARAMS

    sc = load_scenario("sim1").with_overrides(duration=0.2)
    bare = load_controller_class(f"{ctrl_file}:{cls}", "--controller")(params=PAPER_PARAMS, gains=None)
    log = simulate(sc, controller=bare)
    assert log.status is ExitStatus.DIVERGED and f"non-finite {name} at t = 0.0500 s" in log.message
    # the rows before the first non-finite one: all finite (thrust_rate is NaN throughout: no u')
    assert log.n == 50 and all(np.all(np.isfinite(log.arrays[k])) for k in LOG_ARRAYS if k != "thrust_rate")
    code, _, err = _main(capsys, "run", "sim1", "--duration", "0.2", "--quiet", "--controller", f"{ctrl_file}:{cls}")
    assert code == 1 and "non-finite" in err and name in err and "t = 0.0500 s" in err


# ---- memory bound ----------------------------------------------------------------------------------


def test_a_run_too_big_for_memory_is_refused_before_it_starts(capsys, monkeypatch):
    import dataclasses

    import quadfl.scenario.memory as M

    # 1.5e7 steps: a 4.15 GiB log, beyond what load_log reads back (4 GiB). (Built with replace():
    # with_overrides would first check the reference at all 1.5e7 sample times, ~10 s.)
    huge = dataclasses.replace(load_scenario("sim1"), duration=15000.0)
    assert huge.n_steps == 15_000_000
    with pytest.raises(
        ScenarioError,
        match=r"duration: 15000 s at dt = 0.001 s is 15000000 steps, whose log would "
        r"take 4\.15 GiB, more than the 4 GiB",
    ):
        simulate(huge)
    # Within that, but more than half the memory available now: refused with the estimate, one line,
    # exit 2, before any allocation (the run would take ~110 MB; pretend 100 MiB are available).
    monkeypatch.setattr(M, "available_bytes", lambda: 100 * 2**20)
    code = main(["run", "sim1", "--duration", "100", "--quiet"])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and len(err) == 1, err
    assert re.match(
        r"quadfl: error: duration: 100 s at dt = 0.001 s is 100000 steps, which needs about 0\.102 GiB "
        r"of memory \(1100 B per step\), more than 50% of the 0\.0977 GiB available",
        err[0],
    ), err[0]
    monkeypatch.setattr(M, "available_bytes", lambda: 4 * 2**30)
    check_run_memory(load_scenario("sim1").with_overrides(duration=100.0))  # fits


def test_memory_estimate_bounds_the_measured_peak(tmp_path):
    """The per-step constant is above the peak a run (with its summary and .npz) really takes. (The
    CSV is written in blocks of rows: a fixed few MB, whatever the length.)"""
    sc = load_scenario("sim1").with_overrides(duration=20.0, engine="analytic")  # continuous: the largest
    simulate(sc.with_overrides(duration=0.01))  # kernels loaded outside the measurement
    tracemalloc.start()
    try:
        base = tracemalloc.get_traced_memory()[0]
        log = simulate(sc)
        format_summary(log)
        log.save(tmp_path / "m.npz")
        peak = tracemalloc.get_traced_memory()[1] - base
    finally:
        tracemalloc.stop()
    assert log.n == 20001
    # measured ~900 B per row; the constant must bound it, and not by more than a factor 2 (useful)
    assert peak < estimate_run_bytes(sc.n_steps) < 2 * peak, (peak / log.n, RUN_BYTES_PER_ROW)


# ---- fixes found when the pieces met --------------------------------------------------------------

PLANT_MISMATCH = """
name = "plant-mismatch"
duration = 0.3
dt = 0.001
gains = "CG1"
engine = "analytic"
[plant]
mass = 2.2
[initial]
position = [0.0, 0.0, 1.0]
[reference]
x = "0"
y = "0"
z = "1"
yaw = "0"
"""


def test_a_plant_mismatch_on_the_continuous_analytic_loop_completes_with_applied_equal_to_commanded(tmp_path):
    """The continuous loop (no realism toggles) has no clipping or lag: what the rotors produce is the
    command, exactly. Its kernel does not fill the applied-force columns, which once read as NaN and
    ended every such run as diverged."""
    path = tmp_path / "plant.toml"
    path.write_text(PLANT_MISMATCH)
    log = simulate(load_scenario(path))
    assert log.status is ExitStatus.COMPLETED, log.message
    assert log.metadata["control"] == "continuous"
    np.testing.assert_array_equal(log.applied_forces, log.rotor_forces)
    assert not log.saturated.any()
    # the mismatch is real: a 10 % heavier plant sags below the reference (eq. 15 with a mass error)
    assert log.position[-1, 2] < 1.0 - 1e-3


def test_a_sweep_flies_the_scenario_own_controller_with_its_options_and_names_no_gains(tmp_path):
    """A scenario whose [controller] is a user class without gains: a sweep of it flies that class
    (not the paper's law), passes the table's options, and its metadata claims no gains."""
    (tmp_path / "ctrl.py").write_text(
        CONTROLLER.replace(
            "def __init__(self, params, gains):", "def __init__(self, params, scale=1.0):\n        self.scale = scale"
        )
    )
    (tmp_path / "s.toml").write_text(
        PLANT_MISMATCH.replace('gains = "CG1"\n', "").replace("[plant]\nmass = 2.2\n", "")
        + '[controller]\nname = "ctrl.py:Hover"\noptions = { scale = 2.0 }\n'
    )
    (tmp_path / "spec.toml").write_text(
        'scenario = "s.toml"\nn = 3\nduration = 0.05\n[vary]\n"plant.mass" = { uniform = [1.9, 2.1] }\n'
    )
    from quadfl.studies.sweep import load_spec, make_sweep_controller, run_sweep, sweep_metadata

    spec = load_spec(tmp_path / "spec.toml")
    ctrl = make_sweep_controller(spec.controller_ref, spec.scenario)
    assert getattr(ctrl, "inner", ctrl).scale == 2.0
    res = run_sweep(spec, threads=1)
    md = sweep_metadata(res)
    assert md["controller"].endswith("ctrl.py:Hover") and "gains" not in json.dumps(md)
    assert list(res.columns["status"]) == ["completed"] * 3

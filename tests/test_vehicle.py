"""Any vehicle: presets, generated and imported MJCF, the generalised eqs. (1), (3), (7).

Three vehicles besides the paper's are exercised: the presets (a Crazyflie-class micro quad with a
full inertia tensor, an Iris-class X frame with unequal arms), an imported X frame with unequal arms,
its COM 5 cm above the body origin and products of inertia, and an imported wrench-actuated micro
quad (a body thrust plus three body moments, as MuJoCo Menagerie's Crazyflie is built). What proves
the importer is physics: under the same held commands MuJoCo and the analytic eqs. (3)-(4) with the
imported mass, COM, tensor and B agree to RK4 precision, and the gap falls ~16x when dt halves.
"""

from __future__ import annotations

import math
from dataclasses import replace
from pathlib import Path

import mujoco
import numpy as np
import pytest

from conftest import run_main, run_script
from quadfl.errors import ScenarioError
from quadfl.model.params import PAPER_PARAMS
from quadfl.model.vehicle import PAPER_VEHICLE, PRESETS, import_mjcf, parse_vehicle
from quadfl.scenario.format import load_scenario, parse_scenario
from quadfl.sim.plant import held_command_gap
from quadfl.sim.run.simulate import simulate

EXAMPLES = Path(__file__).resolve().parents[1] / "examples" / "vehicles"
# An X frame with unequal arms (front 0.20 m, rear 0.18 m off the x axis), its COM 5 cm above the
# body origin and products of inertia; air density set and a floor geom (quadfl turns both off).
XFRAME = (EXAMPLES / "xframe.xml").read_text()
XFRAME_COM = np.array([0.0, 0.0, 0.05])
XFRAME_I = np.array([[0.02, 0.002, -0.001], [0.002, 0.03, 0.0015], [-0.001, 0.0015, 0.045]])
XFRAME_ROTORS = np.array([[0.12, -0.20, 0.0], [-0.15, -0.18, 0.0], [-0.15, 0.18, 0.0], [0.12, 0.20, 0.0]])
XFRAME_YAW = np.array([-0.02, 0.02, -0.02, 0.02])

# Wrench-actuated micro quad, built like MuJoCo Menagerie's Crazyflie 2 (cf2.xml): one site, a body
# thrust actuator and three body-moment actuators, all with ctrlrange.
MICRO = (EXAMPLES / "micro-wrench.xml").read_text()


def _write(tmp_path, name: str, text: str):
    path = tmp_path / f"{name}.xml"
    path.write_text(text)
    return path


@pytest.fixture(scope="module")
def vehicles(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("mjcf")
    return {
        "paper": PAPER_VEHICLE,
        "crazyflie": parse_vehicle({"preset": "crazyflie"}),
        "iris": parse_vehicle({"preset": "iris"}),
        "hummingbird": parse_vehicle({"preset": "hummingbird"}),
        "xframe": import_mjcf(_write(tmp, "xframe", XFRAME)),
        "micro": import_mjcf(_write(tmp, "micro", MICRO)),
    }


# ---- generated models ------------------------------------------------------------------------


def _tensor(model: mujoco.MjModel, body: int) -> np.ndarray:
    R = np.zeros(9)
    mujoco.mju_quat2Mat(R, model.body_iquat[body])
    R = R.reshape(3, 3)
    return R @ np.diag(model.body_inertia[body]) @ R.T


def _wrench_columns(model: mujoco.MjModel, com_B: np.ndarray) -> np.ndarray:
    """ctrl -> (u, tau about the COM) as MuJoCo applies it: unit ctrl per actuator, gravity off, the
    free body at the origin with identity attitude; qfrc_actuator = (force_W, torque_B about the
    body origin), moved to the COM: tau_com = tau_origin - c x F."""
    data = mujoco.MjData(model)
    model = model.__copy__()
    model.opt.gravity[:] = 0.0
    cols = []
    for i in range(4):
        mujoco.mj_resetData(model, data)
        data.qpos[:] = [0, 0, 0, 1, 0, 0, 0]
        data.ctrl[i] = 1.0
        mujoco.mj_forward(model, data)
        f, tau = data.qfrc_actuator[:3].copy(), data.qfrc_actuator[3:6].copy()
        np.testing.assert_allclose(f[:2], 0.0, atol=1e-15)  # thrust along body z only
        cols.append([f[2], *(tau - np.cross(com_B, f))])
    return np.array(cols).T


@pytest.mark.parametrize("name", [n for n in PRESETS if n != "paper"])
def test_preset_models_match_their_parameters(name, vehicles):
    v = vehicles[name]
    p = v.params
    model = v.build_model(0.001)
    body = model.body("quad").id
    assert model.body_mass[body] == p.mass and mujoco.mj_getTotalmass(model) == pytest.approx(p.mass, rel=1e-15)
    # The tensor comes back from principal moments and axes: equal to rounding (1e-15 relative).
    np.testing.assert_allclose(_tensor(model, body), p.inertia, rtol=0, atol=1e-14 * np.abs(p.inertia).max())
    np.testing.assert_array_equal(model.body_ipos[body], p.com)
    for i in range(4):
        np.testing.assert_array_equal(model.site(f"thrust{i + 1}").pos, p.rotor_positions[i])
    np.testing.assert_allclose(_wrench_columns(model, p.com), p.mixer, rtol=0, atol=1e-15)
    assert np.linalg.matrix_rank(p.mixer) == 4
    assert np.all(model.geom_contype == 0) and model.opt.density == 0
    # the preset's published numbers are what the vehicle carries
    table = PRESETS[name]
    assert p.mass == table["mass"] and p.c == table["c"]
    np.testing.assert_array_equal(p.limits[:, 1], table["rotor_limits"][1])


def test_paper_preset_is_the_paper_model():
    assert parse_vehicle({"preset": "paper"}) is PAPER_VEHICLE
    assert PAPER_VEHICLE.params == PAPER_PARAMS and PAPER_VEHICLE.is_paper
    # an explicit table with Table 1's numbers on the '+' layout is the same vehicle
    v = parse_vehicle({"mass": 2.0, "inertia": [1.2416, 1.2416, 2.4832], "arm_length": 0.2, "c": 0.01, "frame": "plus"})
    assert v.params == PAPER_PARAMS
    np.testing.assert_array_equal(v.params.mixer, PAPER_PARAMS.mixer)


def test_x_frame_allocation_by_hand():
    l, c = 0.25, 0.015
    p = parse_vehicle({"mass": 1.0, "inertia": [0.01, 0.01, 0.018], "arm_length": l, "c": c, "frame": "x"}).params
    a = l / math.sqrt(2)
    # rotor 1 front-right (+a, -a), 2 back-right (-a, -a), 3 back-left (-a, +a), 4 front-left (+a, +a);
    # tau_x = y f, tau_y = -x f, tau_z = spin c f with the spins of eq. (1)
    expected = np.array([[1, 1, 1, 1], [-a, -a, a, a], [-a, a, a, -a], [-c, c, -c, c]])
    np.testing.assert_allclose(p.mixer, expected, rtol=1e-15, atol=1e-17)


# ---- imported models ------------------------------------------------------------------------------


def test_import_reads_mass_com_full_inertia_and_allocation(vehicles):
    v = vehicles["xframe"]
    p = v.params
    assert v.kind == "mjcf" and v.body == "frame" and len(v.mjcf_sha256) == 64
    assert p.mass == pytest.approx(1.2, rel=1e-15)
    np.testing.assert_allclose(p.com, XFRAME_COM, atol=1e-15)
    np.testing.assert_allclose(p.inertia, XFRAME_I, rtol=0, atol=1e-15)
    r = XFRAME_ROTORS - XFRAME_COM
    expected = np.array([np.ones(4), r[:, 1], -r[:, 0], XFRAME_YAW])  # (r - c) x k = (r_y, -r_x, 0)
    np.testing.assert_allclose(p.mixer, expected, rtol=0, atol=1e-15)
    np.testing.assert_allclose(_wrench_columns(v.build_model(0.001), p.com), p.mixer, rtol=0, atol=1e-15)
    assert p.rotor_limits is None
    assert any("fluid forces" in n and "contacts" in n for n in v.notices)
    model = v.build_model(0.001)
    assert model.opt.density == 0 and model.opt.disableflags & mujoco.mjtDisableBit.mjDSBL_CONTACT
    assert model.opt.integrator == mujoco.mjtIntegrator.mjINT_RK4


def test_import_combines_child_bodies_by_the_parallel_axis_theorem(tmp_path):
    """A welded payload: subtree mass, COM and the tensor about the combined COM, computed by hand."""
    text = XFRAME.replace(
        '<site name="r1"',
        '<body name="payload" pos="0.03 0.01 -0.08">'
        '<inertial pos="0 0 0" mass="0.3" diaginertia="0.001 0.002 0.0015"/></body>\n      <site name="r1"',
    )
    p = import_mjcf(_write(tmp_path, "payload", text)).params
    m1, c1, m2, c2 = 1.2, XFRAME_COM, 0.3, np.array([0.03, 0.01, -0.08])
    com = (m1 * c1 + m2 * c2) / (m1 + m2)

    def shift(m, d):
        return m * (d @ d * np.eye(3) - np.outer(d, d))

    I = XFRAME_I + shift(m1, c1 - com) + np.diag([0.001, 0.002, 0.0015]) + shift(m2, c2 - com)
    assert p.mass == pytest.approx(1.5, rel=1e-15)
    np.testing.assert_allclose(p.com, com, atol=1e-15)
    np.testing.assert_allclose(p.inertia, I, rtol=0, atol=1e-15)


def test_wrench_actuated_import(vehicles):
    v = vehicles["micro"]
    p = v.params
    np.testing.assert_allclose(p.mixer, np.diag([1.0, -1e-5, -1e-5, -1e-5]), rtol=0, atol=1e-20)
    np.testing.assert_array_equal(p.limits, [[0, 0.35], [-1, 1], [-1, 1], [-1, 1]])
    np.testing.assert_allclose(p.hover_forces, [0.027 * 9.81, 0, 0, 0], atol=1e-15)


REFUSED = {
    # same-spin rotors 1 and 2 on one edge of the '+' frame: tau_z = (c / l)(tau_x + tau_y)
    # (symmetric arms: tau_z = (c / a) tau_x, yaw tied to roll)
    "same-spin edge": (
        XFRAME.replace("0.12 -0.20 0", "0.15 -0.15 0")
        .replace("-0.15 -0.18 0", "-0.15 -0.15 0")
        .replace("-0.15 0.18 0", "-0.15 0.15 0")
        .replace("0.12 0.20 0", "0.15 0.15 0")
        .replace('name="m2" site="r2" gear="0 0 1 0 0 0.02"', 'name="m2" site="r2" gear="0 0 1 0 0 -0.02"')
        .replace('name="m3" site="r3" gear="0 0 1 0 0 -0.02"', 'name="m3" site="r3" gear="0 0 1 0 0 0.02"'),
        "rank 3 < 4",
    ),
    "second free body": (
        XFRAME.replace(
            "</worldbody>",
            '<body name="box" pos="2 0 1"><freejoint/>'
            '<inertial pos="0 0 0" mass="1" diaginertia="1 1 1"/></body></worldbody>',
        ),
        "2 free bodies",
    ),
    "sideways thrust": (
        XFRAME.replace('name="m2" site="r2" gear="0 0 1 0 0 0.02"', 'name="m2" site="r2" gear="1 0 0 0 0 0.02"'),
        "off the body z axis",
    ),
    "three actuators": (XFRAME.replace('<general name="m4" site="r4" gear="0 0 1 0 0 0.02"/>', ""), "3 actuators"),
    "hinge joint": (
        XFRAME.replace(
            '<site name="r1"',
            '<body name="prop"><joint type="hinge"/>'
            '<inertial pos="0 0 0" mass="0.01" diaginertia="1e-5 1e-5 1e-5"/></body>\n      <site name="r1"',
        ),
        "besides the free joint",
    ),
}


@pytest.mark.parametrize("case", list(REFUSED))
def test_refused_models_get_one_line(case, tmp_path):
    text, expected = REFUSED[case]
    with pytest.raises(ScenarioError, match=expected) as info:
        import_mjcf(_write(tmp_path, "bad", text))
    assert "\n" not in str(info.value)
    if case == "same-spin edge":
        assert "cannot be commanded independently" in str(info.value) and "tau_z" in str(info.value)


def test_refused_model_on_the_command_line(tmp_path):
    _write(tmp_path, "bad", REFUSED["same-spin edge"][0])
    (tmp_path / "s.toml").write_text(
        'name = "bad"\nduration = 0.1\ndt = 0.001\ngains = "CG1"\n[vehicle]\nmjcf = "bad.xml"\n'
        '[initial]\nposition = [0, 0, 1]\n[reference]\nx = "0"\ny = "0"\nz = "1"\nyaw = "0"\n'
    )
    proc = run_main("run", str(tmp_path / "s.toml"), "--quiet")
    assert proc.returncode == 2
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("quadfl: error: vehicle.mjcf:") and "rank 3" in lines[0]


@pytest.mark.parametrize(
    "table, expected",
    [
        ({"preset": "nope"}, "vehicle.preset: unknown preset"),
        ({"mass": 1.0}, "vehicle.inertia: missing"),
        ({"mass": -1.0, "inertia": [1, 1, 1]}, "vehicle.mass: must be positive"),
        (
            {"mass": 1.0, "inertia": [[1, 0.5, 0], [0, 1, 0], [0, 0, 1]]},
            "vehicle.inertia: the 3 x 3 inertia tensor must be symmetric",
        ),
        ({"mass": 1.0, "inertia": [1, 1, 3]}, "violate I1 \\+ I2 >= I3"),
        ({"mass": 1.0, "inertia": [1, 1, 1], "frame": "h"}, "vehicle.frame"),
        ({"mass": 1.0, "inertia": [1, 1, 1], "rotor_spin": [1, 1, 1, 1]}, "rank 3 < 4"),
        ({"mass": 1.0, "inertia": [1, 1, 1], "rotor_limits": [1, 0]}, "vehicle.rotor_limits: need f_min < f_max"),
        ({"mass": 1.0, "inertia": [1, 1, 1], "rotor_positions": [[1, 0, 0]]}, "vehicle.rotor_positions"),
        ({"mass": 1.0, "inertia": [1, 1, 1], "wings": 2}, "vehicle.wings: unknown key"),
        ({"mjcf": "missing.xml"}, "vehicle.mjcf: no such file"),
    ],
)
def test_vehicle_table_errors(table, expected):
    with pytest.raises(ScenarioError, match=expected) as info:
        parse_vehicle(table)
    assert "\n" not in str(info.value)


# ---- cross-validation: MuJoCo against eqs. (1), (3), (4) with the vehicle's numbers ---------------------


def _held_gap(v, dt: float) -> np.ndarray:
    gap, warnings = held_command_gap(v, dt)
    assert warnings == 0
    return gap


@pytest.mark.parametrize("name", ["crazyflie", "iris", "xframe", "micro"])
def test_held_commands_mujoco_equals_analytic_to_rk4_order(name, vehicles):
    """Both plants are 4th order in dt, so their gap is RK4 truncation ~ C dt^4: at dt = 4 ms it is
    small against the motion (tens of degrees, metres), and halving dt divides it by ~2^4 = 16 (a
    mistake in mass, COM, tensor or B would leave an O(1) gap that does not shrink)."""
    v = vehicles[name]
    coarse, fine = _held_gap(v, 0.004), _held_gap(v, 0.002)
    assert coarse.max() < 1e-8, coarse  # measured 6e-10 (1e-11 for the micro quad)
    ratio = coarse.max() / fine.max()
    assert 10.0 < ratio < 25.0, (coarse, fine, ratio)


# ---- the paper's law on every vehicle ---------------------------------------------------------------


GENTLE = {  # r [m], omega [rad/s], gains: ramped circles that start at hover on the reference
    "crazyflie": (0.5, 1.0, "CG1"),
    "iris": (2.0, 0.8, "CG1"),
    "xframe": (1.0, 0.8, "CG1"),
    "micro": (0.2, 0.5, "CG2"),  # body moments are limited to 1e-5 N m: a soft law and a slow circle
}


def _gentle_scenario(name, v, duration: float, dt: float):
    r, w, gains = GENTLE[name]
    s = f"({w}*(t - 1 + exp(-t)))"
    data = {
        "name": f"{name}-gentle",
        "duration": duration,
        "dt": dt,
        "gains": gains,
        "initial": {"position": [r, 0.0, 1.0]},
        "reference": {"x": f"{r}*cos{s}", "y": f"{r}*sin{s}", "z": "1", "yaw": f"0.2*{s}"},
    }
    sc = parse_scenario(data)
    realism = sc.realism if v.params.rotor_limits is None else replace(sc.realism, rotor_limits=v.params.rotor_limits)
    return replace(sc, vehicle=v, realism=realism)


@pytest.mark.parametrize("name", ["crazyflie", "iris", "xframe", "micro"])
def test_paper_law_tracks_a_gentle_trajectory(name, vehicles):
    """Eq. (15) holds whatever the vehicle: started at hover on the reference, only the reference's
    own start (p_r'' != 0 at t = 0) excites the error, which decays with the closed-loop poles."""
    v = vehicles[name]
    log = simulate(_gentle_scenario(name, v, 12.0, 0.002), "mujoco")
    assert log.status.value == "completed", log.message
    err = np.linalg.norm(log.position - log.ref_position, axis=1)
    # CG1's slowest poles are -0.84 +- 0.84j (CG2's about half as fast): 12 s brings the start's
    # acceleration error (r omega / 1 s, up to 1.6 m/s^2) down to well under a centimetre, after a
    # peak position error of a few decimetres at most.
    assert err[-1] < 1e-2 and err.max() < 0.5, (err[-1], err.max())
    if v.params.rotor_limits is not None:
        assert not log.arrays["saturated"].any()  # within the actuator limits throughout


@pytest.mark.parametrize("name", ["crazyflie", "xframe"])
def test_closed_loop_engines_agree_to_first_order_in_dt(name, vehicles):
    """MuJoCo holds the command over each step, the continuous analytic loop does not: the gap is
    the O(dt) hold error, so it halves when dt halves (engine or vehicle mistakes would not shrink)."""
    v = vehicles[name]
    if v.params.rotor_limits is not None:
        v = replace(v, params=replace(v.params, rotor_limits=None))  # the continuous loop has no limits

    def gap(dt):
        sc = _gentle_scenario(name, v, 2.0, dt)
        a, b = simulate(sc, "mujoco"), simulate(sc, "analytic")
        assert b.metadata["control"] == "continuous"
        return np.abs(a.position - b.position).max()

    g1, g2 = gap(0.002), gap(0.001)
    assert g1 < 1e-2
    assert 1.6 < g1 / g2 < 2.5, (g1, g2)


def test_plant_table_mismatch_and_log_metadata(tmp_path, vehicles):
    _write(tmp_path, "xframe", XFRAME)
    text = (
        'name = "mismatch"\nduration = 1.0\ndt = 0.002\ngains = "CG1"\n'
        '[vehicle]\nmjcf = "xframe.xml"\n[plant]\nmjcf = "xframe.xml"\n'
        '[initial]\nposition = [1, 0, 1]\n[reference]\nx = "1"\ny = "0"\nz = "1"\nyaw = "0"\n'
    )
    (tmp_path / "m.toml").write_text(text)
    sc = load_scenario(tmp_path / "m.toml")
    assert sc.plant is not None and sc.plant_vehicle.params == sc.vehicle.params
    heavy = replace(sc.plant.params, mass=1.32)  # 10 % heavier plant than the controller's model
    log = simulate(sc, "mujoco", plant_params=heavy)
    md = log.metadata
    assert md["vehicle"]["kind"] == "mjcf" and md["vehicle"]["sha256"] == vehicles["xframe"].mjcf_sha256
    assert md["plant_params"]["mass"] == 1.32 and md["params"]["mass"] == pytest.approx(1.2)
    # a heavier plant sags below a hover reference the controller thinks it holds
    assert log.position[-1, 2] < 1.0 - 1e-3


@pytest.mark.parametrize("name", ["crazyflie-circle", "crazyflie-step", "iris-circle", "iris-step"])
def test_preset_builtins(name):
    sc = load_scenario(name)
    assert sc.vehicle.kind == "preset" and sc.realism.rotor_limits is not None
    log = simulate(sc.with_overrides(duration=2.0, dt=0.002), "mujoco")
    assert log.status.value == "completed", log.message
    saturated = log.arrays["saturated"].any()
    assert saturated == name.endswith("-step")  # the circles stay within the limits, the steps do not


def test_batch_equals_single_runs_on_an_imported_vehicle(tmp_path):
    """mujoco.batch on the imported X frame (COM offset, products of inertia) with per-actuator
    limits from a ctrlrange and sweepable plant entries: each simulation equals its single run bit
    for bit (the same model, read-out and law per simulation)."""
    from quadfl.sim.run.batch import case, simulate_batch

    text = XFRAME.replace('gear="0 0 1 0 0 0.02"/>', 'gear="0 0 1 0 0 0.02" ctrlrange="0 3.5"/>')
    _write(tmp_path, "xframe", text)
    (tmp_path / "s.toml").write_text(
        'name = "xb"\nduration = 0.3\ndt = 0.002\ngains = "CG1"\n[vehicle]\nmjcf = "xframe.xml"\n'
        '[initial]\nposition = [1, 0, 1]\n[reference]\nx = "cos(t)"\ny = "sin(t)"\nz = "1"\nyaw = "0.3*t"\n'
    )
    sc = load_scenario(tmp_path / "s.toml")
    lim = np.asarray(sc.realism.rotor_limits)
    np.testing.assert_array_equal(lim[[1, 3]], [[0, 3.5], [0, 3.5]])  # ctrlrange of rotors 2 and 4
    assert np.all(np.isinf(lim[[0, 2]]))  # rotors 1 and 3 unlimited
    ov = {
        "plant.mass": np.array([1.2, 1.3, 1.1]),
        "plant.Ixy": np.array([0.002, 0.0, 0.004]),
        "initial.position.z": np.array([1.0, 1.2, 0.9]),
    }
    res = simulate_batch(sc, overrides=ov)
    assert list(res.status) == ["completed"] * 3
    for i in range(3):
        sci, pp = case(sc, ov, i)
        single = simulate(sci, "mujoco", plant_params=pp)
        for name in ("position", "attitude", "rotor_forces"):
            np.testing.assert_array_equal(res.log(i).arrays[name], single.arrays[name], err_msg=name)
    assert res.arrays["saturated"][0].any()  # rotor 2 or 4 hits its 3.5 N ceiling (hover 2.94 N)


def test_cli_run_imported_vehicle_notice_log_and_video(tmp_path):
    """`quadfl run` on an imported MJCF: one notice line (fluid and contacts off), metadata with the
    file's hash, and `quadfl render` of the saved log draws the model's own geoms."""
    import hashlib
    import json

    import imageio_ffmpeg

    path = _write(tmp_path, "xframe", XFRAME)
    (tmp_path / "s.toml").write_text(
        'name = "xv"\nduration = 0.5\ndt = 0.002\ngains = "CG1"\n[vehicle]\nmjcf = "xframe.xml"\n'
        '[initial]\nposition = [1, 0, 1]\n[reference]\nx = "1"\ny = "0"\nz = "1.2"\nyaw = "0"\n'
    )
    log_path, video = tmp_path / "x.npz", tmp_path / "x.mp4"
    run = run_main("run", str(tmp_path / "s.toml"), "--quiet", "--out", str(log_path))
    assert run.returncode == 0, run.stderr
    notices = [line for line in run.stderr.splitlines() if line.startswith("quadfl: notice:")]
    assert len(notices) == 1 and "fluid forces" in notices[0] and "contacts" in notices[0]
    with np.load(log_path, allow_pickle=False) as f:
        md = json.loads(str(f["metadata"]))
    assert md["vehicle"]["sha256"] == hashlib.sha256(path.read_bytes()).hexdigest() and md["cross_validated"] is True
    ren = run_main("render", str(log_path), "--video", str(video), "--size", "320x240", "--fps", "10")
    assert ren.returncode == 0, ren.stderr
    frames, _ = imageio_ffmpeg.count_frames_and_secs(str(video))
    assert frames == 5


def test_keep_fluid_marks_the_run_not_cross_validated(tmp_path):
    _write(tmp_path, "xframe", XFRAME)
    v = parse_vehicle({"mjcf": "xframe.xml", "keep_fluid": True}, tmp_path)
    assert not v.cross_validated and v.notices == ()
    model = v.build_model(0.001)
    assert model.opt.density == pytest.approx(1.2)  # MuJoCo's fluid model stays on
    data = {
        "name": "kf",
        "duration": 0.1,
        "dt": 0.002,
        "gains": "CG1",
        "initial": {"position": [0, 0, 1]},
        "reference": {"x": "0", "y": "0", "z": "1", "yaw": "0"},
        "vehicle": {"mjcf": "xframe.xml", "keep_fluid": True},
    }
    log = simulate(parse_scenario(data, base_dir=tmp_path), "mujoco")
    assert log.metadata["cross_validated"] is False


@pytest.mark.parametrize("controller", ["small-angle", "se3", "pid"])
def test_every_baseline_flies_a_vehicle_with_a_full_inertia_tensor(controller):
    """The baselines get the vehicle's parameters (the Crazyflie preset's tensor has products of
    inertia, its B is the X layout's) and fly its gentle circle within the rotor limits."""
    from quadfl.control import resolve_controller

    sc = load_scenario("crazyflie-circle").with_overrides(duration=4.0, dt=0.002)
    log = simulate(sc, controller=resolve_controller(controller, sc.vehicle.params, sc.gains))
    assert log.status.value == "completed", log.message
    err = np.linalg.norm(log.position - log.ref_position, axis=1)
    assert err.max() < 0.2 and not log.arrays["saturated"].any()


def test_vehicle_crossval_script_checks_itself():
    proc = run_script("vehicle_crossval.py")
    assert proc.returncode == 0, proc.stdout + proc.stderr
    rows = proc.stdout.strip().splitlines()[1:]
    assert len(rows) == len(PRESETS) + 2 and not any("FAILED" in r for r in rows)


def test_with_vehicle_and_the_vehicle_option(tmp_path, capsys):
    """--vehicle flies a scenario (or the compare suite) on another vehicle; its actuator limits
    follow the vehicle unless [realism] set its own."""
    from quadfl.cli import main

    sc = load_scenario("sim2-cg1")
    iris = parse_vehicle({"preset": "iris"})
    flown = sc.with_vehicle(iris)
    assert flown.vehicle is iris and flown.realism.rotor_limits == iris.params.rotor_limits
    back = flown.with_vehicle(PAPER_VEHICLE)  # the vehicle's limits go with it
    assert back.realism.rotor_limits is None and back.vehicle is PAPER_VEHICLE
    own = replace(sc, realism=replace(sc.realism, rotor_limits=(-1.0, 9.0))).with_vehicle(iris)
    assert own.realism.rotor_limits == (-1.0, 9.0)  # a [realism] override stays
    out = tmp_path / "iris.npz"
    assert main(["run", "sim2-cg1", "--vehicle", "iris", "--duration", "0.2", "--quiet", "--out", str(out)]) == 0
    from quadfl.log import load_log

    assert load_log(out).metadata["vehicle"]["name"] == "iris"
    assert main(["run", "sim1", "--vehicle", "nope", "--quiet"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err[-1].startswith("quadfl: error: --vehicle: 'nope' is neither a preset")
    path = EXAMPLES / "xframe.xml"
    assert (
        main(
            [
                "compare",
                "--suite",
                "suite-step",
                "--controllers",
                "paper,se3",
                "--duration",
                "0.5",
                "--quiet",
                "--vehicle",
                str(path),
                "--out",
                str(tmp_path / "cmp"),
            ]
        )
        == 0
    )


# ---- property test: mutated [vehicle] tables -------------------------------------------------------

from hypothesis import HealthCheck, given, settings  # noqa: E402
from hypothesis import strategies as st  # noqa: E402

_VALUES = st.one_of(
    st.floats(allow_nan=True, allow_infinity=True),
    st.integers(-10, 10),
    st.booleans(),
    st.text(max_size=8),
    st.lists(st.floats(-2, 2), max_size=5),
    st.lists(st.lists(st.floats(-1, 1), max_size=4), max_size=5),
    st.none(),
)
_KEYS = st.sampled_from(
    [
        "preset",
        "mass",
        "inertia",
        "arm_length",
        "c",
        "frame",
        "rotor_positions",
        "rotor_spin",
        "rotor_limits",
        "com",
        "name",
        "mjcf",
        "body",
        "keep_fluid",
        "wings",
    ]
)
_BASES = [
    {"preset": "iris"},
    {"mass": 1.0, "inertia": [0.01, 0.01, 0.018], "arm_length": 0.2, "c": 0.01, "frame": "x"},
    {
        "mass": 1.0,
        "inertia": [[0.01, 0.001, 0], [0.001, 0.012, 0], [0, 0, 0.02]],
        "c": 0.01,
        "rotor_positions": [[0.1, -0.2, 0], [-0.1, -0.2, 0], [-0.1, 0.2, 0], [0.1, 0.2, 0]],
    },
]


@settings(max_examples=150, deadline=3000, derandomize=True, suppress_health_check=[HealthCheck.too_slow])
@given(
    st.sampled_from(range(len(_BASES))),
    st.dictionaries(_KEYS, _VALUES | st.sampled_from(["x", "plus", "paper", "crazyflie"]), max_size=3),
    st.lists(_KEYS, max_size=2),
)
def test_mutated_vehicle_tables_are_a_vehicle_or_one_line(base, changes, dropped):
    """Wrong types, NaN/inf, wrong lengths, unknown and missing keys: a valid Vehicle whose B is
    invertible and whose tensor is positive definite, or one ScenarioError line naming a vehicle key."""
    table = {**_BASES[base], **changes}
    for key in dropped:
        table.pop(key, None)
    try:
        v = parse_vehicle(table)
    except ScenarioError as exc:
        msg = str(exc)
        assert "\n" not in msg and msg.startswith("vehicle"), msg
        return
    p = v.params
    assert np.all(np.linalg.eigvalsh(p.inertia) > 0) and np.linalg.matrix_rank(p.mixer) == 4
    assert np.all(np.isfinite(p.mixer_inverse)) and p.mass > 0


def test_sweep_over_a_preset_vehicle_products_of_inertia_and_mass(tmp_path):
    """A sweep on the Iris preset varying its mass and a product of inertia (which rotates the
    plant's principal axes: MuJoCo's general inertial frame): every row is its single run."""
    from quadfl.sim.metrics import summarize
    from quadfl.studies.sweep import parse_spec, run_case, run_sweep

    spec = parse_spec(
        {
            "name": "iris-mass",
            "scenario": "iris-circle",
            "n": 4,
            "seed": 2,
            "chunk": 4,
            "duration": 1.0,
            "dt": 0.002,
            "vary": {"plant.mass": {"uniform": [1.3, 1.7]}, "plant.Ixy": {"normal": [0.0, 0.002]}},
        },
        tmp_path,
    )
    res = run_sweep(spec, threads=1)
    c = res.columns
    assert (c["status"] == "completed").all()
    for i in range(2):
        sc, plant = run_case(spec, i)
        assert sc.vehicle.name == "iris" and plant.Ixy == c["plant.Ixy"][i] and plant.mass == c["plant.mass"][i]
        m = summarize(simulate(sc, plant_params=plant))
        for key in ("final_position_error", "rms_position_error", "peak_rotor_force", "max_tilt"):
            np.testing.assert_allclose(c[key][i], getattr(m, key), rtol=1e-12, err_msg=key)  # summation order: ulps

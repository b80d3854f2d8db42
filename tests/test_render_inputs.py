"""Videos of any vehicle at the default size, what the overlay and arrows say about saturation, labels
of several logs, the chase camera's framing, and hostile logs given to ``quadfl render``.

Every video here is 960x540 (the default, beyond MuJoCo's 640x480 default off-screen buffer) but only
a few frames long (short runs, low frame rates), so that each render takes about a second.
"""

from __future__ import annotations

import json
import math
import os
import warnings
from pathlib import Path
from unittest import mock

import imageio_ffmpeg
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from conftest import assert_one_line_error, run_main
from quadfl.errors import QuadflError
from quadfl.log import LOG_ARRAYS, SimLog, load_log
from quadfl.scenario.format import load_scenario
from quadfl.sim.run.simulate import simulate
from quadfl.viz import render
from quadfl.viz.render import (
    HOVER_ARROW_ARMS,
    MAX_DASHES,
    SATURATED_RGBA,
    SATURATED_TEXT_RGB,
    THRUST_SCALE,
    LogReplay,
    RenderError,
    check_frames,
    check_size,
    default_labels,
    render_video,
)

ROOT = Path(__file__).resolve().parents[1]
XFRAME = ROOT / "examples" / "xframe-mjcf.toml"
W, H = 960, 540  # the default size


def _read_back(path: Path) -> tuple[int, dict]:
    """(frames, metadata) of an MP4, as MUJOCO-NOTES says to read it (mediapy.read_video fails here)."""
    n, _ = imageio_ffmpeg.count_frames_and_secs(str(path))
    gen = imageio_ffmpeg.read_frames(str(path))
    meta = next(gen)
    gen.close()
    return n, meta


# ---- video of any vehicle at 960x540 ---------------------------------------------------------------

PARAM_VEHICLE_TOML = """
name = "param-quad"
duration = 0.4
dt = 0.002
gains = "CG1"
engine = "mujoco"
[vehicle]
mass = 0.8
inertia = [0.006, 0.007, 0.012]
arm_length = 0.12
frame = "x"
c = 0.015
[initial]
position = [0.0, 0.0, 1.0]
[reference]
x = "0.2*t"
y = "0"
z = "1"
yaw = "0"
"""


def test_video_of_a_parameter_vehicle_at_the_default_size(tmp_path):
    # A generated model ([vehicle] table) has MuJoCo's 640x480 buffer unless the video sets its own.
    path = tmp_path / "scenario.toml"
    path.write_text(PARAM_VEHICLE_TOML)
    log = simulate(load_scenario(path))
    assert log.metadata["vehicle"]["kind"] != "mjcf" and log.metadata["vehicle"]["params"]["mass"] == 0.8
    result = render_video(log, tmp_path / "param.mp4", fps=10)  # 0.4 s at 10 frames/s
    n, meta = _read_back(result.path)
    assert n == result.frames == 4
    assert tuple(meta["size"]) == (W, H) and meta["codec"] == "h264"


def test_video_of_the_crazyflie_preset_and_its_scene_model_buffer(tmp_path):
    log = simulate(load_scenario("crazyflie-circle").with_overrides(duration=0.3))
    with LogReplay([log], W, H, "chase") as replay:
        assert replay.model.vis.global_.offwidth >= W and replay.model.vis.global_.offheight >= H
        v = replay.drawn[0]
        assert 0.2 <= v.scale < 0.3  # 0.046 m arm against the paper's 0.2 m: filmed at its own size
    result = render_video(log, tmp_path / "cf.mp4", fps=10)
    assert _read_back(result.path)[0] == 3


def test_imported_mjcf_run_and_render_at_the_default_size(tmp_path):
    # The README's own example: `quadfl run examples/xframe-mjcf.toml --video ...` (the default size),
    # then `quadfl render` of its saved log.
    out, log_path = tmp_path / "x.mp4", tmp_path / "x.npz"
    proc = run_main("run", str(XFRAME), "--duration", "0.3", "--fps", "10", "--video", str(out), "--out", str(log_path))
    assert proc.returncode == 0, proc.stderr
    n, meta = _read_back(out)
    assert n == 3 and tuple(meta["size"]) == (W, H)
    # what `quadfl render x.npz --video again.mp4 --fps 10` does (in-process: a second CLI start costs
    # seconds; test_render.py runs the render command itself)
    result = render_video(load_log(log_path), tmp_path / "again.mp4", fps=10)
    n, meta = _read_back(result.path)
    assert n == 3 and tuple(meta["size"]) == (W, H)


WORLD_MJCF = """
<mujoco model="boxworld">
  <worldbody>
    <geom name="ground" type="plane" size="4 4 0.1" rgba="0.5 0.5 0.5 1"/>
    <geom name="obstacle" type="box" pos="0.9 0.9 0.6" size="0.25 0.25 0.6" rgba="1 1 0 1"/>
    <body name="pillar" pos="0.9 -0.9 0.5">
      <geom name="pillar" type="cylinder" size="0.15 0.5" rgba="0 1 1 1"/>
    </body>
    <body name="quad" pos="0 0 1">
      <freejoint/>
      <inertial pos="0 0 0" mass="1.0" diaginertia="0.01 0.01 0.02"/>
      <geom type="box" size="0.08 0.08 0.02" mass="0" contype="0" conaffinity="0"/>
      <site name="r1" pos="0.15 0 0"/>
      <site name="r2" pos="0 -0.15 0"/>
      <site name="r3" pos="-0.15 0 0"/>
      <site name="r4" pos="0 0.15 0"/>
    </body>
  </worldbody>
  <actuator>
    <general site="r1" gear="0 0 1 0 0 -0.01"/>
    <general site="r2" gear="0 0 1 0 0 0.01"/>
    <general site="r3" gear="0 0 1 0 0 -0.01"/>
    <general site="r4" gear="0 0 1 0 0 0.01"/>
  </actuator>
</mujoco>
"""


def test_an_imported_mjcf_world_is_drawn_with_its_floor_and_obstacles(tmp_path):
    # The file's world geoms (a floor plane, a yellow box) and a static body's geom (a cyan pillar)
    # are drawn where it puts them; the template's floor goes FLOOR_GAP under the file's floor.
    (tmp_path / "world.xml").write_text(WORLD_MJCF)
    scenario = tmp_path / "world.toml"
    scenario.write_text(
        'name = "world"\nduration = 0.05\ndt = 0.01\ngains = "CG1"\nengine = "analytic"\n'
        '[vehicle]\nmjcf = "world.xml"\n[initial]\nposition = [0.0, 0.0, 1.0]\n'
        '[reference]\nx = "0"\ny = "0"\nz = "1"\nyaw = "0"\n'
    )
    log = simulate(load_scenario(scenario))
    with LogReplay([log], 320, 240, "chase", overlay=False) as replay:
        model = replay.model
        names = {model.geom(i).name for i in range(model.ngeom)}
        floor_z = float(model.geom_pos[replay._floor, 2])
        frame = replay.render(0.0, log.position[0]).astype(int)
    assert {"v1/ground", "v1/obstacle", "v1/pillar"} <= names
    assert floor_z == pytest.approx(0.0 - render.FLOOR_GAP)
    r, g, b = frame[..., 0], frame[..., 1], frame[..., 2]
    assert ((r > 170) & (g > 170) & (b < 90)).sum() > 200  # the yellow box (lit: darker on its sides)
    assert ((g > 170) & (b > 170) & (r < 90)).sum() > 100  # the cyan pillar


def test_the_off_screen_buffer_follows_the_requested_size_beyond_the_template():
    # models/quadrotor.xml asks for 1920x1080; the imported X frame for nothing (640x480). The scene
    # model of a 2048x1152 video has a buffer of exactly that size.
    log = simulate(load_scenario(XFRAME).with_overrides(duration=0.02))
    with LogReplay([log], 2048, 1152, "chase", overlay=False) as replay:
        assert (replay.model.vis.global_.offwidth, replay.model.vis.global_.offheight) == (2048, 1152)
        assert replay.renderer.render().shape == (1152, 2048, 3)


def test_size_and_length_are_checked_before_simulating(tmp_path):
    # The run would take long and its log would be written; both errors come first.
    log_path = tmp_path / "never.npz"
    proc = run_main(
        "run",
        "crazyflie-circle",
        "--duration",
        "5000",
        "--dt",
        "0.01",
        "--engine",
        "analytic",
        "--video",
        str(tmp_path / "v.mp4"),
        "--out",
        str(log_path),
    )
    assert_one_line_error(proc, "5000 s", "maximum video length", str(render.MAX_FRAMES))
    assert not log_path.exists()
    proc = run_main(
        "run", "crazyflie-circle", "--video", str(tmp_path / "v.mp4"), "--size", "8000x4000", "--out", str(log_path)
    )
    assert_one_line_error(proc, "--size", "8000x4000", "off-screen buffer")
    assert not log_path.exists()


def test_a_size_beyond_this_opengl_names_the_limit():
    with mock.patch.object(render, "_GL_LIMIT", [(1024, 1024)]):
        with pytest.raises(RenderError, match=r"1280x720 exceeds .* this OpenGL allows, 1024x1024"):
            check_size(1280, 720, gl=True)
        assert check_size(1280, 720) == (1280, 720)  # the static rules alone accept it


def test_a_renderer_refusal_is_reported_whole():
    # MuJoCo's message spans lines ("... Either reduce the image width or specify a larger offscreen
    # framebuffer in the model XML ..."): all of it, on one line.
    import mujoco

    model = mujoco.MjModel.from_xml_string("<mujoco><worldbody/></mujoco>")  # 640x480 buffer
    with pytest.raises(RenderError) as info:
        render._open_renderer(model, W, H, 10)
    text = str(info.value)
    assert "\n" not in text and "960" in text and "offwidth" in text


# ---- several vehicles: sizes, labels, framing ------------------------------------------------------


def test_a_crazyflie_and_an_x_frame_in_one_scene_at_their_own_sizes():
    cf = simulate(load_scenario("crazyflie-circle").with_overrides(duration=0.05))
    xf = simulate(load_scenario(XFRAME).with_overrides(duration=0.05))
    with LogReplay([cf, xf], W, H, "chase", overlay=False) as replay:
        replay.update_scene(0.02, cf.position[0])
        m, d = replay.model, replay.data

        def span(v):  # horizontal extent of the vehicle's rotor sites in the scene [m]
            xy = d.site_xpos[v.sites][:, :2]
            return float(np.max(np.linalg.norm(xy - xy.mean(axis=0), axis=1)))

        a, b = (span(v) for v in replay.drawn)
        masses = [float(m.body_subtreemass[v.body]) for v in replay.drawn]
        assert replay.labels == ["crazyflie", "xframe"]  # what differs: the vehicle
    # the Crazyflie's rotors are 0.046 m from its centre; the X frame's 0.19 to 0.25 m
    assert a == pytest.approx(0.046, rel=0.05) and 0.15 < b < 0.3
    assert masses == pytest.approx([0.028, 1.2], rel=1e-6)


def test_two_logs_differing_in_controller_are_labelled_by_controller(tmp_path):
    from quadfl.control import resolve_controller

    sc = load_scenario("sim1").with_overrides(duration=0.05)
    paper = simulate(sc)
    se3 = simulate(sc, controller=resolve_controller("se3", sc.vehicle.params, sc.gains))
    labels = default_labels([paper, se3])
    assert labels[0] != labels[1]
    assert "se3" in labels[1] and "se3" not in labels[0]
    assert "CG1" not in " ".join(labels)  # the gains are the same: they say nothing
    # the Sim 2 pair differs in gains only
    cg = [simulate(load_scenario(n).with_overrides(duration=0.02)) for n in ("sim2-cg1", "sim2-cg2")]
    assert default_labels(cg) == ["CG1", "CG2"]
    # same everything: numbered, never twice the same label
    assert default_labels([paper, paper]) == ["CG1 #1", "CG1 #2"]
    with LogReplay([paper, se3], 128, 96, "wide") as replay:
        assert replay.labels == labels


def test_chase_camera_keeps_the_reference_in_frame():
    # Sim 2: the vehicle starts at the origin, its constant reference is (5, 10, 15) m, 19 m away.
    # At the fixed chase distance (4.5 m) the reference would be far outside the view.
    log = simulate(load_scenario("sim2-cg1").with_overrides(duration=1.0))
    with LogReplay([log], W, H, "chase", overlay=False) as replay:
        times = replay.frame_times(5.0)
        lookat = replay.chase_lookat(times)
        fovy = math.radians(float(replay.model.vis.global_.fovy))
        tan_v, tan_h = math.tan(fovy / 2), math.tan(fovy / 2) * W / H
        for t, la in zip(times, lookat):
            rows = replay.update_scene(float(t), la)
            cam = replay.renderer.scene.camera[0]
            pos, fwd, up = (np.asarray(x, float) for x in (cam.pos, cam.forward, cam.up))
            right = np.cross(fwd, up)
            for p in (log.ref_position[rows[0]], replay.data.xpos[replay.drawn[0].body]):
                rel = p - pos
                depth = rel @ fwd
                assert depth > 0
                assert abs(rel @ right) / depth < tan_h and abs(rel @ up) / depth < tan_v, (t, p)


# ---- saturation and the vehicle's own force scale --------------------------------------------------


@pytest.fixture(scope="module")
def iris_step():
    """Iris (rotors limited to [0, 7.07] N) on a step: rotors saturate from the first row."""
    log = simulate(load_scenario("iris-step").with_overrides(duration=0.3))
    assert "applied_forces" in log.arrays and log.arrays["saturated"].any()
    return log


def _arrow_geoms(replay):
    import mujoco

    scn = replay.renderer.scene
    return [scn.geoms[i] for i in range(scn.ngeom) if scn.geoms[i].type == mujoco.mjtGeom.mjGEOM_ARROW]


def test_saturated_rotors_get_their_own_colour_and_applied_forces_at_the_vehicles_scale(iris_step):
    log = iris_step
    lo, hi = np.asarray(log.metadata["realism"]["rotor_limits"], float).T
    k = int(np.nonzero(log.arrays["saturated"])[0][0])
    cmd, applied = log.rotor_forces[k], log.arrays["applied_forces"][k]
    over = (cmd > hi) | (cmd < lo)
    assert over.any() and not over.all()
    with LogReplay([log], 320, 240, "chase", overlay=False) as replay:
        v = replay.drawn[0]
        rows = replay.update_scene(float(log.t[k]), log.position[k])
        assert rows == [k]
        arrows = _arrow_geoms(replay)
        white = [g for g in arrows if np.allclose(g.rgba, SATURATED_RGBA)]
        # one white arrow per rotor clipped at its upper limit (a rotor clipped at 0 N draws no arrow,
        # only its thin line down to the negative command)
        assert len(white) == int(np.sum(cmd > hi))
        # arrow lengths are the *applied* forces on the Iris's own scale: its hover force per rotor
        # draws HOVER_ARROW_ARMS arm lengths (arm = its largest rotor distance, hypot(0.13, 0.22) m),
        # so a rotor clipped at its 7.07 N limit draws limit / hover times that
        arm = float(np.max(np.hypot(0.13, np.array([0.22, 0.20]))))
        hover = float(np.max(replay.vehicles[0].params.hover_forces))
        assert v.force_scale == pytest.approx(HOVER_ARROW_ARMS * arm / hover)
        lengths = sorted(float(g.size[2]) for g in white)
        assert lengths == pytest.approx([HOVER_ARROW_ARMS * arm * hi.max() / hover] * len(white), rel=1e-5)
        # a row without saturation: no white arrow
        free = np.nonzero(~log.arrays["saturated"])[0]
        if len(free):
            replay.update_scene(float(log.t[free[0]]), log.position[free[0]])
            assert not any(np.allclose(g.rgba, SATURATED_RGBA) for g in _arrow_geoms(replay))
    assert np.all(applied <= hi + 1e-12) and np.all(applied >= lo - 1e-12)


def test_the_paper_vehicle_keeps_its_arrow_scale():
    log = simulate(load_scenario("sim1").with_overrides(duration=0.02))
    with LogReplay([log], 128, 96, "chase", overlay=False) as replay:
        assert replay.drawn[0].force_scale == THRUST_SCALE
        replay.update_scene(0.0, log.position[0])
        lengths = sorted(float(g.size[2]) for g in _arrow_geoms(replay))
    # Sim 1 starts at about +-520 N: every arrow at the 1.5 m clip
    assert lengths == pytest.approx([render.THRUST_MAX_LENGTH] * 4)


def test_overlay_marks_saturated_rotors():
    overlay = render._Overlay(W, H, ["iris"], [True])
    entry = render._Entry(
        0.5,
        0.1,
        np.array([10.1, 3.4, 7.6, 3.3]),
        np.array([7.07, 3.4, 7.07, 3.3]),
        np.array([True, False, True, False]),
    )
    plain = render._Entry(0.5, 0.1, entry.commanded, entry.commanded, np.zeros(4, dtype=bool))

    def marked_pixels(e):
        frame = np.zeros((H, W, 3), dtype=np.uint8)
        overlay.draw(frame, "t = 0.00 s", [e])
        diff = np.abs(frame.astype(int) - np.array(SATURATED_TEXT_RGB)).max(axis=-1)
        return int((diff < 40).sum())

    assert marked_pixels(entry) > 50  # the saturated rotors' numbers are drawn in their colour
    assert marked_pixels(plain) == 0


def test_overlay_of_a_rendered_saturated_frame(iris_step):
    k = int(np.nonzero(iris_step.arrays["saturated"])[0][0])
    with LogReplay([iris_step], 320, 240, "chase") as replay:
        frame = replay.render(float(iris_step.t[k]), iris_step.position[k])
        box = frame[: replay._overlay.box_h, : replay._overlay.box_w].astype(int)
    assert (np.abs(box - np.array(SATURATED_TEXT_RGB)).max(axis=-1) < 40).sum() > 10


# ---- hostile logs ----------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def base_log(tmp_path_factory) -> Path:
    """A short saved waypoint-course log (21 rows): the file hostile variants are made from."""
    log = simulate(load_scenario("suite-waypoints").with_overrides(duration=0.2, dt=0.01), "analytic")
    assert log.metadata["reference"]["waypoints"]
    return log.save(tmp_path_factory.mktemp("logs") / "base.npz")


def _mutated(base: Path, out: Path, arrays=None, metadata=None) -> Path:
    """Copy of a saved log with arrays (name -> function of the array) and metadata changed."""
    with np.load(base) as z:
        data = {k: z[k].copy() for k in z.files}
    md = json.loads(str(data["metadata"]))
    for name, fn in (arrays or {}).items():
        fn(data[name])
    if metadata:
        metadata(md)
    data["metadata"] = np.array(json.dumps(md))
    np.savez(out, **data)
    return out


@pytest.mark.parametrize(
    "t_last, needle",
    [
        (1e5, "maximum video length"),
        (1e9, "maximum video length"),
        (1e300, "maximum video length"),
        (math.inf, "not finite"),
        (math.nan, "not finite"),
    ],
)
def test_a_hostile_last_time_is_refused_before_anything_is_allocated(base_log, tmp_path, t_last, needle):
    path = _mutated(base_log, tmp_path / "t.npz", {"t": lambda t: t.__setitem__(-1, t_last)})
    log = load_log(path)
    with mock.patch.object(render, "_video_model", side_effect=AssertionError("built the scene")):
        with pytest.raises(RenderError, match=needle) as info:
            render_video(log, tmp_path / "v.mp4", fps=10, size=(128, 96))
    assert "\n" not in str(info.value)
    assert not (tmp_path / "v.mp4").exists()


def test_cli_render_of_a_log_lasting_1e300_s_is_one_line(base_log, tmp_path):
    path = _mutated(base_log, tmp_path / "t.npz", {"t": lambda t: t.__setitem__(-1, 1e300)})
    proc = run_main("render", str(path), "--video", str(tmp_path / "v.mp4"), timeout=60)
    assert_one_line_error(proc, "1e+300 s", "maximum video length")


def test_check_frames_bounds():
    assert check_frames(0.0, 30) == 1
    assert check_frames(10.0, 30) == 300
    assert check_frames(render.MAX_FRAMES / 30, 30) == render.MAX_FRAMES
    for span in (render.MAX_FRAMES / 30 + 1, math.inf, math.nan):
        with pytest.raises(RenderError, match="maximum video length"):
            check_frames(span, 30)


def test_time_going_backwards_is_refused(base_log, tmp_path):
    path = _mutated(base_log, tmp_path / "t.npz", {"t": lambda t: t.__setitem__(5, -1.0)})
    with pytest.raises(RenderError, match="time goes backwards at row 5"):
        render_video(load_log(path), tmp_path / "v.mp4", fps=10, size=(128, 96))


def test_positions_of_1e308_are_left_undrawn_and_the_video_is_written(base_log, tmp_path):
    def huge(p):
        p[8:] = 1e308
        p[10] = -1e308

    path = _mutated(base_log, tmp_path / "p.npz", {"position": huge, "ref_position": huge})
    log = load_log(path)
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # no overflow warning may be printed
        with LogReplay([log], 128, 96, "chase", overlay=True) as replay:
            assert len(replay._dashes) <= MAX_DASHES + 1
            rows = replay.update_scene(float(log.t[-1]), log.position[0])
            assert rows == [7]  # the vehicle stays at its last drawable pose
            frame = replay.render(float(log.t[-1]), log.position[0])
        result = render_video(log, tmp_path / "v.mp4", fps=10, size=(128, 96))
    assert frame.shape == (96, 128, 3) and _read_back(result.path)[0] == result.frames == 2
    # every position beyond reach: nothing to draw, one line
    path = _mutated(base_log, tmp_path / "all.npz", {"position": lambda p: p.__setitem__(slice(None), 1e308)})
    with pytest.raises(RenderError, match="no sample with a finite position"):
        render_video(load_log(path), tmp_path / "w.mp4", fps=10, size=(128, 96))


@pytest.mark.parametrize(
    "waypoints, drawn",
    [
        ([0, 1, 2, 3], 0),  # a flat list
        (["a", "b"], 0),  # strings
        ([[0, 1, 2, 3], [1, 2]], 1),  # ragged rows: the good one is drawn
        ([[0, "x", 1, 2], [1, 0.5, 0.5, 1.0, 0.0]], 1),  # a string inside a row
        ([[[1]]], 0),  # nested too deep
        ({"t": 1}, 0),  # a table
        ([[0, 1e308, 1e308, -1e308]], 0),  # beyond reach
        ([[0, True, 1, 2]], 0),  # a boolean is not a coordinate
    ],
)
def test_malformed_waypoint_metadata_is_not_drawn(base_log, tmp_path, waypoints, drawn):
    def change(md):
        md["reference"]["waypoints"] = waypoints

    log = load_log(_mutated(base_log, tmp_path / "w.npz", metadata=change))
    with LogReplay([log], 128, 96, "wide", overlay=False) as replay:
        assert replay._waypoint_points().shape == (drawn, 3)
        replay.render(0.1)


def test_cli_render_of_malformed_waypoints_writes_the_video(base_log, tmp_path):
    def change(md):
        md["reference"]["waypoints"] = [[0, 1, 2, 3], [1, 2], "x"]

    path = _mutated(base_log, tmp_path / "w.npz", metadata=change)
    out = tmp_path / "v.mp4"
    proc = run_main("render", str(path), "--video", str(out), "--fps", "10", "--size", "128x96", timeout=60)
    assert proc.returncode == 0 and proc.stderr == "", proc.stderr
    assert _read_back(out)[0] == 2


def test_hostile_vehicle_metadata_is_one_line(base_log, tmp_path):
    def change(md):
        md["vehicle"] = {"kind": "parameters", "params": {"mass": "heavy"}}

    log = load_log(_mutated(base_log, tmp_path / "v.npz", metadata=change))
    with pytest.raises(RenderError, match="vehicle") as info:
        render_video(log, tmp_path / "v.mp4", fps=10, size=(128, 96))
    assert "\n" not in str(info.value)


# Values a fuzzer puts into log arrays: non-finite, huge, denormal, zero, negative, ordinary.
HOSTILE = st.sampled_from([math.nan, math.inf, -math.inf, 1e308, -1e308, 1e300, 1e5, 1e-300, 0.0, -1.0, 3.0])


# 10 random examples a run (each a renderer and an encoder, about 0.45 s); QUADFL_FUZZ_EXAMPLES=N runs N.
@settings(
    max_examples=int(os.environ.get("QUADFL_FUZZ_EXAMPLES", "0")) or 10,
    deadline=None,
    suppress_health_check=[HealthCheck.function_scoped_fixture],
)
@given(
    changes=st.lists(
        st.tuples(st.sampled_from(sorted(LOG_ARRAYS)), st.integers(0, 20), st.integers(1, 21), HOSTILE),
        min_size=1,
        max_size=4,
    )
)
def test_property_mutated_log_arrays_give_a_video_or_one_line(base_log, tmp_path, changes):
    """Every outcome is a video of bounded length or one QuadflError line, with no warning printed.
    Time is bounded by construction: at most MAX_FRAMES frames (patched to 20 here) of 64x64."""
    with np.load(base_log) as z:
        arrays = {k: z[k].copy() for k in LOG_ARRAYS}
        md = json.loads(str(z["metadata"]))
    for name, start, length, value in changes:
        arrays[name][start : start + length] = value
    with np.errstate(all="ignore"):  # SimLog derives quaternion/body_rate from the (hostile) attitude
        log = SimLog(arrays=arrays, metadata=md)
    out = tmp_path / "p.mp4"
    out.unlink(missing_ok=True)
    with mock.patch.object(render, "MAX_FRAMES", 20), warnings.catch_warnings():
        warnings.simplefilter("error")
        try:
            result = render_video(log, out, fps=10, size=(64, 64))
        except QuadflError as exc:
            assert "\n" not in str(exc) and str(exc)
            assert not out.exists()
            return
    assert 1 <= result.frames <= 20 and _read_back(out)[0] == result.frames

"""Videos: an MP4 of a short run reads back with the promised frames, codec and content; bad input
gives one-line errors. Short clips at small even sizes keep this file to a few seconds."""

from __future__ import annotations

import ctypes.util
import json
import math

import imageio.v3 as iio
import imageio_ffmpeg
import numpy as np
import pytest

from conftest import assert_one_line_error, run_main
from quadfl.log import SimLog
from quadfl.scenario.format import load_scenario
from quadfl.sim.run.simulate import simulate
from quadfl.viz import render
from quadfl.viz.render import (
    REFERENCE_RGBA,
    TRAIL_RGBA,
    LogReplay,
    RenderError,
    check_video_path,
    parse_size,
    render_video,
)

FPS = 10
DURATION = 1.5
SIZE = (320, 240)


def _main_view(frame: np.ndarray) -> np.ndarray:
    """``frame`` with the corner of the close-up inset blacked out (the wide camera shows the vehicle
    small, so the inset is drawn there): what the main camera sees."""
    out = frame.copy()
    h, w = frame.shape[:2]
    out[h - int(h * render.INSET_FRACTION) - h // 60 :, w - int(w * render.INSET_FRACTION) - h // 60 :] = 0
    return out


def _masks(frame: np.ndarray) -> dict[str, np.ndarray]:
    """Pixels of the drawn colours, with margins for H.264 and lighting."""
    f = frame.astype(int)
    r, g, b = f[..., 0], f[..., 1], f[..., 2]
    return {
        "reference": (r > 160) & (g < 90) & (b < 90),  # dashed red path, red marker
        "thrust+": (g > 160) & (r < 140) & (b < 150),  # green arrows
        "thrust-": (r > 160) & (b > 160) & (g < 120),  # magenta arrows
        "trail1": (b > 170) & (r < 110) & (g > 70) & (g < 190),  # blue trail
        "trail2": (r > 180) & (g > 150) & (b < 90),  # yellow trail
    }


@pytest.fixture(scope="module")
def sim1_log():
    return simulate(load_scenario("sim1").with_overrides(duration=DURATION), "mujoco")


@pytest.fixture(scope="module")
def clip(sim1_log, tmp_path_factory):
    path = tmp_path_factory.mktemp("video") / "sim1.mp4"
    result = render_video(sim1_log, path, camera="wide", fps=FPS, size=SIZE)
    return path, result


@pytest.fixture(scope="module")
def frames(clip):
    return iio.imread(clip[0], plugin="FFMPEG")


def test_clip_reads_back_as_h264_yuv420p_with_duration_times_fps_frames(clip):
    path, result = clip
    n, seconds = imageio_ffmpeg.count_frames_and_secs(str(path))
    assert n == round(DURATION * FPS) == result.frames
    assert seconds == pytest.approx(DURATION, abs=0.5 / FPS)
    gen = imageio_ffmpeg.read_frames(str(path))
    meta = next(gen)
    gen.close()
    assert meta["codec"] == "h264"
    assert meta["pix_fmt"].startswith("yuv420p")
    assert tuple(meta["size"]) == SIZE
    assert meta["fps"] == pytest.approx(FPS)
    assert not path.with_name("sim1.part.mp4").exists()  # the temporary file was renamed


def test_frames_decode_to_the_requested_size(frames):
    assert frames.shape == (round(DURATION * FPS), SIZE[1], SIZE[0], 3)
    assert frames.dtype == np.uint8


def test_vehicle_region_moves_between_first_and_last_frame(frames):
    # The vehicle carries the thrust arrows (green up, magenta down); in the fixed wide view their
    # pixels move with it. Sim 1 flies about 1 m in the first 1.5 s.
    def centroid(frame):
        m = _masks(_main_view(frame))
        region = m["thrust+"] | m["thrust-"]
        region[: SIZE[1] // 3] = False  # below the overlay
        assert region.sum() > 20, "no vehicle (thrust arrow) pixels found"
        return np.argwhere(region).mean(axis=0)

    shift = np.linalg.norm(centroid(frames[0]) - centroid(frames[-1]))
    assert shift > 15.0, shift


def test_reference_path_and_trail_are_drawn(frames):
    last = _masks(_main_view(frames[-1]))
    below = slice(SIZE[1] // 3, None)
    assert last["reference"][below].sum() > 15  # dashed red polyline and marker
    assert last["trail1"][below].sum() > 30  # flown trail, blue
    # the trail grows: at t = 0 there is none
    assert _masks(_main_view(frames[0]))["trail1"][below].sum() < last["trail1"][below].sum() / 4


HOVER_TOML = """
name = "hover"
duration = 0.2
dt = 0.001
gains = "CG1"
engine = "mujoco"
[initial]
position = [0.0, 0.0, 1.0]
velocity = [0.0, 0.0, 0.0]
attitude = [0.0, 0.0, 0.0]
attitude_rate = [0.0, 0.0, 0.0]
[reference]
x = "0"
y = "0"
z = "1"
yaw = "0"
"""


def test_negative_rotor_force_has_its_own_colour(sim1_log, frames, tmp_path):
    # Sim 1 starts with two rotors at about -520 N (the law asks for negative thrust): magenta arrows.
    assert sim1_log.rotor_forces[0].min() < -100
    assert _masks(frames[0])["thrust-"].sum() > 20
    # Hover: four rotors at m g / 4 > 0, green arrows only.
    path = tmp_path / "hover.toml"
    path.write_text(HOVER_TOML)
    hover = simulate(load_scenario(path), "mujoco")
    assert np.all(hover.rotor_forces > 4.0)
    with LogReplay([hover], 320, 240, "chase", overlay=False) as replay:
        frame = replay.render(0.1, hover.position[100])
    m = _masks(frame)
    assert m["thrust+"].sum() > 20
    assert m["thrust-"].sum() == 0


def test_overlay_changes_and_the_scene_is_not_static(frames):
    top = frames[:, : SIZE[1] // 6, : SIZE[0] // 2].astype(int)
    assert np.abs(top[0] - top[-1]).mean() > 1.0  # the time and errors in the text changed
    assert (top[0] > 200).all(axis=-1).sum() > 50  # white text present
    assert np.abs(frames[0].astype(int) - frames[-1].astype(int)).mean() > 2.0


def test_two_vehicles_in_one_scene_with_their_own_trails():
    sc1 = load_scenario("sim2-cg1").with_overrides(duration=1.0)
    sc2 = load_scenario("sim2-cg2").with_overrides(duration=1.0)
    logs = [simulate(sc1, "mujoco"), simulate(sc2, "mujoco")]
    with LogReplay(logs, 320, 240, "wide", overlay=False) as replay:
        times = replay.frame_times(FPS)
        assert len(times) == FPS  # 1 s at 10 fps
        frame = replay.render(float(times[-1]))
        scn = replay.renderer.scene
        geoms = list(scn.geoms[: scn.ngeom])
        vehicle_geoms = sum(1 for g in geoms if g.objtype == 5 and g.objid in replay.vehicle_geoms)  # mjOBJ_GEOM
        trail_rgba = [tuple(np.round(g.rgba, 3)) for g in geoms if g.type == 103]  # mjGEOM_LINE
        qpos = [replay.data.qpos[v.qpos : v.qpos + 3].copy() for v in replay.drawn]
        per_vehicle = [len(v.geoms) for v in replay.drawn]
    # both vehicles, every geom of the paper's MJCF each (hub, 2 arms, 4 rotor discs, nose)
    assert per_vehicle == [8, 8]
    assert vehicle_geoms == len(replay.vehicle_geoms) == 16
    np.testing.assert_allclose(qpos[0], logs[0].position[-100], atol=0.2)
    np.testing.assert_allclose(qpos[1], logs[1].position[-100], atol=0.2)
    assert not np.allclose(qpos[0], qpos[1], atol=0.5)  # CG1 is ahead of CG2
    for colour in TRAIL_RGBA[:2]:  # one trail per vehicle, in its own colour
        assert tuple(np.round(np.float32(colour), 3)) in trail_rgba
    assert _masks(frame)["trail1"].sum() > 10


def test_frames_are_sampled_from_the_log_at_the_video_rate(sim1_log):
    with LogReplay([sim1_log], 64, 64, "wide", overlay=False) as replay:
        t = replay.frame_times(30.0)
        assert len(t) == 45 and t[1] - t[0] == pytest.approx(1 / 30)
        rows = replay.update_scene(float(t[7]))
        assert sim1_log.t[rows[0]] == pytest.approx(t[7], abs=0.5e-3)  # the nearest logged sample
        v = replay.drawn[0]
        np.testing.assert_allclose(replay.data.qpos[v.qpos : v.qpos + 3], sim1_log.position[rows[0]])


def test_reference_colour_constant_is_red():
    assert REFERENCE_RGBA[0] > 0.9 and max(REFERENCE_RGBA[1:3]) < 0.2


@pytest.mark.parametrize(
    "text, match",
    [
        ("321x240", "odd"),
        ("320x241", "odd"),
        ("100000x100000", "off-screen buffer"),
        ("0x0", "too small"),
        ("abc", "WIDTHxHEIGHT"),
        ("320", "WIDTHxHEIGHT"),
        ("-320x240", "WIDTHxHEIGHT"),
    ],
)
def test_bad_sizes_are_rejected(text, match):
    with pytest.raises(RenderError, match=match):
        parse_size(text)


def test_video_path_checks(tmp_path):
    blocker = tmp_path / "afile"
    blocker.write_text("x")
    with pytest.raises(RenderError, match="not a directory"):
        check_video_path(blocker / "v.mp4")
    with pytest.raises(RenderError, match=r"\.mp4"):
        check_video_path(tmp_path / "v.avi")
    with pytest.raises(RenderError, match="directory"):
        check_video_path(tmp_path)
    assert check_video_path(tmp_path / "new" / "v.mp4").name == "v.mp4"


# ---- the CLI ---------------------------------------------------------------------------------------


def test_cli_render_of_a_saved_analytic_log(tmp_path):
    log = simulate(load_scenario("sim1").with_overrides(duration=0.5), "analytic")
    saved = log.save(tmp_path / "a.npz")
    out = tmp_path / "clips" / "a.mp4"
    proc = run_main("render", str(saved), "--video", str(out), "--size", "128x96", "--fps", "12", "--camera", "wide")
    assert proc.returncode == 0, proc.stderr
    assert "Traceback" not in proc.stderr
    assert imageio_ffmpeg.count_frames_and_secs(str(out))[0] == 6


@pytest.mark.parametrize(
    "extra, needles",
    [
        (["--size", "321x240"], ["--size", "even"]),
        (["--size", "99999x99999"], ["--size", "off-screen"]),
        (["--fps", "0"], ["--fps"]),
    ],
)
def test_cli_bad_video_options_are_one_line_errors(tmp_path, extra, needles):
    # checked before the log is even read
    proc = run_main("render", str(tmp_path / "missing.npz"), "--video", str(tmp_path / "v.mp4"), *extra)
    assert_one_line_error(proc, *needles)
    assert not (tmp_path / "v.mp4").exists()


def test_cli_unwritable_video_path_is_a_one_line_error(tmp_path):
    blocker = tmp_path / "afile"
    blocker.write_text("x")
    proc = run_main("run", "sim1", "--duration", "0.1", "--video", str(blocker / "v.mp4"))
    assert_one_line_error(proc, "--video", "not a directory")


def test_cli_render_rejects_a_file_that_is_not_a_log(tmp_path):
    bogus = tmp_path / "not-a-log.npz"
    bogus.write_text("hello")
    proc = run_main("render", str(bogus), "--video", str(tmp_path / "v.mp4"))
    assert_one_line_error(proc, "not a quadfl log")
    other = tmp_path / "other.npz"
    np.savez(other, t=np.zeros(3))
    assert_one_line_error(run_main("render", str(other), "--video", str(tmp_path / "v.mp4")), "not a quadfl log")


@pytest.mark.skipif(
    ctypes.util.find_library("OSMesa") is not None, reason="OSMesa is installed: that backend would work"
)
def test_cli_without_a_working_gl_backend_names_the_fix(tmp_path):
    import os
    import subprocess
    import sys

    env = dict(os.environ, MUJOCO_GL="osmesa")
    proc = subprocess.run(
        [sys.executable, "-m", "quadfl.cli", "render", "x.npz", "--video", str(tmp_path / "v.mp4")],
        capture_output=True,
        text=True,
        env=env,
        timeout=60,
    )
    assert_one_line_error(proc, "MUJOCO_GL", "egl")


# ---- what the video of a failure shows: sky, close-up, requirement, wind, layout --------------------

FAILING_TOML = """
name = "offset-hold"
duration = 0.5
dt = 0.01
gains = "CG1"
engine = "analytic"
[initial]
position = [0.5, 0.0, 1.0]
[reference]
x = "0"
y = "0"
z = "1"
yaw = "0"
[[requirement]]
name = "hold"
formula = "always (e_p <= 10 cm)"
"""


def _near(frame: np.ndarray, rgb, tol: int = 45) -> np.ndarray:
    """Pixels within ``tol`` of an overlay colour on every channel (H.264 smears colours a little)."""
    return np.abs(frame.astype(int) - np.asarray(rgb, dtype=int)).max(axis=-1) < tol


@pytest.fixture(scope="module")
def hover_log(tmp_path_factory):
    path = tmp_path_factory.mktemp("hover") / "hover.toml"
    path.write_text(HOVER_TOML)
    return simulate(load_scenario(path), "mujoco")


def test_the_top_rows_show_the_sky_not_a_black_strip(hover_log):
    # The cameras look 22 deg down with a 45 deg field of view: the top rows see just above the
    # horizon, where nothing is drawn (black). They are painted in the sky's colour.
    with LogReplay([hover_log], 320, 240, "chase", overlay=False) as replay:
        frame = replay.render(0.1, hover_log.position[100])
    assert (frame[0] == render.SKY_RGB).all(axis=-1).mean() > 0.9
    assert not (frame[:40] == 0).all(axis=-1).any()  # no black pixel left in the top rows
    assert (frame[60:] == render.SKY_RGB).all(axis=-1).mean() < 0.01  # the floor below is not painted


H_SMALL = 240


def test_a_far_reference_gets_a_close_up_of_the_vehicle(hover_log):
    # The reference 30 m away: the chase camera backs off to frame it and the vehicle shrinks to a few
    # pixels; the close-up inset (the same scene from INSET_DISTANCE_ARMS arm lengths) shows it large.
    arrays = dict(hover_log.arrays)
    arrays["ref_position"] = hover_log.ref_position + np.array([30.0, 0.0, 0.0])
    far = SimLog(arrays=arrays, metadata=dict(hover_log.metadata))
    with LogReplay([far], 320, 240, "chase", overlay=False) as replay:
        t = float(far.t[100])
        rows = replay.update_scene(t, far.position[100])
        views = replay.inset_views(rows)
        assert [i for i, _ in views] == [0]
        left, bottom, w, h = views[0][1]
        with_inset = replay.render(t, far.position[100])
        replay.insets = False
        plain = replay.render(t, far.position[100])
    top = H_SMALL - bottom - h
    box = (slice(top + 3, top + h - 3), slice(left + 3, left + w - 3))  # inside the border
    assert np.abs(with_inset[box].astype(int) - plain[box].astype(int)).mean() > 5  # a different view there
    green_inset = _masks(with_inset)["thrust+"][box].sum()  # the rotor arrows (hover: all positive)
    main = _masks(plain)["thrust+"]
    main[box] = False
    assert green_inset > 40 and green_inset > 4 * main.sum(), (green_inset, main.sum())
    border = with_inset[top, left + w // 2]  # drawn in the vehicle's trail colour
    np.testing.assert_allclose(border, np.array(TRAIL_RGBA[0][:3]) * 255, atol=2)
    # the rest of the frame is the main view as before (llvmpipe redraws a few edge pixels differently)
    outside = np.abs(with_inset[: top - 1].astype(int) - plain[: top - 1].astype(int)).max(axis=-1)
    assert (outside > 30).mean() < 1e-3


def test_rotor_arrows_scale_with_each_vehicles_hover_force():
    # Whatever the rotor limits (the hummingbird's 12.5 N against its 1.23 N hover force), a rotor at
    # hover draws HOVER_ARROW_ARMS arm lengths.
    from quadfl.model.vehicle import vehicle_from_option

    for name in ("hummingbird", "crazyflie", "iris"):
        vehicle = vehicle_from_option(name)
        scale, _ = render._force_scale(vehicle)
        hover = float(np.max(vehicle.params.hover_forces))
        assert scale * hover == pytest.approx(render.HOVER_ARROW_ARMS * render._vehicle_size(vehicle), rel=1e-12)


def test_the_wind_is_an_arrow_onto_the_vehicle_and_a_line_of_the_overlay(hover_log):
    md = json.loads(json.dumps(hover_log.metadata))
    md.setdefault("realism", {})["wind_velocity"] = [0.0, 3.0, 0.0]
    windy = SimLog(arrays=dict(hover_log.arrays), metadata=md)
    with LogReplay([windy], 320, 240, "chase") as replay:
        replay.update_scene(0.1, windy.position[100])
        scn = replay.renderer.scene
        wind = [scn.geoms[i] for i in range(scn.ngeom) if np.allclose(scn.geoms[i].rgba, render.WIND_RGBA)]
        lines = [" ".join(text for text, _ in line) for line in replay._overlay.lines("t", [])]
        arm = replay.drawn[0].arm
    assert len(wind) == 1
    g = wind[0]
    axis = g.mat.reshape(3, 3)[:, 2]  # a connector's z axis runs from its start to its end
    np.testing.assert_allclose(axis, [0.0, 1.0, 0.0], atol=1e-6)  # downwind, +y
    # 3 m/s: WIND_ARROW_ARMS per m/s, within WIND_ARROW_MAX_ARMS, ending 1.3 arms upwind of the COM
    assert g.size[2] == pytest.approx(min(3 * render.WIND_ARROW_ARMS, render.WIND_ARROW_MAX_ARMS) * arm, rel=1e-5)
    end = np.asarray(g.pos) + g.size[2] * axis
    np.testing.assert_allclose(end, windy.position[100] - [0.0, 1.3 * arm, 0.0], atol=1e-5)
    assert any("wind (+0, +3, +0) m/s" in line for line in lines)


@pytest.mark.parametrize("label", ["CG1, hummingbird", "se3 CG1, plant a-very-long-vehicle-name-x"])
def test_overlay_fields_never_run_together(label):
    # A label as long as the old fixed column ran into "|e_p|" ("CG1, hummingbird|e_p|"): every field is
    # placed at its measured width, with SEPARATOR's blank columns between.
    overlay = render._Overlay(960, 540, [label], [False])
    entry = render._Entry(1.9, 1.4e-6, np.full(4, 1.24), None, np.zeros(4, dtype=bool))
    frame = np.zeros((540, 960, 3), dtype=np.uint8)
    overlay.draw(frame, ["t = 5.97 s", "mujoco, dt 0.005 s", "chase camera"], [entry])
    row = frame[overlay.pad + overlay.line : overlay.pad + 2 * overlay.line].max(axis=(0, 2))  # the label line
    end = overlay.pad + overlay.font.getlength(overlay.labels[0])  # as drawn (at most 40 characters)
    gap = row[int(math.ceil(end)) + 1 : int(end + overlay.font.getlength("  ")) - 1]
    assert len(gap) >= 4 and gap.max() < 60  # blank between the label and the separator's bar
    assert row[int(end + overlay.font.getlength("  |  |e_p|")) - 4 :].max() > 120  # the field follows


def test_a_failed_requirement_in_the_video_of_its_run(tmp_path):
    # quadfl run of a scenario with a [[requirement]] and --video: the overlay names the requirement, its
    # robustness in the formula's unit and the deciding time; the bottom strip plots the signal.
    path = tmp_path / "offset.toml"
    path.write_text(FAILING_TOML)
    out = tmp_path / "offset.mp4"
    proc = run_main("run", str(path), "--video", str(out), "--size", "320x240", "--fps", "10", "--quiet")
    assert proc.returncode == 0, proc.stderr
    assert "requirement hold: FAIL" in proc.stdout
    frames = iio.imread(out, plugin="FFMPEG")
    assert len(frames) == 5
    strip = int(240 * render.STRIP_FRACTION) // 2 * 2
    for frame in frames[[0, -1]]:
        bottom = frame[240 - strip :]
        assert _near(bottom, render.FAIL_TEXT_RGB).sum() > 30  # threshold, marker, label in the FAIL colour
        assert (bottom.min(axis=-1) > 200).sum() > 10  # the white trace and cursor
        assert _near(frame[: 240 - strip], render.FAIL_TEXT_RGB).sum() > 30  # the overlay's FAIL lines


def test_requirement_marks_give_the_formulas_unit_and_the_deciding_sample(tmp_path):
    from quadfl.cli.render import requirement_marks
    from quadfl.verify.stl import parse_requirement
    from quadfl.verify.verdict import evaluate_log

    path = tmp_path / "offset.toml"
    path.write_text(FAILING_TOML)
    scenario = load_scenario(path)
    log = simulate(scenario)
    reqs = [parse_requirement(n, f) for n, f in scenario.requirements]
    (mark,) = requirement_marks(evaluate_log(reqs, log), log)
    # |e_p| starts at exactly 0.5 m and only decays: the worst sample is t = 0, 10 cm - 50 cm
    assert float(np.linalg.norm(log.position_error[0])) == 0.5
    assert np.all(np.linalg.norm(log.position_error, axis=1) <= 0.5)
    assert mark["passed"] is False and mark["robustness"] == "-40.00 cm" and mark["time"] == 0.0
    assert mark["predicate"] == "e_p <= 10 cm" and mark["signal"] == "e_p" and mark["unit"] == "cm"
    assert mark["threshold"] == pytest.approx(10.0, rel=1e-12)
    np.testing.assert_allclose(mark["trace"], np.linalg.norm(log.position_error, axis=1) / 0.01, rtol=1e-12)
    shown = render.requirement_marks({render.REQUIREMENT_MARKS_KEY: [mark, {"name": 3}, "junk"]})
    assert [m.name for m in shown] == ["hold"] and len(shown[0].trace) == log.n


def test_run_figures_name_the_plant_effects_in_their_titles(hover_log, tmp_path):
    from unittest import mock

    from quadfl.sim.metrics import plant_effects_text
    from quadfl.viz import plots

    md = json.loads(json.dumps(hover_log.metadata))
    md.setdefault("realism", {})["latency"] = 0.01
    effects = plant_effects_text(md)
    assert effects  # "latency 10 ms"
    titles = []

    def keep_title(fig, out_dir, stem):
        titles.append(fig._suptitle.get_text() if fig._suptitle else fig.axes[0].get_title())
        import matplotlib.pyplot as plt

        plt.close(fig)
        return []

    with mock.patch.object(plots, "save_figure", keep_title):
        plots.run_figures(SimLog(arrays=dict(hover_log.arrays), metadata=md), tmp_path)
    assert len(titles) >= 3 and all(f"plant: {effects}" in t for t in titles[:3]), titles

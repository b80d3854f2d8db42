"""Figures (Figs. 4-8, engine gap, linear prediction) and the reproduction report.

One shortened reproduction (5 % of every horizon) feeds all tests; its videos are tiny.
"""

from __future__ import annotations

import html
import re
import xml.etree.ElementTree as ET
from pathlib import Path

import imageio.v3 as iio
import imageio_ffmpeg
import numpy as np
import pytest

from conftest import assert_one_line_error, run_main
from quadfl.log import SimLog
from quadfl.scenario.format import load_scenario
from quadfl.sim.run.simulate import simulate
from quadfl.studies.report import Artifacts, write_report, write_reproduction
from quadfl.studies.reproduce import reproduce
from quadfl.viz.plots import PAPER_FIGURES, _decimate, linear_prediction


@pytest.fixture(scope="module")
def rep():
    return reproduce(engine="mujoco", cross_check="analytic", duration_scale=0.05)


@pytest.fixture(scope="module")
def artifacts(rep, tmp_path_factory):
    out = tmp_path_factory.mktemp("reproduce")
    return write_reproduction(rep, out, video=True, fps=8, size=(128, 96))


def test_every_paper_figure_is_written_as_png_and_svg(artifacts):
    for key in PAPER_FIGURES:
        paths = artifacts.figures[key]
        assert {p.suffix for p in paths} == {".png", ".svg"}
        for p in paths:
            assert p.is_file() and p.stat().st_size > 10_000, p
        png = next(p for p in paths if p.suffix == ".png")
        img = iio.imread(png)
        assert img.ndim == 3 and min(img.shape[:2]) > 300
        assert img[..., :3].std() > 10  # not a blank canvas
        svg = next(p for p in paths if p.suffix == ".svg")
        assert ET.parse(svg).getroot().tag.endswith("svg")


def test_beyond_the_paper_figures_are_written(artifacts, rep):
    assert artifacts.figures["engine-gap"][0].stat().st_size > 10_000
    for name in rep.logs:
        assert artifacts.figures[f"linear-{name}"][0].stat().st_size > 10_000


def test_report_references_files_that_exist(artifacts):
    text = artifacts.report.read_text()
    refs = re.findall(r'(?:src|href)="([^"]+)"', text)
    local = [html.unescape(r) for r in refs if not r.startswith("data:")]
    assert local, "the report links nothing"
    for ref in local:
        assert not Path(ref).is_absolute()
        assert (artifacts.report.parent / ref).is_file(), ref
    # every video is a <video> tag, every paper figure is embedded
    for spec, result in artifacts.videos:
        assert f'<video controls preload="metadata" width="128" src="{spec.name}"' in text
        assert imageio_ffmpeg.count_frames_and_secs(str(result.path))[0] == result.frames
    assert text.count("data:image/png;base64,") >= len(PAPER_FIGURES) + 1


def test_report_puts_each_claim_beside_its_figure_and_states_the_setup(artifacts, rep):
    import mujoco

    text = artifacts.report.read_text()
    for claim in rep.claims:
        assert html.escape(claim.paper) in text
        assert html.escape(claim.measured) in text
    # a claim about Fig. 6 sits in the section whose figure is Fig. 6
    section = text.split("<h3>Sim 1, Fig. 6</h3>")[1].split("<h3>")[0]
    assert "fig6-sim1-thrusts.png" in section and "peak |f_1..4|" in section
    section7 = text.split("<h3>Sim 2, Fig. 7</h3>")[1].split("<h3>")[0]
    assert "fig7-sim2-tracking.png" in section7 and "sim2-cg1-vs-cg2.mp4" in section7
    assert mujoco.__version__ in text
    assert "<td>0.001</td>" in text  # dt
    assert "held" in text and "mujoco" in text  # control mode and engine
    held = sum(c.holds for c in rep.claims)
    assert f"{held} of {len(rep.claims)} paper claims hold" in text


def test_report_without_videos(rep, artifacts, tmp_path):
    art = Artifacts(out_dir=tmp_path, report=tmp_path / "report.html", figures=artifacts.figures)
    text = write_report(rep, art, video_requested=False).read_text()
    assert "<video" not in text and "--no-video" in text
    for ref in re.findall(r'href="([^"]+)"', text):  # links to the figures elsewhere still resolve
        assert (tmp_path / html.unescape(ref)).is_file(), ref


def test_linear_prediction_initial_error_state_from_the_model(rep):
    # Sim 1: p(0) = (0, -1, 0) at hover (p'' = 0, p''' = 0), p_r = (cos t, sin t, sqrt(t + 0.1)).
    pred = linear_prediction(rep.logs["sim1"])
    z0 = np.sqrt(0.1)
    np.testing.assert_allclose(pred.e0[0], [-1.0, -1.0, -z0], atol=1e-12)  # e_p
    np.testing.assert_allclose(pred.e0[1], [0.0, -1.0, -0.5 / z0], atol=1e-12)  # -p_r'
    np.testing.assert_allclose(pred.e0[2], [1.0, 0.0, 0.25 * 0.1**-1.5], atol=1e-9)  # -p_r''
    np.testing.assert_allclose(pred.e0[3], [0.0, 1.0, -0.375 * 0.1**-2.5], atol=1e-7)  # -p_r'''
    np.testing.assert_allclose(pred.position_predicted[0], pred.e0[0], atol=1e-12)


def test_linear_prediction_matches_the_continuous_closed_loop_and_catches_wrong_gains():
    log = simulate(load_scenario("sim2-cg1").with_overrides(duration=3.0), "analytic")
    assert log.metadata["control"] == "continuous"
    pred = linear_prediction(log)
    # exact linearization: only the RK4 error of the 1 ms step remains (errors of metres here)
    assert pred.max_position_deviation < 1e-5
    assert pred.max_yaw_deviation < 1e-6
    assert np.abs(pred.position_measured).max() > 1.0
    # the same log described with CG2's gains does not match: the check has teeth
    md = dict(log.metadata)
    from quadfl.control.gains import CG2

    md["gains"] = CG2.as_dict()
    wrong = linear_prediction(SimLog(arrays=log.arrays, metadata=md))
    assert wrong.max_position_deviation > 0.1


def test_decimation_keeps_peaks():
    t = np.linspace(0, 20, 20001)
    y = np.sin(t)
    y[12345] = 500.0
    y[777] = -400.0
    idx = _decimate(t, y, n=1000)
    assert len(idx) < 1100
    assert 12345 in idx and 777 in idx and idx[0] == 0 and idx[-1] == len(t) - 1


def test_thinned_series_keep_global_extremes_first_and_last_samples():
    """Each plotted line is thinned to its own min/max per bucket (narrower than a pixel column):
    the global min and max and the first and last samples are drawn exactly; a NaN gap stays."""
    from quadfl.viz.plots import MAX_POINTS, fig_thrusts

    rng = np.random.default_rng(7)
    m = 20001
    t = np.linspace(0.0, 20.0, m)
    y = np.cumsum(rng.normal(size=m))
    y[3] = 550.0  # a Sim-1-like peak near t = 0
    y[m - 5] = -777.0
    y[1000:1003] = np.nan
    idx = _decimate(t, y)
    assert np.all(np.diff(idx) > 0) and idx[0] == 0 and idx[-1] == m - 1
    assert len(idx) <= MAX_POINTS + 3
    assert np.nanmax(y[idx]) == np.nanmax(y) == 550.0 and np.nanmin(y[idx]) == np.nanmin(y) == -777.0
    assert np.isnan(y[idx]).any()  # the gap is drawn as a gap
    # in a figure: every rotor line of Fig. 6 keeps its extremes and ends
    forces = np.column_stack([np.sin(t * (k + 1)) * 40.0 for k in range(4)])
    forces[2, 0], forces[5, 2] = 551.5, -523.25
    arrays = {
        "t": t,
        "position": np.zeros((m, 3)),
        "velocity": np.zeros((m, 3)),
        "attitude": np.zeros((m, 3)),
        "attitude_rate": np.zeros((m, 3)),
        "thrust": np.zeros(m),
        "thrust_rate": np.zeros(m),
        "torque": np.zeros((m, 3)),
        "rotor_forces": forces,
        "ref_position": np.zeros((m, 3)),
        "ref_yaw": np.zeros(m),
    }
    fig = fig_thrusts(SimLog(arrays=arrays, metadata={}))
    lines = [ln for ln in fig.axes[0].get_lines() if ln.get_label().startswith("f_")]
    assert len(lines) == 4
    for k, line in enumerate(lines):
        ys = np.asarray(line.get_ydata())
        assert len(ys) <= MAX_POINTS + 2
        assert ys.max() == forces[:, k].max() and ys.min() == forces[:, k].min()
        assert ys[0] == forces[0, k] and ys[-1] == forces[-1, k]
    import matplotlib.pyplot as plt

    plt.close(fig)


def test_figure_workers_draw_the_same_files_and_raise_a_figures_error(rep, tmp_path):
    from scipy.linalg import expm

    from quadfl.viz.plots import FigureRenderer, PlotError, _expm, _linear_figure, fig_thrusts

    log = rep.logs["sim1"]
    no_gains = SimLog(arrays=log.arrays, metadata={"scenario": "x"})
    for workers in (1, 2):
        out = tmp_path / str(workers)
        with FigureRenderer(workers) as renderer:
            renderer.submit("thrusts", out, "thrusts", fig_thrusts, (log,), cost=0.3)
            renderer.submit("linear", out, "linear", _linear_figure, (no_gains, "x"))
            with pytest.raises(PlotError, match="lacks the gains"):
                renderer.results()
        assert sorted(p.name for p in out.iterdir()) == ["thrusts.png", "thrusts.svg"]
    # eq. (15)'s matrix exponential without scipy's import
    A = np.random.default_rng(3).normal(size=(12, 12))
    for scale in (1e-3, 0.1, 3.0):
        np.testing.assert_allclose(
            _expm(A * scale), expm(A * scale), rtol=1e-12, atol=1e-13 * np.abs(expm(A * scale)).max()
        )


def test_reproduce_reports_each_run_as_it_finishes():
    calls = []
    rep = reproduce(
        engine="mujoco", cross_check="analytic", duration_scale=0.01, on_log=lambda *a: calls.append((a[0], a[2]))
    )
    assert calls == [(n, False) for n in rep.logs] + [(n, True) for n in rep.cross_logs]
    assert list(rep.logs) == list(rep.cross_logs) == ["sim1", "sim2-cg1", "sim2-cg2"]


def test_cli_run_writes_plots_and_video(tmp_path):
    proc = run_main(
        "run",
        "sim1",
        "--duration",
        "0.5",
        "--plot",
        str(tmp_path / "figs"),
        "--video",
        str(tmp_path / "v" / "run.mp4"),
        "--size",
        "128x96",
        "--fps",
        "10",
        "--quiet",
    )
    assert proc.returncode == 0, proc.stderr
    names = sorted(p.name for p in (tmp_path / "figs").iterdir())
    for kind in ("tracking", "path3d", "thrusts", "linear-prediction"):
        assert f"paper-sim1-{kind}.png" in names and f"paper-sim1-{kind}.svg" in names
    assert imageio_ffmpeg.count_frames_and_secs(str(tmp_path / "v" / "run.mp4"))[0] == 5
    assert "run.mp4" in proc.stdout


def test_cli_reproduce_rejects_an_unwritable_out_before_simulating(tmp_path):
    blocker = tmp_path / "afile"
    blocker.write_text("x")
    proc = run_main("reproduce", "--out", str(blocker), "--no-video")
    assert_one_line_error(proc, "--out", "not a directory")
    assert "paper claims" not in proc.stdout


def test_report_links_the_controller_comparison(rep, artifacts, tmp_path):
    """With a comparison in OUT/compare (quadfl reproduce --compare), the report links its files."""
    from quadfl.studies.compare import run_comparison
    from quadfl.studies.compare import write_report as write_comparison

    art = Artifacts(out_dir=tmp_path, report=tmp_path / "report.html", figures=artifacts.figures)
    assert "quadfl reproduce --compare" in write_report(rep, art, video_requested=False).read_text()
    comp = run_comparison(["paper", "small-angle"], ["suite-helix"], duration=0.3)
    write_comparison(comp, tmp_path / "compare")
    text = write_report(rep, art, video_requested=False).read_text()
    for ref in ("compare/comparison.md", "compare/comparison.csv", "compare/plots/suite-helix.png"):
        assert f'href="{ref}"' in text and (tmp_path / ref).is_file(), ref
    assert "small-angle" in text  # the table itself is shown

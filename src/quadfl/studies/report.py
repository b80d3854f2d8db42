"""The artefacts of ``quadfl reproduce``: figures, videos and one HTML report beside them.

Layout of the output folder (default ``videos/``)::

    report.html                 claims beside the measured figures; PNGs embedded (base64)
    figures/*.png, *.svg        Figs. 4-8, engine gap, linear prediction (SVG linked from the report)
    sim1-chase.mp4              Sim 1, chase camera
    sim1-wide.mp4               Sim 1, fixed wide camera (the whole path)
    sim2-cg1-vs-cg2.mp4         Sim 2, CG1 and CG2 as two vehicles in one scene, wide camera

The report opens without a server: figures are inside it, videos are ``<video>`` tags with relative
links to the MP4s beside it.
"""

from __future__ import annotations

import base64
import datetime as _dt
import html
import os
import platform
import re
import sys
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path

from quadfl.errors import QuadflError
from quadfl.paths import check_output_dir

__all__ = [
    "ReportError",
    "Artifacts",
    "VideoSpec",
    "paper_videos",
    "start_figures",
    "write_reproduction",
    "write_report",
    "versions",
]


class ReportError(QuadflError):
    """The report folder cannot be written."""


@dataclass(frozen=True)
class VideoSpec:
    """One video of the reproduction: file name, logs (scenario names), camera, caption."""

    name: str
    scenarios: tuple[str, ...]
    camera: str
    caption: str
    labels: tuple[str, ...] | None = None
    figure: int | None = None  # the paper figure whose claims the video is shown beside


def paper_videos() -> list[VideoSpec]:
    return [
        VideoSpec("sim1-chase.mp4", ("sim1",), "chase", "Sim 1 (time-varying reference, CG1), chase camera", figure=4),
        VideoSpec(
            "sim1-wide.mp4", ("sim1",), "wide", "Sim 1, fixed wide camera: the whole reference and flown path", figure=4
        ),
        VideoSpec(
            "sim2-cg1-vs-cg2.mp4",
            ("sim2-cg1", "sim2-cg2"),
            "wide",
            "Sim 2 (constant reference 5, 10, 15 m, yaw 1 rad): CG1 (blue trail) and CG2 (yellow trail) in one scene",
            ("CG1", "CG2"),
            figure=7,
        ),
    ]


@dataclass
class Artifacts:
    """What :func:`write_reproduction` wrote."""

    out_dir: Path
    report: Path
    figures: dict[str, list[Path]] = field(default_factory=dict)
    videos: list[tuple[VideoSpec, object]] = field(default_factory=list)  # (spec, render.VideoResult)
    seconds: dict[str, float] = field(default_factory=dict)


def versions() -> dict[str, str]:
    """Versions of Python, the platform and the packages that produced the results."""
    from importlib import metadata

    from quadfl import __version__

    out = {"quadfl": __version__, "python": sys.version.split()[0], "platform": platform.platform()}
    for pkg in ("mujoco", "numpy", "scipy", "control", "sympy", "matplotlib", "mediapy", "imageio-ffmpeg"):
        try:
            out[pkg] = metadata.version(pkg)
        except metadata.PackageNotFoundError:
            out[pkg] = "not installed"
    return out


def start_figures(out_dir: str | Path, workers: int | None = None):
    """The figure workers of a reproduction into ``out_dir`` (its ``figures/``), started before the
    simulations: pass ``.add`` to :func:`~quadfl.studies.reproduce.reproduce` as ``on_log`` and the result to
    :func:`write_reproduction` as ``figures``; close it (a context manager) when done."""
    from quadfl.studies.claims import SIM1_PEAK_WINDOW, SIM1_STEADY_FROM
    from quadfl.studies.reproduce import PAPER_SCENARIOS
    from quadfl.viz.plots import FigureRenderer, PaperFigures

    return PaperFigures(
        Path(out_dir) / "figures",
        FigureRenderer(workers),
        scenarios=PAPER_SCENARIOS,
        fig6_windows=(SIM1_PEAK_WINDOW, SIM1_STEADY_FROM),
    )


def write_reproduction(
    rep,
    out_dir: str | Path = "videos",
    *,
    video: bool = True,
    fps: float | None = None,
    size: tuple[int, int] | None = None,
    progress: bool = False,
    videos: Sequence[VideoSpec] | None = None,
    figures=None,
) -> Artifacts:
    """Figures, videos (unless ``video`` is False) and ``report.html`` of a :class:`~quadfl.studies.reproduce.Reproduction`.

    ``figures``: the :func:`start_figures` of this ``out_dir`` that was fed the runs of ``rep`` as they
    finished (its figures are being drawn); without it the figures start here. They are drawn in
    worker processes while the videos render.
    """

    out = check_output_dir(out_dir)
    art = Artifacts(out_dir=out, report=out / "report.html")
    t0 = time.perf_counter()
    own = figures is None
    if own:
        figures = start_figures(out)
        for name, log in rep.logs.items():
            figures.add(name, log)
        for name, log in rep.cross_logs.items():
            figures.add(name, log, cross=True)
    elif Path(figures.out_dir).resolve() != (out / "figures").resolve():
        raise ReportError(f"the figures were started for {str(figures.out_dir)!r}, not {str(out / 'figures')!r}")
    try:
        if video:
            from quadfl.viz.render import DEFAULT_FPS, DEFAULT_SIZE, render_video

            t1 = time.perf_counter()
            for spec in videos or paper_videos():
                logs = [rep.logs[s] for s in spec.scenarios]
                result = render_video(
                    logs,
                    out / spec.name,
                    camera=spec.camera,
                    fps=fps or DEFAULT_FPS,
                    size=size or DEFAULT_SIZE,
                    labels=spec.labels,
                    progress=progress,
                )
                art.videos.append((spec, result))
            art.seconds["videos"] = time.perf_counter() - t1
        art.figures = figures.finish()
    finally:
        if own:
            figures.close()
    art.seconds["figures"] = time.perf_counter() - t0 - art.seconds.get("videos", 0.0)  # the wait beyond the videos
    write_report(rep, art, predictions=figures.predictions, video_requested=video)
    return art


# ---- HTML -----------------------------------------------------------------------------------------

_CSS = """
body { font-family: system-ui, -apple-system, 'Segoe UI', sans-serif; margin: 0 auto; max-width: 1400px;
       padding: 1em 2em; color: #1b1f24; background: #fafbfc; }
h1 { font-size: 1.5em; } h2 { border-bottom: 1px solid #d0d7de; padding-bottom: .2em; margin-top: 2em; }
table { border-collapse: collapse; margin: .5em 0; font-size: .92em; }
td, th { border: 1px solid #d0d7de; padding: .3em .6em; text-align: left; vertical-align: top; }
th { background: #eef1f4; }
.pass { color: #116329; font-weight: bold; } .fail { color: #cf222e; font-weight: bold; }
.pair { display: flex; gap: 1.5em; align-items: flex-start; flex-wrap: wrap; margin: 1em 0; }
.pair > .claims { flex: 1 1 420px; } .pair > .figs { flex: 1.4 1 560px; }
figure { margin: 0 0 1em 0; } figure img, video { max-width: 100%; border: 1px solid #d0d7de; background: white; }
figcaption { font-size: .85em; color: #57606a; }
pre { background: #f0f2f4; padding: .8em; overflow-x: auto; font-size: .82em; }
.summary { font-size: 1.1em; }
"""

_FIG_KEYS = {4: "fig4", 5: "fig5", 6: "fig6", 7: "fig7", 8: "fig8"}


def _figure_numbers(source: str) -> list[int]:
    """'Sim 1, Figs. 4-5' -> [4, 5]; 'Sim 2, Fig. 7' -> [7]; 'Table 2' -> []."""
    m = re.search(r"Figs?\.\s*([\d\s,\-\u2013]+)", source)
    if not m:
        return []
    out: list[int] = []
    for part in re.split(r"\s*,\s*", m.group(1).strip()):
        bounds = [int(x) for x in re.split(r"\s*[\-\u2013]\s*", part) if x.strip().isdigit()]
        if len(bounds) == 2:
            out.extend(range(bounds[0], bounds[1] + 1))
        elif bounds:
            out.append(bounds[0])
    return out


def _rel(path: Path, base: Path) -> str:
    return Path(os.path.relpath(path, base)).as_posix()


def _img(paths: Sequence[Path], base: Path, caption: str) -> str:
    png = next((p for p in paths if p.suffix == ".png"), None)
    svg = next((p for p in paths if p.suffix == ".svg"), None)
    if png is None:
        return ""
    data = base64.b64encode(png.read_bytes()).decode("ascii")
    link = f' &middot; <a href="{html.escape(_rel(svg, base))}">SVG</a>' if svg else ""
    return (
        f'<figure><img alt="{html.escape(caption)}" src="data:image/png;base64,{data}">'
        f'<figcaption>{html.escape(caption)} &middot; <a href="{html.escape(_rel(png, base))}">PNG</a>{link}</figcaption></figure>'
    )


def _video(spec: VideoSpec, result, base: Path) -> str:
    rel = html.escape(_rel(result.path, base))
    return (
        f'<figure><video controls preload="metadata" width="{result.size[0]}" src="{rel}"></video>'
        f"<figcaption>{html.escape(spec.caption)} &middot; {result.frames} frames at {result.fps:g} fps, "
        f'{result.size[0]}x{result.size[1]}, H.264 &middot; <a href="{rel}">{html.escape(spec.name)}</a></figcaption></figure>'
    )


def _claim_rows(claims) -> str:
    rows = ["<table><tr><th></th><th>the paper says</th><th>measured here</th></tr>"]
    for c in claims:
        cls, word = ("pass", "PASS") if c.holds else ("fail", "FAIL")
        rows.append(
            f'<tr><td class="{cls}">{word}</td><td>{html.escape(c.paper)}</td><td>{html.escape(c.measured)}</td></tr>'
        )
    rows.append("</table>")
    return "\n".join(rows)


def write_report(rep, art: Artifacts, *, predictions: Mapping | None = None, video_requested: bool = True) -> Path:
    """Write ``art.report`` from the reproduction and the artefacts already on disk."""
    from quadfl.studies.reproduce import format_claims
    from quadfl.viz.plots import PAPER_FIGURES

    base = art.out_dir
    first = next(iter(rep.logs.values()))
    md = first.metadata
    held = sum(c.holds for c in rep.claims)
    cross_engine = next(iter(rep.cross_logs.values())).metadata.get("engine") if rep.cross_logs else None
    parts: list[str] = []
    parts.append(
        f'<!DOCTYPE html><html lang="en"><head><meta charset="utf-8"><title>quadfl reproduction report</title>'
        f"<style>{_CSS}</style></head><body>"
    )
    parts.append(
        "<h1>Reproduction: &ldquo;Trajectory Tracking Control of a Quadrotor Using Feedback Linearization&rdquo;</h1>"
    )
    verdict = "pass" if held == len(rep.claims) else "fail"
    parts.append(
        f'<p class="summary"><span class="{verdict}">{held} of {len(rep.claims)} paper claims hold</span> '
        f"&middot; engine <b>{html.escape(rep.engine)}</b> ({html.escape(str(md.get('control', '?')))} control)"
        + (f", cross-checked on <b>{html.escape(str(cross_engine))}</b>" if cross_engine else "")
        + f" &middot; generated {html.escape(_dt.datetime.now(_dt.UTC).strftime('%Y-%m-%d %H:%M UTC'))}</p>"
    )

    # run set-up
    parts.append(
        "<h2>Set-up</h2><table><tr><th>scenario</th><th>engine</th><th>control</th><th>dt [s]</th><th>duration [s]</th>"
        "<th>gains</th><th>status</th><th>wall time [s]</th></tr>"
    )
    for name, log in list(rep.logs.items()) + [(f"{n} (cross-check)", l) for n, l in rep.cross_logs.items()]:
        m = log.metadata
        secs = rep.seconds.get(
            name.replace(" (cross-check)", f" ({m.get('engine')})"), rep.seconds.get(name, float("nan"))
        )
        parts.append(
            f"<tr><td>{html.escape(name)}</td><td>{html.escape(str(m.get('engine')))}</td><td>{html.escape(str(m.get('control')))}</td>"
            f"<td>{m.get('dt')}</td><td>{m.get('duration')}</td><td>{html.escape(str((m.get('gains') or {}).get('name')))}</td>"
            f"<td>{html.escape(str(m.get('status')))}</td><td>{secs:.1f}</td></tr>"
        )
    parts.append("</table>")
    vers = versions()
    parts.append(
        "<table><tr>"
        + "".join(f"<th>{html.escape(k)}</th>" for k in vers)
        + "</tr><tr>"
        + "".join(f"<td>{html.escape(v)}</td>" for v in vers.values())
        + "</tr></table>"
    )

    # claims, grouped by source, each group beside its figures
    groups: dict[str, list] = {}
    for c in rep.claims:
        groups.setdefault(c.source, []).append(c)
    parts.append("<h2>Paper claims beside the measured figures</h2>")
    shown: set[int] = set()  # indices into art.videos
    for source, claims in groups.items():
        numbers = _figure_numbers(source)
        figs = []
        for num in numbers:
            key = _FIG_KEYS.get(num)
            if key and key in art.figures:
                figs.append(_img(art.figures[key], base, PAPER_FIGURES[key]))
        for i, (spec, result) in enumerate(art.videos):
            if i not in shown and spec.figure in numbers:
                shown.add(i)
                figs.append(_video(spec, result, base))
        figs_html = f'<div class="figs">{"".join(figs)}</div>' if figs else ""
        parts.append(
            f'<h3>{html.escape(source)}</h3><div class="pair"><div class="claims">{_claim_rows(claims)}</div>'
            f"{figs_html}</div>"
        )
    rest = [_video(spec, result, base) for i, (spec, result) in enumerate(art.videos) if i not in shown]
    if rest:
        parts.append("<h3>Videos</h3>" + "".join(rest))
    if not video_requested:
        parts.append("<p>Videos were not rendered (<code>--no-video</code>).</p>")
    elif art.videos:
        parts.append(
            "<p>In the videos: dashed red line = reference path, red sphere = current reference point, "
            "blue (and yellow) line = flown trail; arrows at the rotors = the rotor forces applied (the "
            "commands, without rotor limits), length proportional to the force on the vehicle's own scale "
            "(clipped), green = positive, magenta = negative (pointing down: a thrust no propeller can give), "
            "white = saturated (clipped to its limit; a thin white line reaches out to the command); orange bar = "
            "heading (body +x). Overlay: time, |e_p|, e_psi, commanded and applied rotor forces (saturated in red, "
            "marked !).</p>"
        )

    # beyond the paper
    parts.append("<h2>Beyond the paper</h2>")
    if rep.cross_logs and "engine-gap" in art.figures:
        rows = "".join(
            f"<tr><td>{html.escape(n)}</td><td>{rep.engine_gap(n):.2e}</td><td>{rep.logs[n].metadata.get('dt')}</td></tr>"
            for n in rep.logs
        )
        parts.append(
            f'<h3>{html.escape(rep.engine)} vs {html.escape(str(cross_engine))}</h3><div class="pair"><div class="claims">'
            f"<p>The same scenario on both engines; the difference is the hold of the control over each step "
            f"and the integrators, so it shrinks with dt.</p><table><tr><th>scenario</th><th>max |p difference| [m]</th>"
            f'<th>dt [s]</th></tr>{rows}</table></div><div class="figs">'
            f"{_img(art.figures['engine-gap'], base, 'trajectory difference between the engines')}</div></div>"
        )
    parts.append("<h3>Tracking error against the linear error dynamics of eq. (15)</h3>")
    parts.append(
        "<p>Feedback linearization makes the tracking error obey e'''' + K4 e''' + K3 e'' + K2 e' + K1 e = 0 "
        "exactly in continuous time; the prediction e(t) = expm((A &minus; BK) t) e(0) starts from the "
        "log's own initial error (e_p'', e_p''' from the model at u = m g, u' = 0). Deviations measure the "
        "sampled-and-held control and the integrator.</p>"
    )
    if predictions:
        rows = "".join(
            f"<tr><td>{html.escape(n)}</td><td>{p.max_position_deviation:.2e}</td><td>{p.max_yaw_deviation:.2e}</td></tr>"
            for n, p in predictions.items()
        )
        parts.append(
            f"<table><tr><th>scenario</th><th>max |e_p &minus; e_p,lin| [m]</th><th>max |e_psi &minus; e_psi,lin| [rad]</th></tr>{rows}</table>"
        )
    for name in rep.logs:
        key = f"linear-{name}"
        if key in art.figures:
            parts.append(_img(art.figures[key], base, f"{name}: measured tracking error vs eq. (15)"))

    parts.append("<h3>Comparison with other controllers</h3>")
    compare_md = base / "compare" / "comparison.md"
    if compare_md.is_file():
        parts.append(
            f"<p>The paper's law against its small-angle version, SE(3) and cascaded PID on the trajectory suite "
            f'(<code>quadfl compare</code>): <a href="{_rel(compare_md, base)}">comparison.md</a>, '
            f'<a href="{_rel(compare_md.with_suffix(".csv"), base)}">comparison.csv</a>; error plots: '
            + ", ".join(
                f'<a href="{_rel(p, base)}">{html.escape(p.stem)}</a>'
                for p in sorted((base / "compare" / "plots").glob("*.png"))
            )
            + f".</p><pre>{html.escape(compare_md.read_text(encoding='utf-8'))}</pre>"
        )
    else:
        parts.append(
            f"<p>Not run. <code>quadfl reproduce --compare</code> (or <code>quadfl compare --out "
            f"{html.escape(str(base / 'compare'))}</code>) adds the paper's law against its small-angle version, "
            "SE(3) and cascaded PID on the trajectory suite here.</p>"
        )

    parts.append("<h2>Claims table (as printed by <code>quadfl reproduce</code>)</h2>")
    parts.append(f"<pre>{html.escape(format_claims(rep))}</pre>")
    parts.append("</body></html>")
    try:
        art.report.write_text("\n".join(parts), encoding="utf-8")
    except OSError as exc:
        raise ReportError(f"cannot write {str(art.report)!r}: {exc.strerror or exc}") from None
    return art.report

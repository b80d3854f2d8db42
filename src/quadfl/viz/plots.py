"""Figures of the paper (Figs. 4-8) and two it lacks, with matplotlib (Agg), as PNG and SVG.

* Fig. 4: position components and yaw against the reference vs time (Sim 1);
* Fig. 5: the 3-D path against the reference (Sim 1);
* Fig. 6: the four rotor thrusts vs time (Sim 1), with the claims' 100 N and 50 N levels;
* Fig. 7: Sim 2 trajectories with CG1 (solid blue) and CG2 (dashed black), reference dashed red;
* Fig. 8: their rotor thrusts;
* a run's rotor forces at its vehicle's scale (``quadfl run --plot``, :func:`fig_rotor_forces`):
  the vehicle's rotor limits and hover force per rotor, commanded and applied, over the run's
  horizon; several runs are labelled by what differs between them (:func:`run_labels`);
* engine gap: MuJoCo vs analytic trajectory difference vs time, per scenario;
* linear prediction: the measured tracking error against the linear error dynamics of eq. (15),
  e(t) = expm((A - B K) t) e(0), and the yaw error against e_psi'' + k_psi2 e_psi' + k_psi1 e_psi = 0.

Long logs are thinned for drawing, each line on its own, to its min/max envelope per bucket of
samples, a bucket narrower than a pixel column: peaks (the > 100 N rotor forces near t = 0 of Sim 1)
survive at their samples and SVGs stay small. The figures of ``quadfl reproduce`` are drawn in worker
processes (:class:`FigureRenderer`), while the simulations run.
"""

from __future__ import annotations

import functools
import os
import sys
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from quadfl.errors import QuadflError
from quadfl.log import SimLog
from quadfl.viz.labels import run_label, run_labels

__all__ = [
    "PlotError",
    "LinearPrediction",
    "linear_prediction",
    "fig_tracking",
    "fig_path3d",
    "fig_thrusts",
    "fig_compare_tracking",
    "fig_compare_thrusts",
    "fig_rotor_forces",
    "run_label",
    "run_labels",
    "RunScale",
    "run_scale",
    "several_run_figures",
    "fig_engine_gap",
    "fig_linear_prediction",
    "save_figure",
    "run_figures",
    "paper_figures",
    "PaperFigures",
    "FigureRenderer",
    "figure_workers",
    "PAPER_FIGURES",
]

PAPER_FIGURES = {
    "fig4": "Fig. 4: position and yaw against the reference (Sim 1)",
    "fig5": "Fig. 5: 3-D path against the reference (Sim 1)",
    "fig6": "Fig. 6: rotor thrusts (Sim 1)",
    "fig7": "Fig. 7: Sim 2 trajectories, CG1 and CG2",
    "fig8": "Fig. 8: Sim 2 rotor thrusts, CG1 and CG2",
}
MAX_POINTS = 3000
"""Points a plotted series is thinned to (:func:`_decimate`): 1500 buckets, more than the pixel columns
of the widest axes (a 7.5 in figure at 150 dpi is 1125 px wide)."""
REF_STYLE: dict[str, Any] = dict(color="tab:red", linestyle="--", linewidth=1.4, label="reference")
RUN_STYLES: tuple[dict[str, Any], ...] = (
    dict(color="tab:blue", linestyle="-", linewidth=1.4),
    dict(color="black", linestyle="--", linewidth=1.4),
    dict(color="tab:green", linestyle="-.", linewidth=1.2),
    dict(color="tab:purple", linestyle=":", linewidth=1.2),
)


class PlotError(QuadflError):
    """A figure cannot be made or written."""


def _plt():
    import matplotlib

    matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt

    return plt


def _decimate(t: np.ndarray, *ys: np.ndarray, n: int = MAX_POINTS) -> np.ndarray:
    """Indices to draw: every sample of a short log, else the first and last samples and, in each of
    about ``n / 2`` equal buckets of samples, the argmin and argmax of every column of ``ys``.

    A bucket is narrower than a pixel column of the figure (``MAX_POINTS`` is more than twice the
    widest axes' width in pixels at 150 dpi), so in every pixel column the drawn line reaches the
    extremes the full series reaches: every peak (the +-550 N rotor forces near t = 0 of Sim 1) is
    kept at its sample, and the global min and max of each series are among the indices. Non-finite samples are never a bucket's
    min or max; the first one of a bucket is kept, so a gap in the line stays a gap.
    """
    m = len(t)
    if m <= n:
        return np.arange(m)
    width = -(-m // max(1, n // 2))  # samples per bucket (ceil)
    buckets = -(-m // width)
    pad = buckets * width - m  # the last bucket is short: padded with values never chosen
    starts = np.arange(buckets) * width
    keep = [np.array([0, m - 1])]
    for y in ys:
        y = np.asarray(y, dtype=float).reshape(m, -1)
        for col in y.T:
            finite = np.isfinite(col)
            lo = np.concatenate([np.where(finite, col, np.inf), np.full(pad, np.inf)]).reshape(buckets, width)
            hi = np.concatenate([np.where(finite, col, -np.inf), np.full(pad, -np.inf)]).reshape(buckets, width)
            keep.append(starts + lo.argmin(axis=1))
            keep.append(starts + hi.argmax(axis=1))
            if not finite.all():
                bad = np.concatenate([~finite, np.zeros(pad, bool)]).reshape(buckets, width)
                rows = np.flatnonzero(bad.any(axis=1))
                keep.append(starts[rows] + bad[rows].argmax(axis=1))
    idx = np.unique(np.concatenate(keep))
    return idx[idx < m]


MAX_DRAWN = 1e150
"""Values beyond +-this (a diverged or hand-made log's 1e308) are drawn as gaps: matplotlib's axis
and tick arithmetic overflows on a span near the largest double."""


def _drawable(y) -> np.ndarray:
    """``y`` as floats with values beyond :data:`MAX_DRAWN` (and infinities) replaced by NaN (gaps)."""
    y = np.asarray(y, dtype=float)
    with np.errstate(invalid="ignore"):
        return np.where(np.abs(y) <= MAX_DRAWN, y, np.nan)


GAP_NOTE = f"samples not finite or beyond {MAX_DRAWN:g} are drawn as gaps: only the finite part is plotted"
"""The note :func:`save_figure` writes at the foot of a figure that has such gaps."""


def _mark_gaps(fig, *drawn: np.ndarray) -> None:
    """Flag ``fig`` for :data:`GAP_NOTE` where a series it draws (:func:`_drawable` values) has a gap."""
    if not all(np.isfinite(d).all() for d in drawn):
        fig._quadfl_gaps = True


def _plot_thinned(ax, t: np.ndarray, y: np.ndarray, method: str = "plot", floor: float | None = None, **style):
    """``ax.plot`` (or ``ax.semilogy``) of y(t) thinned by :func:`_decimate`, each line on its own
    extremes; ``floor`` clips from below (log axes: exact zeros). Values beyond :data:`MAX_DRAWN`
    are gaps (:func:`_drawable`)."""
    t, y = _drawable(t), _drawable(y)
    _mark_gaps(ax.figure, t, y)
    idx = _decimate(t, y)
    yy = y[idx] if floor is None else np.maximum(y[idx], floor)
    return getattr(ax, method)(t[idx], yy, **style)


_SUPERSCRIPT = str.maketrans("-0123456789", "\u207b\u2070\u00b9\u00b2\u00b3\u2074\u2075\u2076\u2077\u2078\u2079")


def _power_label(value: float, pos=None) -> str:
    """'10⁻⁵' for a power of ten (else ''): the log axis' tick labels as plain text, since
    matplotlib's mathtext labels ($10^{-5}$) cost a parse per label, DPI and backend."""
    if not (np.isfinite(value) and value > 0):
        return ""
    e = int(np.round(np.log10(value)))
    return "10" + str(e).translate(_SUPERSCRIPT) if abs(value / 10.0**e - 1.0) < 1e-6 else ""


def _log_floor(ax, values: Sequence[np.ndarray], decades: float = 9.0) -> None:
    """Keep a semilog axis to ``decades`` below its largest value (exact zeros at t = 0 would
    otherwise pull it down to 1e-16); label its decades 10⁻⁵ etc."""
    from matplotlib.ticker import FuncFormatter

    ax.yaxis.set_major_formatter(FuncFormatter(_power_label))
    drawn = [d[np.isfinite(d)] for d in (_drawable(v) for v in values)]  # what the axis shows: no inf, no 1e308
    top = max((float(d.max()) for d in drawn if d.size), default=0.0)
    if top > 0:
        ax.set_ylim(bottom=top * 10.0 ** (-decades))


def _label(log: SimLog, default: str) -> str:
    return run_label(log.metadata) or default


@dataclass(frozen=True)
class RunScale:
    """What a run's figures are scaled to, from its log's metadata.

    Attributes
    ----------
    t0, t_end : the run's horizon [s]: its first time and the scenario's duration (a run that
        stopped early still spans the horizon it was asked to fly).
    vehicle : name of the simulated vehicle.
    limits : (4, 2) rotor limits [N] the simulation applied (``realism.rotor_limits``, else the
        vehicle's own), or None.
    hover : (4,) what each rotor holds at hover, B^-1 (m g, 0, 0, 0) [N], or None when the log
        lacks the vehicle's numbers.
    """

    t0: float
    t_end: float
    vehicle: str
    limits: np.ndarray | None
    hover: np.ndarray | None


def run_scale(log: SimLog) -> RunScale:
    """The horizon, rotor limits and hover forces of a run (:class:`RunScale`). The vehicle is the
    one the log's metadata records (``plant_vehicle`` where the plant differed, else ``vehicle``; its
    parameters as :func:`quadfl.model.vehicle.vehicle_from_metadata` reads them, without re-importing an
    MJCF file); logs without it (older, or hand-made) get no levels."""
    from quadfl.model.params import QuadParams

    md = log.metadata
    t0 = float(log.t[0]) if log.n else 0.0
    t_end = float(log.t[-1]) if log.n else t0
    duration = md.get("duration")
    if isinstance(duration, (int, float)) and np.isfinite(duration) and duration > t0:
        t_end = max(float(duration), t_end if np.isfinite(t_end) else float(duration))
    if not np.isfinite(t_end) or t_end <= t0:
        t_end = t0 + 1.0
    params = None
    name = "?"
    for key in ("plant_vehicle", "vehicle"):
        v = md.get(key)
        if isinstance(v, Mapping) and isinstance(v.get("params"), Mapping):
            try:
                params = QuadParams.from_dict(v["params"])
            except (AttributeError, TypeError, ValueError, QuadflError):
                continue
            name = str(v.get("name") or params.name)
            break
    if params is None and isinstance(md.get("params"), Mapping):
        try:
            params = QuadParams.from_dict(md["params"])
            name = params.name
        except (AttributeError, TypeError, ValueError, QuadflError):
            params = None
    limits = None
    realism = md.get("realism")
    raw = realism.get("rotor_limits") if isinstance(realism, Mapping) else None
    if raw is None and params is not None:
        raw = params.rotor_limits
    if raw is not None:
        try:
            limits = np.broadcast_to(np.asarray(raw, float), (4, 2)).copy()
        except (TypeError, ValueError):
            limits = None
        if limits is not None and not np.all(np.isfinite(limits)):
            limits = None
    hover = None
    if params is not None:
        with np.errstate(all="ignore"):
            hover = np.asarray(params.hover_forces, float)
        if not np.all(np.isfinite(hover)):
            hover = None
    return RunScale(t0=t0, t_end=t_end, vehicle=name, limits=limits, hover=hover)


def _set_horizon(axes, scale: RunScale) -> None:
    for ax in np.ravel(axes):
        ax.set_xlim(scale.t0, scale.t_end)


def _levels(values: np.ndarray) -> list[float]:
    """The distinct values of ``values`` (to 1e-12 relative), in order."""
    out: list[float] = []
    for v in np.ravel(values):
        v = float(v)
        if not any(abs(v - u) <= 1e-12 * max(abs(u), abs(v), 1e-300) for u in out):
            out.append(v)
    return out


def _padded(lo: float, hi: float, pad: float = 0.08) -> tuple[float, float]:
    """(lo, hi) widened by ``pad`` of its span (a flat span by 10 % of its value, or 1)."""
    span = hi - lo
    if not span > 0:
        span = abs(hi) * 0.2 if hi != 0 else 2.0
        return lo - span / 2, hi + span / 2
    return lo - pad * span, hi + pad * span


def _finite_range(*arrays) -> tuple[float, float] | None:
    vals = [_drawable(a).ravel() for a in arrays if np.size(a)]
    vals = [v[np.isfinite(v)] for v in vals]
    vals = [v for v in vals if v.size]
    if not vals:
        return None
    return float(min(v.min() for v in vals)), float(max(v.max() for v in vals))


def _mask_spans(t: np.ndarray, mask: np.ndarray, min_gap: float) -> list[tuple[float, float]]:
    """Time spans [t_start, t_end) where ``mask`` holds (row k held over [t_k, t_k+1)); spans closer
    than ``min_gap`` [s] are merged, so a chattering saturation is drawn as a few bands, not 10^5."""
    mask = np.asarray(mask, bool)
    if not mask.any():
        return []
    edges = np.diff(np.concatenate([[0], mask.astype(np.int8), [0]]))
    starts, ends = np.flatnonzero(edges == 1), np.flatnonzero(edges == -1)
    tt = np.append(t, t[-1] + (t[-1] - t[-2] if len(t) > 1 else 0.0))
    spans: list[tuple[float, float]] = []
    for a, b in zip(tt[starts], tt[ends]):
        if spans and a - spans[-1][1] < min_gap:
            spans[-1] = (spans[-1][0], float(b))
        else:
            spans.append((float(a), float(b)))
    return spans


def save_figure(fig, out_dir: str | Path, stem: str) -> list[Path]:
    """Write ``stem``.png (150 dpi) and ``stem``.svg into ``out_dir``; returns both paths.

    The figure's layout engine runs once, here, at the PNG's 150 dpi (as savefig would run it), and
    is then removed: each file is drawn once. savefig with a layout engine (even 'none') draws the
    whole figure an extra time before each file just to lay it out, which was a third of the time.
    """
    import matplotlib

    plt = _plt()
    out_dir = Path(out_dir)
    if getattr(fig, "_quadfl_gaps", False):  # a log with NaN, inf or 1e308 samples: say what is not drawn
        fig.supxlabel(GAP_NOTE, fontsize=7, color="tab:red")  # below the axes: the layout makes room for it
    try:
        out_dir.mkdir(parents=True, exist_ok=True)
        paths = [out_dir / f"{stem}.png", out_dir / f"{stem}.svg"]
        fig.set_dpi(150)
        engine = fig.get_layout_engine()
        if engine is not None:
            engine.execute(fig)  # axes and titles placed in figure fractions, kept for both files
            with matplotlib.rc_context({"figure.autolayout": False, "figure.constrained_layout.use": False}):
                fig.set_layout_engine(None)
        with np.errstate(over="ignore", invalid="ignore"):  # matplotlib's tick maths on a log's 1e308 values
            fig.savefig(paths[0], dpi=150)
            fig.savefig(paths[1])
    except OSError as exc:
        raise PlotError(f"cannot write figure {stem!r} into {str(out_dir)!r}: {exc.strerror or exc}") from None
    finally:
        plt.close(fig)
    return paths


# ---- Figs. 4-8 ------------------------------------------------------------------------------------


def fig_compare_tracking(logs: Mapping[str, SimLog], title: str):
    """x, y, z [m] and yaw [rad] vs t [s] of each log (solid blue, dashed black, ...) and the reference."""
    plt = _plt()
    fig, axes = plt.subplots(4, 1, figsize=(7.5, 8.0), sharex=True, layout="constrained")
    names = ("p_x [m]", "p_y [m]", "p_z [m]", "yaw psi [rad]")
    first = next(iter(logs.values()))
    for k, ax in enumerate(axes):
        ref = first.ref_position[:, k] if k < 3 else first.ref_yaw
        _plot_thinned(ax, first.t, ref, **REF_STYLE)
        for j, (label, log) in enumerate(logs.items()):
            y = log.position[:, k] if k < 3 else log.attitude[:, 2]
            _plot_thinned(ax, log.t, y, label=label, **RUN_STYLES[j % len(RUN_STYLES)])
        ax.set_ylabel(names[k])
        ax.grid(True, alpha=0.3)
    _set_horizon(axes, _common_horizon(logs.values()))
    axes[0].legend(loc="best", fontsize=8)
    axes[-1].set_xlabel("t [s]")
    fig.suptitle(title)
    return fig


def _common_horizon(logs) -> RunScale:
    """The span of every log's horizon (first time to the latest duration)."""
    scales = [run_scale(log) for log in logs]
    return RunScale(
        t0=min(sc.t0 for sc in scales), t_end=max(sc.t_end for sc in scales), vehicle="", limits=None, hover=None
    )


def fig_tracking(log: SimLog, title: str = "Fig. 4: position and yaw (solid blue) against the reference (dashed red)"):
    return fig_compare_tracking({_label(log, "run"): log}, title)


def fig_path3d(logs: Mapping[str, SimLog] | SimLog, title: str = "Fig. 5: path (blue) against the reference (red)"):
    """3-D path [m] of each log against the reference."""
    plt = _plt()
    if isinstance(logs, SimLog):
        logs = {_label(logs, "run"): logs}
    fig = plt.figure(figsize=(7.0, 6.0), layout="constrained")
    ax = fig.add_subplot(projection="3d")
    first = next(iter(logs.values()))
    ref_position = _drawable(first.ref_position)
    _mark_gaps(fig, ref_position)
    i = _decimate(first.t, ref_position)
    r = ref_position[i]
    style = dict(REF_STYLE)
    ax.plot(r[:, 0], r[:, 1], r[:, 2], **style)
    if len(r) and np.all(np.isfinite(ref_position)) and np.ptp(ref_position, axis=0).max() < 1e-9:
        ax.scatter(*ref_position[0], color="tab:red", s=40, marker="x")
    for j, (label, log) in enumerate(logs.items()):
        position = _drawable(log.position)
        _mark_gaps(fig, position)
        idx = _decimate(log.t, position)
        p = position[idx]
        ax.plot(p[:, 0], p[:, 1], p[:, 2], label=label, **RUN_STYLES[j % len(RUN_STYLES)])
        if len(p):
            ax.scatter(*position[0], color=RUN_STYLES[j % len(RUN_STYLES)]["color"], s=20, marker="o")
    ax.set_xlabel("p_x [m]")
    ax.set_ylabel("p_y [m]")
    ax.set_zlabel("p_z [m]")
    ax.legend(loc="upper left", fontsize=8)
    ax.set_title(title, fontsize=10)
    return fig


def fig_thrusts(
    log: SimLog,
    title: str = "Fig. 6: rotor thrusts",
    peak_window: float = 1.0,
    peak_level: float = 100.0,
    steady_from: float = 5.0,
    steady_level: float = 50.0,
):
    """f_1..f_4 [N] vs t: full range (top, with +-``peak_level`` over t <= ``peak_window``) and zoomed
    to the steady state (bottom, +-``steady_level`` from ``steady_from``): the two claims of Fig. 6."""
    plt = _plt()
    fig, (top, bottom) = plt.subplots(2, 1, figsize=(7.5, 6.5), sharex=True, layout="constrained")
    colours = ("tab:blue", "tab:orange", "tab:green", "tab:purple")
    for ax in (top, bottom):
        for k in range(4):
            _plot_thinned(ax, log.t, log.rotor_forces[:, k], color=colours[k], linewidth=1.1, label=f"f_{k + 1}")
        ax.grid(True, alpha=0.3)
        ax.set_ylabel("rotor force [N]")
    top.hlines(
        [peak_level, -peak_level],
        0,
        peak_window,
        colors="tab:red",
        linestyles=":",
        label=f"+-{peak_level:g} N, t <= {peak_window:g} s",
    )
    t_end = float(log.t[-1]) if log.n else steady_from
    bottom.hlines(
        [steady_level, -steady_level],
        steady_from,
        t_end,
        colors="tab:red",
        linestyles=":",
        label=f"+-{steady_level:g} N, t >= {steady_from:g} s",
    )
    late = _finite_range(np.abs(log.rotor_forces[log.t >= steady_from]))  # a non-finite force is a gap
    lim = max(1.3 * steady_level, 1.2 * late[1] if late is not None else 0.0)
    bottom.set_ylim(-lim, lim)
    top.legend(loc="upper right", fontsize=8, ncol=5)
    bottom.legend(loc="upper right", fontsize=8)
    top.set_title("full range", fontsize=9)
    bottom.set_title("steady state (zoom)", fontsize=9)
    bottom.set_xlabel("t [s]")
    fig.suptitle(title)
    return fig


def fig_compare_thrusts(
    logs: Mapping[str, SimLog],
    title: str = "Fig. 8: rotor thrusts, CG1 (solid blue) and CG2 (dashed black)",
    normalize: bool | None = None,
):
    """f_1..f_4 [N] vs t, one panel per rotor, one line style per log, with each vehicle's rotor
    limits (dotted, in its line's colour) where the logs record them.

    ``normalize``: draw f_i / f_hover,i (each vehicle's own hover force, B^-1 (m g, 0, 0, 0)), so that
    vehicles of different sizes share one scale; None (default): only where the logs' hover forces
    differ by more than 1 % (a 28 g and a 1.2 kg vehicle), else newtons as in Fig. 8.
    """
    plt = _plt()
    fig, axes = plt.subplots(2, 2, figsize=(8.5, 6.0), sharex=True, layout="constrained")
    scales = {label: run_scale(log) for label, log in logs.items()}
    hovers = [sc.hover for sc in scales.values()]
    if normalize is None:
        known = [h for h in hovers if h is not None]
        normalize = (
            len(known) == len(hovers)
            and len(known) > 1
            and bool(np.max([np.max(np.abs(h / known[0] - 1.0)) for h in known]) > 0.01)
        )
    for k, ax in enumerate(axes.ravel()):
        for j, (label, log) in enumerate(logs.items()):
            style = RUN_STYLES[j % len(RUN_STYLES)]
            sc = scales[label]
            if normalize and sc.hover is None:
                raise ValueError(f"normalize: the log {label!r} lacks its vehicle's hover forces")
            unit = sc.hover[k] if normalize and sc.hover is not None else 1.0
            _plot_thinned(ax, log.t, log.rotor_forces[:, k] / unit, label=label, **style)
            if sc.limits is not None:
                ax.hlines(sc.limits[k] / unit, sc.t0, sc.t_end, colors=style["color"], linestyles=":", linewidth=0.9)
        ax.set_title(f"rotor {k + 1}", fontsize=9)
        ax.grid(True, alpha=0.3)
        ax.set_ylabel("f / f_hover [-]" if normalize else "f [N]")
    _set_horizon(axes, _common_horizon(logs.values()))
    for ax in axes[-1]:
        ax.set_xlabel("t [s]")
    axes[0, 0].legend(fontsize=8)
    fig.suptitle(
        title + (" (each vehicle's force over its own hover force; dotted: its rotor limits)" if normalize else "")
    )
    return fig


def fig_rotor_forces(log: SimLog, title: str | None = None):
    """The rotor forces of one run at its vehicle's scale (``quadfl run --plot``).

    Top: the commanded f_1..f_4 [N] over the run's horizon, with the vehicle's rotor limits (red
    dotted, where it has any) and the force each rotor holds at hover (grey dash-dot,
    B^-1 (m g, 0, 0, 0)). Bottom: where the log has ``applied_forces`` (a vehicle with rotor limits),
    what the rotors gave, with the saturated time shaded; otherwise the second half of the horizon,
    zoomed to the forces there. The y axes span the forces drawn and these levels, nothing fixed:
    a 28 g vehicle's 0.09 N limit fills its panel as a 2 kg vehicle's 20 N does.
    """
    plt = _plt()
    sc = run_scale(log)
    md = log.metadata
    title = title or f"{md.get('scenario', 'run')}: rotor forces"
    fig, (top, bottom) = plt.subplots(2, 1, figsize=(7.5, 6.5), sharex=True, layout="constrained")
    colours = ("tab:blue", "tab:orange", "tab:green", "tab:purple")
    t = log.t
    commanded = log.rotor_forces
    applied = log.arrays.get("applied_forces")
    if applied is not None and not np.isfinite(applied).any():
        applied = None
    levels: list[tuple[float, str, dict]] = []
    if sc.limits is not None:
        for bound, word in ((1, "f_max"), (0, "f_min")):
            for v in _levels(sc.limits[:, bound]):
                levels.append((v, f"{word} {v:.4g} N", dict(colors="tab:red", linestyles=":", linewidth=1.2)))
    if sc.hover is not None:
        for v in _levels(sc.hover):
            levels.append((v, f"hover {v:.4g} N", dict(colors="0.4", linestyles="-.", linewidth=1.0)))

    def draw_levels(ax):
        for v, label, style in levels:
            ax.hlines([v], sc.t0, sc.t_end, label=label, **style)

    for k in range(4):
        _plot_thinned(top, t, commanded[:, k], color=colours[k], linewidth=1.1, label=f"f_{k + 1}")
    draw_levels(top)
    level_values = [v for v, _, _ in levels]
    span = _finite_range(commanded, level_values)
    if span is not None:
        top.set_ylim(*_padded(*span))
    top.set_title("commanded" + (" (before the rotor limits)" if sc.limits is not None else ""), fontsize=9)
    if applied is not None:
        for k in range(4):
            _plot_thinned(bottom, t, applied[:, k], color=colours[k], linewidth=1.1, label=f"f_{k + 1}")
        draw_levels(bottom)
        saturated = log.arrays.get("saturated")
        if saturated is not None and len(saturated) == len(t) and np.any(saturated):
            spans = _mask_spans(t, saturated, (sc.t_end - sc.t0) / 1000.0)
            total = float(sum(b - a for a, b in spans))
            for i, (a, b) in enumerate(spans):
                bottom.axvspan(
                    a,
                    b,
                    color="tab:red",
                    alpha=0.12,
                    linewidth=0,
                    label=f"saturated (~{total:.3g} s)" if i == 0 else None,
                )
        span = _finite_range(applied, level_values)
        bottom.set_title("applied (what the rotors gave)", fontsize=9)
    else:
        late = t >= sc.t0 + 0.5 * (sc.t_end - sc.t0)
        for k in range(4):
            if late.any():
                _plot_thinned(bottom, t[late], commanded[late, k], color=colours[k], linewidth=1.1, label=f"f_{k + 1}")
        draw_levels(bottom)
        span = _finite_range(commanded[late], [] if sc.hover is None else sc.hover)
        bottom.set_title("second half of the horizon (zoom)", fontsize=9)
    if span is not None:
        bottom.set_ylim(*_padded(*span))
    for ax in (top, bottom):
        ax.grid(True, alpha=0.3)
        ax.set_ylabel("rotor force [N]")
    _set_horizon((top, bottom), sc)
    top.legend(loc="upper right", fontsize=7, ncol=4)
    bottom.legend(loc="upper right", fontsize=7, ncol=4)
    bottom.set_xlabel("t [s]")
    fig.suptitle(title if sc.vehicle in title else f"{title}, vehicle {sc.vehicle}")
    return fig


# ---- beyond the paper -----------------------------------------------------------------------------


def fig_engine_gap(pairs: Mapping[str, tuple[SimLog, SimLog]], title: str | None = None):
    """|p_a - p_b| [m] and |psi_a - psi_b| [rad] vs t for each scenario (a, b: two engines)."""
    plt = _plt()
    fig, (ax_p, ax_y) = plt.subplots(2, 1, figsize=(7.5, 5.5), sharex=True, layout="constrained")
    engines = ("?", "?")
    gaps_p, gaps_y = [], []
    for j, (name, (a, b)) in enumerate(pairs.items()):
        engines = (a.metadata.get("engine", "?"), b.metadata.get("engine", "?"))
        n = min(a.n, b.n)
        t = a.t[:n]
        dp = np.linalg.norm(a.position[:n] - b.position[:n], axis=1)
        dy = np.abs(a.attitude[:n, 2] - b.attitude[:n, 2])
        gaps_p.append(dp)
        gaps_y.append(dy)
        style = dict(RUN_STYLES[j % len(RUN_STYLES)], label=name)
        _plot_thinned(ax_p, t, dp, "semilogy", 1e-16, **style)
        _plot_thinned(ax_y, t, dy, "semilogy", 1e-16, **style)
    ax_p.set_ylabel(f"|p_{engines[0]} - p_{engines[1]}| [m]")
    ax_y.set_ylabel("|psi difference| [rad]")
    ax_y.set_xlabel("t [s]")
    _log_floor(ax_p, gaps_p)
    _log_floor(ax_y, gaps_y)
    for ax in (ax_p, ax_y):
        ax.grid(True, which="both", alpha=0.3)
        ax.legend(fontsize=8)
    fig.suptitle(title or f"{engines[0]} vs {engines[1]}: trajectory difference")
    return fig


@dataclass(frozen=True)
class LinearPrediction:
    """Measured tracking errors of a log and the linear prediction of eqs. (15) and (9).

    Attributes
    ----------
    t : (n,) [s].
    e0 : (4, 3) initial error state (e_p, e_p', e_p'', e_p''') [m, m/s, m/s^2, m/s^3]; the higher
        derivatives from the model at u = m g, u' = 0 (the paper's law returns them).
    position_predicted : (n, 3) e_p(t) = first block of expm((A - B K) t) e(0) [m].
    position_measured : (n, 3) p - p_r [m].
    yaw_predicted, yaw_measured : (n,) e_psi [rad].
    """

    t: np.ndarray
    e0: np.ndarray
    position_predicted: np.ndarray
    position_measured: np.ndarray
    yaw_predicted: np.ndarray
    yaw_measured: np.ndarray

    @property
    def max_position_deviation(self) -> float:
        """max_t |e_p measured - e_p predicted| [m]."""
        d = np.linalg.norm(self.position_measured - self.position_predicted, axis=1)
        return float(np.nanmax(d)) if d.size else float("nan")

    @property
    def max_yaw_deviation(self) -> float:
        d = np.abs(self.yaw_measured - self.yaw_predicted)
        return float(np.nanmax(d)) if d.size else float("nan")


@functools.lru_cache(maxsize=32)
def _trajectory(expressions: tuple[str, str, str, str]):
    """The reference of a log from its expression strings (sympy differentiation is slow: cached)."""
    from quadfl.trajectory.reference import Trajectory

    return Trajectory.from_strings(*expressions)


def _expm(M: np.ndarray) -> np.ndarray:
    """The matrix exponential by scaling and squaring its Taylor series: M / 2^s has 1-norm <= 1/4,
    so 18 terms reach the rounding of doubles (1/4^18 / 18! ~ 1e-27); M = (A - BK) dt is small
    here (no squaring at dt = 1 ms). Saves scipy.linalg's import (0.15 s) in each figure worker."""
    M = np.asarray(M, dtype=float)
    norm = float(np.abs(M).sum(axis=0).max()) if M.size else 0.0
    if not np.isfinite(norm):
        raise PlotError("eq. (15): the closed-loop matrix is not finite")
    s = max(0, int(np.ceil(np.log2(norm / 0.25)))) if norm > 0.25 else 0
    X = M / 2.0**s
    E = term = np.eye(len(M))
    for k in range(1, 19):
        term = term @ X / k
        E = E + term
    for _ in range(s):
        E = E @ E
    return E


def _initial_response(A: np.ndarray, x0: np.ndarray, t: np.ndarray, block: int = 128) -> np.ndarray:
    """x(t_i) = expm(A (t_i - t_0)) x0, (n, len(x0)), on equally spaced times ``t``.

    python-control's algorithm (x_{i+1} = expm(A dt) x_i with dt = (t_n - t_0) / (n - 1)) without
    its 1.4 s import, in blocks: x_{kb + j} = Phi^j x_{kb} for j < b, Phi = expm(A dt).
    """
    n, m = len(t), len(x0)
    x = np.empty((n, m))
    if n == 0:
        return x
    x[0] = x0
    if n == 1:
        return x
    dt = (t[-1] - t[0]) / (n - 1)
    if not np.allclose(np.diff(t), dt):
        raise PlotError("the log's times are not equally spaced: no sampled eq. (15) to compare with")
    phi = _expm(A * dt)
    powers = np.empty((block, m, m))
    powers[0] = np.eye(m)
    for j in range(1, block):
        powers[j] = phi @ powers[j - 1]
    step = phi @ powers[-1]  # Phi^block
    cur = np.asarray(x0, dtype=float)
    for k in range(0, n, block):
        seg = min(block, n - k)
        x[k : k + seg] = powers[:seg] @ cur
        cur = step @ cur
    return x


def linear_prediction(log: SimLog) -> LinearPrediction:
    """The linear error dynamics the design promises, from the log's own initial state and gains.

    Needs the paper's law's metadata (``gains`` with K and k_psi, ``reference`` expressions,
    ``params``); raises :class:`PlotError` for a log without them.
    """
    from quadfl.control.gains import Gains, error_system
    from quadfl.control.paper import feedback_linearization_law
    from quadfl.model.params import QuadParams
    from quadfl.model.state import QuadState

    md = log.metadata
    try:
        g = md["gains"]
        gains = Gains(k_psi=tuple(g["k_psi"]), K=np.array(g["K"], dtype=float), name=str(g.get("name", "custom")))
        if "waypoints" in md["reference"]:  # a waypoint course
            from quadfl.trajectory.waypoints import reference_from_metadata

            ref = reference_from_metadata(md["reference"])
        else:
            ref = _trajectory(tuple(str(md["reference"][k]) for k in ("x", "y", "z", "yaw")))
        params = QuadParams.from_dict(md["params"])
    except (KeyError, TypeError, ValueError, QuadflError) as exc:
        raise PlotError(
            f"log of {md.get('scenario', '?')!r} lacks the gains, reference or parameters for eq. (15) ({exc})"
        ) from None
    if log.n == 0:
        raise PlotError("empty log: no initial error for eq. (15)")
    t = log.t - log.t[0]
    state0 = QuadState(log.position[0], log.velocity[0], log.attitude[0], log.attitude_rate[0])
    r0 = ref.sample(float(log.t[0]))
    out = feedback_linearization_law(state0, params.hover_thrust, 0.0, r0, gains, params)
    e0 = np.asarray(out.position_error, dtype=float)  # (4, 3): e_p, e_p', e_p'', e_p'''
    A, B = error_system()
    K = gains.K_matrix
    pos_pred = _initial_response(A - B @ K, e0.reshape(12), t)[:, :3]
    k1, k2 = gains.k_psi
    ey0 = [float(log.attitude[0, 2] - r0.yaw[0]), float(log.attitude_rate[0, 2] - r0.yaw[1])]
    yaw_pred = _initial_response(np.array([[0.0, 1.0], [-k1, -k2]]), np.array(ey0), t)[:, 0]
    return LinearPrediction(
        t=log.t.copy(),
        e0=e0,
        position_predicted=pos_pred,
        position_measured=log.position_error.copy(),
        yaw_predicted=yaw_pred,
        yaw_measured=log.yaw_error.copy(),
    )


def fig_linear_prediction(log: SimLog, name: str | None = None, pred: LinearPrediction | None = None):
    """Measured e_x, e_y, e_z, e_psi (solid) against the linear prediction (dashed), and the deviation."""
    plt = _plt()
    pred = pred or linear_prediction(log)
    md = log.metadata
    fig, axes = plt.subplots(3, 2, figsize=(9.0, 7.5), sharex=True, layout="constrained")
    t = pred.t
    labels = ("e_x [m]", "e_y [m]", "e_z [m]", "e_psi [rad]")
    series = [(pred.position_measured[:, k], pred.position_predicted[:, k]) for k in range(3)]
    series.append((pred.yaw_measured, pred.yaw_predicted))
    for ax, label, (meas, lin) in zip(axes[:2].ravel(), labels, series):
        _plot_thinned(ax, t, meas, color="tab:blue", linewidth=1.4, label="measured")
        _plot_thinned(ax, t, lin, color="black", linestyle="--", linewidth=1.2, label="linear prediction")
        ax.set_ylabel(label)
        ax.grid(True, alpha=0.3)
    axes[0, 0].legend(fontsize=8)
    with np.errstate(over="ignore", invalid="ignore"):  # a hostile log's 1e308 or inf: a gap, not a warning
        dp = np.linalg.norm(pred.position_measured - pred.position_predicted, axis=1)
        dy = np.abs(pred.yaw_measured - pred.yaw_predicted)
    _plot_thinned(axes[2, 0], t, dp, "semilogy", 1e-16, color="tab:red")
    axes[2, 0].set_ylabel("|e_p - e_p,lin| [m]")
    _plot_thinned(axes[2, 1], t, dy, "semilogy", 1e-16, color="tab:red")
    axes[2, 1].set_ylabel("|e_psi - e_psi,lin| [rad]")
    _log_floor(axes[2, 0], [dp])
    _log_floor(axes[2, 1], [dy])
    for ax in axes[2]:
        ax.grid(True, which="both", alpha=0.3)
        ax.set_xlabel("t [s]")
    _set_horizon(axes, run_scale(log))
    fig.suptitle(
        f"{name or md.get('scenario', '')}: tracking error vs eq. (15) e(t) = expm((A - BK) t) e(0) "
        f"[{md.get('engine', '?')}, {md.get('control', '?')} control, dt {md.get('dt', '?')} s]",
        fontsize=10,
    )
    return fig


# ---- sets of figures ------------------------------------------------------------------------------


def run_figures(
    log: SimLog, out_dir: str | Path, stem: str | None = None, label: str | None = None
) -> dict[str, list[Path]]:
    """Figures of one run (``quadfl run --plot DIR``): tracking, 3-D path, rotor forces at the
    vehicle's scale (:func:`fig_rotor_forces`), linear prediction; each over the run's horizon.
    ``label``: the run's legend label (default :func:`run_label`; :func:`run_labels` tells several
    runs apart)."""
    stem = stem or str(log.metadata.get("scenario", "run"))
    label = label or run_label(log.metadata) or "run"
    named = f"{stem} ({label})" if label not in stem else stem
    from quadfl.sim.metrics import plant_effects_text

    effects = plant_effects_text(log.metadata)  # the plant beyond eqs. (3)-(4), named in every title
    plant = f"\nplant: {effects}" if effects else ""
    out: dict[str, list[Path]] = {}
    out["tracking"] = save_figure(
        fig_compare_tracking({label: log}, f"{named}: position and yaw, reference dashed red{plant}"),
        out_dir,
        f"{stem}-tracking",
    )
    out["path3d"] = save_figure(
        fig_path3d({label: log}, f"{named}: path, reference red{plant}"), out_dir, f"{stem}-path3d"
    )
    out["thrusts"] = save_figure(fig_rotor_forces(log, f"{named}: rotor forces{plant}"), out_dir, f"{stem}-thrusts")
    try:
        out["linear"] = save_figure(fig_linear_prediction(log, stem), out_dir, f"{stem}-linear-prediction")
    except PlotError:
        pass  # another controller's log: no eq. (15) to compare with
    return out


def several_run_figures(logs: Sequence[SimLog], out_dir: str | Path, stem: str = "runs") -> dict[str, list[Path]]:
    """Several runs in one set of figures (``quadfl render A.npz B.npz --plot DIR``): tracking, 3-D
    paths and rotor forces, each run labelled by what differs between them (:func:`run_labels`);
    forces over each vehicle's hover force where the vehicles differ in size."""
    labelled = dict(zip(run_labels(logs), logs))
    out: dict[str, list[Path]] = {}
    out["tracking"] = save_figure(
        fig_compare_tracking(labelled, f"{stem}: position and yaw against the reference (dashed red)"),
        out_dir,
        f"{stem}-tracking",
    )
    out["path3d"] = save_figure(
        fig_path3d(labelled, f"{stem}: paths against the reference (red)"), out_dir, f"{stem}-path3d"
    )
    out["thrusts"] = save_figure(fig_compare_thrusts(labelled, f"{stem}: rotor forces"), out_dir, f"{stem}-thrusts")
    return out


def paper_figures(
    logs: Mapping[str, SimLog],
    out_dir: str | Path,
    cross_logs: Mapping[str, SimLog] | None = None,
    predictions: Mapping[str, LinearPrediction] | None = None,
    workers: int | None = None,
    *,
    fig6_windows: tuple[float, float],
) -> dict[str, list[Path]]:
    """Figs. 4-8 from the logs of ``sim1``, ``sim2-cg1``, ``sim2-cg2``, the engine gap (when
    ``cross_logs`` are given) and one linear-prediction figure per scenario. Keys: fig4..fig8,
    engine-gap, linear-<scenario>. Drawn by ``workers`` processes (:func:`figure_workers`).
    ``fig6_windows``: (peak window, steady from) [s] of Fig. 6's claims (:mod:`quadfl.studies.claims`)."""
    with PaperFigures(out_dir, FigureRenderer(workers), predictions, fig6_windows=fig6_windows) as figs:
        for name, log in logs.items():
            figs.add(name, log)
        for name, log in (cross_logs or {}).items():
            figs.add(name, log, cross=True)
        return figs.finish()


class PaperFigures:
    """The figures of :func:`paper_figures`, each handed to a :class:`FigureRenderer` as soon as the
    logs it needs are there: :meth:`add` after each run (``quadfl reproduce`` passes it to
    :func:`quadfl.studies.reproduce.reproduce` as ``on_log``), so they are drawn while the other runs
    simulate; :meth:`finish` waits for them. The linear predictions of eq. (15) are computed with
    their figures (:attr:`predictions`). A context manager: leaving it stops the renderer's workers."""

    def __init__(
        self,
        out_dir: str | Path,
        renderer: FigureRenderer | None = None,
        predictions: Mapping[str, LinearPrediction] | None = None,
        scenarios: Sequence[str] | None = None,
        *,
        fig6_windows: tuple[float, float],
    ):
        self.out_dir = Path(out_dir)
        # Fig. 6's two claims, (peak window, steady from) [s]: the caller passes quadfl.studies.claims'
        self.fig6_windows = fig6_windows
        self.renderer = renderer if renderer is not None else FigureRenderer()
        self.logs: dict[str, SimLog] = {}
        self.cross_logs: dict[str, SimLog] = {}
        self.predictions: dict[str, LinearPrediction] = dict(predictions or {})
        self.scenarios = tuple(scenarios or ())  # with them, the engine gap starts once all are cross-checked
        self._sent: set[str] = set()

    def add(self, name: str, log: SimLog, cross: bool = False) -> None:
        """A finished run of scenario ``name`` (``cross``: on the cross-check engine). The linear
        prediction is computed here (about 15 ms once the scenario's reference is parsed; a fresh
        worker would first import sympy's printers)."""
        (self.cross_logs if cross else self.logs)[name] = log
        if not cross and name not in self.predictions:
            try:
                self.predictions[name] = linear_prediction(log)
            except PlotError:
                pass  # the figure job raises it
        self._send(gap=bool(self.scenarios) and all(n in self.logs and n in self.cross_logs for n in self.scenarios))

    # about the seconds each takes on one core: the costliest waiting figure is drawn first
    _COST = {"linear": 0.65, "fig8": 0.55, "fig4": 0.45, "fig7": 0.42, "fig6": 0.35, "engine-gap": 0.3, "fig5": 0.25}

    def _submit(self, key: str, stem: str, maker, *args, **kwargs) -> None:
        if key not in self._sent:
            self._sent.add(key)
            self.renderer.submit(
                key,
                self.out_dir,
                stem,
                maker,
                args,
                kwargs,
                cost=self._COST.get("linear" if key.startswith("linear-") else key, 0.5),
            )

    def _send(self, final: bool = False, gap: bool = False) -> None:
        peak_window, steady_from = self.fig6_windows
        # each job gets only the arrays its figure reads (_slim): they go to the worker by pickle
        logs = self.logs
        for name, log in logs.items():  # the heaviest first: six panels and eq. (15)
            pred = self.predictions.get(name)
            self._submit(
                f"linear-{name}",
                f"linear-prediction-{name}",
                _linear_figure,
                log if pred is None else _slim(log),
                name,
                pred,
            )
        if final or "sim1" in logs:
            sim1 = logs["sim1"]
            self._submit("fig4", "fig4-sim1-tracking", fig_tracking, _slim(sim1, *_TRACKING_ARRAYS))
            self._submit(
                "fig6",
                "fig6-sim1-thrusts",
                fig_thrusts,
                _slim(sim1, "rotor_forces"),
                "Fig. 6: rotor thrusts (Sim 1)",
                peak_window=peak_window,
                steady_from=steady_from,
            )
            self._submit("fig5", "fig5-sim1-path3d", fig_path3d, _slim(sim1, "position", "ref_position"))
        if final or ("sim2-cg1" in logs and "sim2-cg2" in logs):
            sim2 = {"CG1": logs["sim2-cg1"], "CG2": logs["sim2-cg2"]}
            self._submit(
                "fig8", "fig8-sim2-thrusts", fig_compare_thrusts, {k: _slim(v, "rotor_forces") for k, v in sim2.items()}
            )
            self._submit(
                "fig7",
                "fig7-sim2-tracking",
                fig_compare_tracking,
                {k: _slim(v, *_TRACKING_ARRAYS) for k, v in sim2.items()},
                "Fig. 7: reference (dashed red), CG1 (solid blue), CG2 (dashed black)",
            )
        if (final or gap) and self.cross_logs:
            pairs = {
                name: (_slim(logs[name], "position", "attitude"), _slim(self.cross_logs[name], "position", "attitude"))
                for name in logs
                if name in self.cross_logs
            }
            if pairs:
                self._submit("engine-gap", "engine-gap", fig_engine_gap, pairs)

    def finish(self) -> dict[str, list[Path]]:
        """Hand over what is left (the engine gap needs every run), wait, and return the paths by key
        (fig4..fig8, engine-gap, linear-<scenario>); raises the first error of a figure."""
        self._send(final=True)
        done = self.renderer.results()
        order = ["fig4", "fig5", "fig6", "fig7", "fig8", "engine-gap"] + [f"linear-{name}" for name in self.logs]
        out: dict[str, list[Path]] = {}
        for key in order:
            if key in self._sent:
                paths, extra = done[key]
                out[key] = paths
                if key.startswith("linear-") and isinstance(extra, LinearPrediction):
                    self.predictions[key[len("linear-") :]] = extra
        self.predictions = {name: self.predictions[name] for name in self.logs if name in self.predictions}
        return out

    def close(self) -> None:
        self.renderer.close()

    def __enter__(self) -> PaperFigures:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


_TRACKING_ARRAYS = ("position", "attitude", "ref_position", "ref_yaw")


def _slim(log: SimLog, *keep: str) -> SimLog:
    """The log with only ``t`` and the ``keep`` arrays (the others emptied, zero rows), for a
    figure job that reads only those: a quarter of the bytes to pickle to a worker."""
    kept = {"t", *keep}
    return SimLog(arrays={k: v if k in kept else v[:0] for k, v in log.arrays.items()}, metadata=log.metadata)


def _linear_figure(log: SimLog, name: str, pred: LinearPrediction | None = None):
    """The linear-prediction figure, and its prediction if it had to be computed here."""
    if pred is not None:
        return fig_linear_prediction(log, name, pred), None
    pred = linear_prediction(log)
    return fig_linear_prediction(log, name, pred), pred


# ---- drawing in worker processes ------------------------------------------------------------------


def figure_workers() -> int:
    """Processes that draw figures: ``QUADFL_FIGURE_WORKERS`` if set (1: in this process), else the
    CPUs this process may use, at most 4."""
    env = os.environ.get("QUADFL_FIGURE_WORKERS", "").strip()
    if env:
        try:
            return max(1, int(env))
        except ValueError:
            raise PlotError(f"QUADFL_FIGURE_WORKERS must be a whole number, got {env!r}") from None
    try:
        cpus = len(os.sched_getaffinity(0))
    except AttributeError:  # macOS, Windows
        cpus = os.cpu_count() or 1
    return max(1, min(4, cpus))


def _start_worker() -> None:
    """A worker's start: matplotlib (Agg), the 3-D axes and the font, loaded while the caller still
    simulates. Ctrl-C is the parent's to handle."""
    import io
    import signal

    signal.signal(signal.SIGINT, signal.SIG_IGN)
    plt = _plt()
    import mpl_toolkits.mplot3d  # noqa: F401

    fig = plt.figure(figsize=(1.0, 1.0))
    fig.text(0.1, 0.5, "p_x [m] 10\u207b\u2075")
    fig.savefig(io.BytesIO(), format="png", dpi=150)
    plt.close(fig)


def _render(out_dir: str, stem: str, maker, args: tuple, kwargs: dict):
    """Draw ``maker(*args, **kwargs)`` (a figure, or a figure and a result) and save it: (paths, result)."""
    made = maker(*args, **kwargs)
    fig, extra = made if isinstance(made, tuple) else (made, None)
    return save_figure(fig, out_dir, stem), extra


class FigureRenderer:
    """Draws and saves figures in worker processes, started here so that they import matplotlib
    while the caller simulates. A job is ``maker(*args, **kwargs)``, a function of this module that
    returns a figure (or a figure and a result), written by :func:`save_figure`; its arguments go to
    the worker by pickle. Each worker holds one job at a time and the costliest waiting job goes
    next, so a figure that becomes ready late but costs much does not end up last. With one worker
    (:func:`figure_workers`), or where no process starts, each job is drawn in this process when
    submitted. Either way a job's error is raised by :meth:`results`. Linux forks the workers;
    elsewhere they spawn."""

    def __init__(self, workers: int | None = None):
        import threading

        self.workers = figure_workers() if workers is None else max(1, int(workers))
        self._pool = None
        self._cv = threading.Condition(threading.RLock())  # the job callbacks run in the pool's thread
        self._waiting: list[tuple[float, int, str]] = []  # heap of (-cost, order, key)
        self._jobs: dict[str, tuple] = {}
        self._futures: dict = {}
        self._done: dict[str, tuple | Exception] = {}  # drawn in this process: (paths, result) or the error
        self._busy = 0
        if self.workers > 1:
            import multiprocessing
            from concurrent.futures import ProcessPoolExecutor

            method = "fork" if sys.platform.startswith("linux") else "spawn"
            try:
                self._pool = ProcessPoolExecutor(
                    self.workers, mp_context=multiprocessing.get_context(method), initializer=_start_worker
                )
                for _ in range(self.workers):  # start them now, not at the first figure
                    self._pool.submit(int)
            except (OSError, RuntimeError, ValueError):
                self._drop_pool()

    def _drop_pool(self) -> None:
        with self._cv:
            pool, self._pool = self._pool, None
            self._cv.notify_all()
        if pool is not None:
            pool.shutdown(wait=False, cancel_futures=True)

    def submit(
        self,
        key: str,
        out_dir: str | Path,
        stem: str,
        maker,
        args: tuple = (),
        kwargs: dict | None = None,
        cost: float = 1.0,
    ) -> None:
        """Draw ``maker(*args, **kwargs)`` into ``out_dir``/``stem``.png and .svg, as job ``key``;
        ``cost`` ranks the waiting jobs (about the seconds it takes)."""
        import heapq

        job = (str(out_dir), stem, maker, tuple(args), dict(kwargs or {}))
        with self._cv:
            self._jobs[key] = job
            if self._pool is not None:
                heapq.heappush(self._waiting, (-float(cost), len(self._jobs), key))
                self._feed()
                return
        self._run_here(key)

    def _run_here(self, key: str) -> None:
        """Draw job ``key`` in this process; its error is kept for :meth:`results`, as a worker's is."""
        try:
            self._done[key] = _render(*self._jobs[key])
        except Exception as exc:  # noqa: BLE001 - re-raised by results()
            self._done[key] = exc

    def _feed(self) -> None:
        """Hand the costliest waiting jobs to idle workers."""
        import heapq
        from concurrent.futures.process import BrokenProcessPool

        with self._cv:
            while self._pool is not None and self._waiting and self._busy < self.workers:
                key = self._waiting[0][2]
                try:
                    future = self._pool.submit(_render, *self._jobs[key])
                except (BrokenProcessPool, RuntimeError):  # broken or shut down: results() draws the rest here
                    self._drop_pool()
                    return
                heapq.heappop(self._waiting)
                self._busy += 1
                self._futures[key] = future
                self._cv.notify_all()
                future.add_done_callback(self._finished)

    def _finished(self, future) -> None:
        with self._cv:
            self._busy -= 1
            self._feed()
            self._cv.notify_all()

    def _result(self, key: str):
        from concurrent.futures import CancelledError
        from concurrent.futures.process import BrokenProcessPool

        if key not in self._done:
            with self._cv:
                while key not in self._futures and self._pool is not None:
                    self._cv.wait(timeout=0.5)
                future = self._futures.get(key)
            if future is not None:
                try:
                    return future.result()
                except (BrokenProcessPool, CancelledError):  # a worker died (killed, out of memory)
                    self._drop_pool()
            self._run_here(key)
        done = self._done[key]
        if isinstance(done, Exception):
            raise done
        return done

    def results(self) -> dict[str, tuple[list[Path], object]]:
        """Wait for every job: key -> (paths, result). A figure's error is raised here; a job whose
        worker died is drawn again in this process."""
        return {key: self._result(key) for key in list(self._jobs)}

    def close(self) -> None:
        """Stop the workers (after the job each is drawing); jobs not started are dropped."""
        with self._cv:
            pool, self._pool = self._pool, None
            self._waiting.clear()
        if pool is not None:
            pool.shutdown(wait=True, cancel_futures=True)

    def __enter__(self) -> FigureRenderer:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

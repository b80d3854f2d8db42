"""The verdict's figures as inline SVG: line and step plots drawn straight into text.

``verdict.html`` shows, for the findings that matter, the deciding predicate's two sides over time and
the convergence of a search. Drawn with matplotlib they cost about 0.3 s each and 0.5 to 1 s to import
it, several times the simulations of a nominal campaign (49 figures: 16 s against 2.7 s). These plots
need only polylines, shaded spans, ticks and labels, so they are written as SVG here, in milliseconds,
with no import: each line is cut to at most two points per pixel column (the min and the max of the
samples in it, in time order), which draws the same picture as every sample would, extremes included.

:func:`line_plot` takes the series in the units to show (the caller converts them) and returns one
``<svg>`` element.
"""

from __future__ import annotations

import html
import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

__all__ = ["Series", "Span", "line_plot", "nice_ticks"]

WIDTH, HEIGHT = 720, 270
"""Size of a figure [px]."""
_LEFT, _RIGHT, _TOP, _BOTTOM = 64, 12, 26, 38
COLORS = ("#1f77b4", "#000000", "#ff7f0e", "#2ca02c", "#9467bd", "#8c564b")


@dataclass(frozen=True)
class Series:
    """One line: x and y samples (NaN/inf samples break the line), its legend label and style."""

    x: np.ndarray
    y: np.ndarray
    label: str
    color: str = COLORS[0]
    dashed: bool = False
    step: bool = False
    """Drawn as a step function (the value held until the next sample), as a best-so-far curve."""


@dataclass(frozen=True)
class Span:
    """Shaded x ranges: where ``mask`` (over ``x``) is true, drawn as full-height bands."""

    x: np.ndarray
    mask: np.ndarray
    label: str
    color: str
    opacity: float


def nice_ticks(lo: float, hi: float, target: int = 6) -> list[float]:
    """About ``target`` round tick values (1, 2 or 5 times a power of ten apart) within [lo, hi]."""
    if not (math.isfinite(lo) and math.isfinite(hi)) or hi <= lo:
        return [lo] if math.isfinite(lo) else []
    raw = (hi - lo) / max(1, target)
    power = 10.0 ** math.floor(math.log10(raw))
    step = next(m * power for m in (1.0, 2.0, 5.0, 10.0) if m * power >= raw)
    first = math.ceil(lo / step - 1e-9) * step
    ticks: list[float] = []
    v = first
    while v <= hi + 1e-9 * step and len(ticks) < 50:
        ticks.append(0.0 if abs(v) < 1e-12 * step else v)
        v = first + len(ticks) * step
    return ticks


def _fmt(v: float) -> str:
    return f"{v:.4g}"


def _decimate(x: np.ndarray, y: np.ndarray, columns: int) -> tuple[np.ndarray, np.ndarray]:
    """At most two samples per pixel column (its min and max, in time order), the ends kept."""
    n = len(x)
    if n <= 2 * columns:
        return x, y
    edges = np.linspace(0, n, columns + 1).astype(int)
    keep = [0, n - 1]
    for a, b in zip(edges[:-1], edges[1:]):
        if b <= a:
            continue
        seg = y[a:b]
        if not np.isfinite(seg).all():  # keep a gap's samples so the line breaks where it should
            keep.extend(range(a, b))
            continue
        keep.extend((a + int(np.argmin(seg)), a + int(np.argmax(seg))))
    idx = np.unique(np.asarray(keep))
    return x[idx], y[idx]


def _runs(mask: np.ndarray) -> list[tuple[int, int]]:
    """(start, stop) index ranges where ``mask`` is true."""
    m = np.concatenate([[False], np.asarray(mask, dtype=bool), [False]])
    d = np.flatnonzero(np.diff(m.astype(np.int8)))
    return list(zip(d[::2], d[1::2]))


def line_plot(
    series: Sequence[Series],
    *,
    title: str,
    xlabel: str,
    ylabel: str,
    spans: Sequence[Span] = (),
    hlines: Sequence[float] = (),
    vline: float | None = None,
    note: str = "",
    ylim: tuple[float, float] | None = None,
    ident: str = "plot",
) -> str:
    """An ``<svg>`` plot of ``series`` against their x, with shaded ``spans``, horizontal lines at
    ``hlines``, a vertical marker at ``vline`` labelled ``note``, the y range ``ylim`` (default: the
    finite values of the series and hlines, padded) and a legend; ``ident`` names its clip path (unique
    within one HTML page)."""
    pw, ph = WIDTH - _LEFT - _RIGHT, HEIGHT - _TOP - _BOTTOM
    xs = [np.asarray(s.x, dtype=float) for s in series]
    ys = [np.asarray(s.y, dtype=float) for s in series]
    finite_x = np.concatenate([x[np.isfinite(x)] for x in xs] or [np.zeros(1)])
    x0, x1 = (float(finite_x.min()), float(finite_x.max())) if finite_x.size else (0.0, 1.0)
    if x1 <= x0:
        x1 = x0 + 1.0
    if ylim is None:
        vals = np.concatenate([y[np.isfinite(y)] for y in ys] + [np.asarray(hlines, dtype=float)])
        vals = vals[np.isfinite(vals)]
        lo, hi = (float(vals.min()), float(vals.max())) if vals.size else (-1.0, 1.0)
        pad = 0.08 * (hi - lo) or 0.1 * max(abs(hi), 1e-12)
        ylim = (lo - pad, hi + pad)
    y0, y1 = ylim

    def px(x: np.ndarray | float) -> np.ndarray:
        return _LEFT + (np.asarray(x, dtype=float) - x0) / (x1 - x0) * pw

    def py(y: np.ndarray | float) -> np.ndarray:
        return (
            _TOP + (1.0 - (np.clip(np.asarray(y, dtype=float), y0 - (y1 - y0), y1 + (y1 - y0)) - y0) / (y1 - y0)) * ph
        )

    esc = html.escape
    out = [
        f"<svg xmlns='http://www.w3.org/2000/svg' width='{WIDTH}' height='{HEIGHT}' viewBox='0 0 {WIDTH} {HEIGHT}' "
        "font-family='sans-serif' font-size='11'>",
        f"<defs><clipPath id='{ident}'><rect x='{_LEFT}' y='{_TOP}' width='{pw}' height='{ph}'/></clipPath></defs>",
        f"<text x='{WIDTH / 2:.0f}' y='15' text-anchor='middle' font-size='12'>{esc(title)}</text>",
    ]
    legend: list[tuple[str, str, str]] = []  # (label, color, kind)
    for span in spans:
        sx = np.asarray(span.x, dtype=float)
        for a, b in _runs(span.mask):
            xa = float(px(sx[a] - (0.5 * (sx[1] - sx[0]) if len(sx) > 1 else 0.0)))
            xb = float(px(sx[b - 1] + (0.5 * (sx[1] - sx[0]) if len(sx) > 1 else 0.0)))
            xa, xb = max(xa, _LEFT), min(xb, _LEFT + pw)
            if xb > xa:
                out.append(
                    f"<rect x='{xa:.1f}' y='{_TOP}' width='{xb - xa:.1f}' height='{ph}' fill='{span.color}' "
                    f"fill-opacity='{span.opacity}'/>"
                )
        if np.any(span.mask):
            legend.append((span.label, span.color, "box"))
    # axes, ticks and grid
    out.append(f"<rect x='{_LEFT}' y='{_TOP}' width='{pw}' height='{ph}' fill='none' stroke='#444'/>")
    for v in nice_ticks(x0, x1):
        xp = float(px(v))
        out.append(f"<line x1='{xp:.1f}' y1='{_TOP + ph}' x2='{xp:.1f}' y2='{_TOP + ph + 4}' stroke='#444'/>")
        out.append(f"<text x='{xp:.1f}' y='{_TOP + ph + 15}' text-anchor='middle'>{_fmt(v)}</text>")
    for v in nice_ticks(y0, y1, 5):
        yp = float(py(v))
        out.append(f"<line x1='{_LEFT}' y1='{yp:.1f}' x2='{_LEFT + pw}' y2='{yp:.1f}' stroke='#ddd'/>")
        out.append(f"<text x='{_LEFT - 5}' y='{yp + 4:.1f}' text-anchor='end'>{_fmt(v)}</text>")
    out.append(f"<text x='{_LEFT + pw / 2:.0f}' y='{HEIGHT - 6}' text-anchor='middle'>{esc(xlabel)}</text>")
    out.append(
        f"<text x='14' y='{_TOP + ph / 2:.0f}' text-anchor='middle' transform='rotate(-90 14 {_TOP + ph / 2:.0f})'>"
        f"{esc(ylabel)}</text>"
    )
    for v in hlines:
        yp = float(py(v))
        out.append(
            f"<line x1='{_LEFT}' y1='{yp:.1f}' x2='{_LEFT + pw}' y2='{yp:.1f}' stroke='#000' stroke-width='0.8'/>"
        )
    # the lines, broken at non-finite samples
    out.append(f"<g clip-path='url(#{ident})' fill='none' stroke-width='1.3'>")
    for s, x, y in zip(series, xs, ys):
        if s.step and len(x) > 1:  # post-step: (x_i, y_i) to (x_{i+1}, y_i)
            x = np.repeat(x, 2)[1:]
            y = np.repeat(y, 2)[:-1]
        x, y = _decimate(x, y, pw)
        ok = np.isfinite(x) & np.isfinite(y)
        dash = " stroke-dasharray='5,3'" if s.dashed else ""
        for a, b in _runs(ok):
            pts = " ".join(f"{u:.1f},{w:.1f}" for u, w in zip(px(x[a:b]), py(y[a:b])))
            out.append(f"<polyline points='{pts}' stroke='{s.color}'{dash}/>")
        legend.append((s.label, s.color, "dash" if s.dashed else "line"))
    out.append("</g>")
    if vline is not None and math.isfinite(vline) and x0 <= vline <= x1:
        xp = float(px(vline))
        out.append(f"<line x1='{xp:.1f}' y1='{_TOP}' x2='{xp:.1f}' y2='{_TOP + ph}' stroke='#d62728'/>")
        if note:
            right = xp > _LEFT + 0.6 * pw
            out.append(
                f"<text x='{xp + (-4 if right else 4):.1f}' y='{_TOP + 12}' text-anchor='{'end' if right else 'start'}' "
                f"fill='#d62728'>{esc(note)}</text>"
            )
    # legend, top right inside the axes, on a white box
    top = _TOP + 4 + (14 if vline is not None and note else 0)
    if legend:
        wl = 28 + 6.2 * max(len(label) for label, _, _ in legend)
        out.append(
            f"<rect x='{_LEFT + pw - 4 - wl:.1f}' y='{top}' width='{wl:.1f}' height='{13 * len(legend) + 4}' "
            "fill='#fff' fill-opacity='0.85' stroke='#ccc'/>"
        )
    for i, (label, color, kind) in enumerate(legend):
        yl = top + 12 + 13 * i
        xl = _LEFT + pw - 8
        if kind == "box":
            out.append(f"<rect x='{xl - 16}' y='{yl - 8}' width='14' height='9' fill='{color}' fill-opacity='0.35'/>")
        else:
            dash = " stroke-dasharray='4,2'" if kind == "dash" else ""
            out.append(f"<line x1='{xl - 16}' y1='{yl - 4}' x2='{xl - 2}' y2='{yl - 4}' stroke='{color}'{dash}/>")
        out.append(f"<text x='{xl - 20}' y='{yl}' text-anchor='end'>{esc(label)}</text>")
    out.append("</svg>")
    return "\n".join(out)

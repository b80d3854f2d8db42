"""MkDocs hook: the equations of every page rendered to MathML at build time, so the site shows them offline.

``pymdownx.arithmatex`` (``generic: true``) leaves each formula as escaped LaTeX in
``<span class="arithmatex">\\( .. \\)</span>`` (inline) or ``<div class="arithmatex">\\[ .. \\]</div>``
(display). :func:`on_page_content` replaces each with the MathML that ``latex2mathml`` makes of it:
browsers render MathML Core natively (Chromium 109+, Firefox, Safari), so the built site needs no
script, no font and no network connection. (The alternative, vendoring KaTeX with its auto-render
script and fonts, adds about 1 MB of assets and JavaScript to every page for the few formulas the
docs have.)

A formula that does not convert fails the build with one line naming the page and the formula:
a LaTeX syntax error raises in ``latex2mathml``, and a command it does not know (which it would
otherwise pass through as text, ``<mi>\\foo</mi>``) is caught by :func:`to_mathml`.
"""

from __future__ import annotations

import html
import re

from latex2mathml.converter import convert
from mkdocs.exceptions import PluginError

__all__ = ["MathError", "to_mathml", "render_math", "on_page_content"]

_ARITHMATEX = re.compile(
    r'<(?P<tag>span|div) class="arithmatex">\s*'
    r"(?:\\\((?P<inline>.*?)\\\)|\\\[(?P<block>.*?)\\\])"
    r"\s*</(?P=tag)>",
    re.DOTALL,
)
# A LaTeX command left as the text of a token element: latex2mathml's output for a command it does not know.
_UNCONVERTED = re.compile(r"<(m[ion])\b[^>]*>\s*(\\[A-Za-z]+)")


class MathError(ValueError):
    """A formula that latex2mathml cannot convert (a syntax error or an unknown command)."""


def to_mathml(latex: str, display: bool = False) -> str:
    """The MathML ``<math>`` element of one LaTeX formula (``display``: a block, else inline).

    Raises
    ------
    MathError
        Naming the formula, when it does not parse or uses a command latex2mathml does not know.
    """
    try:
        mathml = convert(latex.strip(), display="block" if display else "inline")
    except Exception as exc:  # latex2mathml raises its own exception types (and IndexError etc.) on bad input
        raise MathError(f"cannot convert formula {latex.strip()!r}: {type(exc).__name__} {exc}".rstrip()) from exc
    unknown = _UNCONVERTED.search(mathml)
    if unknown:
        raise MathError(f"cannot convert formula {latex.strip()!r}: unknown command {unknown.group(2)}")
    return mathml


def render_math(page_html: str) -> tuple[str, int]:
    """``page_html`` with every arithmatex formula replaced by MathML, and the number replaced."""
    count = 0

    def replace(m: re.Match[str]) -> str:
        nonlocal count
        count += 1
        display = m.group("block") is not None
        latex = html.unescape(m.group("block") if display else m.group("inline"))
        mathml = to_mathml(latex, display=display)
        return f'<div class="arithmatex">{mathml}</div>' if display else f'<span class="arithmatex">{mathml}</span>'

    return _ARITHMATEX.sub(replace, page_html), count


def on_page_content(html: str, page, config, files) -> str:
    """MkDocs event: the page's HTML (its Markdown and any mkdocstrings output) with MathML for LaTeX."""
    try:
        return render_math(html)[0]
    except MathError as exc:
        raise PluginError(f"{page.file.src_path}: {exc}") from exc

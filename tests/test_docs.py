"""The documentation's own checks: every formula in docs/*.md converts to MathML (as the build's hook,
docs/hooks/mathml.py, converts it), and the Python example of docs/api/verify.md runs and prints what
the page says it prints."""

from __future__ import annotations

import importlib.util
import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
DOCS = ROOT / "docs"
HOOK = DOCS / "hooks" / "mathml.py"


def _hook():
    """docs/hooks/mathml.py as a module (skipped where the docs toolchain of the dev extra is absent)."""
    pytest.importorskip("latex2mathml", reason="latex2mathml (the dev extra) renders the docs' equations")
    pytest.importorskip("mkdocs", reason="mkdocs (the dev extra) builds the docs")
    spec = importlib.util.spec_from_file_location("quadfl_docs_mathml", HOOK)
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def _page_html(path: Path) -> str:
    """A page's Markdown as HTML with the extensions that decide what is a formula (code blocks are not)."""
    markdown = pytest.importorskip("markdown", reason="Markdown (with mkdocs) parses the docs")
    pytest.importorskip("pymdownx", reason="pymdown-extensions (with mkdocs-material) finds the formulas")
    return markdown.markdown(
        path.read_text(encoding="utf-8"),
        extensions=["pymdownx.arithmatex", "pymdownx.superfences", "tables", "attr_list", "def_list", "footnotes"],
        extension_configs={"pymdownx.arithmatex": {"generic": True}},
    )


def test_every_formula_in_the_docs_converts_to_mathml() -> None:
    hook = _hook()
    total = 0
    for path in sorted(DOCS.rglob("*.md")):
        html, n = hook.render_math(_page_html(path))  # raises MathError naming the formula
        total += n
        # Nothing arithmatex marked is left as LaTeX: each formula became one <math> element.
        assert html.count("<math ") - _page_html(path).count("<math ") == n, path
        assert not re.search(r'class="arithmatex">\s*\\[(\[]', html), f"{path}: a formula left as LaTeX"
    assert total >= 2, "the docs' equations (docs/verify.md's steady-state offsets) were not found"


def test_the_hook_renders_fractions_and_refuses_what_it_cannot_convert() -> None:
    hook = _hook()
    block = hook.to_mathml(r"e_z = -\frac{K_3}{K_1}(\rho - 1)\,g", display=True)
    assert 'display="block"' in block and "<mfrac>" in block and "<mi>&#x003C1;</mi>" in block  # rho, U+03C1
    inline, n = hook.render_math('<p>a <span class="arithmatex">\\(x^2\\)</span> b</p>')
    assert n == 1 and 'display="inline"' in inline and "<msup>" in inline
    with pytest.raises(hook.MathError, match="frac"):
        hook.to_mathml(r"\frac{a}{")  # a syntax error
    with pytest.raises(hook.MathError, match=r"unknown command \\foo"):
        hook.to_mathml(r"x + \foo y")  # latex2mathml would pass it through as text


def _code_block(text: str, heading: str, lang: str) -> str:
    """The first fenced ``lang`` block after ``heading`` in a page."""
    rest = text[text.index(heading) :]
    m = re.search(rf"```{lang}\n(.*?)\n```", rest, re.DOTALL)
    assert m, f"no {lang} block after {heading!r}"
    return m.group(1)


def test_the_verify_api_example_runs_as_documented(tmp_path, monkeypatch, capsys) -> None:
    page = (DOCS / "api" / "verify.md").read_text(encoding="utf-8")
    code = _code_block(page, "## Run a campaign from Python", "python")
    expected = _code_block(page, "## Run a campaign from Python", "text").splitlines()
    monkeypatch.chdir(tmp_path)
    exec(compile(code, "docs/api/verify.md", "exec"), {"__name__": "__docs__"})
    printed = capsys.readouterr().out.splitlines()
    assert printed[: len(expected)] == expected  # the verdict lines the page shows, digit for digit
    assert (tmp_path / "out" / "sim1-mass" / "verdict.json").is_file()
    # The failure is the law's steady height offset (eqs. (4), (15)): e_z = (K3/K1)(rho - 1) g for a
    # plant of mass rho*m, from 10 s on, when the slowest closed-loop root (about -0.6 /s) has left
    # under 1 % of the transient; Sim 1's horizontal tracking error adds a few mm. So the robustness
    # of "e_p <= 5 cm" is 0.05 m - |e_z| to within 2 % of |e_z|.
    m = re.search(r"FAIL track: worst robustness (\S+) at \{'plant.mass': (\S+)\}", "\n".join(printed))
    assert m, printed
    rho = float(m.group(2)) / 2.0
    offset = 34.9796 / 31.6228 * abs(rho - 1.0) * 9.81
    assert float(m.group(1)) == pytest.approx(0.05 - offset, abs=0.02 * offset)

"""The top-level API: every public name imports and is its home module's object; importing quadfl (and
building the command's parser) stays light; the examples in quadfl's docstring work as written."""

from __future__ import annotations

import importlib
import json
import os
import re
import subprocess
import sys
import textwrap

import pytest

import quadfl
from conftest import ROOT

HEAVY = ("numpy", "mujoco", "sympy", "scipy", "matplotlib", "numba")
"""Libraries that cost tens to hundreds of milliseconds to import."""


def _modules_after(code: str, env: dict | None = None) -> set[str]:
    """The top-level packages and quadfl modules in sys.modules after running ``code`` in a fresh interpreter."""
    script = code + "\nimport json, sys\nprint(json.dumps(sorted(sys.modules)))\n"
    proc = subprocess.run(
        [sys.executable, "-c", script],
        capture_output=True,
        text=True,
        timeout=120,
        cwd=ROOT,
        env=dict(os.environ, **(env or {})),
    )
    assert proc.returncode == 0, proc.stderr
    return set(json.loads(proc.stdout.strip().splitlines()[-1]))


@pytest.mark.parametrize("name", [n for n in quadfl.__all__ if n != "__version__"])
def test_every_public_name_is_its_home_modules_object(name):
    value = getattr(quadfl, name)
    home = importlib.import_module(quadfl._HOMES[name])
    assert value is getattr(home, name)
    assert name in dir(quadfl)


def test_star_import_and_unknown_names():
    namespace: dict = {}
    exec("from quadfl import *", namespace)
    assert set(quadfl.__all__) <= set(namespace)
    with pytest.raises(AttributeError, match="no attribute 'simulat'"):
        quadfl.simulat  # noqa: B018
    assert isinstance(quadfl.__version__, str) and quadfl.__version__


def test_the_documented_names_are_the_public_names():
    """Every name the docstring lists as public is in __all__ and the reverse (the list is the docs)."""
    listed = set(re.findall(r":(?:class|func|data):`(\w+)`", quadfl.__doc__))
    assert listed == set(quadfl.__all__) - {"__version__"}


def test_import_quadfl_is_light():
    loaded = _modules_after("import quadfl")
    assert not {m.split(".")[0] for m in loaded} & set(HEAVY), sorted(loaded)
    env = {k: v for k, v in os.environ.items() if k != "MUJOCO_GL"}
    proc = subprocess.run(
        [sys.executable, "-c", "import os, quadfl; print(os.environ['MUJOCO_GL'])"],
        capture_output=True,
        text=True,
        timeout=60,
        env=env,
    )
    assert proc.stdout.strip() == "egl", proc.stderr  # off-screen rendering by default, set before mujoco loads


def test_building_the_parser_imports_no_library():
    """``quadfl --help`` and every subcommand's options cost no numpy, MuJoCo, sympy or renderer."""
    loaded = _modules_after("from quadfl.cli import build_parser\nbuild_parser().parse_args(['run', 'sim1'])")
    assert not {m.split(".")[0] for m in loaded} & set(HEAVY)
    assert "quadfl.viz.render" not in loaded and "quadfl.studies.check" not in loaded


NOT_ON_A_RUN = (
    "sympy",
    "scipy",
    "matplotlib",
    "OpenGL",  # mujoco imported without its OpenGL backend: nothing renders
    "onnx",
    "onnxruntime",
    "torch",
    "gymnasium",
    "pyulog",
    "quadfl.viz.render",
    "quadfl.viz.plots",
    "quadfl.studies.report",
    "quadfl.flight",
    "quadfl.gym",
    "quadfl.verify",
    "quadfl.control.policy",
    "quadfl.control.contract",
    "quadfl.control.loader",
    "quadfl.control.small_angle",
)
"""What ``quadfl run`` of the paper's law loads none of: renderer, figures, symbolic algebra, learned
policies and their readers, flight logs, environments, requirements (the scenario has none), the loader
of users' classes. (:mod:`quadfl.control.mlp` is a source module of the compiled kernels: it loads.)"""


@pytest.mark.parametrize("engine", ["analytic", "mujoco"])
def test_a_run_imports_only_what_it_uses(tmp_path, engine):
    """``quadfl run`` without --video or --plot, its reference derived before: none of
    :data:`NOT_ON_A_RUN` (the paper's vehicle has no rotor limits: no feasibility linear algebra), and
    ``MUJOCO_GL`` is still ``egl`` for child processes."""
    code = textwrap.dedent(f"""
        import contextlib, io, os
        from pathlib import Path
        from quadfl.trajectory import cache
        cache.FOLDERS = [Path({str(tmp_path)!r})]
        from quadfl.cli import main
        with contextlib.redirect_stdout(io.StringIO()):
            assert main(["run", "sim1", "--duration", "0.005", "--engine", {engine!r}, "--quiet"]) == 0
        assert os.environ["MUJOCO_GL"] == "egl", os.environ["MUJOCO_GL"]
    """)
    first = _modules_after(code, env={"MUJOCO_GL": "egl"})
    assert "sympy" in first  # the first run derived the reference (a real miss)
    assert "quadfl.sim.run.simulate" in first and "mujoco" in first  # it ran
    again = _modules_after(code, env={"MUJOCO_GL": "egl"})
    assert sorted(set(NOT_ON_A_RUN) & again) == []


def test_a_run_with_a_video_keeps_the_opengl_backend():
    """The OpenGL backend is skipped only where nothing renders: ``run --video`` imports mujoco with it
    (checked without rendering: the command stops at the bad frame rate, after choosing the backend)."""
    code = textwrap.dedent("""
        import contextlib, io, sys
        from quadfl.cli import main
        with contextlib.redirect_stderr(io.StringIO()):
            assert main(["run", "sim1", "--duration", "0.005", "--video", "x.mp4", "--fps", "-1"]) == 2
    """)
    loaded = _modules_after(code, env={"MUJOCO_GL": "egl"})
    assert "mujoco" in loaded and "OpenGL" in loaded


def _snippets() -> list[str]:
    """The literal blocks (after ``::``) of quadfl's docstring."""
    blocks = re.findall(r"::\n\n((?:    .*\n|\n)+)", quadfl.__doc__)
    return [textwrap.dedent(b) for b in blocks]


def test_docstring_run_example(capsys):
    run, _ = _snippets()
    exec(run.replace("duration=0.5", "duration=0.05"), {})  # shorter: the same calls
    out = capsys.readouterr().out
    assert out.startswith("ExitStatus.COMPLETED [")


def test_docstring_controller_example(tmp_path, capsys):
    """The documented controller runs through ``quadfl run --controller FILE.py:CLASS``; its constant
    hover thrust m g holds the vehicle's altitude while sim1's reference moves away, so the summary
    reports it flown (completed) under its own name."""
    from quadfl.cli import main

    _, controller = _snippets()
    path = tmp_path / "hover.py"
    path.write_text(controller)
    code = main(
        ["run", "sim1", "--duration", "0.05", "--engine", "analytic", "--quiet", "--controller", f"{path}:Hover"]
    )
    out = capsys.readouterr().out
    assert code == 0 and "completed" in out and "controller hover" in out, out

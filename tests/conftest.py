"""Shared fixtures and helpers for the test suite."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

# Off-screen rendering (tests/test_render.py): the GL backend is fixed when mujoco is first imported,
# and some test modules import mujoco before quadfl (which would set this default itself).
os.environ.setdefault("MUJOCO_GL", "egl")

ROOT = Path(__file__).resolve().parents[1]


def run_cli(*args: str, timeout: float = 120, cwd: Path | None = None) -> subprocess.CompletedProcess:
    """Run ``python -m quadfl.cli ARGS`` in a subprocess (as a user would run ``quadfl``)."""
    env = dict(os.environ)
    env.setdefault("MUJOCO_GL", "egl")
    return subprocess.run(
        [sys.executable, "-m", "quadfl.cli", *args],
        capture_output=True,
        text=True,
        timeout=timeout,
        cwd=cwd or ROOT,
        env=env,
    )


def run_main(*args: str, timeout: float | None = None, cwd: Path | None = None) -> subprocess.CompletedProcess:
    """Run ``quadfl ARGS`` in this process (:func:`quadfl.cli.main`) and give what :func:`run_cli` gives.

    For tests of a command's behaviour, where starting an interpreter is not what is tested: each
    subprocess costs 1-2 s (quadfl's bytecode is recompiled where PYTHONDONTWRITEBYTECODE is set).
    See :func:`_in_process` for what is captured; ``timeout`` is accepted for :func:`run_cli`'s
    signature and not enforced.
    """
    from quadfl.cli import main

    return _in_process(lambda: main(list(args)), ["quadfl", *args], cwd)


def run_script(script: str, *args: str, cwd: Path | None = None) -> subprocess.CompletedProcess:
    """Run ``python scripts/SCRIPT ARGS`` in this process (``runpy`` as ``__main__``, ``sys.argv`` set),
    for a script's own checks and argument errors, as a subprocess would give them (see
    :func:`_in_process`)."""
    import runpy

    path = str(ROOT / "scripts" / script)

    def call() -> int:
        saved = sys.argv
        sys.argv = [path, *args]
        try:
            runpy.run_path(path, run_name="__main__")
        finally:
            sys.argv = saved
        return 0  # a script that returns without sys.exit

    return _in_process(call, [path, *args], cwd)


def _in_process(call, argv: list[str], cwd: Path | None) -> subprocess.CompletedProcess:
    """``call()`` in folder ``cwd`` (default: the repository) with its output captured at the file
    descriptors as well as at ``sys.stdout``/``sys.stderr``, so that what a library writes below Python
    (MuJoCo, ffmpeg, C extensions) is seen as in a subprocess; a ``SystemExit`` (argparse,
    ``sys.exit(main())``) gives the exit status; any other exception propagates (in a subprocess it
    would be a traceback, which the tests refuse anyway)."""
    import contextlib
    import io
    import tempfile

    import mujoco  # noqa: F401 - imported with its GL backend before quadfl may import it without one

    py_out, py_err = io.StringIO(), io.StringIO()
    sys.stdout.flush()
    sys.stderr.flush()
    with tempfile.TemporaryFile() as fd_out, tempfile.TemporaryFile() as fd_err:
        saved = os.dup(1), os.dup(2)
        here = os.getcwd()
        try:
            os.dup2(fd_out.fileno(), 1)
            os.dup2(fd_err.fileno(), 2)
            os.chdir(cwd or ROOT)
            with contextlib.redirect_stdout(py_out), contextlib.redirect_stderr(py_err):
                try:
                    code = call()
                except SystemExit as exc:
                    if isinstance(exc.code, str):
                        print(exc.code, file=sys.stderr)
                    code = exc.code if isinstance(exc.code, int) else (0 if exc.code is None else 1)
        finally:
            os.chdir(here)
            os.dup2(saved[0], 1)
            os.dup2(saved[1], 2)
            os.close(saved[0])
            os.close(saved[1])
        fd_out.seek(0)
        fd_err.seek(0)
        stdout = py_out.getvalue() + fd_out.read().decode(errors="replace")
        stderr = py_err.getvalue() + fd_err.read().decode(errors="replace")
    return subprocess.CompletedProcess(argv, code, stdout, stderr)


def run_without_jit(script: str, *args: str, timeout: float = 300) -> None:
    """Run ``python -c script ARGS`` with ``NUMBA_DISABLE_JIT=1`` (quadfl's kernels as the plain Python
    they are written in); the script writes its results to a file named in ARGS."""
    env = dict(os.environ, NUMBA_DISABLE_JIT="1", MUJOCO_GL=os.environ.get("MUJOCO_GL", "egl"))
    proc = subprocess.run(
        [sys.executable, "-c", script, *args], env=env, cwd=ROOT, capture_output=True, text=True, timeout=timeout
    )
    assert proc.returncode == 0, proc.stderr


def assert_one_line_error(proc: subprocess.CompletedProcess, *needles: str) -> None:
    """A user error: non-zero exit, no traceback, one line on stderr containing every needle."""
    assert proc.returncode == 2, (proc.returncode, proc.stdout, proc.stderr)
    assert "Traceback" not in proc.stderr
    lines = [ln for ln in proc.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1, proc.stderr
    for needle in needles:
        assert needle in lines[0], (needle, lines[0])


@pytest.fixture(scope="session")
def root() -> Path:
    return ROOT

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

"""The cross-process cache of derived references (quadfl.trajectory.cache): a hit samples bit for bit
what a fresh sympy derivation samples; a corrupt, foreign or hostile entry is ignored, never run."""

from __future__ import annotations

import json
import subprocess
import sys
import textwrap

import numpy as np
import pytest
from numpy.testing import assert_array_equal

from conftest import ROOT
from quadfl.scenario.format import builtin_names, load_scenario
from quadfl.trajectory import cache
from quadfl.trajectory.expr import FUNCTIONS
from quadfl.trajectory.reference import AXES, Trajectory

EXTRA = [
    # constants, rational and negative powers, every function of the language, big exact integers
    ("pi/2 + t**(3/2)", "E*t - 1/3", "sqrt(t + 0.1)**-3", "atan(t) + log(2 + t)"),
    ("sinh(0.1*t) + cosh(0.1*t)", "tanh(t - 1)", "asin(0.5*sin(t))", "acos(0.3*cos(t)) + tan(0.2*t)"),
    ("(3*t)**40/10**40", "exp(-t**2)", "1e-3*t**5", "0"),
]


@pytest.fixture
def folder(tmp_path, monkeypatch):
    monkeypatch.setattr(cache, "FOLDERS", [tmp_path])
    return tmp_path


def _expression_references() -> list[tuple[str, tuple[str, ...], float]]:
    out = []
    for name in builtin_names():
        sc = load_scenario(name)
        if isinstance(sc.reference, Trajectory):
            out.append((name, tuple(sc.reference.expressions[a] for a in AXES), sc.duration))
    assert len(out) >= 10  # the built-ins but the waypoint course
    return out


def _grid(duration: float) -> np.ndarray:
    """A dense grid over the horizon, with the RK4 half steps of dt = 1 ms at its start."""
    return np.concatenate([np.linspace(0.0, duration, 20_001), np.arange(1000) * 1e-3 + 0.5e-3])


def _assert_same(a: Trajectory, b: Trajectory, t: np.ndarray) -> None:
    sa, sb = a.sample(t), b.sample(t)
    assert_array_equal(sa.position, sb.position)
    assert_array_equal(sa.yaw, sb.yaw)


def test_hit_equals_fresh_derivation_bit_for_bit(folder):
    cases = _expression_references() + [(f"extra-{i}", texts, 10.0) for i, texts in enumerate(EXTRA)]
    for name, texts, duration in cases:
        fresh = Trajectory.from_strings(*texts, cache=False)
        Trajectory.from_strings(*texts)  # a miss: derived and stored
        assert cache.entry_path(dict(zip(AXES, texts)), folder).is_file(), name
        hit = Trajectory.from_strings(*texts)
        assert not hit._symbolic, name  # from the store: nothing was derived
        _assert_same(fresh, hit, _grid(duration))
        assert hit.symbolic == fresh.symbolic  # derived on demand, the same expressions


def test_waypoint_course_needs_no_derivation(tmp_path):
    """A waypoint course is polynomial (no sympy, no cache entry); loading and sampling it imports neither."""
    code = textwrap.dedent(f"""
        import sys
        from pathlib import Path
        from quadfl.trajectory import cache
        cache.FOLDERS = [Path({str(tmp_path)!r})]
        from quadfl.scenario.format import load_scenario
        sc = load_scenario("suite-waypoints")
        sc.reference.sample([0.0, 1.0])
        print("sympy" in sys.modules, "scipy.linalg" in sys.modules)
    """)
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120, cwd=ROOT)
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.split() == ["False", "True"]  # min-snap solves with scipy; no symbols
    assert not (tmp_path / "references").exists()


def test_a_second_process_does_not_import_sympy(folder):
    """This process derives sim1's reference and stores it; another process samples it from the store,
    without importing sympy, to the same bits."""
    first = load_scenario("sim1").reference.sample([0.0, 0.5])
    assert list((folder / "references").glob("*.json"))  # derived here and stored
    code = textwrap.dedent(f"""
        import sys
        from pathlib import Path
        from quadfl.trajectory import cache
        cache.FOLDERS = [Path({str(folder)!r})]
        from quadfl.scenario.format import load_scenario
        s = load_scenario("sim1").reference.sample([0.0, 0.5])
        print("sympy" in sys.modules, repr(s.position.tobytes().hex()))
    """)
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120, cwd=ROOT)
    assert proc.returncode == 0, proc.stderr
    imported, hexed = proc.stdout.split()
    assert imported == "False" and hexed == repr(first.position.tobytes().hex())


TEXTS = ("cos(t)", "sin(t)", "1 + 0.1*t", "0.2*t")


def _entry(folder) -> tuple[dict, object]:
    Trajectory.from_strings(*TEXTS)
    path = cache.entry_path(dict(zip(AXES, TEXTS)), folder)
    return json.loads(path.read_text()), path


HOSTILE = [
    "def _lambdifygenerated(t):\n    open({marker!r}, 'w')\n    return [t]\n",
    "def _lambdifygenerated(t):\n    x0 = __import__('os').system('touch ' + {marker!r})\n    return [x0]\n",
    "def _lambdifygenerated(t):\n    return [t.__class__]\n",
    "def _lambdifygenerated(t):\n    return [9**9**9**9]\n",
    "def _lambdifygenerated(t):\n    return [sin(t, out=t)]\n",
    "def _lambdifygenerated(t):\n    sin = print\n    return [sin(t)]\n",
    "def _lambdifygenerated(t, u=1):\n    return [t]\n",
    "import os\ndef _lambdifygenerated(t):\n    return [t]\n",
    "def _lambdifygenerated(t):\n    return [t]\n",  # valid, but the wrong number of values
    "def _lambdifygenerated(t):\n    return [numpy.sin(t)]\n",
    "def _lambdifygenerated(t):\n    return [lambda: 0]\n",
    "def _lambdifygenerated(t):\n    return [\n",
]


def test_corrupt_foreign_or_hostile_entries_are_ignored(folder, tmp_path):
    fresh = Trajectory.from_strings(*TEXTS, cache=False)
    t = _grid(5.0)
    entry, path = _entry(folder)
    marker = tmp_path / "ran"
    bad_entries = [b"\x00\xff not json", b"[]", json.dumps({**entry, "key": {**entry["key"], "code": "other"}})]
    bad_entries.append(json.dumps({"key": entry["key"], "sources": {"position": 3, "yaw": "x"}}))
    for src in HOSTILE:
        source = src.format(marker=str(marker))
        with pytest.raises(ValueError, match="not a stored reference function"):
            cache.validate(source, 15)
        bad_entries.append(json.dumps({"key": entry["key"], "sources": {**entry["sources"], "position": source}}))
    for bad in bad_entries:
        path.write_bytes(bad.encode() if isinstance(bad, str) else bad)
        traj = Trajectory.from_strings(*TEXTS)
        assert traj._symbolic, bad  # not taken from the entry: derived afresh ...
        _assert_same(fresh, traj, t)
        assert json.loads(path.read_text()) == entry  # ... and the entry replaced by a good one
    assert not marker.exists()


def test_every_function_of_the_language_is_stored(folder):
    """lambdify prints each function of the expression language under a name the whitelist knows."""
    for name in FUNCTIONS:
        arg = "0.5*sin(t)" if name in ("asin", "acos") else "2 + sin(t)"
        texts = (f"{name}({arg})", "0", "1", f"0.1*{name}({arg})")
        assert cache.store(dict(zip(AXES, texts)), _sources(texts), {"position": 15, "yaw": 3}) is not None, name


def _sources(texts) -> dict[str, str]:
    """The generated sources of a fresh derivation, as ``Trajectory.from_strings`` stores them."""
    from quadfl.trajectory import reference as R

    derivs = R._derive(dict(zip(AXES, texts)))
    pos = [derivs[a][k] for k in range(R.POSITION_ORDER + 1) for a in ("x", "y", "z")]
    return {"position": R._compile(pos, "p")[1], "yaw": R._compile(derivs["yaw"], "y")[1]}


def test_an_unwritable_cache_is_no_error(tmp_path, monkeypatch):
    blocked = tmp_path / "file"
    blocked.write_text("not a folder")
    monkeypatch.setattr(cache, "FOLDERS", [blocked])
    fresh = Trajectory.from_strings(*TEXTS, cache=False)
    _assert_same(fresh, Trajectory.from_strings(*TEXTS), _grid(5.0))

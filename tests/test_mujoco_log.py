"""MuJoCo's warnings from the Python API: ``simulate()``, ``run_sweep()`` and ``run_comparison()``
called as a library (not through the command, whose ``captured`` routes them) leave no
``MUJOCO_LOG.TXT`` in the working folder, and the warning reaches the caller as a Python warning."""

from __future__ import annotations

import warnings

import mujoco
import numpy as np
import pytest

HUGE_CONTROLLER = '''
import numpy as np
from quadfl import Command


class Huge:
    """Finite rotor forces too large for MuJoCo: it warns "Nan, Inf or huge value in CTRL" (the sum of
    the four overflows, so quadfl's own non-finite check lets them reach the plant)."""

    name = "huge"

    def __init__(self, params=None):
        pass

    def reset(self):
        pass

    def step(self, t, state, ref, dt):
        return Command(rotor_forces=np.full(4, 1e300), thrust=4e300, torque=np.zeros(3))
'''
MUJOCO_WARNING = "MuJoCo: Nan, Inf or huge value in CTRL"


@pytest.fixture()
def huge(tmp_path, monkeypatch):
    """The controller's file, in a fresh working folder (the one MuJoCo would write its log into)."""
    monkeypatch.chdir(tmp_path)
    (tmp_path / "huge.py").write_text(HUGE_CONTROLLER)
    assert mujoco.get_mju_user_warning() is None  # no handler installed before: MuJoCo would log to the file
    return tmp_path


def _mujoco_warnings(caught) -> list[str]:
    return [str(w.message) for w in caught if str(w.message).startswith("MuJoCo:")]


def test_simulate_routes_mujoco_warnings_away_from_the_working_folder(huge):
    from quadfl import simulate
    from quadfl.control.loader import load_controller_class
    from quadfl.scenario.format import load_scenario

    cls = load_controller_class(f"{huge / 'huge.py'}:Huge")
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        log = simulate(load_scenario("sim1").with_overrides(duration=0.01), controller=cls())
    assert log.metadata["status"] == "diverged" and "bad control" in log.message  # MuJoCo saw the command
    found = _mujoco_warnings(caught)
    assert len(found) == 1 and found[0].startswith(MUJOCO_WARNING), [str(w.message) for w in caught]
    assert not (huge / "MUJOCO_LOG.TXT").exists()
    assert mujoco.get_mju_user_warning() is None  # MuJoCo's own handling is back once the run is done


def test_sweep_routes_mujoco_warnings_away_from_the_working_folder(huge):
    from quadfl.studies.sweep import load_spec, run_sweep

    (huge / "spec.toml").write_text(
        'scenario = "sim1"\nn = 2\nseed = 1\nchunk = 1\nduration = 0.01\ncontroller = "huge.py:Huge"\n'
        '[vary]\n"plant.mass" = { uniform = [1.9, 2.1] }\n'
    )
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        result = run_sweep(load_spec(huge / "spec.toml"), threads=2)
    status = np.asarray(result.columns["status"]).tolist()
    assert status == ["diverged", "diverged"], status
    assert any(m.startswith(MUJOCO_WARNING) for m in _mujoco_warnings(caught)), [str(w.message) for w in caught]
    assert not (huge / "MUJOCO_LOG.TXT").exists()
    assert mujoco.get_mju_user_warning() is None


def test_a_handler_already_installed_keeps_the_warnings(huge):
    """Inside the command's capture (or a user's own handler) the warnings stay where it sends them:
    no second routing, nothing re-issued."""
    from quadfl import simulate
    from quadfl.control.loader import load_controller_class
    from quadfl.diagnostics import captured
    from quadfl.scenario.format import load_scenario

    cls = load_controller_class(f"{huge / 'huge.py'}:Huge")
    with captured() as cap:
        simulate(load_scenario("sim1").with_overrides(duration=0.01), controller=cls())
    assert [m for m in cap.messages if m.startswith(MUJOCO_WARNING)] and not any(
        m.startswith("RuntimeWarning: MuJoCo:") for m in cap.messages
    ), cap.messages
    assert not (huge / "MUJOCO_LOG.TXT").exists()

"""Compiled scalar kernels of the closed loop (numba, ``cache=True``, fastmath off): the modules by role.

Each kernel has one role and works on one vehicle, on plain float64 arrays with the fixed layouts of
:mod:`quadfl.sim.engine.layout`, so that a single run and every simulation of a batch call the very
same compiled code (a batched simulation equals its single run bit for bit). The formulas are those
of :mod:`quadfl.model.kinematics`, :mod:`quadfl.control.paper`, :mod:`quadfl.model.dynamics` and the
baselines (:mod:`quadfl.control.se3`, :mod:`quadfl.control.pid`), written in the same order of
floating-point operations; ``tests/test_engine.py`` and ``tests/test_engine_baselines.py`` run them
with ``NUMBA_DISABLE_JIT=1`` (plain Python) and compare with the compiled run, and compare them
with the Python laws.

The kernel modules (:data:`KERNEL_MODULES`), each importing only those before it:

* :mod:`~quadfl.sim.engine.layout`: the array layouts (constants);
* :mod:`~quadfl.sim.engine.readout`: the MuJoCo state in the paper's coordinates;
* :mod:`~quadfl.sim.engine.laws`: one kernel per law (the paper's, SE(3), PID);
* :mod:`~quadfl.sim.engine.stages`: the controller and actuation stages (noise, limits, wind, lag);
* :mod:`~quadfl.sim.engine.record`: the log row, the checks after a step, a batch's metrics;
* :mod:`~quadfl.sim.engine.estimator`: the IMU, the fix and the two filters of :mod:`quadfl.sim.plant.estimator`;
* :mod:`~quadfl.sim.engine.plant`: the analytic model, its RK4 step and the continuous loop;
* :mod:`~quadfl.sim.engine.stepping`: the stages on either side of the controller (observe, apply,
  the analytic plant's step), and the kernels that put a command from outside between them
  (:class:`quadfl.sim.run.simulator.Simulator` and its batch);
* :mod:`~quadfl.sim.engine.steps`: the same stages with the law between them: a step of one vehicle,
  a single run's compiled loop (``mj_step`` called from it), a batch.

This module gathers their names (``kernels.fl_law``, ``kernels.C_DT``, ...), compiles them
(:func:`jit`) and names the entry points Python calls, with their ahead-of-time signatures
(:data:`ENTRY_POINTS`, built by :mod:`quadfl.sim.engine.cache`).
"""

from __future__ import annotations

import hashlib
import importlib
import sys
from pathlib import Path
from types import FunctionType, ModuleType
from typing import Any

from quadfl.control import mlp as _mlp
from quadfl.sim.engine import compiling as _compiling
from quadfl.sim.engine import steps as _steps
from quadfl.sim.engine.compiling import NJIT_OPTIONS as NJIT_OPTIONS
from quadfl.sim.engine.compiling import kernel as kernel
from quadfl.sim.engine.estimator import *  # noqa: F403
from quadfl.sim.engine.laws import *  # noqa: F403
from quadfl.sim.engine.layout import *  # noqa: F403
from quadfl.sim.engine.plant import *  # noqa: F403
from quadfl.sim.engine.policy_law import *  # noqa: F403
from quadfl.sim.engine.readout import *  # noqa: F403
from quadfl.sim.engine.record import *  # noqa: F403
from quadfl.sim.engine.stages import *  # noqa: F403
from quadfl.sim.engine.stepping import *  # noqa: F403
from quadfl.sim.engine.steps import *  # noqa: F403

KERNEL_MODULES: tuple[str, ...] = ("quadfl.control.mlp",) + tuple(
    f"quadfl.sim.engine.{m}"
    for m in (
        "compiling",
        "layout",
        "readout",
        "laws",
        "policy_law",
        "stages",
        "record",
        "estimator",
        "plant",
        "stepping",
        "steps",
    )
)
"""The modules the compiled kernels are built from (with this one): what the ahead-of-time module's
name hashes (:func:`quadfl.sim.engine.cache.module_path`) and what :func:`jit` rebinds."""


def kernel_modules() -> list[ModuleType]:
    """:data:`KERNEL_MODULES` and this facade, imported."""
    return [importlib.import_module(name) for name in KERNEL_MODULES] + [sys.modules[__name__]]


def source_digest() -> str:
    """SHA-256 (hex) of the source of every kernel module, :data:`KERNEL_MODULES` and this one, in order."""
    h = hashlib.sha256()
    for module in kernel_modules():
        h.update(module.__name__.encode())
        h.update(Path(module.__file__ or "").read_bytes())
    return h.hexdigest()


def jit() -> None:
    """Rebind every kernel to its numba dispatcher (:data:`NJIT_OPTIONS`), in every kernel module and
    here (:func:`quadfl.sim.engine.compiling.jit`), numba's cache in a folder of the package's
    ``__pycache__`` named for :func:`source_digest`; first the compiled loop's call of MuJoCo's
    ``mj_step`` (:func:`quadfl.sim.engine.steps.plant_step`, plain Python through ctypes) to its
    intrinsic (:func:`quadfl.sim.engine.steps.compiled_plant_step`)."""
    global plant_step
    from numba.core import config as numba_config

    if not getattr(numba_config, "DISABLE_JIT", False) and isinstance(_steps.plant_step, FunctionType):
        _steps.plant_step = plant_step = _steps.compiled_plant_step()  # MuJoCo's mj_step, called from the loop
    _compiling.jit(kernel_modules(), cache_dir())


def cache_dir() -> Path:
    """numba's cache folder of the kernels, and of what is compiled against them (the effects' passive
    callback): the package's ``__pycache__/numba_<digest>``, named for :func:`source_digest`."""
    return Path(__file__).parent / "__pycache__" / f"numba_{source_digest()[:16]}"


def _mlp_rows() -> Any:
    """:data:`quadfl.control.mlp.ENGINE_ROWS`: the kernels compiled (:func:`jit`), then the dispatcher of
    :func:`quadfl.control.mlp.forward_rows` (a kernel of :mod:`~quadfl.sim.engine.policy_law`), which
    calls the compiled :func:`~quadfl.control.mlp.forward` the policy law calls: one compiled forward
    pass, in this cache, for the compiled loop and for a policy controller in Python."""
    jit()
    return mlp_forward_rows  # noqa: F405 - policy_law's, rebound to its dispatcher by jit()


_mlp.ENGINE_ROWS = _mlp_rows


# ---- entry points (called from Python) with their ahead-of-time signatures ------------------------
#
# Layouts: the kernels the entry points call are compiled once per distinct argument types, so a
# single run and a batch must hand each stage the same types. A batch's MuJoCo arrays are
# ``mujoco.batch.Batch`` views, rows of one buffer per simulation (rows of qpos, qvel, ctrl, act,
# xfrc_applied, userdata with strides of the whole mjData: not C-contiguous, numba's layout 'A'),
# and its noise and gust streams are step-major, so simulation i's stream ``noise[:, i]`` is strided
# too. The single run's entry points therefore declare those arrays any-layout as well (``f8[:]``,
# ``f8[:, :]``; what a single run passes, contiguous, is valid for them), and the analytic plant
# hands the stages its rotor state as a strided view (``wk[a:b:1]``). Declaring an array C-contiguous
# (``::1``) is only for arrays that every caller passes contiguous: numba's ahead-of-time wrappers do
# not check the layout, and would index a strided array as if it were contiguous.

_MJ = "f8[:]"  # a MuJoCo vehicle's qpos, qvel, ctrl, act, xfrc (its body's row), air: any layout
_NOISE = "f8[:, :]"  # one vehicle's measurement-noise or gust stream (rows, 12 | 3): any layout

ENTRY_POINTS: dict[str, str] = {
    "readout_mujoco": "f8(f8[::1], f8[::1], f8[::1], b1, f8, f8[::1])",
    "batch_readout": "i8(f8[:, :], f8[:, :], f8[::1], b1, f8[::1], f8[:, ::1])",
    "mujoco_run_step": f"i8(i8, {_MJ}, {_MJ}, {_MJ}, {_MJ}, {_MJ}, {_MJ}, i4[:], f8[::1], f8[::1], f8[:, ::1], "
    f"{_NOISE}, {_NOISE}, f8[:, ::1])",
    "mujoco_run": f"i8(i8, i8, i8, i8, i8, i8, {_MJ}, {_MJ}, {_MJ}, {_MJ}, {_MJ}, {_MJ}, i4[:], f8[::1], "
    f"f8[::1], f8[:, ::1], {_NOISE}, {_NOISE}, f8[:, ::1])",
    "analytic_held_run": f"i8(i8, i8, i8, f8[::1], f8[::1], f8[:, ::1], {_NOISE}, {_NOISE}, f8[:, ::1], f8[::1])",
    "analytic_continuous_run": "i8(i8, i8, i8, f8[::1], f8[::1], f8[:, ::1], f8[:, ::1], f8[:, ::1], f8[::1])",
    "batch_step": "i8(i8, i8, f8[:, :], f8[:, :], f8[:, :], f8[:, :], f8[:, :, :], i8, f8[:, :], i4[:, :], f8[:, ::1], "
    "f8[:, ::1], "
    "f8[:, ::1], f8[:, :, ::1], f8[:, :, ::1], f8[:, :, ::1], b1, f8[:, ::1], f8[:, ::1], i8, b1[::1], "
    "i8[::1], i8[::1])",
    "analytic_plant_step": "void(f8[::1], f8[::1], f8[::1], f8[::1], f8[::1])",
    "effects_plant_step": "void(f8[::1], f8[::1], f8[::1], f8[::1], f8[::1], f8[::1])",
    "mujoco_observe": f"i8(i8, {_MJ}, {_MJ}, {_MJ}, i4[:], f8[::1], f8[::1], {_NOISE}, {_NOISE}, f8[::1])",
    "mujoco_act": f"i8(i8, f8[::1], {_MJ}, {_MJ}, {_MJ}, {_MJ}, f8[::1], f8[::1], f8[:, ::1], {_NOISE}, f8[::1])",
    "mujoco_between": f"i8(i8, {_MJ}, {_MJ}, i4[:], f8[::1], {_MJ}, {_MJ}, {_MJ}, {_MJ}, f8[::1], f8[::1], "
    f"f8[:, ::1], {_NOISE}, {_NOISE}, f8[::1])",
    "analytic_observe": f"i8(i8, f8[::1], f8[::1], {_NOISE}, {_NOISE}, f8[::1])",
    "analytic_period": f"i8(i8, i8, f8[::1], f8[::1], f8[::1], f8[:, ::1], {_NOISE}, {_NOISE}, f8[:, ::1], b1, "
    "f8[::1], f8[::1])",
    "batch_observe": "i8(i8[::1], f8[:, :], f8[:, :], f8[:, :], i4[:, :], f8[:, ::1], f8[:, ::1], f8[:, :, ::1], "
    "f8[:, :, ::1], f8[:, ::1], b1[::1], i8[::1])",
    "estimate": "i8(i8, f8[::1], f8[::1], f8[::1], f8[::1])",
    "split_columns": "void(f8[:, ::1], i8, i8[:, ::1], f8[::1])",
    "batch_act": "i8(i8[::1], f8[:, ::1], f8[:, :], f8[:, :], f8[:, :, :], i8, f8[:, :], f8[:, ::1], f8[:, ::1], "
    "f8[:, ::1], f8[:, :, ::1], f8[:, :, ::1], b1, b1[::1], i8[::1])",
    "batch_analytic_period": "i8(i8[::1], i8, f8[:, ::1], f8[:, ::1], f8[:, ::1], f8[:, ::1], f8[:, :, ::1], "
    "f8[:, :, ::1], f8[:, :, ::1], b1, f8[::1], f8[:, ::1], b1[::1], i8[::1])",
}
"""numba type signatures of the functions :mod:`quadfl.sim.engine` calls (the arrays' dtypes and
layouts: see the comment above for which are any-layout and why)."""

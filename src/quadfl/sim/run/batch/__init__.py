"""Batched closed loop: N MuJoCo simulations stepped by ``mujoco.batch.Batch`` on threads.

Controllers (:func:`batch_mode`): the compiled ones (the paper's law, small-angle, SE(3), PID; one
for all simulations or one per simulation) run inside the compiled loop of :mod:`quadfl.sim.engine`; a
batched controller (``batched = True``, :mod:`quadfl.control.api`) is a Python driver over a
:class:`~quadfl.sim.run.batch.stepped.BatchSimulator`, its ``step`` on arrays with a leading N axis; any other controller runs one
:func:`quadfl.sim.run.simulate.simulate` per simulation (slower). Each simulation has its own initial state,
plant parameters (mass, inertia, arm length via the rotor sites, yaw coefficient via the actuator
gear) and realism settings, while the controller keeps its nominal parameters: model mismatch.

The steps and their order are those of the single held loop (:func:`quadfl.sim.run.simulate.simulate`, with
every toggle), so simulation i of a batch equals the single run
of :func:`case` ``(scenario, overrides, i)`` bit for bit (tests/test_batch.py checks it).

A simulation that goes singular or diverges is marked failed with its reason and frozen (no longer
stepped, its ``ctrl`` zeroed, its rows after the failure NaN in full logs and not counted in metrics)
while the others run on. Per-simulation values are given as ``overrides``: a dict from one of
:data:`PARAMETERS` to an array (N,).

One front door, :func:`simulate_batch`, and a module per part:

* :mod:`~quadfl.sim.run.batch.overrides`: :data:`PARAMETERS`, their checks, :func:`case`, the per-simulation inputs;
* :mod:`~quadfl.sim.run.batch.physics`: the ``Batch`` built with every plant and initial state, and stepped;
* :mod:`~quadfl.sim.run.batch.lanes`: compiled controllers, in lanes (one Batch and thread each) or one Batch;
* :mod:`~quadfl.sim.run.batch.stepped`: :class:`~quadfl.sim.run.batch.stepped.BatchSimulator`, N vehicles stepped by the caller;
* :mod:`~quadfl.sim.run.batch.driver`: a batched controller flown over a BatchSimulator;
* :mod:`~quadfl.sim.run.batch.per_simulation`: any other controller, one single run after another;
* :mod:`~quadfl.sim.run.batch.results`: :class:`BatchResult`, the parts merged, the figures.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Literal

import mujoco
import numpy as np

from quadfl.log import LOG_ARRAYS, ExitStatus, SimLog
from quadfl.model.params import QuadParams
from quadfl.scenario.format import Scenario
from quadfl.sim.run.batch.driver import run_batched
from quadfl.sim.run.batch.lanes import (
    LANE_MIN,
    LANES_PER_THREAD,
    lane_slices,
    run_group,
    run_lanes,
    side_by_side,
    slice_inputs,
)
from quadfl.sim.run.batch.overrides import (
    PARAMETERS,
    PLANT_GEOMETRY,
    case,
    check_overrides,
    check_plant_variation,
    per_simulation_inputs,
    plant_params,
)
from quadfl.sim.run.batch.per_simulation import run_per_simulation
from quadfl.sim.run.batch.physics import Stopped, bare_step_batch, build_batch, drive
from quadfl.sim.run.batch.results import BatchResult, batch_metrics, merge_parts

__all__ = [
    "PARAMETERS",
    "PLANT_GEOMETRY",
    "BATCH_MODES",
    "BatchResult",
    "simulate_batch",
    "simulate_logs",
    "batch_mode",
    "batch_controller",
    "case",
    "check_overrides",
    "check_plant_variation",
    "plant_params",
    "per_simulation_inputs",
    "bare_step_batch",
    "build_batch",
    "drive",
    "Stopped",
    "side_by_side",
    "LANE_MIN",
    "LANES_PER_THREAD",
]


BATCH_MODES = ("compiled", "batched", "per-simulation")
"""How :func:`simulate_batch` runs a controller: the compiled kernels inside one Batch, a batched
controller's array step in a Python driver over a BatchSimulator (one Batch), or one :func:`quadfl.sim.run.simulate.simulate`
after another (a controller without either: slower)."""


def _metadata_gains(controller):
    """The gains the batch's controller flies with (:func:`quadfl.sim.run.simulate.controller_gains`; for a
    list, the gains all of them share), else None: the metadata then names no gains."""
    from quadfl.sim.run.simulate import controller_gains

    if not isinstance(controller, list):
        return controller_gains(controller)
    gains = [controller_gains(c) for c in controller]
    first = gains[0] if gains else None
    return first if first is not None and all(g is not None and g.as_dict() == first.as_dict() for g in gains) else None


def needs_effects_loop(scenario: Scenario, overrides, mode: str = "compiled") -> bool:
    """Whether a batch of ``scenario`` with these override names runs one
    :func:`quadfl.sim.run.simulate.simulate` per simulation (:mod:`quadfl.sim.run.effects`' Python loop):
    an estimator, rotor speeds, aerodynamics, ground effect or latency under a controller that is not
    compiled. The compiled batch runs those itself (the passive callback on the Batch's threads, the
    latency's ring buffer and the estimator's block in each simulation's work vector)."""
    if scenario.realism.estimator is not None and mode != "compiled":
        return True
    from quadfl.sim.run.effects import uses_effects

    prefixes = ("plant.rotor.", "plant.aero.", "realism.latency", "realism.ground_effect.")
    effects = uses_effects(scenario) or any(str(k).startswith(prefixes) for k in overrides)
    return effects and mode != "compiled"


def batch_mode(controller) -> str:
    """Which of :data:`BATCH_MODES` :func:`simulate_batch` takes for ``controller`` (an instance)."""
    from quadfl.control.loader import batched_core
    from quadfl.sim.engine import compiled_law

    if compiled_law(controller) is not None:
        return "compiled"
    return "batched" if batched_core(controller) is not None else "per-simulation"


def batch_controller(controller, params: QuadParams, scenario: Scenario):
    """(controller or list of controllers, the nominal params, mode) for a batch: a registry name or
    ``FILE.py:CLASS`` built with ``params`` and the scenario's gains, an instance, or a sequence of
    compiled ones (one per simulation); mode is one of :data:`BATCH_MODES`."""
    from quadfl.control import resolve_controller
    from quadfl.sim.engine import compiled_law

    def build(c):
        return resolve_controller(c, params, scenario.gains) if isinstance(c, str) else c

    if isinstance(controller, (list, tuple)):
        controller = [build(c) for c in controller]
        bad = [c for c in controller if compiled_law(c) is None]
        if bad:
            label = getattr(bad[0], "label", None) or getattr(bad[0], "name", type(bad[0]).__name__)
            raise ValueError(
                f"controller {label} has no compiled kernel: a list of controllers (one per simulation) "
                "takes compiled ones (the paper's law, small-angle, SE(3), PID)"
            )
        return controller, _law_params(controller[0]) if controller else params, "compiled"
    controller = build(controller)
    from quadfl.control.policy import check_flown

    check_flown(controller, scenario)  # a learned policy's contract: the scenario's control rate and vehicle
    mode = batch_mode(controller)
    if mode == "compiled":
        return controller, _law_params(controller), mode
    return controller, params, mode


def simulate_batch(
    scenario: Scenario,
    n: int | None = None,
    overrides: dict | None = None,
    *,
    params: QuadParams | None = None,
    controller="paper",
    nthread: int = 1,
    record: Literal["full", "metrics"] = "full",
    band: float = 0.1,
    envelope_points: int = 201,
    progress: Callable[[int], None] | None = None,
    group: bool | None = None,
) -> BatchResult:
    """Run N simulations of ``scenario`` on MuJoCo, closed loop with ``controller`` (the paper's law by default).

    Parameters
    ----------
    scenario : the base scenario (its engine is ignored: the batch runs MuJoCo).
    n : number of simulations (default: the overrides' length, else 1).
    overrides : name (one of :data:`PARAMETERS`) -> (N,) per-simulation values.
    params : the controller's nominal model (default: the scenario's ``[vehicle]``); the plant is the
        scenario's plant vehicle, with the ``plant.*`` overrides.
    controller : a registry name (``"paper"``, ``"small-angle"``, ``"se3"``, ``"pid"``) or
        ``FILE.py:CLASS``, built with ``params`` and the scenario's gains, or an instance (it brings
        its own model, gains and, in a ``CheckedController``, lost-track limit); or a sequence of N
        compiled controllers, one per simulation. Three ways to run (:func:`batch_mode`): the
        compiled engine (:func:`quadfl.sim.engine.compiled_law`: the paper's law, small-angle, SE(3),
        PID) inside one Batch; a batched controller (``batched = True``, quadfl.control.api) on
        one Batch, a Python driver over a BatchSimulator; any other controller one simulation after another
        (``simulate(case(...))``, slower). Each simulation equals ``simulate(case(...),
        controller=...)`` of the same controller bit for bit (a batched controller's: where its
        arithmetic is elementwise).
    nthread : threads of the Batch (0: all CPUs).
    group : compiled batches: None (default) runs one lane per thread, each with its own Batch and its
        share of the law (:func:`~quadfl.sim.run.batch.lanes.run_lanes`), where there are at least :data:`LANE_MIN` simulations
        per lane; True always, False one Batch on ``nthread`` threads. Results are identical either way.
    record : "full" keeps (N, n_steps + 1, ...) logs (memory!); "metrics" keeps only the figures.
    band : convergence band on the final position error [m].
    envelope_points : about how many samples of the error norm to keep per simulation.
    progress : called with the number of steps done, every ~1 % of the run.

    Metrics (N,): ``final_time``, ``final_position_error``, ``rms_position_error``,
    ``max_position_error`` [m], ``final_yaw_error`` [rad], ``peak_rotor_force`` (max |f_cmd|),
    ``min_rotor_force`` (min f_cmd), ``peak_applied_force``, ``min_applied_force`` [N],
    ``time_in_saturation`` [s], ``max_tilt`` [rad], ``converged`` (completed and final error < band).
    """
    ov = check_overrides(
        overrides or {},
        n if n is not None else (len(next(iter(overrides.values()))) if overrides else 1),
        dt=scenario.dt,
    )
    n = n if n is not None else (len(next(iter(ov.values()))) if ov else 1)
    params = scenario.vehicle.params if params is None else params
    controller, params, mode = batch_controller(controller, params, scenario)
    if needs_effects_loop(scenario, ov, mode):
        # The effects plant with latency or an estimator (or effects under a Python controller) runs in
        # quadfl.sim.run.effects' loop: one simulate() per simulation, exactly the single runs.
        mode = "per-simulation"
    inputs = per_simulation_inputs(scenario, ov, n, scenario.plant_vehicle.params)
    if mode == "compiled" and n and int(inputs["delay"].max()) > 0:
        from quadfl.sim.engine import check_delay_memory

        check_delay_memory(int(inputs["delay"].max()), scenario.n_steps, n, scenario.dt)
    if inputs.get("effects") is not None:
        from quadfl.sim.plant import mujoco_effects

        # the rotors' and the air's wrench on every thread, installed once per process (one line
        # before any Batch is built where the compiled callback is unavailable)
        mujoco_effects.install_callback()
    parts = _run(scenario, ov, inputs, n, controller, params, mode, nthread, record, envelope_points, progress, group)
    status, messages, rows, acc, arrays, env_t, envelope = merge_parts(parts, record)
    return BatchResult(
        scenario=scenario,
        status=status.astype(str),
        messages=messages,
        rows=rows,
        arrays=arrays,
        metrics=batch_metrics(status, rows, acc, scenario.dt, band),
        envelope_t=env_t,
        envelope=envelope,
        metadata=_metadata(scenario, controller, mode, params, sorted(ov), band, n, nthread),
    )


def _law_params(controller) -> QuadParams:
    """The model of a compiled controller's law (:func:`quadfl.sim.engine.compiled_law`'s holder)."""
    from quadfl.sim.engine import compiled_law

    spec = compiled_law(controller)
    assert spec is not None  # callers pass compiled controllers only (batch_mode said "compiled")
    return spec[1].params


def _rotor0(controller, params: QuadParams, mode: str, n: int, core):
    """The rotor state a batch with rotor lag starts from: the hover forces of each simulation's
    controller model ((N, 4) for a list of controllers), of a batched controller's (``core``:
    :func:`quadfl.control.loader.batched_core`'s answer) model, else of ``params``."""
    if isinstance(controller, list):
        rotor0 = np.array([_law_params(c).hover_forces for c in controller])
        if len(controller) != n:
            raise ValueError(f"controller: {len(controller)} controllers for {n} simulations")
        return rotor0
    if mode == "compiled":
        return params.hover_forces
    return getattr(getattr(core[0] if core else controller, "params", None), "hover_forces", params.hover_forces)


def _run(
    scenario: Scenario,
    ov: dict,
    inputs: dict,
    n: int,
    controller,
    params: QuadParams,
    mode: str,
    nthread: int,
    record: str,
    envelope_points: int,
    progress,
    group: bool | None,
) -> list[dict]:
    """The results dicts of the batch's parts, run in ``mode``: one per lane of a compiled batch
    (:mod:`~quadfl.sim.run.batch.lanes`), else one (a batched controller's loop, or the per-simulation runs)."""
    # Compiled batches run in lanes, one per thread (see lane_slices); the Python driver of a
    # batched controller stays one Batch.
    groups = lane_slices(n, nthread, group) if mode == "compiled" else [slice(0, n)]
    args = (scenario, params, record, envelope_points)
    core = None
    if mode != "compiled" and not isinstance(controller, list):
        from quadfl.control.loader import batched_core

        core = batched_core(controller)
    rotor0 = _rotor0(controller, params, mode, n, core)
    if mode == "per-simulation":
        return [run_per_simulation(scenario, ov, n, controller, params, record, envelope_points, progress)]
    if mode == "batched":
        assert core is not None  # batch_mode said "batched": batched_core found the batched controller
        threads = nthread if nthread > 0 else 0
        batched, lost, label = core
        return [run_batched(scenario, ov, n, threads, record, envelope_points, progress, batched, lost, label, rotor0)]
    if len(groups) == 1:
        b = build_batch(scenario, inputs, n, nthread if nthread > 0 else 0, rotor0)
        return [run_group(*args, inputs, n, b, progress, controller=controller)]
    # Models are compiled and batches built in this thread (MuJoCo's XML compiler is not meant to
    # run concurrently); only Batch.step runs on the worker threads.
    shares = [slice_inputs(inputs, g) for g in groups]
    sizes = [g.stop - g.start for g in groups]
    per_lane = [controller[g] for g in groups] if isinstance(controller, list) else [controller] * len(groups)
    lane_rotor0 = [rotor0[g] for g in groups] if isinstance(controller, list) else [rotor0] * len(groups)
    batches = [build_batch(scenario, sh, m, 1, r0) for sh, m, r0 in zip(shares, sizes, lane_rotor0)]
    return run_lanes(args, shares, sizes, batches, progress, per_lane)


def _metadata(
    scenario: Scenario, controller, mode: str, params: QuadParams, overrides: list, band: float, n: int, nthread: int
) -> dict:
    """The batch's metadata: the scenario, the controller (a list: each one's name) and its mode,
    gains and model, the vehicles, realism, the names overridden, and the versions."""
    dt = scenario.dt
    control_dt = scenario.realism.control_every(dt) * dt
    return {
        "scenario": scenario.name,
        "engine": "mujoco",
        "control": "held",
        "dt": dt,
        "control_dt": control_dt,
        "duration": scenario.duration,
        "controller": (
            [getattr(c, "name", type(c).__name__) for c in controller]
            if isinstance(controller, list)
            else getattr(controller, "name", type(controller).__name__)
        ),
        "controller_mode": mode,
        **({"gains": gains.as_dict()} if (gains := _metadata_gains(controller)) is not None else {}),
        "params": params.as_dict(),
        "vehicle": scenario.vehicle.metadata(),
        **({"plant_vehicle": scenario.plant.metadata()} if scenario.plant is not None else {}),
        "cross_validated": scenario.plant_vehicle.cross_validated,
        "realism": scenario.realism.as_dict(),
        "overrides": overrides,
        "band": band,
        "nsim": n,
        "nthread": nthread,
        "mujoco_version": mujoco.__version__,
    }


def simulate_logs(
    scenario: Scenario, controllers, *, params: QuadParams | None = None, nthread: int = 2
) -> list[SimLog]:
    """``[simulate(scenario, "mujoco", params=params, controller=c) for c in controllers]``, as batches:
    the compiled controllers in one Batch (one simulation each, each row of the configuration its own
    law), each batched controller (``batched = True``) in a Batch of its own. Every log, arrays and
    metadata, equals its single run's bit for bit (a batched controller's: where its arithmetic is
    elementwise). A controller without either raises ValueError: run it with ``simulate``."""
    from quadfl.control.loader import SingleFromBatched, is_batched
    from quadfl.sim.run.simulate import run_metadata

    params = scenario.vehicle.params if params is None else params
    modes = [batch_mode(c) for c in controllers]
    for c, m in zip(controllers, modes):
        if m == "per-simulation":
            raise ValueError(
                f"controller {getattr(c, 'name', type(c).__name__)} is neither compiled nor batched: "
                "run it with simulate()"
            )
    plant_params = scenario.plant.params if scenario.plant is not None else None
    extended = scenario.realism.active or plant_params is not None
    plant_params = params if plant_params is None else plant_params
    names = list(LOG_ARRAYS) + (["applied_forces", "saturated"] if extended else [])
    compiled = [j for j, m in enumerate(modes) if m == "compiled"]
    groups = ([compiled] if compiled else []) + [[j] for j, m in enumerate(modes) if m == "batched"]
    logs: list = [None] * len(controllers)
    for g in groups:
        ctrl = [controllers[j] for j in g] if modes[g[0]] == "compiled" else controllers[g[0]]
        res = simulate_batch(scenario, len(g), controller=ctrl, params=params, nthread=nthread, record="full")
        for i, j in enumerate(g):
            rows = int(res.rows[i])
            arrays = {k: res.arrays[k][i, :rows].copy() for k in names}
            c = controllers[j]
            md = run_metadata(
                scenario,
                "mujoco",
                "held",
                SingleFromBatched(c) if is_batched(c) else c,
                params,
                plant_params,
                extended,
                ExitStatus(res.status[i]),
                res.messages[i],
            )
            logs[j] = SimLog(arrays=arrays, metadata=md)
    return logs

"""The MuJoCo side of a batch: one ``mujoco.batch.Batch`` of N simulations, built with each one's
plant and initial state (:func:`build_batch`), stepped as a loop generator asks (:func:`drive`), and
stepped bare, for the benchmark's baseline (:func:`bare_step_batch`).
"""

from __future__ import annotations

import threading

import mujoco
import numpy as np
from mujoco import batch as mjbatch

from quadfl.model.params import X_DIRECTIONS
from quadfl.model.state import QuadState
from quadfl.model.vehicle import principal_inertia
from quadfl.scenario.format import Scenario
from quadfl.sim.plant import ROTOR_DIRECTIONS, mujoco_state
from quadfl.sim.run.batch.overrides import check_overrides, check_plant_variation, per_simulation_inputs

__all__ = ["build_batch", "drive", "Stopped", "bare_step_batch"]


_BUILD_LOCK = threading.Lock()


def build_batch(scenario: Scenario, inputs: dict, n: int, nthread: int, rotor0: np.ndarray) -> mjbatch.Batch:
    """The Batch of ``n`` simulations with their initial states and plant parameters. Models are
    compiled one at a time (batches may be built on several threads, e.g. by ``quadfl compare``)."""
    with _BUILD_LOCK:
        return _make_batch(scenario, inputs, n, nthread, rotor0)


def _make_batch(scenario: Scenario, inputs: dict, n: int, nthread: int, rotor0: np.ndarray) -> mjbatch.Batch:
    dt = scenario.dt
    lag = inputs["lag"]
    vehicle = scenario.plant_vehicle
    plant = inputs.get("plant")
    # products of inertia in any simulation: MuJoCo's general inertial frame, as a single run with
    # such plant parameters has (quadfl.sim.plant.build_mujoco_model)
    general = plant is not None and bool(np.any(plant["inertia"] - plant["inertia"] * np.eye(3) != 0))
    effects = inputs.get("effects")
    if effects is not None:
        from quadfl.sim.plant import effects_model

        model = effects_model(dt, vehicle, vehicle.params, _nominal_effects(scenario), general)
    else:
        model = vehicle.build_model(dt, float(lag[0]) if lag is not None else 0.0, general_inertia=general)
    b = mjbatch.Batch(model, nsim=n, nthread=nthread)
    if lag is not None:
        b.expand("actuator_dynprm")[:, :, 0] = lag[:, None]
    if plant is not None:
        nominal = vehicle.params
        body = model.body(vehicle.body).id
        varied = {"plant.mass"}  # mass and inertia are always set: the single-body question
        varied |= {"plant.arm_length"} if np.any(plant["arm_length"] != nominal.arm_length) else set()
        varied |= {"plant.c"} if np.any(plant["c"] != nominal.c) else set()
        check_plant_variation(vehicle, varied, model=model)
        b.expand("body_mass")[:, body] = plant["mass"]
        principal = [principal_inertia(I) for I in plant["inertia"]]
        b.expand("body_inertia")[:, body] = np.array([p[0] for p in principal])
        b.expand("body_iquat")[:, body] = np.array([p[1] for p in principal])
        if vehicle.kind != "mjcf":
            site_pos = b.expand("site_pos")
            gear = b.expand("actuator_gear")
            signs = nominal.rotor_yaw_signs
            directions = X_DIRECTIONS if nominal.frame == "x" else ROTOR_DIRECTIONS
            for i in range(4):
                site = model.site(f"thrust{i + 1}").id
                if nominal.frame == "custom":
                    site_pos[:, site] = nominal.rotor_positions[i]
                else:
                    site_pos[:, site] = plant["arm_length"][:, None] * directions[i]
                gear[:, model.actuator(f"rotor{i + 1}").id, 5] = signs[i] * plant["c"]
        b.set_const()
    b.reset(stage=mujoco.mjtStage.mjSTAGE_NONE.value)
    qpos, qvel = b.qpos, b.qvel
    init = inputs["initial"]
    com = vehicle.params.com
    for i in range(n):
        st = QuadState(*(init[f][i] for f in ("position", "velocity", "attitude", "attitude_rate")))
        qpos[i], qvel[i] = mujoco_state(st, com)
    if lag is not None:
        b.act[:] = rotor0
    if effects is not None:
        _set_effects(b, model, effects, n, rotor0)
    return b


def _nominal_effects(scenario: Scenario):
    from quadfl.sim.plant import plant_effects

    fx = plant_effects(scenario)
    assert fx is not None  # inputs["effects"] exists only for a plant with a rotor model
    return fx


def _set_effects(b: mjbatch.Batch, model: mujoco.MjModel, effects: dict, n: int, rotor0: np.ndarray) -> None:
    """Each simulation's rotor, aerodynamic and ground-effect coefficients (its row of the callback's
    numeric, :mod:`quadfl.sim.plant.mujoco_effects`), motor time constant and initial rotor speeds."""
    from quadfl.model.rotor import commanded_rotor_speeds
    from quadfl.sim.plant import mujoco_effects as E

    vec = E._coefficients(model)
    assert vec is not None  # effects_model put them there
    ids = dict(body_id=int(vec[E.SLOT_BODY]), dof_adr=int(vec[E.SLOT_DOF]))
    adr = dict(act_adr=int(vec[E.SLOT_ACT]), wind_adr=int(vec[E.SLOT_WIND]))
    rows = np.empty((n, E.LAYOUT_SIZE))
    cache: dict[tuple, np.ndarray] = {}
    for i in range(n):
        key = (id(effects["params"][i]), effects["rotor"][i], effects["aero"][i], effects["ground"][i])
        if key not in cache:
            cache[key] = E.effects_vector(
                effects["params"][i], effects["rotor"][i], effects["aero"][i], effects["ground"][i], **ids, **adr
            )
        rows[i] = cache[key]
    b.numeric(E.NUMERIC_NAME).data = rows
    b.expand("actuator_dynprm")[:, :, 0] = np.array([r.tau_m for r in effects["rotor"]])[:, None]
    f0 = np.broadcast_to(np.asarray(rotor0, float), (n, 4))
    b.act[:] = np.array([commanded_rotor_speeds(effects["rotor"][i], f0[i]) for i in range(n)])


def drive(loop, b: mjbatch.Batch, abort=None, ids=None, started: bool = False) -> dict:
    """Step ``b`` as the loop generator says until it returns its results. ``started``: the loop has
    already yielded ``ids`` (the first step's). ``abort`` (a threading.Event): stop at the next step."""
    try:
        if not started:
            ids = next(loop)
        while True:
            if abort is not None and abort.is_set():
                loop.close()
                raise Stopped
            b.step(ids=ids)
            ids = loop.send(None)
    except StopIteration as stop:
        return stop.value


class Stopped(Exception):
    """A task of :func:`quadfl.sim.run.batch.lanes.side_by_side` stopped because another failed or the run was interrupted."""


def bare_step_batch(
    scenario: Scenario,
    n: int,
    nthread: int,
    steps: int,
    overrides: dict | None = None,
    commands: np.ndarray | None = None,
) -> tuple[float, float]:
    """(wall, CPU) seconds of ``steps`` bare ``Batch.step`` calls of the same model and N: the
    benchmark's baseline. CPU time sums all threads of the process.

    ``commands`` None: hover forces held (a vehicle at rest). ``commands`` (steps, N, 4): replay
    these applied forces, one row per step (a copy into ``ctrl`` per step, under 0.1 % of a step at
    N >= 64): MuJoCo alone flying the motion a closed loop flew, with its ``overrides``' plants.
    """
    import time

    params = scenario.plant_vehicle.params
    inputs = per_simulation_inputs(scenario, check_overrides(overrides or {}, n), n, params)
    b = build_batch(scenario, inputs, n, nthread, params.hover_forces)
    b.ctrl[:] = params.hover_forces
    ctrl = b.ctrl
    t0, c0 = time.perf_counter(), time.process_time()
    if commands is None:
        for _ in range(steps):
            b.step()
    else:
        for k in range(steps):
            ctrl[:] = commands[k]
            b.step()
    return time.perf_counter() - t0, time.process_time() - c0

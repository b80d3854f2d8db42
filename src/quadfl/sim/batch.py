"""Batched closed loop: N MuJoCo simulations stepped by ``mujoco.batch.Batch`` on threads.

Controllers (:func:`batch_mode`): the compiled ones (the paper's law, small-angle, SE(3), PID; one
for all simulations or one per simulation) run inside the compiled loop of :mod:`quadfl.sim.engine`; a
batched controller (``batched = True``, :mod:`quadfl.control.api`) runs on the same Batch in a
Python-driven loop (:func:`_group_loop`), its ``step`` on arrays with a leading N axis; any other
controller runs one :func:`quadfl.sim.simulate.simulate` per simulation (slower). Each simulation has its own initial state,
plant parameters (mass, inertia, arm length via the rotor sites, yaw coefficient via the actuator
gear) and realism settings, while the controller keeps its nominal parameters: model mismatch.

The steps and their order are those of the single held loop (:func:`quadfl.sim.simulate.simulate`, with
every toggle), so simulation i of a batch equals the single run
of :func:`case` ``(scenario, overrides, i)`` bit for bit (tests/test_batch.py checks it).

A simulation that goes singular or diverges is marked failed with its reason and frozen (no longer
stepped, its ``ctrl`` zeroed, its rows after the failure NaN in full logs and not counted in metrics)
while the others run on. Per-simulation values are given as ``overrides``: a dict from one of
:data:`PARAMETERS` to an array (N,).
"""

from __future__ import annotations

import math
import os
import threading
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from typing import Literal

import mujoco
import numpy as np
from mujoco import batch as mjbatch

from quadfl.errors import ScenarioError
from quadfl.model.params import X_DIRECTIONS, QuadParams
from quadfl.model.state import QuadState
from quadfl.model.vehicle import principal_inertia
from quadfl.sim.log import LOG_ARRAYS, ExitStatus, SimLog
from quadfl.sim.plants import ROTOR_DIRECTIONS, mujoco_state
from quadfl.sim.realism import (
    GUST_STREAM,
    MEASUREMENT_STREAM,
    BatchNoiseStream,
    GustStream,
    Realism,
    add_noise,
    drag_force,
)
from quadfl.sim.scenarios import INITIAL_LIMIT, Scenario
from quadfl.trajectory.reference import ReferenceSample

__all__ = ["PARAMETERS", "BatchResult", "simulate_batch", "case", "check_plant_variation", "bare_step_batch"]

_AXES = {
    "position": "xyz",
    "velocity": "xyz",
    "attitude": ("phi", "theta", "psi"),
    "attitude_rate": ("phi", "theta", "psi"),
}
_NOISE = ("position", "velocity", "attitude", "attitude_rate")

PARAMETERS: dict[str, str] = {
    **{f"initial.{f}.{a}": f"initial {f} {a} (scenario units)" for f, ax in _AXES.items() for a in ax},
    "plant.mass": "plant mass [kg]",
    "plant.Ixx": "plant Ixx [kg m^2]",
    "plant.Iyy": "plant Iyy [kg m^2]",
    "plant.Izz": "plant Izz [kg m^2]",
    "plant.Ixy": "plant product of inertia Ixy [kg m^2]",
    "plant.Ixz": "plant product of inertia Ixz [kg m^2]",
    "plant.Iyz": "plant product of inertia Iyz [kg m^2]",
    "plant.inertia_scale": "factor on every entry of the plant's inertia tensor [-]",
    "plant.arm_length": "plant arm length l (rotor site positions) [m]",
    "plant.c": "plant yaw coefficient c (actuator gear) [m]",
    "realism.rotor_limits.min": "rotor force lower limit [N]",
    "realism.rotor_limits.max": "rotor force upper limit [N]",
    "realism.rotor_lag": "rotor time constant tau_m [s] (> 0 for every simulation, or 0 for all)",
    **{f"realism.noise.{k}": f"measurement noise std on {k}" for k in _NOISE},
    **{f"realism.wind.velocity.{a}": f"constant wind {a} [m/s]" for a in "xyz"},
    "realism.wind.gust_std": "gust std per axis [m/s]",
    "realism.wind.gust_time": "gust correlation time [s]",
    "realism.wind.drag": "quadratic drag coefficient [N s^2/m^2]",
    "realism.seed": "noise and gust seed (integer)",
}
"""Names of per-simulation values a batch (and a sweep) can set."""

DIVERGENCE_LIMIT = 1e6  # as quadfl.sim.simulate.DIVERGENCE_LIMIT
_WARNINGS = [
    int(w)
    for w in (
        mujoco.mjtWarning.mjWARN_BADQACC,
        mujoco.mjtWarning.mjWARN_BADCTRL,
        mujoco.mjtWarning.mjWARN_BADQPOS,
        mujoco.mjtWarning.mjWARN_BADQVEL,
    )
]


def _check_overrides(overrides: dict, n: int, key: str = "") -> dict[str, np.ndarray]:
    """The overrides as float arrays (n,), checked: known names, shapes, finite values, initial states
    within :data:`~quadfl.sim.scenarios.INITIAL_LIMIT` (``key`` prefixes the name in errors)."""
    from quadfl.errors import did_you_mean

    out = {}
    for name, values in overrides.items():
        if name not in PARAMETERS:
            raise ScenarioError(f"{key}{name}: unknown batch parameter; {did_you_mean(name, PARAMETERS, 'parameters')}")
        arr = np.asarray(values, dtype=float)
        if arr.shape != (n,):
            raise ValueError(f"{name}: expected shape ({n},), got {arr.shape}")
        if name.startswith("initial."):
            bad = ~(np.abs(arr) <= INITIAL_LIMIT)  # NaN too; beyond 1e10 MuJoCo resets instead of diverging
            if bad.any():
                i = int(np.argmax(bad))
                raise ScenarioError(
                    f"{key}{name}: {arr[i]:.3g} (simulation {i}) exceeds {INITIAL_LIMIT:g} (MuJoCo would "
                    "reset the simulation instead of diverging)"
                )
        else:  # a rotor limit may be infinite (no limit on that side), nothing may be NaN
            bad = np.isnan(arr) if name.startswith("realism.rotor_limits.") else ~np.isfinite(arr)
            if bad.any():
                i = int(np.argmax(bad))
                raise ScenarioError(f"{key}{name}: value {arr[i]!r} (simulation {i}) is not finite")
        out[name] = arr
    return out


PLANT_GEOMETRY = ("plant.arm_length", "plant.c")
"""Plant parameters set through the generated model's rotor sites and actuator gears (a generated
vehicle's), as opposed to its body mass and inertia."""


def check_plant_variation(vehicle, names, key: str = "", model: mujoco.MjModel | None = None) -> None:
    """Refuse varying the ``plant.*`` parameters ``names`` on a plant ``vehicle`` that cannot take them.

    The one home of the rule (:func:`_make_batch` applies it to a batch's values, :mod:`quadfl.studies.sweep`
    to a spec's names before any run): an imported MJCF's rotor geometry and yaw coefficient are its
    own sites and gears (``plant.arm_length`` and ``plant.c`` cannot vary), and its mass and inertia
    vary only when the vehicle is one body (a welded child body keeps its own); a vehicle with
    explicit rotor positions has no arm length to vary. ``key`` prefixes the parameter in the
    one-line :class:`ScenarioError` (e.g. ``"vary."``); ``model``: the compiled plant model, when at hand.
    """
    plant = sorted(n for n in names if n.startswith("plant."))
    if not plant:
        return
    what = f"the plant vehicle {vehicle.name!r}"
    if vehicle.kind == "mjcf":
        geometry = [n for n in plant if n in PLANT_GEOMETRY]
        if geometry:
            raise ScenarioError(
                f"{key}{geometry[0]}: {what} is an imported MJCF whose rotor sites and gears are its "
                "own; only plant.mass, the plant.I* entries and plant.inertia_scale can vary"
            )
        if model is None:
            model = vehicle.build_model(0.001)
        body = model.body(vehicle.body).id
        if model.body_subtreemass[body] != model.body_mass[body]:
            raise ScenarioError(
                f"{key}{plant[0]}: {what} is an imported MJCF of several bodies "
                f"({model.body_subtreemass[body]:.6g} kg in all, {model.body_mass[body]:.6g} kg in "
                f"{vehicle.body!r}); its mass and inertia vary only for a single-body model"
            )
    elif "plant.arm_length" in plant and vehicle.params.frame == "custom":
        raise ScenarioError(
            f"{key}plant.arm_length: {what} has explicit rotor positions; the arm length varies "
            "only on the plus and x layouts"
        )


def case(
    scenario: Scenario, overrides: dict, i: int, params: QuadParams | None = None
) -> tuple[Scenario, QuadParams | None]:
    """Simulation i of a batch as a single run: ``simulate(sc, plant_params=pp)`` reproduces it.

    Returns the scenario with simulation i's initial state and realism, and its plant parameters
    (None when no ``plant.*`` value is overridden: the plant vehicle's own, as in a plain run).
    ``params`` is the plant's nominal parameters (default: the scenario's plant vehicle's).
    """
    params = scenario.plant_vehicle.params if params is None else params
    v = {k: float(np.asarray(a)[i]) for k, a in overrides.items()}
    fields = {}
    for f, ax in _AXES.items():
        vec = np.array(getattr(scenario.initial, f), dtype=float)
        for j, a in enumerate(ax):
            vec[j] = v.get(f"initial.{f}.{a}", vec[j])
        fields[f] = vec
    r = scenario.realism
    limits = r.rotor_limits
    if "realism.rotor_limits.min" in v or "realism.rotor_limits.max" in v:
        lim = np.broadcast_to(np.asarray(limits if limits is not None else (-math.inf, math.inf), float), (4, 2))
        lo = np.full(4, v["realism.rotor_limits.min"]) if "realism.rotor_limits.min" in v else lim[:, 0]
        hi = np.full(4, v["realism.rotor_limits.max"]) if "realism.rotor_limits.max" in v else lim[:, 1]
        limits = tuple((float(a), float(b)) for a, b in zip(lo, hi))
    wind = tuple(v.get(f"realism.wind.velocity.{a}", r.wind_velocity[j]) for j, a in enumerate("xyz"))
    realism = replace(
        r,
        rotor_limits=limits,
        rotor_lag=v.get("realism.rotor_lag", r.rotor_lag),
        noise_std=tuple(v.get(f"realism.noise.{k}", r.noise_std[j]) for j, k in enumerate(_NOISE)),
        wind_velocity=wind,
        gust_std=v.get("realism.wind.gust_std", r.gust_std),
        gust_time=v.get("realism.wind.gust_time", r.gust_time),
        drag=v.get("realism.wind.drag", r.drag),
        seed=int(v.get("realism.seed", r.seed)),
    )
    sc = replace(scenario, initial=QuadState(**fields), realism=realism)
    return sc, plant_params(params, v)


def plant_params(params: QuadParams, values: dict[str, float]) -> QuadParams | None:
    """The plant of one simulation: ``params`` with its ``plant.*`` values (name -> float; the
    inertia entries set, then every entry scaled by ``plant.inertia_scale``), validated by
    :class:`QuadParams`; None when no ``plant.*`` value is given."""
    v = values
    if not any(k.startswith("plant.") for k in v):
        return None
    s = v.get("plant.inertia_scale", 1.0)
    return replace(
        params,
        mass=v.get("plant.mass", params.mass),
        Ixx=v.get("plant.Ixx", params.Ixx) * s,
        Iyy=v.get("plant.Iyy", params.Iyy) * s,
        Izz=v.get("plant.Izz", params.Izz) * s,
        Ixy=v.get("plant.Ixy", params.Ixy) * s,
        Ixz=v.get("plant.Ixz", params.Ixz) * s,
        Iyz=v.get("plant.Iyz", params.Iyz) * s,
        c=v.get("plant.c", params.c),
        arm_length=v.get("plant.arm_length", params.arm_length),
    )


@dataclass
class BatchResult:
    """Outcome of :func:`simulate_batch`.

    Attributes
    ----------
    status : (N,) str, ExitStatus values ("completed", "singular", "diverged").
    messages : N one-line messages ("" when completed).
    rows : (N,) number of log rows each simulation recorded (n_steps + 1 when completed).
    arrays : full logs, name -> (N, n_steps + 1, ...) (the core schema plus ``applied_forces`` and
        ``saturated``), NaN after a simulation's last row; empty with ``record="metrics"``.
    metrics : name -> (N,) per-simulation figures (see :func:`simulate_batch`).
    envelope_t, envelope : times (m,) [s] and position-error norms (N, m) [m] (NaN after a failure).
    """

    scenario: Scenario
    status: np.ndarray
    messages: list[str]
    rows: np.ndarray
    arrays: dict[str, np.ndarray] = field(default_factory=dict)
    metrics: dict[str, np.ndarray] = field(default_factory=dict)
    envelope_t: np.ndarray = field(default_factory=lambda: np.zeros(0))
    envelope: np.ndarray = field(default_factory=lambda: np.zeros((0, 0)))
    metadata: dict = field(default_factory=dict)

    @property
    def n(self) -> int:
        return len(self.status)

    def log(self, i: int) -> SimLog:
        """Simulation i's log in the core schema (needs ``record="full"``)."""
        if not self.arrays:
            raise ValueError("no logs recorded (record='metrics')")
        rows = int(self.rows[i])
        arrays = {k: v[i, :rows].copy() for k, v in self.arrays.items()}
        md = dict(self.metadata, status=str(self.status[i]), message=self.messages[i], simulation=i)
        return SimLog(arrays=arrays, metadata=md)


def _per_sim(scenario: Scenario, ov: dict[str, np.ndarray], n: int, params: QuadParams):
    """Arrays (N, ...) of every per-simulation input, from the scenario and the overrides."""
    r: Realism = scenario.realism

    def get(name, default):
        return ov[name] if name in ov else np.full(n, float(default))

    initial = {}
    for f, ax in _AXES.items():
        base = np.asarray(getattr(scenario.initial, f), dtype=float)
        initial[f] = np.stack([get(f"initial.{f}.{a}", base[j]) for j, a in enumerate(ax)], axis=-1)
    out = {"initial": initial}
    if any(k.startswith("plant.") for k in ov):
        s = get("plant.inertia_scale", 1.0)
        out["plant"] = {
            "mass": get("plant.mass", params.mass),
            # (N, 3, 3) tensors: the diagonal overridden, every entry scaled by inertia_scale.
            "inertia": _tensors(
                get("plant.Ixx", params.Ixx) * s,
                get("plant.Iyy", params.Iyy) * s,
                get("plant.Izz", params.Izz) * s,
                get("plant.Ixy", params.Ixy) * s,
                get("plant.Ixz", params.Ixz) * s,
                get("plant.Iyz", params.Iyz) * s,
            ),
            "arm_length": get("plant.arm_length", params.arm_length),
            "c": get("plant.c", params.c),
        }
    lim = np.broadcast_to(
        np.asarray(r.rotor_limits if r.rotor_limits is not None else (-math.inf, math.inf), float), (4, 2)
    )
    has_limits = r.rotor_limits is not None or "realism.rotor_limits.min" in ov or "realism.rotor_limits.max" in ov

    def per_rotor(name, base):  # (N, 4): an override applies to every actuator
        return np.repeat(ov[name][:, None], 4, axis=1) if name in ov else np.tile(base, (n, 1))

    out["limits"] = (
        (per_rotor("realism.rotor_limits.min", lim[:, 0]), per_rotor("realism.rotor_limits.max", lim[:, 1]))
        if has_limits
        else None
    )
    lag = get("realism.rotor_lag", r.rotor_lag)
    if np.any(lag > 0) and not np.all(lag > 0):
        raise ValueError("realism.rotor_lag: a batch has rotor lag in every simulation or in none")
    out["lag"] = lag if np.all(lag > 0) else None
    noise = np.stack([get(f"realism.noise.{k}", r.noise_std[j]) for j, k in enumerate(_NOISE)], axis=-1)
    out["noise"] = noise if np.any(noise > 0) else None
    drag = get("realism.wind.drag", r.drag)
    if np.any(drag > 0):
        out["wind"] = {
            "velocity": np.stack(
                [get(f"realism.wind.velocity.{a}", r.wind_velocity[j]) for j, a in enumerate("xyz")], axis=-1
            ),
            "gust_std": get("realism.wind.gust_std", r.gust_std),
            "gust_time": get("realism.wind.gust_time", r.gust_time),
            "drag": drag,
        }
    else:
        out["wind"] = None
    out["seeds"] = get("realism.seed", r.seed).astype(np.int64)
    return out


def _tensors(Ixx, Iyy, Izz, Ixy, Ixz, Iyz) -> np.ndarray:
    """(N, 3, 3) inertia tensors from (N,) entries."""
    return np.stack([np.stack([Ixx, Ixy, Ixz], -1), np.stack([Ixy, Iyy, Iyz], -1), np.stack([Ixz, Iyz, Izz], -1)], 1)


def _result_buffers(n: int, steps: int, full: bool, envelope_points: int):
    """(arrays, acc, env_every, env_rows, envelope) of a Python-driven batch loop: the full logs
    (N, steps + 1, ...) when ``full``, the online metrics and the error envelope, before any row."""
    arrays = {}
    if full:
        arrays = {name: np.full((n, steps + 1, *shape), np.nan) for name, (shape, _) in LOG_ARRAYS.items()}
        arrays["applied_forces"] = np.full((n, steps + 1, 4), np.nan)
        arrays["saturated"] = np.zeros((n, steps + 1), dtype=bool)
    acc = {
        "sumsq": np.zeros(n),
        "max_err": np.zeros(n),
        "final_err": np.full(n, np.nan),
        "final_yaw": np.full(n, np.nan),
        "fmax": np.full(n, -np.inf),
        "fmin": np.full(n, np.inf),
        "amax": np.full(n, -np.inf),
        "amin": np.full(n, np.inf),
        "sat": np.zeros(n, dtype=np.int64),
        "mincos": np.full(n, np.inf),
        "final_t": np.full(n, np.nan),
    }
    env_every = max(1, steps // max(1, envelope_points - 1))
    env_rows = np.arange(0, steps + 1, env_every)
    return arrays, acc, env_every, env_rows, np.full((n, len(env_rows)), np.nan)


def _colmax(f: np.ndarray) -> np.ndarray:
    return np.maximum(np.maximum(f[:, 0], f[:, 1]), np.maximum(f[:, 2], f[:, 3]))


def _colmin(f: np.ndarray) -> np.ndarray:
    return np.minimum(np.minimum(f[:, 0], f[:, 1]), np.minimum(f[:, 2], f[:, 3]))


_BUILD_LOCK = threading.Lock()


def _build_batch(scenario: Scenario, inputs: dict, n: int, nthread: int, rotor0: np.ndarray) -> mjbatch.Batch:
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
    # such plant parameters has (plants.build_mujoco_model)
    general = plant is not None and bool(np.any(plant["inertia"] - plant["inertia"] * np.eye(3) != 0))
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
    return b


BATCH_MODES = ("compiled", "batched", "per-simulation")
"""How :func:`simulate_batch` runs a controller: the compiled kernels inside one Batch, a batched
controller's array step in a Python-driven loop on one Batch, or one :func:`quadfl.sim.simulate.simulate`
after another (a controller without either: slower)."""


def _metadata_gains(controller):
    """The gains the batch's controller flies with (:func:`quadfl.sim.simulate.controller_gains`; for a
    list, the gains all of them share), else None: the metadata then names no gains."""
    from quadfl.sim.simulate import controller_gains

    if not isinstance(controller, list):
        return controller_gains(controller)
    gains = [controller_gains(c) for c in controller]
    first = gains[0] if gains else None
    return first if first is not None and all(g is not None and g.as_dict() == first.as_dict() for g in gains) else None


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
        return controller, compiled_law(controller[0])[1].params if controller else params, "compiled"
    controller = build(controller)
    mode = batch_mode(controller)
    if mode == "compiled":
        return controller, compiled_law(controller)[1].params, mode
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
        one Batch in a Python-driven loop; any other controller one simulation after another
        (``simulate(case(...))``, slower). Each simulation equals ``simulate(case(...),
        controller=...)`` of the same controller bit for bit (a batched controller's: where its
        arithmetic is elementwise).
    nthread : threads of the Batch (0: all CPUs).
    group : compiled batches: None (default) runs one lane per thread, each with its own Batch and its
        share of the law (:func:`_run_lanes`), where there are at least :data:`LANE_MIN` simulations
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
    ov = _check_overrides(
        overrides or {}, n if n is not None else (len(next(iter(overrides.values()))) if overrides else 1)
    )
    n = n if n is not None else (len(next(iter(ov.values()))) if ov else 1)
    params = scenario.vehicle.params if params is None else params
    controller, params, mode = batch_controller(controller, params, scenario)
    inputs = _per_sim(scenario, ov, n, scenario.plant_vehicle.params)
    dt = scenario.dt
    control_dt = scenario.realism.control_every(dt) * dt
    # Compiled batches run in lanes, one per thread (see _groups); the Python-driven loop of a batched
    # controller stays one Batch.
    groups = _groups(n, nthread, group) if mode == "compiled" else [slice(0, n)]
    args = (scenario, params, record, envelope_points)
    if isinstance(controller, list):
        from quadfl.sim.engine import compiled_law

        rotor0 = np.array([compiled_law(c)[1].params.hover_forces for c in controller])
        if len(controller) != n:
            raise ValueError(f"controller: {len(controller)} controllers for {n} simulations")
    elif mode == "compiled":
        rotor0 = params.hover_forces
    else:
        from quadfl.control.loader import batched_core

        core = batched_core(controller)
        rotor0 = getattr(getattr(core[0] if core else controller, "params", None), "hover_forces", params.hover_forces)
    if mode == "per-simulation":
        parts = [_per_simulation(scenario, ov, n, controller, params, record, envelope_points, progress)]
    elif mode == "batched":
        b = _build_batch(scenario, inputs, n, nthread if nthread > 0 else 0, rotor0)
        parts = [_drive(_group_loop(scenario, record, envelope_points, inputs, n, b, progress, *core), b)]
    elif len(groups) == 1:
        b = _build_batch(scenario, inputs, n, nthread if nthread > 0 else 0, rotor0)
        parts = [_run_group(*args, inputs, n, b, progress, controller=controller)]
    else:
        # Models are compiled and batches built in this thread (MuJoCo's XML compiler is not meant to
        # run concurrently); only Batch.step runs on the worker threads.
        shares = [_slice(inputs, g) for g in groups]
        sizes = [g.stop - g.start for g in groups]
        per_lane = [controller[g] for g in groups] if isinstance(controller, list) else [controller] * len(groups)
        lane_rotor0 = [rotor0[g] for g in groups] if isinstance(controller, list) else [rotor0] * len(groups)
        batches = [_build_batch(scenario, sh, m, 1, r0) for sh, m, r0 in zip(shares, sizes, lane_rotor0)]
        parts = _run_lanes(args, shares, sizes, batches, progress, per_lane)
    merged = {
        k: (np.concatenate([pt[k] for pt in parts]) if k not in ("messages", "arrays", "env_t", "acc") else None)
        for k in parts[0]
    }
    status, rows, acc, envelope = merged["status"], merged["rows"], {}, merged["envelope"]
    messages = sum((pt["messages"] for pt in parts), [])
    for key in parts[0]["acc"]:
        acc[key] = np.concatenate([pt["acc"][key] for pt in parts])
    arrays = {}
    if record == "full":
        arrays = {k: np.concatenate([pt["arrays"][k] for pt in parts]) for k in parts[0]["arrays"]}
    env_t = parts[0]["env_t"]
    a = acc
    count = np.maximum(rows, 1)
    completed = status == ExitStatus.COMPLETED.value
    metrics = {
        "final_time": a["final_t"],
        "final_position_error": a["final_err"],
        "rms_position_error": np.where(rows > 0, np.sqrt(a["sumsq"] / count), np.nan),
        "max_position_error": np.where(rows > 0, a["max_err"], np.nan),
        "final_yaw_error": a["final_yaw"],
        "peak_rotor_force": np.where(rows > 0, np.maximum(a["fmax"], -a["fmin"]), np.nan),  # max |f_cmd|
        "min_rotor_force": np.where(rows > 0, a["fmin"], np.nan),
        "peak_applied_force": np.where(rows > 0, a["amax"], np.nan),
        "min_applied_force": np.where(rows > 0, a["amin"], np.nan),
        "time_in_saturation": a["sat"] * dt,
        "max_tilt": np.where(rows > 0, np.arccos(np.clip(a["mincos"], -1.0, 1.0)), np.nan),
        "converged": completed & (a["final_err"] < band),
    }
    metadata = {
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
        "overrides": sorted(ov),
        "band": band,
        "nsim": n,
        "nthread": nthread,
        "mujoco_version": mujoco.__version__,
    }
    return BatchResult(
        scenario=scenario,
        status=status.astype(str),
        messages=messages,
        rows=rows,
        arrays=arrays,
        metrics=metrics,
        envelope_t=env_t,
        envelope=envelope,
        metadata=metadata,
    )


def simulate_logs(
    scenario: Scenario, controllers, *, params: QuadParams | None = None, nthread: int = 2
) -> list[SimLog]:
    """``[simulate(scenario, "mujoco", params=params, controller=c) for c in controllers]``, as batches:
    the compiled controllers in one Batch (one simulation each, each row of the configuration its own
    law), each batched controller (``batched = True``) in a Batch of its own. Every log, arrays and
    metadata, equals its single run's bit for bit (a batched controller's: where its arithmetic is
    elementwise). A controller without either raises ValueError: run it with ``simulate``."""
    from quadfl.control.loader import SingleFromBatched, is_batched
    from quadfl.sim.simulate import run_metadata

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


def _per_simulation(
    scenario: Scenario, ov: dict, n: int, controller, params: QuadParams, record: str, envelope_points: int, progress
) -> dict:
    """The results dict of :func:`_run_group` from one :func:`quadfl.sim.simulate.simulate` per simulation
    (``case(scenario, ov, i)``): for controllers neither compiled nor batched. The figures are the
    compiled batch's (:func:`quadfl.sim.engine.kernels.accumulate`), computed from each log in the same order."""
    from quadfl.sim.simulate import simulate

    steps = scenario.n_steps
    t_grid = np.arange(steps + 1) * scenario.dt
    status = np.array([ExitStatus.COMPLETED.value] * n, dtype=object)
    messages = [""] * n
    rows = np.full(n, steps + 1, dtype=np.int64)
    full = record == "full"
    arrays, acc, env_every, env_rows, envelope = _result_buffers(n, steps, full, envelope_points)
    for i in range(n):
        sc, plant = case(scenario, ov, i)
        log = simulate(sc, "mujoco", params=params, controller=controller, plant_params=plant)
        m = log.n
        status[i], messages[i], rows[i] = log.metadata["status"], log.metadata["message"], m
        if full:
            for name in LOG_ARRAYS:
                arrays[name][i, :m] = log.arrays[name]
            arrays["applied_forces"][i, :m] = log.arrays.get("applied_forces", log.arrays["rotor_forces"])
            if "saturated" in log.arrays:
                arrays["saturated"][i, :m] = log.arrays["saturated"]
        if m:
            e = log.arrays["position"] - log.arrays["ref_position"]
            err = np.sqrt(e[:, 0] * e[:, 0] + e[:, 1] * e[:, 1] + e[:, 2] * e[:, 2])
            f = log.arrays["rotor_forces"]
            applied = log.arrays.get("applied_forces", f)
            att = log.arrays["attitude"]
            acc["sumsq"][i] = np.cumsum(err * err)[-1]  # a running sum, as the kernel's
            acc["max_err"][i] = np.maximum(0.0, err.max())
            acc["final_err"][i] = err[-1]
            acc["final_yaw"][i] = att[-1, 2] - log.arrays["ref_yaw"][-1]
            acc["final_t"][i] = log.arrays["t"][-1]
            acc["fmax"][i], acc["fmin"][i] = f.max(), f.min()
            acc["amax"][i], acc["amin"][i] = applied.max(), applied.min()
            if "saturated" in log.arrays:
                acc["sat"][i] = int(log.arrays["saturated"][: min(m, steps)].sum())
            acc["mincos"][i] = (np.cos(att[:, 0]) * np.cos(att[:, 1])).min()
            env = err[::env_every]
            envelope[i, : len(env)] = env
        if progress is not None:
            progress((i + 1) * steps // n)
    return {
        "status": status,
        "messages": messages,
        "rows": rows,
        "acc": acc,
        "envelope": envelope,
        "env_t": t_grid[env_rows],
        "arrays": arrays,
    }


def _groups(n: int, nthread: int, group: bool | None) -> list[slice]:
    """The lanes of a compiled batch, each on its own Batch (nthread=1) and thread (:func:`_run_lanes`):
    :data:`LANES_PER_THREAD` per thread, fewer where a lane would get under :data:`LANE_MIN`
    simulations. ``group`` None (the default): lanes when there are at least two threads and two
    lanes of LANE_MIN; True: lanes whenever there are two threads; False: one Batch stepped on its
    own threads (the law then runs on one thread between steps)."""
    threads = nthread if nthread > 0 else (os.cpu_count() or 1)
    k = min(threads * LANES_PER_THREAD, n)
    if group is not True:
        k = min(k, n // LANE_MIN)
    if group is False or threads <= 1 or k <= 1:
        return [slice(0, n)]
    edges = np.linspace(0, n, k + 1).round().astype(int)
    return [slice(int(a), int(b)) for a, b in zip(edges[:-1], edges[1:]) if b > a]


def _slice(inputs: dict, g: slice) -> dict:
    def cut(v):
        if isinstance(v, dict):
            return {k: cut(x) for k, x in v.items()}
        if isinstance(v, tuple):
            return tuple(cut(x) for x in v)
        if v is None:
            return None
        return v[g]

    return {k: cut(v) for k, v in inputs.items()}


def _run_group(
    scenario: Scenario,
    params: QuadParams,
    record: str,
    envelope_points: int,
    inputs: dict,
    n: int,
    b: mjbatch.Batch,
    progress,
    controller=None,
) -> dict:
    """The closed loop of ``n`` simulations on one Batch, stepped here; see :func:`simulate_batch`."""
    from quadfl.sim.engine import batch_group_loop  # the compiled loop; _group_loop is its numpy reference

    return _drive(batch_group_loop(scenario, params, record, envelope_points, inputs, n, b, progress, controller), b)


def _drive(loop, b: mjbatch.Batch, abort=None, ids=None, started: bool = False) -> dict:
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
    """A task of :func:`side_by_side` stopped because another failed or the run was interrupted."""


def side_by_side(calls: list, workers: int, stop: threading.Event) -> list:
    """Run ``calls`` (no arguments each) on ``workers`` threads and return their results in order.

    The first exception in a call, or Ctrl-C here, sets ``stop``: calls not started are cancelled,
    the running ones are expected to check ``stop`` and raise :class:`Stopped`, and once they have
    the first real exception is raised here (Ctrl-C at once)."""
    from concurrent.futures import FIRST_EXCEPTION, ThreadPoolExecutor, wait

    with ThreadPoolExecutor(max(1, workers)) as pool:
        futures = [pool.submit(c) for c in calls]

        def halt():
            stop.set()
            for f in futures:
                f.cancel()

        try:
            done, _ = wait(futures, return_when=FIRST_EXCEPTION)
        except BaseException:  # Ctrl-C while waiting: stop the others (the pool waits for them), raise it
            halt()
            raise
        if any(f.exception() is not None for f in done):
            halt()
            wait(futures)
        errors = [f.exception() for f in futures if not f.cancelled() and f.exception() is not None]
        real = [e for e in errors if not isinstance(e, Stopped)]
        if real:
            raise real[0]
        return [f.result() for f in futures]


LANE_MIN = 16
"""Fewest simulations per lane for :func:`_groups` to split a batch by default: below it a lane's
``Batch.step`` is too short for the other lanes' laws to hide behind it."""

LANES_PER_THREAD = 1
"""Lanes per thread. Two per thread let the OS balance lanes across cores when one core is slowed
by other work, but on the 2-core machine they measured no better at N = 1024 and worse at N = 64
(1.12 vs 1.10 x bare ``Batch.step``, best of 8): one lane per thread."""


def _run_lanes(args: tuple, shares: list, sizes: list, batches: list, progress, controllers: list) -> list[dict]:
    """Several groups ("lanes"), each on its own Batch (nthread=1) and its own thread: a lane runs its
    compiled law for its simulations, then its ``Batch.step``, which releases the GIL, so each lane's
    law runs while the other lanes' physics does, and the law runs on every core. The kernels hold
    the GIL, so two lanes' laws never run at once (they need not: a lane's law is about 5 % of its
    physics). Loops are set up and run to their first step here, in the calling thread; an exception
    in a lane (or Ctrl-C here) stops every lane at its next step and is raised here."""
    from quadfl.sim.engine import batch_group_loop

    abort = threading.Event()
    lanes = []  # (index, loop, batch, the first step's ids) of each loop still running
    results: list = [None] * len(batches)
    for j, (sh, m, b, c) in enumerate(zip(shares, sizes, batches, controllers)):
        loop = batch_group_loop(*args, sh, m, b, progress if j == 0 else None, c)
        try:
            lanes.append((j, loop, b, next(loop)))
        except StopIteration as stop:
            results[j] = stop.value
    calls = [lambda loop=loop, b=b, ids=ids: _drive(loop, b, abort, ids, True) for _, loop, b, ids in lanes]
    for (j, *_), res in zip(lanes, side_by_side(calls, len(calls), abort)):
        results[j] = res
    return results


def _as_shape(x, shape) -> np.ndarray:
    """``x`` as a float array of ``shape`` (broadcast if it is not already)."""
    a = np.asarray(x, float)
    return a if a.shape == shape else np.broadcast_to(a, shape)


def _group_loop(
    scenario: Scenario,
    record: str,
    envelope_points: int,
    inputs: dict,
    n: int,
    b: mjbatch.Batch,
    progress,
    controller,
    lost: float | None,
    label: str,
):
    """Generator: the closed loop of a batched controller (``batched = True``, quadfl.control.api) on one
    Batch; yields the ids to step (None: all), returns the results dict of :func:`_run_group`.

    The steps and their order are those of the single held loop (:func:`quadfl.sim.simulate._run_held`
    with a :class:`~quadfl.control.CheckedController`): read-out (the compiled kernel of every run,
    :func:`quadfl.sim.engine.kernels.batch_readout`), noise, the lost-track check, the controller on all N rows
    (rows of simulations that have ended keep their frozen state; their commands are ignored), the
    command's shape and finiteness, rotor limits, wind, the record, the step, MuJoCo's warnings and
    the divergence check. A non-finite row ends that simulation as diverged; SingularityError or
    DivergenceError raised by ``step`` ends every simulation still running, with its message.
    """
    from quadfl.control.loader import ControllerError, _one_line
    from quadfl.errors import DivergenceError, QuadflError, SingularityError
    from quadfl.sim.engine import kernels as K
    from quadfl.sim.engine.cache import load

    dt = scenario.dt
    steps = scenario.n_steps
    every = scenario.realism.control_every(dt)
    control_dt = every * dt
    t_grid = np.arange(steps + 1) * dt
    ref = scenario.reference.sample(t_grid)
    qpos, qvel, ctrl = b.qpos, b.qvel, b.ctrl
    warn = b.warning[:, :, 1]  # (N, mjNWARNING) counters, live
    act = b.act if inputs["lag"] is not None else None
    xfrc = b.xfrc_applied if inputs["wind"] is not None else None
    body = int(b.model.jnt_bodyid[0])  # the vehicle's free body
    com = np.asarray(scenario.plant_vehicle.params.com, float)
    veh = np.zeros(K.VEH_SIZE)
    veh[K.V_COM : K.V_COM + 3] = com
    has_com = bool(np.any(com != 0.0))
    readout = load().batch_readout
    states = np.zeros((n, K.STATE_SIZE))
    seeds = inputs["seeds"]
    noise_std = inputs["noise"]
    noise = BatchNoiseStream(seeds, MEASUREMENT_STREAM, 12) if noise_std is not None else None
    wind = inputs["wind"]
    gust = (
        GustStream(BatchNoiseStream(seeds, GUST_STREAM, 3), wind["gust_std"], dt, wind["gust_time"])
        if wind is not None
        else None
    )
    limits = inputs["limits"]
    lo = hi = None
    if limits is not None:
        lo, hi = limits

    yaw = inputs["initial"]["attitude"][:, 2].copy()
    alive = np.ones(n, dtype=bool)
    rows = np.full(n, steps + 1, dtype=np.int64)
    status = np.array([ExitStatus.COMPLETED.value] * n, dtype=object)
    messages = [""] * n

    def end(newly, k, st, msg):
        for i in np.flatnonzero(newly):
            status[i] = st.value
            messages[i] = msg
        rows[newly] = k
        alive[newly] = False

    full = record == "full"
    # Online metrics (acc): updated only where the simulation is alive at that row.
    arrays, acc, env_every, env_rows, envelope = _result_buffers(n, steps, full, envelope_points)
    report = max(1, steps // 100)

    # The reference of every step as (N, 5, 3) and (N, 3) read-only views (one trajectory for all).
    ref_n = ReferenceSample(
        position=np.broadcast_to(ref.position[:, None], (steps + 1, n, 5, 3)),
        yaw=np.broadcast_to(ref.yaw[:, None], (steps + 1, n, 3)),
    )
    controller.reset()
    forces = thrust = torque = thrust_rate = None
    with np.errstate(all="ignore"):  # frozen (failed) simulations may carry non-finite values
        for k in range(steps + 1):
            t = t_grid[k]
            readout(qpos, qvel, veh, has_com, yaw, states)
            state = QuadState.measured(
                states[:, K.S_P : K.S_P + 3].copy(),
                states[:, K.S_V : K.S_V + 3].copy(),
                states[:, K.S_A : K.S_A + 3].copy(),
                states[:, K.S_AD : K.S_AD + 3].copy(),
                rotation=states[:, K.S_R : K.S_R + 9].reshape(n, 3, 3).copy(),
                quaternion=states[:, K.S_Q : K.S_Q + 4].copy(),
                body_rate=states[:, K.S_W : K.S_W + 3].copy(),
            )
            if k % every == 0:
                measured = add_noise(state, noise.next(), noise_std) if noise is not None else state
                if lost is not None:  # CheckedController's lost-track test, before the step
                    e = measured.position - ref.position[k, 0]
                    err = np.sqrt(e[:, 0] * e[:, 0] + e[:, 1] * e[:, 1] + e[:, 2] * e[:, 2])
                    newly = alive & ~(err <= lost)
                    for i in np.flatnonzero(newly):
                        end(
                            np.arange(n) == i,
                            k,
                            ExitStatus.DIVERGED,
                            f"lost track at t = {t:.4f} s: |p - p_r| = {err[i]:.3g} m > {lost:g} m",
                        )
                r_k = ReferenceSample(position=ref_n.position[k], yaw=ref_n.yaw[k])
                try:
                    out = controller.step(t, measured, r_k, control_dt)
                except SingularityError as exc:
                    end(alive.copy(), k, ExitStatus.SINGULAR, str(exc))
                    break
                except DivergenceError as exc:
                    end(alive.copy(), k, ExitStatus.DIVERGED, str(exc))
                    break
                except QuadflError:
                    raise
                except Exception as exc:
                    raise ControllerError(
                        f"controller {label} raised {type(exc).__name__} at t = {t:.4f} s: {_one_line(exc)}"
                    ) from None
                forces = getattr(out, "rotor_forces", None)
                if forces is None or not hasattr(out, "thrust") or not hasattr(out, "torque"):
                    raise ControllerError(
                        f"controller {label}: step() must return a Command (rotor_forces, thrust, "
                        f"torque), got {type(out).__name__}"
                    )
                if np.shape(forces) != (n, 4):
                    raise ControllerError(
                        f"controller {label}: a batched step() must return rotor_forces of shape "
                        f"(N, 4) = ({n}, 4), got {np.shape(forces)} at t = {t:.4f} s"
                    )
                forces = np.array(forces, dtype=float)
                try:
                    thrust = _as_shape(out.thrust, (n,))
                    torque = _as_shape(out.torque, (n, 3))
                    thrust_rate = _as_shape(getattr(out, "thrust_rate", np.nan), (n,))
                except (TypeError, ValueError) as exc:
                    raise ControllerError(
                        f"controller {label}: thrust (N,), torque (N, 3) and thrust_rate (N,) of "
                        f"a batched Command: {_one_line(exc)}"
                    ) from None
                # A non-finite command ends its simulation (never reaching ctrl).
                if not np.isfinite(forces).all():
                    end(
                        alive & ~np.isfinite(forces).all(axis=1),
                        k,
                        ExitStatus.DIVERGED,
                        f"controller {label} commanded non-finite rotor forces at t = {t:.4f} s",
                    )
                if not alive.any():
                    break
            applied = forces
            saturated = None
            if lo is not None:
                applied = np.clip(forces, lo, hi)
                ne = applied != forces
                saturated = (ne[:, 0] | ne[:, 1]) | (ne[:, 2] | ne[:, 3])
            if gust is not None:
                xfrc[:, body, :3] = drag_force(state.velocity, wind["velocity"] + gust.value, wind["drag"])
                gust.advance()
            held = applied
            if act is not None:
                applied = act.copy()

            # --- record row k of the simulations alive at k
            w = alive
            err_v = state.position - ref.position[k, 0]
            e0, e1, e2 = err_v[:, 0], err_v[:, 1], err_v[:, 2]
            err = np.sqrt(e0 * e0 + e1 * e1 + e2 * e2)
            a = acc
            np.add(a["sumsq"], err * err, out=a["sumsq"], where=w)
            np.maximum(a["max_err"], err, out=a["max_err"], where=w)
            np.copyto(a["final_err"], err, where=w)
            np.copyto(a["final_yaw"], state.attitude[:, 2] - ref.yaw[k, 0], where=w)
            np.copyto(a["final_t"], t, where=w)
            np.maximum(a["fmax"], _colmax(forces), out=a["fmax"], where=w)
            np.minimum(a["fmin"], _colmin(forces), out=a["fmin"], where=w)
            np.maximum(a["amax"], _colmax(applied), out=a["amax"], where=w)
            np.minimum(a["amin"], _colmin(applied), out=a["amin"], where=w)
            if saturated is not None and k < steps:
                a["sat"] += saturated & alive
            np.minimum(
                a["mincos"], np.cos(state.attitude[:, 0]) * np.cos(state.attitude[:, 1]), out=a["mincos"], where=w
            )
            if k % env_every == 0:
                envelope[:, k // env_every] = np.where(alive, err, np.nan)
            if full:
                arrays["t"][:, k] = t
                arrays["position"][:, k] = state.position
                arrays["velocity"][:, k] = state.velocity
                arrays["attitude"][:, k] = state.attitude
                arrays["attitude_rate"][:, k] = state.attitude_rate
                arrays["thrust"][:, k] = thrust
                arrays["thrust_rate"][:, k] = thrust_rate
                arrays["torque"][:, k] = torque
                arrays["rotor_forces"][:, k] = forces
                arrays["ref_position"][:, k] = ref.position[k, 0]
                arrays["ref_yaw"][:, k] = ref.yaw[k, 0]
                arrays["applied_forces"][:, k] = applied
                if saturated is not None:
                    arrays["saturated"][:, k] = saturated
            if k == steps:
                break

            # --- step the simulations still alive: the driver calls b.step(ids) and resumes here
            if alive.all():
                ctrl[:] = held
                yield None
            else:
                ctrl[:] = np.where(alive[:, None], held, 0.0)
                yield np.flatnonzero(alive)
            # MuJoCo's warnings (simulate.check_plant's order and messages), per simulation: one
            # whole-array test per step, per simulation only when it fails.
            if warn[:, _WARNINGS].any():
                t1 = t_grid[k + 1]
                warned = warn[:, _WARNINGS].any(axis=1) & alive
                for i in np.flatnonzero(warned):
                    what = (
                        "a bad acceleration"
                        if warn[i, _WARNINGS[0]]
                        else "a bad control (NaN, inf or huge ctrl)"
                        if warn[i, _WARNINGS[1]]
                        else "a bad position or velocity"
                    )
                    status[i] = ExitStatus.DIVERGED.value
                    messages[i] = f"diverged at t = {t1:.4f} s: MuJoCo reported {what}"
                rows[warned] = k + 1
                alive &= ~warned
            # NaN fails <=: one whole-array test per step; per simulation only when it fails.
            if not (np.abs(qvel).max() <= DIVERGENCE_LIMIT and np.abs(qpos).max() <= DIVERGENCE_LIMIT):
                ok = (np.abs(qvel).max(axis=1) <= DIVERGENCE_LIMIT) & (np.abs(qpos).max(axis=1) <= DIVERGENCE_LIMIT)
                end(
                    alive & ~ok,
                    k + 1,
                    ExitStatus.DIVERGED,
                    f"diverged at t = {t_grid[k + 1]:.4f} s: state left the finite range "
                    f"(|x| > {DIVERGENCE_LIMIT:g} or non-finite)",
                )
            if progress is not None and (k + 1) % report == 0:
                progress(k + 1)
            if not alive.any():
                break

    if full:
        for i in np.flatnonzero(rows < steps + 1):
            for arr in arrays.values():
                arr[i, rows[i] :] = False if arr.dtype == bool else np.nan

    return {
        "status": status,
        "messages": messages,
        "rows": rows,
        "acc": acc,
        "envelope": envelope,
        "env_t": t_grid[env_rows],
        "arrays": arrays,
    }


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
    inputs = _per_sim(scenario, _check_overrides(overrides or {}, n), n, params)
    b = _build_batch(scenario, inputs, n, nthread, params.hover_forces)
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

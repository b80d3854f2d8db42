"""Per-simulation values of a batch: the names (:data:`PARAMETERS`), their checks, and what they make.

A batch (and a sweep) varies, per simulation, the initial state, the plant (mass, inertia, arm
length, yaw coefficient) and the realism settings, while the controller keeps its nominal model.
:func:`check_overrides` validates the values, :func:`per_simulation_inputs` turns them into the
(N, ...) arrays the loops read, and :func:`case` turns simulation i back into a single run.
"""

from __future__ import annotations

import math
from dataclasses import replace
from typing import Any, cast

import mujoco
import numpy as np

from quadfl.errors import ScenarioError
from quadfl.model.params import MAX_MAGNITUDE, QuadParams
from quadfl.model.state import QuadState
from quadfl.model.vehicle import AERO_KEYS
from quadfl.scenario.format import INITIAL_LIMIT, Scenario
from quadfl.scenario.realism import Realism

__all__ = [
    "PARAMETERS",
    "PLANT_GEOMETRY",
    "check_overrides",
    "check_plant_variation",
    "check_support",
    "parameter_bounds",
    "MAX_LATENCY_STEPS",
    "case",
    "plant_params",
    "per_simulation_inputs",
]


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
    "realism.latency": "transport delay of the control [s] (rounded to whole steps dt)",
    "realism.ground_effect.floor_height": "floor height of the ground effect [m] (needs [realism.ground_effect])",
    "plant.rotor.k_eta": "rotor thrust coefficient k_eta [N s^2/rad^2] (needs [vehicle.rotor])",
    "plant.rotor.k_m": "rotor reaction-torque coefficient k_m [N m s^2/rad^2] (the plant's c = k_m / k_eta)",
    "plant.rotor.tau_m": "motor time constant tau_m [s]",
    "plant.rotor.rotor_speed_max": "rotor speed limit omega_max [rad/s]",
    **{f"plant.aero.{k}": f"aerodynamic coefficient {k} (RotorPy's; needs [vehicle.rotor])" for k in AERO_KEYS},
}
"""Names of per-simulation values a batch (and a sweep) can set."""

EFFECT_PREFIXES = ("plant.rotor.", "plant.aero.")
"""``plant.*`` names of the rotor model and the aerodynamics (not QuadParams fields)."""


def is_params_override(name: str) -> bool:
    """Whether ``name`` sets a QuadParams field of the plant (mass, inertia, arm length, c)."""
    return name.startswith("plant.") and not name.startswith(EFFECT_PREFIXES)


MAX_LATENCY_STEPS = 10**6
"""Longest transport delay [steps dt] a value of ``realism.latency`` may take, as a scenario's
``[realism] latency`` (:mod:`quadfl.scenario.format`)."""


def parameter_bounds(name: str, dt: float | None = None) -> tuple[float, float, str] | None:
    """The closed range ``(lo, hi, what)`` that a scenario file allows for parameter ``name``, or None
    where only finiteness (and the checks of the plant a value builds) applies.

    The one home of the bounds a sampled value is held to (a sweep's ``[vary]``, a campaign's
    ``[envelope]``, a batch's overrides), so that no draw reaches a run that the same number in a
    scenario file could not: the rotor and aerodynamic constants and the floor height within
    :data:`~quadfl.model.params.MAX_MAGNITUDE` (:func:`quadfl.model.rotor.check_constant`; their signs
    are the models' own checks, per sample), the latency from 0 to :data:`MAX_LATENCY_STEPS` steps of
    ``dt`` [s] (``dt`` None: only >= 0), an initial state within :data:`INITIAL_LIMIT`. ``what`` names
    the scenario file's key for the error line."""
    if name.startswith(EFFECT_PREFIXES):
        table = "rotor" if name.startswith("plant.rotor.") else "aero"
        return -MAX_MAGNITUDE, MAX_MAGNITUDE, f"[vehicle.{table}] {name.split('.')[-1]}"
    if name == "realism.ground_effect.floor_height":
        return -MAX_MAGNITUDE, MAX_MAGNITUDE, "[realism.ground_effect] floor_height [m]"
    if name == "realism.latency":
        hi = math.inf if dt is None else MAX_LATENCY_STEPS * dt
        return 0.0, hi, f"[realism] latency [s] ({MAX_LATENCY_STEPS:g} steps of dt = {dt!r} s at most)"
    if name.startswith("initial."):
        return -INITIAL_LIMIT, INITIAL_LIMIT, f"[initial] (MuJoCo's mjMAXVAL, {INITIAL_LIMIT:g})"
    return None


def check_support(name: str, lo: float, hi: float, key: str = "", dt: float | None = None, what: str = "") -> None:
    """Refuse a distribution whose support [lo, hi] (a uniform's range, a list's least and greatest
    value) leaves :func:`parameter_bounds`: one line naming ``key`` + ``name`` and the bound."""
    bounds = parameter_bounds(name, dt)
    if bounds is None:
        return
    low, high, where = bounds
    for end, ok in ((lo, lo >= low), (hi, hi <= high)):
        if not ok:
            raise ScenarioError(
                f"{key}{name}: {what or 'the draws reach'} {end!r}, outside [{low:g}, {high:g}], the range a "
                f"scenario file allows for {where}"
            )


def check_overrides(overrides: dict, n: int, key: str = "", dt: float | None = None) -> dict[str, np.ndarray]:
    """The overrides as float arrays (n,), checked: known names, shapes, finite values, each within
    :func:`parameter_bounds` (initial states within :data:`~quadfl.scenario.format.INITIAL_LIMIT`, the
    latency within :data:`MAX_LATENCY_STEPS` steps of ``dt`` [s] when given); ``key`` prefixes the
    name in errors."""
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
        if name == "realism.latency" and np.any(arr < 0):
            i = int(np.argmax(arr < 0))
            raise ScenarioError(
                f"{key}{name}: value {float(arr[i])!r} (simulation {i}) is negative; a delay is >= 0 [s]"
            )
        bounds = parameter_bounds(name, dt)
        if bounds is not None and not name.startswith("initial."):
            outside = (arr < bounds[0]) | (arr > bounds[1])
            if outside.any():
                i = int(np.argmax(outside))
                raise ScenarioError(
                    f"{key}{name}: value {float(arr[i])!r} (simulation {i}) is outside [{bounds[0]:g}, "
                    f"{bounds[1]:g}], the range a scenario file allows for {bounds[2]}"
                )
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
    effect = sorted(n for n in names if n.startswith(EFFECT_PREFIXES))
    if effect and vehicle.rotor is None:
        raise ScenarioError(
            f"{key}{effect[0]}: the plant vehicle {vehicle.name!r} has no rotor model; add [vehicle.rotor] "
            "(and [vehicle.aero] for the aerodynamic coefficients)"
        )
    if any(n.startswith("plant.aero.") for n in effect) and vehicle.aero is None:
        raise ScenarioError(
            f"{key}{effect[0]}: the plant vehicle {vehicle.name!r} has no aerodynamics; add [vehicle.aero]"
        )
    plant = sorted(n for n in names if is_params_override(n))
    if not plant:
        return
    what = f"the plant vehicle {vehicle.name!r}"
    if "plant.c" in plant and vehicle.rotor is not None:  # as a [plant] c beside [plant.rotor] is refused
        raise ScenarioError(
            f"{key}plant.c: {what} has a rotor model, whose yaw coefficient is its k_m / k_eta "
            f"({vehicle.rotor.yaw_factor:.6g} m); vary plant.rotor.k_m (or plant.rotor.k_eta) instead"
        )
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
    wind = cast(
        tuple[float, float, float],
        tuple(v.get(f"realism.wind.velocity.{a}", r.wind_velocity[j]) for j, a in enumerate("xyz")),
    )
    noise_std = cast(
        tuple[float, float, float, float],
        tuple(v.get(f"realism.noise.{k}", r.noise_std[j]) for j, k in enumerate(_NOISE)),
    )
    realism = replace(
        r,
        rotor_limits=limits,
        rotor_lag=v.get("realism.rotor_lag", r.rotor_lag),
        noise_std=noise_std,
        wind_velocity=wind,
        gust_std=v.get("realism.wind.gust_std", r.gust_std),
        gust_time=v.get("realism.wind.gust_time", r.gust_time),
        drag=v.get("realism.wind.drag", r.drag),
        seed=int(v.get("realism.seed", r.seed)),
    )
    if "realism.latency" in v:
        realism = replace(realism, latency=round(v["realism.latency"] / scenario.dt) * scenario.dt)
    if "realism.ground_effect.floor_height" in v:
        if realism.ground_effect is None:
            raise ScenarioError("realism.ground_effect.floor_height: the scenario has no [realism.ground_effect]")
        realism = replace(
            realism, ground_effect=replace(realism.ground_effect, floor_height=v["realism.ground_effect.floor_height"])
        )
    sc = replace(scenario, initial=QuadState(**fields), realism=realism)
    if any(k.startswith(EFFECT_PREFIXES) for k in v):
        sc = replace(sc, plant=_effects_plant(sc, v))
    return sc, plant_params(params, v)


def _effects_plant(scenario: Scenario, v: dict[str, float]):
    """The plant vehicle with the ``plant.rotor.*`` / ``plant.aero.*`` values of one simulation."""
    from quadfl.errors import VehicleError
    from quadfl.model.vehicle import with_effects

    vehicle = scenario.plant_vehicle
    if vehicle.rotor is None:
        raise ScenarioError(f"{sorted(v)[0]}: the plant vehicle has no rotor model; add [vehicle.rotor]")
    try:  # the models' own checks (check_constant's bounds, signs, derived numbers), as [plant.rotor]'s
        rotor = replace(vehicle.rotor, **{k[12:]: x for k, x in v.items() if k.startswith("plant.rotor.")})
    except VehicleError as exc:
        raise ScenarioError(f"plant.rotor.{exc}") from None
    aero = vehicle.aero
    if any(k.startswith("plant.aero.") for k in v):
        if aero is None:
            raise ScenarioError(f"{sorted(v)[0]}: the plant vehicle has no aerodynamics; add [vehicle.aero]")
        try:
            aero = replace(aero, **{k[11:]: x for k, x in v.items() if k.startswith("plant.aero.")})
        except VehicleError as exc:
            raise ScenarioError(f"plant.aero.{exc}") from None
    out = with_effects(vehicle, rotor, aero, "plant")
    if out.params != vehicle.params and out.model_base is None and vehicle.kind != "mjcf":
        out = replace(out, model_base=replace(vehicle, rotor=None, aero=None, model_base=None))
    return out


def plant_params(params: QuadParams, values: dict[str, float]) -> QuadParams | None:
    """The plant of one simulation: ``params`` with its ``plant.*`` values (name -> float; the
    inertia entries set, then every entry scaled by ``plant.inertia_scale``), validated by
    :class:`QuadParams`; None when no ``plant.*`` value is given."""
    v = values
    if not any(is_params_override(k) for k in v):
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


def per_simulation_inputs(scenario: Scenario, ov: dict[str, np.ndarray], n: int, params: QuadParams):
    """Arrays (N, ...) of every per-simulation input, from the scenario and the overrides."""
    r: Realism = scenario.realism

    def get(name, default):
        return ov[name] if name in ov else np.full(n, float(default))

    initial = {}
    for f, ax in _AXES.items():
        base = np.asarray(getattr(scenario.initial, f), dtype=float)
        initial[f] = np.stack([get(f"initial.{f}.{a}", base[j]) for j, a in enumerate(ax)], axis=-1)
    out: dict[str, Any] = {"initial": initial}
    if any(is_params_override(k) for k in ov):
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
    out["effects"] = _effects_inputs(scenario, ov, n, params)
    air = out["effects"] is not None and any(a is not None for a in out["effects"]["aero"])
    drag = get("realism.wind.drag", r.drag)
    windy = np.any(get("realism.wind.gust_std", r.gust_std) > 0) or any(
        np.any(get(f"realism.wind.velocity.{a}", r.wind_velocity[j]) != 0) for j, a in enumerate("xyz")
    )
    if np.any(drag > 0) or (air and windy):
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
    # the latency in whole steps, as case() rounds it (the compiled kernels' ring buffer)
    out["delay"] = np.round(get("realism.latency", r.latency) / scenario.dt).astype(np.int64)
    return out


def _effects_inputs(scenario: Scenario, ov: dict[str, np.ndarray], n: int, params: QuadParams) -> dict | None:
    """Per simulation (lists of N): the plant's rotor model, aerodynamics, ground effect and
    parameters (its geometry for the callback's coefficients), or None when the plant vehicle has
    no rotor model. Simulations without an override share the nominal objects."""
    from quadfl.sim.plant import plant_effects

    nominal = plant_effects(scenario)
    if nominal is None:
        return None
    names = [k for k in ov if k.startswith(EFFECT_PREFIXES) or k == "realism.ground_effect.floor_height"]
    varied_params = any(is_params_override(k) for k in ov)
    rotor, aero, ground, plants = [nominal.rotor] * n, [nominal.aero] * n, [nominal.ground] * n, [params] * n
    if names or varied_params:
        for i in range(n):
            v = {k: float(ov[k][i]) for k in ov}
            if names:
                sc_i, _ = case(scenario, {k: ov[k][i : i + 1] for k in names}, 0)
                fx = plant_effects(sc_i)
                assert fx is not None  # the plant keeps its rotor model
                rotor[i], aero[i], ground[i] = fx.rotor, fx.aero, fx.ground
                plants[i] = sc_i.plant_vehicle.params
            if varied_params:
                plants[i] = plant_params(plants[i], v) or plants[i]
    return {"rotor": rotor, "aero": aero, "ground": ground, "params": plants}


def _tensors(Ixx, Iyy, Izz, Ixy, Ixz, Iyz) -> np.ndarray:
    """(N, 3, 3) inertia tensors from (N,) entries."""
    return np.stack([np.stack([Ixx, Ixy, Ixz], -1), np.stack([Ixy, Iyy, Iyz], -1), np.stack([Ixz, Iyz, Izz], -1)], 1)

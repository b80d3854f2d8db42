"""An environment's configuration from its keyword options: the scenario it flies, the contract, the
domain randomisation, the reward and the termination thresholds (:func:`make_config`).

Every option is checked here, before any simulator is built; a bad one is a one-line
:class:`~quadfl.errors.ScenarioError` (or :class:`~quadfl.control.contract.ContractError`) naming it.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np

from quadfl.control.contract import ACTIONS, ATTITUDES, ActionMap, PolicyContract, Scaling
from quadfl.errors import ScenarioError
from quadfl.scenario.format import ENGINES, Scenario, load_scenario
from quadfl.verify.signals import SIGNALS

__all__ = ["EnvConfig", "make_config", "TASKS", "HOVER_TARGET", "HOVER_RANDOMIZE", "DEFAULT_INFO"]

TASKS = ("hover", "track")

HOVER_TARGET = (0.0, 0.0, 1.0)
"""Where ``quadfl/Hover-v0`` holds the vehicle by default, p_r [m], world frame."""

HOVER_RANDOMIZE = {
    "initial.position.x": ("uniform", (-0.5, 0.5)),
    "initial.position.y": ("uniform", (-0.5, 0.5)),
    "initial.position.z": ("uniform", (-0.5, 0.5)),
    "initial.velocity.x": ("uniform", (-0.5, 0.5)),
    "initial.velocity.y": ("uniform", (-0.5, 0.5)),
    "initial.velocity.z": ("uniform", (-0.5, 0.5)),
    "initial.attitude.phi": ("uniform", (-0.2, 0.2)),
    "initial.attitude.theta": ("uniform", (-0.2, 0.2)),
}
"""Hover's default initial error, drawn every episode: offsets from the target [m], velocities [m/s]
and roll/pitch [rad] (``[vary]`` distributions; the position ones are shifted by the target)."""

DEFAULT_INFO = ("t", "e_p", "e_x", "e_y", "e_z", "e_yaw", "tilt", "omega", "speed", "z", "u", "f_min", "f_max")
"""The verify signals every step's ``info`` carries by default (plus ``saturated`` and ``sat_time``);
the wrapped heading error ``e_psi`` on request (``info_signals``: it alone takes about a third of the signals' time)."""

_LOST_TRACK = 2.0  # m: the default position error beyond which an episode terminates


@dataclass(frozen=True)
class EnvConfig:
    """What an environment flies (built by :func:`make_config`).

    Attributes
    ----------
    task : ``"hover"`` or ``"track"``.
    scenario : the scenario, with the options applied (its duration the episode length, its
        ``[realism] control_dt`` the control period).
    engine : ``"mujoco"`` or ``"analytic"``.
    contract : the environment's :class:`~quadfl.control.contract.PolicyContract`.
    action_map : its actions' map to rotor forces on the nominal vehicle.
    vary_initial : ``[vary]`` distributions of ``initial.*`` names, drawn at every episode start.
    vary_plant : the other ``[vary]`` distributions (plant, realism), drawn when the whole
        environment is reset (the simulator rebuilt).
    lost_track : position error [m] beyond which an episode terminates (inf: never).
    reward : a callable ``(signals, action, observation) -> (N,)`` or None for :func:`~quadfl.gym.reward.tracking_reward`.
    info_signals : the verify signals each step's ``info`` carries.
    horizon : control steps in an episode (the duration over the control period).
    nthread : MuJoCo batch threads (vector environments).
    """

    task: str
    scenario: Scenario
    engine: str
    contract: PolicyContract
    action_map: ActionMap
    vary_initial: dict[str, tuple[str, tuple]]
    vary_plant: dict[str, tuple[str, tuple]]
    lost_track: float
    reward: Callable[..., Any] | None
    info_signals: tuple[str, ...]
    horizon: int
    nthread: int = 2

    @property
    def control_dt(self) -> float:
        """The control period [s]."""
        return self.scenario.realism.control_every(self.scenario.dt) * self.scenario.dt


def _scenario(value: Any, task: str) -> Scenario:
    if value is None:
        return load_scenario("sim1" if task == "hover" else "suite-figure8")
    if isinstance(value, Scenario):
        return value
    if isinstance(value, str | Path):
        return load_scenario(value)
    raise ScenarioError(f"scenario: expected a built-in name, a TOML path or a Scenario, got {type(value).__name__}")


def _vehicle(sc: Scenario, value: Any) -> Scenario:
    from quadfl.model.vehicle import parse_vehicle

    if value is None:
        return sc
    table = {"preset": value} if isinstance(value, str) else value
    return sc.with_vehicle(parse_vehicle(table, key="vehicle"))


def _hover(sc: Scenario, target: Any) -> Scenario:
    from quadfl.model.state import QuadState
    from quadfl.trajectory.reference import Trajectory

    p = np.asarray(HOVER_TARGET if target is None else target, dtype=float)
    if p.shape != (3,) or not np.isfinite(p).all():
        raise ScenarioError(f"target: expected 3 finite numbers (x, y, z) [m], got {target!r}")
    x, y, z = (repr(float(v)) for v in p)
    ref = Trajectory.from_strings(x, y, z, "0")
    z3 = np.zeros(3)
    return replace(sc, reference=ref, initial=QuadState(p.copy(), z3, z3.copy(), z3.copy()), name=f"hover-{sc.name}")


def _randomize(value: Any, task: str, target: np.ndarray) -> dict[str, tuple[str, tuple]]:
    """``[vary]`` distributions from a table (or a sweep spec's file), parsed by the sweep's parser."""
    from quadfl.studies.sweep import _distribution

    if value is None:
        if task != "hover":
            return {}
        out = dict(HOVER_RANDOMIZE)
        for j, a in enumerate("xyz"):
            kind, (lo, hi) = out[f"initial.position.{a}"]
            out[f"initial.position.{a}"] = (kind, (lo + target[j], hi + target[j]))
        return out
    if isinstance(value, str | Path):
        from quadfl.scenario.format import read_toml

        data = read_toml(Path(value), what="spec")
        value = data.get("vary", {})
    if not isinstance(value, Mapping):
        raise ScenarioError("randomize: expected a table of parameter = { distribution = [...] } or a sweep spec file")
    out = {}
    for name, dist in value.items():
        if isinstance(dist, tuple) and len(dist) == 2 and isinstance(dist[0], str):
            dist = {dist[0]: list(dist[1])}
        kind, args = _distribution(str(name), dist)
        if name == "realism.seed":
            raise ScenarioError("randomize.realism.seed: the seeds follow reset(seed=...); leave it out")
        out[str(name)] = (kind, args)
    return out


def make_config(
    task: str,
    scenario: Any = None,
    *,
    vehicle: Any = None,
    realism: Mapping[str, Any] | None = None,
    control_rate: float | None = 100.0,
    episode_length: float | None = None,
    dt: float | None = None,
    engine: str | None = None,
    randomize: Any = None,
    action: str = "thrusts",
    attitude: str = "rotation",
    scaling: Mapping[str, Any] | Scaling | None = None,
    target: Any = None,
    lost_track: float | None = _LOST_TRACK,
    reward: Callable[..., Any] | None = None,
    info_signals: Any = None,
    nthread: int = 2,
) -> EnvConfig:
    """An :class:`EnvConfig` from the environments' keyword options (see ``docs/gym.md``).

    Parameters
    ----------
    task : ``"hover"`` (hold ``target``) or ``"track"`` (follow the scenario's reference, waypoints included).
    scenario : a built-in scenario's name, a TOML file or a Scenario (default ``sim1``'s vehicle for
        hover, ``suite-figure8`` for track).
    vehicle : a preset name (``"crazyflie"``) or a ``[vehicle]`` table, replacing the scenario's.
    realism : a ``[realism]`` table replacing the scenario's (any plant effect: limits, lag, noise,
        wind, latency, ground effect, sensors and estimator), checked as a sweep spec's.
    control_rate : the policy's rate [Hz] (the control period a multiple of the scenario's dt); None
        keeps the scenario's ``control_dt``.
    episode_length : the horizon [s] (default: 5 s for hover, the scenario's duration for track).
    dt : the physics step [s] (default the scenario's).
    engine : ``"mujoco"`` or ``"analytic"`` (default the scenario's).
    randomize : ``[vary]`` distributions (name -> ``{uniform = [lo, hi]}``, ``{normal = [mean, std]}``
        or ``{list = [...]}``, names of :data:`quadfl.sim.run.batch.PARAMETERS`) or a sweep spec file
        whose ``[vary]`` is read; hover's default is :data:`HOVER_RANDOMIZE`, ``{}`` switches it off.
    action, attitude, scaling : the contract's action mode, attitude encoding and scaling.
    target : hover's p_r [m] (default :data:`HOVER_TARGET`).
    lost_track : the position error [m] that terminates an episode (None: never).
    reward : a callable replacing the default tracking reward.
    info_signals : the verify signals in ``info`` (names of :data:`quadfl.verify.signals.SIGNALS`;
        ``"all"`` for every one; default :data:`DEFAULT_INFO`).
    """
    from quadfl.scenario.format import _check_control_dt
    from quadfl.studies.sweep import _spec_realism

    if task not in TASKS:
        raise ScenarioError(f"task: unknown task {task!r} (one of {', '.join(TASKS)})")
    if action not in ACTIONS:
        raise ScenarioError(f"action: unknown action mode {action!r} (one of {', '.join(ACTIONS)})")
    if attitude not in ATTITUDES:
        raise ScenarioError(f"attitude: unknown attitude encoding {attitude!r} (one of {', '.join(ATTITUDES)})")
    sc = _vehicle(_scenario(scenario, task), vehicle)
    if task == "hover":
        sc = _hover(sc, target)
    elif target is not None:
        raise ScenarioError("target: only quadfl/Hover-v0 takes a target (Track follows the scenario's reference)")
    if engine is not None:
        if engine not in ENGINES:
            raise ScenarioError(f"engine: unknown engine {engine!r} (one of {', '.join(ENGINES)})")
        sc = replace(sc, engine=engine)
    if dt is not None:
        if control_rate is not None:  # the new rate below, on the new step
            sc = replace(sc, realism=replace(sc.realism, control_dt=None))
        sc = sc.with_overrides(dt=dt)
    if realism is not None:
        sc = replace(sc, realism=_spec_realism(dict(realism), sc))
    if control_rate is not None:
        if isinstance(control_rate, bool) or not isinstance(control_rate, int | float) or not control_rate > 0:
            raise ScenarioError(f"control_rate: expected a positive rate [Hz], got {control_rate!r}")
        cdt = sc.dt * round(1.0 / (float(control_rate) * sc.dt))
        _check_control_dt(1.0 / float(control_rate), sc.dt, "control_rate")
        sc = replace(sc, realism=replace(sc.realism, control_dt=cdt))
    length = episode_length if episode_length is not None else (5.0 if task == "hover" else None)
    if length is not None:
        sc = sc.with_overrides(duration=float(length), duration_key="episode_length")
    every = sc.realism.control_every(sc.dt)
    horizon = sc.n_steps // every
    if horizon < 1:
        raise ScenarioError(f"episode_length: {sc.duration:g} s is shorter than one control period")
    if isinstance(scaling, Mapping):
        try:
            scaling = Scaling(**scaling)
        except TypeError as e:
            raise ScenarioError(f"scaling: {e}") from None
    scaling = scaling or Scaling()
    contract = PolicyContract(
        action=action,
        attitude=attitude,
        control_rate=1.0 / (every * sc.dt),
        vehicle=sc.vehicle.params.name,
        scaling=scaling,
    )
    limits = sc.realism.rotor_limits if sc.realism.rotor_limits is not None else sc.vehicle.params.rotor_limits
    amap = ActionMap.build(action, sc.vehicle.params, scaling, limits)
    p0 = np.asarray(sc.initial.position, dtype=float)
    vary = _randomize(randomize, task, p0)
    vary_initial = {k: v for k, v in vary.items() if k.startswith("initial.")}
    vary_plant = {k: v for k, v in vary.items() if not k.startswith("initial.")}
    if vary_plant:
        from quadfl.sim.run.batch import check_plant_variation

        check_plant_variation(sc.plant_vehicle, vary_plant, key="randomize.")
    if lost_track is None:
        lost = math.inf
    elif isinstance(lost_track, bool) or not isinstance(lost_track, int | float) or not lost_track > 0:
        raise ScenarioError(f"lost_track: expected a positive position error [m] or None, got {lost_track!r}")
    else:
        lost = float(lost_track)
    if reward is not None and not callable(reward):
        raise ScenarioError(f"reward: expected a callable (signals, action, observation) -> reward, got {reward!r}")
    if info_signals is None:
        names: tuple[str, ...] = DEFAULT_INFO
    elif info_signals == "all":
        names = tuple(n for n in SIGNALS if n not in ("saturated", "sat_time"))
    else:
        names = tuple(str(n) for n in info_signals)
        for n in names:
            if n not in SIGNALS:
                from quadfl.verify.signals import check_signal

                check_signal(n, "info_signals: ")
        names = tuple(n for n in names if n not in ("saturated", "sat_time"))
    if isinstance(nthread, bool) or not isinstance(nthread, int) or nthread < 1:
        raise ScenarioError(f"nthread: expected a positive integer, got {nthread!r}")
    return EnvConfig(
        task=task,
        scenario=sc,
        engine=sc.engine,
        contract=contract,
        action_map=amap,
        vary_initial=vary_initial,
        vary_plant=vary_plant,
        lost_track=lost,
        reward=reward,
        info_signals=names,
        horizon=horizon,
        nthread=nthread,
    )


def draw(vary: Mapping[str, tuple[str, tuple]], rngs: list[np.random.Generator]) -> dict[str, np.ndarray]:
    """One value (N,) per name of ``vary`` (sorted by name), lane k's from ``rngs[k]``, as the sweep draws them."""
    out: dict[str, np.ndarray] = {}
    for name in sorted(vary):
        kind, args = vary[name]
        vals = np.empty(len(rngs))
        for k, g in enumerate(rngs):
            if kind == "uniform":
                vals[k] = g.uniform(args[0], args[1])
            elif kind == "normal":
                vals[k] = g.normal(args[0], args[1])
            else:
                vals[k] = float(args[int(g.integers(0, len(args)))])
        out[name] = vals
    return out

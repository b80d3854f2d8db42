"""The Python closed loop of held control: one ordered list of stages over either plant.

:func:`run_held` flies a controller the compiled engine does not run (a user's, in Python) on the
plant of :func:`quadfl.sim.plant.build_plant` (MuJoCo or analytic, with or without the effect set).
Per physics step k: read the true state; set the wind (air velocity of the aerodynamics, gusts, and
the lumped drag force); the estimator (option: ``[realism.estimator]``); the delay line (option:
``[realism] latency``); at control steps the measurement noise and the controller, held over the
control period; the command check; the rotor limits; record; step the plant; the plant check.

The continuous mode of the analytic plant (``continuous=True``: the paper's law evaluated inside every
RK4 stage, no hold) is an option of the same loop, not a loop of its own: its plant and controller
stages are one object, :class:`ClosedLoopOde`, which integrates z = (x, u, u') with the law at each
stage and answers the loop's measure/step calls, so the loop's stage order, record, checks and
progress are the ones of held control. The compiled engine runs
the same stages and checks in its kernels (:mod:`quadfl.sim.engine`; same limit, same order, same
messages; ``tests/test_engine.py`` and ``tests/test_simulator.py`` check they agree).
"""

from __future__ import annotations

import math
from collections import deque

import mujoco
import numpy as np

from quadfl.errors import DivergenceError
from quadfl.model.params import QuadParams
from quadfl.model.rotor import commanded_rotor_speeds
from quadfl.model.state import QuadState
from quadfl.sim.plant import MujocoPlant, build_plant, plant_effects
from quadfl.sim.plant.noise import GUST_STREAM, MEASUREMENT_STREAM, GustStream, NoiseStream, add_noise, drag_force
from quadfl.trajectory.reference import ReferenceSample

__all__ = ["DIVERGENCE_LIMIT", "check_command", "check_plant", "run_held"]

DIVERGENCE_LIMIT = 1e6
"""A state component beyond this magnitude (m, m/s, rad, rad/s) counts as divergence."""


def _ref_at(ref: ReferenceSample, k: int) -> ReferenceSample:
    return ReferenceSample(position=ref.position[k], yaw=ref.yaw[k])


def _check_finite(t: float, x: np.ndarray) -> None:
    # NaN fails the comparison, so one reduction catches NaN, inf and runaway values.
    if not np.abs(x).max() <= DIVERGENCE_LIMIT:
        raise DivergenceError(
            f"diverged at t = {t:.4f} s: state left the finite range (|x| > {DIVERGENCE_LIMIT:g} or non-finite)", t=t
        )


def check_command(controller, t: float, forces) -> None:
    """Raise :class:`DivergenceError` if a command is not finite: it ends the run (as in the compiled
    engine) and never reaches the plant (MuJoCo would zero the controls and fly on)."""
    try:  # one scalar test per step; NaN and inf propagate through the sum
        if math.isfinite(forces[0] + forces[1] + forces[2] + forces[3]):
            return
    except (TypeError, IndexError, ValueError):
        pass
    if np.all(np.isfinite(np.asarray(forces, dtype=float))):
        return  # finite, only large enough for the sum to overflow (MuJoCo's BADCTRL check catches it)
    label = getattr(controller, "label", None) or getattr(controller, "name", type(controller).__name__)
    raise DivergenceError(f"controller {label} commanded non-finite rotor forces at t = {t:.4f} s", t=t)


def check_plant(plant, t: float) -> None:
    """Raise :class:`DivergenceError` if the plant's state after a step (ending at t) is not sane."""
    if isinstance(plant, MujocoPlant):
        if plant.data.warning[mujoco.mjtWarning.mjWARN_BADQACC].number:
            raise DivergenceError(f"diverged at t = {t:.4f} s: MuJoCo reported a bad acceleration", t=t)
        if plant.data.warning[mujoco.mjtWarning.mjWARN_BADCTRL].number:  # it zeroed the controls
            raise DivergenceError(
                f"diverged at t = {t:.4f} s: MuJoCo reported a bad control (NaN, inf or huge ctrl)", t=t
            )
        w = plant.data.warning
        if w[mujoco.mjtWarning.mjWARN_BADQPOS].number or w[mujoco.mjtWarning.mjWARN_BADQVEL].number:
            # MuJoCo reset the simulation (it would go on from rest)
            raise DivergenceError(f"diverged at t = {t:.4f} s: MuJoCo reported a bad position or velocity", t=t)
        _check_finite(t, plant.data.qvel)
        _check_finite(t, plant.data.qpos)
    else:
        _check_finite(t, plant.x)


def run_held(
    engine: str,
    controller,
    scenario,
    t_grid,
    ref,
    recorder,
    plant_params: QuadParams,
    pbar,
    extended: bool = True,
    continuous: bool = False,
    lost_track: float | None = None,
) -> None:
    """The closed loop (see the module docstring); fills ``recorder``.

    ``continuous``: the analytic plant's continuous mode (the paper's law ``controller``, no realism;
    :class:`ClosedLoopOde`), with ``lost_track`` [m] ending the run at the first step whose
    |p - p_r| exceeds it (held control checks it in :class:`~quadfl.control.loader.CheckedController`).

    ``extended`` (realism toggles, plant effects or a plant mismatch): the plant is built with
    ``plant_params``, the rotor lag and the effect set of the scenario, and the log adds
    ``applied_forces`` and ``saturated``; without it the plant is the vehicle's own, as in the paper's
    exact path. The log keeps the true state in ``position`` ... ``attitude_rate`` and adds
    ``rotor_speeds`` (a rotor model) and the ``estimate_*`` arrays (an estimator;
    :data:`quadfl.log.EFFECT_ARRAYS`).
    """
    if continuous:
        ode = ClosedLoopOde(controller, scenario, t_grid, ref, plant_params, lost_track)
        _steps(ode, _OdeLaw(ode), scenario, t_grid, ref, recorder, None, None, None, None, pbar, False)
        return
    r = scenario.realism
    n = len(t_grid) - 1
    dt = scenario.dt
    effects = plant_effects(scenario)
    # Rotors start at the controller's hover split (the paper's law starts at u = m g); a lagged rotor
    # holds that force at t = 0, a rotor model the speeds that give it. Controllers without a model use the plant's.
    forces0 = getattr(getattr(controller, "params", None), "hover_forces", plant_params.hover_forces)
    forces0 = np.asarray(forces0, float)
    plant = build_plant(scenario, engine, plant_params, extended, r.rotor_lag, effects)
    if effects is None:  # eq. (1) rotors (lag, limits), maybe with latency, ground effect or an estimator
        plant.reset(scenario.initial, forces0)
    else:
        plant.reset(scenario.initial, commanded_rotor_speeds(effects.rotor, forces0))  # the hover speeds
    noise = NoiseStream(r.seed, MEASUREMENT_STREAM, 12) if r.has_noise else None
    gusty = r.has_wind or r.gust_std > 0
    gust = GustStream(NoiseStream(r.seed, GUST_STREAM, 3), r.gust_std, dt, r.gust_time) if gusty else None
    estimator = None
    if r.estimator is not None:
        from quadfl.sim.plant.estimator import StateEstimator

        estimator = StateEstimator(r.imu, r.fix, r.estimator, dt, r.seed, scenario.initial, g=plant_params.g)
    a = recorder.arrays
    if extended:
        a["applied_forces"] = np.full((n + 1, 4), np.nan)
        a["saturated"] = np.zeros(n + 1, dtype=bool)
    if effects is not None:
        a["rotor_speeds"] = np.full((n + 1, 4), np.nan)
    if estimator is not None:
        for name in ("position", "velocity", "attitude", "attitude_rate"):
            a[f"estimate_{name}"] = np.full((n + 1, 3), np.nan)
    _steps(plant, controller, scenario, t_grid, ref, recorder, effects, noise, gust, estimator, pbar, extended)


def _steps(plant, controller, scenario, t_grid, ref, recorder, effects, noise, gust, estimator, pbar, extended) -> None:
    """:func:`run_held`'s steps."""
    r = scenario.realism
    n = len(t_grid) - 1
    dt = scenario.dt
    every = r.control_every(dt)
    control_dt = every * dt
    a = recorder.arrays
    wind0 = np.asarray(r.wind_velocity, float)
    delay = r.latency_steps(dt)
    line: deque[QuadState] = deque(maxlen=delay + 1)
    bounds = r.limit_bounds()
    f_lo, f_hi = effects.rotor.thrust_limits if effects is not None else (-np.inf, np.inf)
    out = None
    wind = wind0.copy()
    for k in range(n + 1):
        t = t_grid[k]
        state = plant.measure()
        if gust is not None:
            wind = wind0 + gust.value
        plant.set_wind(wind)
        if r.drag > 0:
            plant.external_force = drag_force(state.velocity, wind, r.drag)
        seen = state
        if estimator is not None:
            seen = estimator.update(k, state, plant.specific_force_B())
            a["estimate_position"][k] = seen.position
            a["estimate_velocity"][k] = seen.velocity
            a["estimate_attitude"][k] = seen.attitude
            a["estimate_attitude_rate"][k] = seen.attitude_rate
        line.append(seen)
        seen = line[0]  # the entry `delay` steps old (the initial one until then)
        if k % every == 0:
            measured = add_noise(seen, noise.next(), r.noise_std) if noise is not None else seen
            out = controller.step(t, measured, _ref_at(ref, k), control_dt)
            check_command(controller, t, out.rotor_forces)
        assert out is not None  # k = 0 is a control step
        forces = np.asarray(out.rotor_forces, float)
        clipped = forces if bounds is None else np.clip(forces, bounds[0], bounds[1])
        if extended:
            a["saturated"][k] = bool(np.any(clipped != forces) or np.any(clipped < f_lo) or np.any(clipped > f_hi))
        if gust is not None:
            gust.advance()
        recorder.record(k, t, state, out, ref.position[k, 0], ref.yaw[k, 0])
        if extended:
            a["applied_forces"][k] = clipped if effects is None and r.rotor_lag <= 0 else plant.applied_forces
        if effects is not None:
            a["rotor_speeds"][k] = plant.rotor_speeds
        if k == n:
            break
        plant.step(clipped)
        check_plant(plant, t_grid[k + 1])
        if pbar is not None and k % 1000 == 999:
            pbar.update(1000)


class ClosedLoopOde:
    """The continuous mode's plant and controller stages in one: z = (x, u, u') (14,) integrated by RK4
    over each physics step with the paper's law evaluated at every stage (the reference at t, t + dt/2
    and t + dt; u'' = v_u of the law), so nothing is held.

    It is the loop's plant (``measure``, ``set_wind``: no wind in this mode, ``step``: the RK4 step,
    whose command is the law's own output at the step's start, and ``x``: the state
    :func:`check_plant` checks, all of z), and :meth:`control` is the loop's controller stage (the law
    at the step's start). The dynamic extension starts where the controller's reset put it (hover for the
    paper's law)."""

    external_force = None

    def __init__(self, controller, scenario, t_grid, ref, params: QuadParams, lost_track: float | None = None):
        from quadfl.control.paper import describe_singularity, feedback_linearization_law
        from quadfl.errors import SingularityError
        from quadfl.model.dynamics import state_derivative

        self.inner = controller
        dt = scenario.dt
        ref_half = scenario.reference.sample(t_grid[:-1] + 0.5 * dt)
        gains, ctrl_params = controller.gains, controller.params  # its (nominal) model; ``params``: the plant's
        self._k = 0
        self.z = np.concatenate(
            [scenario.initial.as_vector(), [float(controller.thrust), float(controller.thrust_rate)]]
        )

        def law(t: float, z: np.ndarray, r: ReferenceSample):
            state = QuadState.from_vector(z[:12])
            out = feedback_linearization_law(
                state, z[12], z[13], r, gains, ctrl_params, thrust_model=controller.thrust_model
            )
            if out.singular:
                raise SingularityError(describe_singularity(t, state, z[12]), t=t)
            check_command(controller, t, out.rotor_forces)  # as held control: a non-finite force ends the run
            return out

        def f(t: float, z: np.ndarray, r: ReferenceSample) -> np.ndarray:
            out = law(t, z, r)
            dz = np.empty(14)
            wrench = params.wrench(out.rotor_forces)
            dz[:12] = state_derivative(z[:12], wrench[0], wrench[1:], params)
            dz[12] = z[13]
            dz[13] = out.thrust_accel
            return dz

        def rk4(k: int, z: np.ndarray) -> np.ndarray:
            t = t_grid[k]
            r0, rh, r1 = _ref_at(ref, k), _ref_at(ref_half, k), _ref_at(ref, k + 1)
            k1 = f(t, z, r0)
            k2 = f(t + 0.5 * dt, z + 0.5 * dt * k1, rh)
            k3 = f(t + 0.5 * dt, z + 0.5 * dt * k2, rh)
            k4 = f(t + dt, z + dt * k3, r1)
            return z + (dt / 6.0) * (k1 + 2.0 * k2 + 2.0 * k3 + k4)

        self._law, self._rk4, self._ref, self._lost = law, rk4, ref, lost_track

    @property
    def x(self) -> np.ndarray:
        return self.z

    def measure(self) -> QuadState:
        return QuadState.from_vector(self.z[:12])

    def set_wind(self, wind: np.ndarray) -> None:
        pass

    def step(self, command: np.ndarray) -> None:
        """One RK4 step of z (``command``, the law's output at the step's start, is re-evaluated in it)."""
        self.z = self._rk4(self._k, self.z)
        self._k += 1

    def control(self, t: float, state: QuadState, r: ReferenceSample, control_dt: float):
        """The law at the step's start, after the lost-track check (``state`` is z's)."""
        if self._lost is not None:
            e = self.z[:3] - self._ref.position[self._k, 0]
            err = float(np.sqrt(e @ e))
            if not err <= self._lost:
                raise DivergenceError(f"lost track at t = {t:.4f} s: |p - p_r| = {err:.3g} m > {self._lost:g} m", t=t)
        return self._law(t, self.z, r)


class _OdeLaw:
    """:class:`ClosedLoopOde`'s controller stage, named as the controller it evaluates."""

    def __init__(self, ode: ClosedLoopOde):
        inner = ode.inner
        self.label = getattr(inner, "label", None)
        self.name = getattr(inner, "name", type(inner).__name__)
        self.step = ode.control

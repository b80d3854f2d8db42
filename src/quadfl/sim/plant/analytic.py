"""The analytic plant: eqs. (3)-(4) by RK4 in the compiled kernel, with rotor lag or the effect set."""

from __future__ import annotations

import numpy as np

from quadfl.model.params import QuadParams
from quadfl.model.state import QuadState
from quadfl.sim.plant.base import PlantEffects, ideal_specific_force_B, specific_force_B

__all__ = ["AnalyticPlant"]


class _CompiledStep:
    """One RK4 step of the analytic plant in the compiled kernel: z = (x, rotor forces with lag)."""

    def __init__(self, dt: float, params: QuadParams, rotor_lag: float):
        from quadfl.control.gains import CG1
        from quadfl.sim.engine import kernels as K
        from quadfl.sim.engine import make_config, vehicle_vector
        from quadfl.sim.engine.cache import load

        self._cfg = make_config(
            dt=dt, every=1, law=K.LAW_PAPER, params=params, gains=CG1, plant_vehicle=vehicle_vector(params),
            rotor_lag=rotor_lag,
        )  # fmt: skip
        self._z = np.zeros(16)
        self._f = np.zeros(4)
        self._fext = np.zeros(3)
        self._scratch = np.zeros(96)
        self._kern = load().analytic_plant_step

    def __call__(self, x: np.ndarray, rotor, forces, fext_per_mass) -> np.ndarray:
        z = self._z
        z[:12] = x
        if rotor is not None:
            z[12:] = rotor
        self._f[:] = forces
        if fext_per_mass is None:
            self._fext[:] = 0.0
        else:
            self._fext[:] = fext_per_mass
        self._kern(z, self._f, self._fext, self._cfg, self._scratch)
        return z


class AnalyticPlant:
    """Eqs. (3)-(4) integrated by fixed-step RK4 with the rotor forces held over each step, with the
    realism toggles that make sense for the analytic model.

    * rotor lag (``rotor_lag`` [s] > 0): the state carries the rotor forces f (4,),
      f' = (f_cmd - f) / tau_m, integrated in the same RK4 as the body (as MuJoCo's
      ``dyntype="filter"``); ``rotor_lag=0`` applies f_cmd directly;
    * an external world-frame force on the centre of mass [N] (``external_force``, wind drag), held
      over the step, as MuJoCo's ``xfrc_applied``;
    * the effect set ``effects`` (:class:`PlantEffects`): RK4 on z = (x, omega) under the rotors' and
      the air's wrench (:func:`effects_wrench`, with the ground-effect gain) evaluated in every stage,
      omega' = (omega_cmd - omega) / tau_m; ``step(rotor_forces)`` maps the commanded forces to
      omega_cmd (:func:`~quadfl.model.rotor.commanded_rotor_speeds`) and holds it and the wind
      (:meth:`set_wind`) over the step.

    The step is the compiled engine's (:func:`quadfl.sim.engine.plant.analytic_plant_step`, with effects
    :func:`quadfl.sim.engine.plant.effects_plant_step`), so a Python loop over this plant and the compiled
    loops integrate the very same arithmetic."""

    def __init__(self, dt: float, params: QuadParams, rotor_lag: float = 0.0, effects: PlantEffects | None = None):
        if effects is not None and rotor_lag > 0:
            raise ValueError("a plant with a rotor model takes its lag from it (tau_m), not rotor_lag")
        self.dt = dt
        self.params = params
        self.rotor_lag = rotor_lag
        self.effects = effects
        self.x = np.zeros(12)
        self.rotor = np.zeros(4)  # the lagged rotor forces [N]
        self._omega = np.zeros(4)  # the rotor speeds [rad/s] (with effects)
        self.external_force = np.zeros(3)
        self.wind_W = np.zeros(3)
        self._last = np.zeros(4)  # the forces of the last step (without lag: what the rotors apply)
        self._step: _CompiledStep | None = None
        self._kernel = None  # the effects step (with effects)
        self._cfg = np.zeros(0)
        self._scratch = np.zeros(96)

    def reset(self, state: QuadState, rotor: np.ndarray | None = None) -> None:
        """Start at ``state`` with the rotors' state ``rotor``: the (lagged) forces [N] (default the
        hover split), or with effects the rotor speeds [rad/s] (required; the wind is zeroed)."""
        self.x = state.as_vector().astype(float)
        self.external_force = np.zeros(3)
        if self.effects is not None:
            assert rotor is not None, "a rotor-speed plant starts at given rotor speeds"
            self._omega = np.asarray(rotor, float).copy()
            self.wind_W = np.zeros(3)
            return
        self.rotor = self.params.hover_forces if rotor is None else np.asarray(rotor, float).copy()
        self._last = np.asarray(self.rotor, float).copy()

    def set_wind(self, wind_W: np.ndarray) -> None:
        """The air's velocity [m/s], world frame (read by the aerodynamics of ``effects`` only)."""
        self.wind_W = np.asarray(wind_W, float).copy() if self.effects is not None else np.asarray(wind_W, float)

    @property
    def rotor_speeds(self) -> np.ndarray | None:
        """The rotor speeds omega [rad/s] with effects, else None."""
        return self._omega if self.effects is not None else None

    @property
    def applied_forces(self) -> np.ndarray:
        """The rotor forces [N] acting now: with effects k_eta omega_i^2 (before ground effect and
        lift), else the lagged rotor state, else the last step's command."""
        if self.effects is not None:
            return self.effects.rotor.k_eta * self._omega**2
        return np.asarray(self.rotor, float).copy() if self.rotor_lag > 0 else self._last

    def specific_force_B(self) -> np.ndarray:
        """What an ideal accelerometer at the COM reads [m/s^2], body frame (:func:`specific_force_B`
        with effects, else :func:`ideal_specific_force_B`)."""
        if self.effects is not None:
            return specific_force_B(self.params, self.effects, self.x, self._omega, self.wind_W, self.external_force)
        return ideal_specific_force_B(self.params, self.measure(), self.applied_forces, self.external_force)

    def measure(self) -> QuadState:
        return QuadState.from_vector(self.x.copy())

    def step(self, rotor_forces: np.ndarray) -> None:
        if self.effects is not None:
            self._step_effects(rotor_forces)
            return
        self._last = np.asarray(rotor_forces, float).copy()
        if self._step is None:
            self._step = _CompiledStep(self.dt, self.params, self.rotor_lag)
        fext = np.asarray(self.external_force, float) / self.params.mass
        z = self._step(self.x, self.rotor if self.rotor_lag > 0 else None, rotor_forces, fext)
        self.x = z[:12].copy()
        self.rotor = z[12:].copy()

    def _step_effects(self, rotor_forces: np.ndarray) -> None:
        """One RK4 step of z = (x, omega) in the compiled kernel, omega_cmd of the forces clipped to the
        rotors' thrust range (:func:`~quadfl.model.rotor.commanded_rotor_speeds`)."""
        effects = self.effects
        assert effects is not None
        if self._kernel is None:
            from quadfl.control.gains import CG1
            from quadfl.sim.engine import kernels as K
            from quadfl.sim.engine import make_config, vehicle_vector
            from quadfl.sim.engine.cache import load

            self._cfg = make_config(
                dt=self.dt, every=1, law=K.LAW_PAPER, params=self.params, gains=CG1,
                plant_vehicle=vehicle_vector(self.params), effects=effects, effects_params=self.params,
            )  # fmt: skip
            self._kernel = load().effects_plant_step
        f_min, f_max = effects.rotor.thrust_limits
        f_app = np.clip(np.asarray(rotor_forces, dtype=float), f_min, f_max)
        z = np.concatenate([self.x, self._omega])
        self._kernel(
            z, f_app, np.ascontiguousarray(self.wind_W, float), np.ascontiguousarray(self.external_force, float),
            self._cfg, self._scratch,
        )  # fmt: skip
        self.x, self._omega = z[:12], z[12:]

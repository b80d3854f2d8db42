"""A plant you can step: one vehicle (:class:`Simulator`) or N at once (:class:`BatchSimulator`, of
:mod:`quadfl.sim.run.batch.stepped`, re-exported here).

``simulate()`` flies a scenario from start to end with a controller it calls itself. These classes
hand the controller's seat to the caller: ``reset()`` returns what a controller would read at
t = 0, and each ``step(command)`` holds the command over one control period (``[realism]
control_dt``, else dt) and returns what the controller reads at the next control step. Everything
else is the scenario's, in the order of the closed loop: the latency's delay line, the measurement
noise, the state estimator (reading its IMU and fix), the rotor limits, rotor lag or rotor speeds,
aerodynamics, ground effect, wind and gusts, and the log (:class:`~quadfl.log.SimLog`).

The stages are the compiled engine's own kernels (:mod:`quadfl.sim.engine.stepping`) around the
plant's step (``mj_step`` on MuJoCo, ``mujoco.batch.Batch.step`` for N, the compiled RK4 of eqs.
(3)-(4) on the analytic plant): no physics runs in Python. A controller that steps a
:class:`Simulator` (reading the state it returns, the reference of :attr:`Simulator.reference`)
produces the log :func:`quadfl.sim.run.simulate.simulate` produces with that controller, bit for bit.

Commands (:meth:`Simulator.step`): a :class:`~quadfl.control.api.Command` (rotor forces f_1..f_4
[N], with the thrust, torque and thrust rate it logs), an array of four rotor forces [N], a
:class:`Wrench` (u [N], tau_B [N m], mapped through the inverse of eq. (1) of the scenario's
``[vehicle]``), or :class:`RotorSpeeds` (omega [rad/s], on a plant vehicle with a rotor model: flown
as the forces k_eta omega^2).
"""

from __future__ import annotations

from contextlib import ExitStack
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from quadfl.errors import ScenarioError
from quadfl.log import ExitStatus, SimLog
from quadfl.model.params import QuadParams
from quadfl.model.state import QuadState
from quadfl.scenario.format import ENGINES, Scenario
from quadfl.sim.engine import kernels as K
from quadfl.sim.run.batch.stepped import (
    BatchSimulator,
    RotorSpeeds,
    SimulatorError,
    Wrench,
    _Commands,
    _External,
    _failure_status,
    _kernels,
    _message,
    _state_of,
    _StateView,
    as_scenario,
)
from quadfl.trajectory.reference import ReferenceSample

__all__ = ["Simulator", "BatchSimulator", "Wrench", "RotorSpeeds", "SimulatorError", "as_scenario"]


def _callback_stack(effects) -> ExitStack:
    """What a simulator holds while it lives (the rotor-speed plant's passive-force callback is
    installed once per process when its model is built: nothing to hold)."""
    return ExitStack()


# ---- one vehicle ------------------------------------------------------------------------------------


class Simulator:
    """One vehicle of ``scenario`` stepped by the caller, one control period per :meth:`step`.

    Parameters
    ----------
    scenario : a :class:`~quadfl.scenario.format.Scenario`, a built-in scenario's name or a TOML path.
    engine : ``"mujoco"`` or ``"analytic"`` (default: the scenario's).
    plant_params : the plant's parameters where they differ from the plant vehicle's (model mismatch;
        :func:`quadfl.sim.run.batch.case` gives a batch simulation's).

    The run lasts the scenario's ``duration``: its n = duration / dt physics steps and n + 1 log rows.
    The step whose period reaches row n records it (the command logged, not flown) and ends the run
    (:attr:`done`); stepping on raises :class:`SimulatorError` until :meth:`reset`. A step that fails
    (a non-finite command, MuJoCo's warnings, a state beyond
    :data:`~quadfl.sim.run.simulate.DIVERGENCE_LIMIT`) ends the run too: :attr:`terminated`, with
    :attr:`status` and :attr:`message` as :func:`~quadfl.sim.run.simulate.simulate` reports them.

    Attributes
    ----------
    t : time [s] of the state the last call returned.
    control_dt : the period [s] one step holds its command over.
    """

    def __init__(
        self, scenario: Scenario | str | Path, engine: str | None = None, *, plant_params: QuadParams | None = None
    ):
        from quadfl.sim.engine import reference_table
        from quadfl.sim.plant import plant_effects
        from quadfl.sim.run.drivers import run_config
        from quadfl.sim.run.effects import uses_effects
        from quadfl.sim.run.simulate import check_run_memory

        sc = as_scenario(scenario)
        engine = engine or sc.engine
        if engine not in ENGINES:
            raise ScenarioError(f"engine: unknown engine {engine!r} (one of {', '.join(ENGINES)})")
        check_run_memory(sc)
        self.scenario, self.engine = sc, engine
        r = sc.realism
        self.dt = sc.dt
        self.every = r.control_every(sc.dt)
        self.control_dt = self.every * sc.dt
        self.n = sc.n_steps
        if plant_params is None and sc.plant is not None:
            plant_params = sc.plant.params
        self._mismatch = plant_params is not None
        self.params = sc.vehicle.params if plant_params is None else plant_params
        self.effects = plant_effects(sc)
        self.extended = r.active or self._mismatch or uses_effects(sc)
        self._estimated = r.estimator is not None
        self._cfg = run_config(
            sc,
            engine,
            self.params,
            self.effects,
            r,
            params=sc.vehicle.params,
            gains=sc.gains,
            estimated=self._estimated,
        )
        self._noisy = bool(self._cfg[K.C_NOISE] != 0.0)  # the state's sensor-side fields follow the noisy angles
        self._t_grid = np.arange(self.n + 1) * sc.dt
        self._ref = sc.reference.sample(self._t_grid)
        self._reft = reference_table(self._ref)
        self._commands = _Commands(sc.vehicle.params, self.effects.rotor if self.effects is not None else None)
        self._cmd = np.zeros(K.CMD_SIZE)
        self._meas = np.zeros(K.STATE_SIZE)
        self._log = np.full((self.n + 1, K.NCOL_EST if self._estimated else K.NCOL), np.nan)
        self._scratch = np.zeros(96)
        self._stack = _callback_stack(self.effects if engine == "mujoco" else None)
        self._plant = self._build_plant()
        self._kern = _kernels()
        self._io: tuple | None = None
        import mujoco

        self._mj_step = mujoco.mj_step
        self._k = 0
        self._rows = 0
        self._code = K.OK
        self._state: QuadState | None = None
        self._seed = r.seed

    # -- construction --------------------------------------------------------------------------------

    def _build_plant(self):
        sc = self.scenario
        if self.engine != "mujoco":
            return None
        from quadfl.sim.plant import build_plant

        return build_plant(sc, "mujoco", self.params, self.extended, sc.realism.rotor_lag, self.effects)

    def close(self) -> None:
        """Release the rotor-speed plant's passive-force callback (also when the simulator is collected)."""
        self._stack.close()

    def __del__(self) -> None:
        stack = getattr(self, "_stack", None)
        if stack is not None:
            stack.close()

    # -- the loop ------------------------------------------------------------------------------------

    def reset(
        self, seed: int | None = None, *, initial: QuadState | None = None, rotor_forces: npt.ArrayLike | None = None
    ) -> QuadState:
        """Start again at t = 0 and return what a controller reads there.

        ``seed``: the seed of the measurement-noise, gust and sensor streams (default the scenario's
        ``[realism] seed``); ``initial``: the initial state (default the scenario's); ``rotor_forces``:
        the rotor state at t = 0 with rotor lag or rotor speeds [N] (default the plant's hover split).
        """
        from quadfl.sim.engine import GUST_STREAM, MEASUREMENT_STREAM, noise_table, work_size
        from quadfl.sim.plant.estimator import EstimatorSetup

        sc, r, cfg = self.scenario, self.scenario.realism, self._cfg
        self._seed = r.seed if seed is None else int(seed)
        init = sc.initial if initial is None else initial
        rotor0 = self.params.hover_forces if rotor_forces is None else np.asarray(rotor_forces, float)
        n, every = self.n, self.every
        self._noise = (
            noise_table(self._seed, MEASUREMENT_STREAM, 12, n // every + 1) if r.has_noise else np.zeros((1, 12))
        )
        self._gust = noise_table(self._seed, GUST_STREAM, 3, n + 2) if cfg[K.C_WIND] != 0.0 else np.zeros((1, 3))
        base = work_size(r.latency_steps(sc.dt), n)
        est = EstimatorSetup(r, sc.dt, self.params.g, init, self._seed, n) if self._estimated else None
        self._wk = wk = np.zeros(base + (est.size if est is not None else 0))
        if est is not None:
            est.attach(cfg, wk, base)
        wk[K.W_FAPP : K.W_FAPP + 4] = rotor0  # the forces applied before step 0 (the accelerometer's at k = 0)
        wk[K.W_YAW] = float(np.asarray(init.attitude, float)[2])
        self._log[:] = np.nan
        self._k, self._rows, self._code, self._message = 0, 0, K.OK, ""
        kern = _kernels()
        if self.engine == "mujoco":
            plant = self._plant
            if self.effects is not None:
                from quadfl.model.rotor import commanded_rotor_speeds

                plant.reset(init, commanded_rotor_speeds(self.effects.rotor, rotor0))
            else:
                plant.reset(init)
                if r.rotor_lag > 0:
                    plant.data.act[:] = rotor0
            com = plant.params.com if self.effects is not None else getattr(plant, "com_B", None)
            if com is not None and np.any(np.asarray(com) != 0.0):
                cfg[K.C_PVEH + K.V_COM : K.C_PVEH + K.V_COM + 3] = np.asarray(com, float)
                cfg[K.C_COM] = 1.0
            else:
                cfg[K.C_COM] = 0.0
            d = plant.data
            self._m, self._d = plant.model, d
            air = np.zeros(0)
            if self.effects is not None:
                from quadfl.sim.plant import mujoco_effects as E

                air = d.userdata[E.wind_slice(plant.model)]
            self._io = (d.qpos, d.qvel, d.warning.number, d.ctrl, d.act, d.xfrc_applied[int(plant.body_id)], air)
            qpos, qvel, warn = self._io[:3]
            self._fast = (
                kern.mujoco_act, kern.mujoco_observe, kern.mujoco_between, self._mj_step, plant.model, d,
                *self._io, cfg, wk, self._reft, self._noise, self._gust, self._log, self._meas, self.every,
            )  # fmt: skip
            code = kern.mujoco_observe(0, qpos, qvel, d.act, warn, cfg, wk, self._noise, self._gust, self._meas)
        else:
            z = wk[K.W_X : K.W_X + 16]
            z[:12] = init.as_vector()
            if self.effects is not None:
                from quadfl.model.rotor import commanded_rotor_speeds

                z[12:] = commanded_rotor_speeds(self.effects.rotor, rotor0)
            else:
                z[12:] = rotor0
            code = kern.analytic_observe(0, cfg, wk, self._noise, self._gust, self._meas)
        assert code == K.OK  # the state at t = 0 is the scenario's (checked finite)
        self._state = _state_of(self._meas, self._noisy)
        return self._state

    @property
    def t(self) -> float:
        """Time [s] of the state the last :meth:`reset` or :meth:`step` returned."""
        return min(self._k, self.n) * self.dt

    @property
    def done(self) -> bool:
        """Whether the run is over: its last row recorded, or a step failed (:attr:`terminated`)."""
        return self._k > self.n or self._code != K.OK

    @property
    def terminated(self) -> bool:
        """Whether a step failed (non-finite command or state, MuJoCo's warnings)."""
        return self._code != K.OK

    @property
    def status(self) -> ExitStatus:
        if self._code != K.OK:
            return _failure_status(self._code)
        return ExitStatus.COMPLETED if self._k > self.n else ExitStatus.INTERRUPTED

    @property
    def message(self) -> str:
        return self._message

    @property
    def reference(self) -> ReferenceSample:
        """The reference at :attr:`t`: p_r and its derivatives (5, 3), psi_r and two derivatives (3,)."""
        k = min(self._k, self.n)
        return ReferenceSample(position=self._ref.position[k], yaw=self._ref.yaw[k])

    def step(self, command: Any) -> QuadState:
        """Hold ``command`` over one control period; return the state a controller reads at the next
        control step (the last one's where the period reached the end of the run or failed)."""
        if self._state is None:
            raise SimulatorError("call reset() before step()")
        k, n = self._k, self.n
        if k > n or self._code:
            raise SimulatorError(f"the run is over ({self.status.value} at t = {self.t:.4f} s): call reset()")
        cmd = self._cmd
        if type(command) is np.ndarray and command.shape == (4,):  # rotor forces, the common case, quickly
            cmd[0:4] = command
            cmd[9] = 1.0  # the kernel derives (u, tau_B) of eq. (1)
        else:
            self._commands.fill(cmd, command)
        if self._io is not None:  # MuJoCo: the arguments packed once per reset
            (act_k, observe_k, between_k, mj_step, m, d, qpos, qvel, warn, ctrl, act, xfrc, air, cfg, wk, reft,
             noise, gust, log, meas, every) = self._fast  # fmt: skip
            code = act_k(k, cmd, ctrl, act, xfrc, air, cfg, wk, reft, gust, log[k])
            while code == 0:  # K.OK
                if k == n:
                    k += 1
                    break
                mj_step(m, d)
                k += 1
                if k % every == 0:
                    code = observe_k(k, qpos, qvel, act, warn, cfg, wk, noise, gust, meas)
                    break
                code = between_k(k, qpos, qvel, warn, cmd, ctrl, act, xfrc, air, cfg, wk, reft, noise, gust, log[k])
        else:
            cfg, wk, meas = self._cfg, self._wk, self._meas
            code = self._kern.analytic_period(
                k, n, cmd, cfg, wk, self._reft, self._noise, self._gust, self._log, True, self._scratch, meas
            )
            k = int(wk[K.W_STOP])
        self._k = k
        self._rows = k if k <= n else n + 1
        if code:
            self._code = code
            self._message = _message(code, float(self._t_grid[min(k, n)]), cfg, wk)
            return self._state
        if k <= n:
            st = object.__new__(_StateView)  # _state_of, inline
            st.__dict__["_buf"] = meas.copy()
            if self._noisy:
                st.__dict__["_noisy"] = True
            self._state = st
        return self._state

    def log(self, controller=None) -> SimLog:
        """The :class:`~quadfl.log.SimLog` recorded so far (status ``completed`` once :attr:`done`,
        ``interrupted`` before, ``diverged`` after a failure), its metadata naming ``controller``
        (default "external"), as :func:`quadfl.sim.run.simulate.simulate` writes it."""
        from quadfl.sim.engine import log_arrays
        from quadfl.sim.run.simulate import first_nonfinite_row, hover_shortfall, run_metadata

        rows = self._rows
        arrays = log_arrays(self._log, rows, self.extended, self.effects is not None)
        status, message = self.status, self._message
        if status is ExitStatus.INTERRUPTED:
            message = f"stepped to t = {self.t:.4f} s of {self.scenario.duration:g} s"
        bad = first_nonfinite_row(arrays) if status is ExitStatus.COMPLETED else None
        if bad is not None:
            row, name = bad
            who = "the state" if name in ("position", "velocity", "attitude", "attitude_rate") else "the command"
            status = ExitStatus.DIVERGED
            message = f"non-finite {name} at t = {float(arrays['t'][row]):.4f} s ({who} gave NaN or inf); the log ends before it"
            arrays = {k: v[:row] for k, v in arrays.items()}
        if status in (ExitStatus.DIVERGED, ExitStatus.SINGULAR):
            why = hover_shortfall(self.scenario, self.params)
            if why:
                message = f"{message}; {why}"
        md = run_metadata(
            self.scenario,
            self.engine,
            "held",
            _External() if controller is None else controller,
            self.scenario.vehicle.params,
            self.params,
            self.extended,
            status,
            message,
        )
        return SimLog(arrays=arrays, metadata=md)

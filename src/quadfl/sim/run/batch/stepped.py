"""N vehicles stepped by the caller (:class:`BatchSimulator`), and what both stepped simulators share.

:class:`BatchSimulator` holds N vehicles of a scenario on one ``mujoco.batch.Batch`` (or N compiled
RK4 plants): ``reset()`` returns what a controller reads at t = 0 on every lane and each
``step(commands)`` holds (N, 4) rotor commands over one control period. The batch's drivers
(:mod:`quadfl.sim.run.batch.driver`) and :class:`quadfl.sim.run.simulator.Simulator` share the rest of
this module: the commands (:class:`Wrench`, :class:`RotorSpeeds`, a Command or rotor forces into the
kernels' command rows), the states handed back (views of the kernels' state vectors) and
:class:`SimulatorError`.

The stages are the compiled engine's own kernels (:mod:`quadfl.sim.engine.stepping`) around
``Batch.step``: no physics runs in Python, and lane i equals a single
:class:`~quadfl.sim.run.simulator.Simulator` of its case bit for bit.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from contextlib import ExitStack
from dataclasses import dataclass
from pathlib import Path
from types import SimpleNamespace
from typing import Any

import numpy as np
import numpy.typing as npt

from quadfl.errors import QuadflError, ScenarioError
from quadfl.log import ExitStatus, SimLog
from quadfl.model.params import QuadParams
from quadfl.model.state import QuadState
from quadfl.scenario.format import ENGINES, Scenario
from quadfl.sim.engine import kernels as K

__all__ = ["BatchSimulator", "Wrench", "RotorSpeeds", "SimulatorError", "as_scenario"]


class SimulatorError(QuadflError):
    """A simulator stepped past its end or after a failure (reset it), or given a command it cannot fly."""


@dataclass(frozen=True)
class Wrench:
    """A command as total thrust u [N] along the body z axis and body torque tau_B (3,) [N m] (eq. 1)."""

    thrust: float
    torque: npt.ArrayLike


@dataclass(frozen=True)
class RotorSpeeds:
    """A command as rotor speeds omega_1..omega_4 [rad/s] (a plant vehicle with ``[vehicle.rotor]``)."""

    omega: npt.ArrayLike


def as_scenario(scenario: Scenario | str | Path) -> Scenario:
    """A loaded :class:`~quadfl.scenario.format.Scenario`, a built-in scenario's name, or a TOML file's path."""
    if isinstance(scenario, Scenario):
        return scenario
    from quadfl.scenario.format import load_scenario

    return load_scenario(scenario)


class _External:
    """The controller a simulator's log names: the program that stepped it."""

    name = "external"


# ---- what both classes share ----------------------------------------------------------------------


def _kernels():
    from quadfl.sim.engine.cache import load

    return load()


def _failure_status(code: int) -> ExitStatus:
    return ExitStatus.SINGULAR if code == K.SINGULAR else ExitStatus.DIVERGED


def _message(code: int, t: float, cfg: np.ndarray, wk: np.ndarray) -> str:
    """The message :func:`quadfl.sim.run.simulate.simulate` gives for an exit code at time t [s]."""
    from quadfl.sim.engine import failure

    return str(failure(code, t, wk, cfg, "external"))


_FIELDS = {
    "position": (K.S_P, 3),
    "velocity": (K.S_V, 3),
    "attitude": (K.S_A, 3),
    "attitude_rate": (K.S_AD, 3),
    "rotation": (K.S_R, 9),
    "quaternion": (K.S_Q, 4),
    "body_rate": (K.S_W, 3),
}


class _StateView(QuadState):
    """A :class:`~quadfl.model.state.QuadState` over a copy of a kernel state vector (STATE_SIZE, or
    (N, STATE_SIZE)): each field (the sensor-side rotation, quaternion and body rate included) is a
    view of it, made when first read, so a step returns its state without building seven arrays a
    caller may not read. Under measurement noise (``_noisy``) the rotation, quaternion and body rate
    follow from the noisy Euler angles and rates instead, as :func:`quadfl.sim.plant.noise.add_noise`'s
    state of a Python loop gives them."""

    def __getattr__(self, name: str) -> np.ndarray:
        where = _FIELDS.get(name)
        buf = self.__dict__.get("_buf")
        if where is None or buf is None:  # not a field, or made by the constructor (dataclasses.replace)
            return QuadState.__getattr__(self, name)
        if where[0] >= K.S_R and self.__dict__.get("_noisy"):  # rotation, quaternion, body rate
            return QuadState.__getattr__(self, name)
        o, size = where
        value = buf[..., o : o + size]
        if name == "rotation":
            value = value.reshape(*buf.shape[:-1], 3, 3)
        self.__dict__[name] = value
        return value

    def __reduce__(self):
        return (
            QuadState.measured,
            tuple(getattr(self, f) for f in _FIELDS)[:4],
            {f: getattr(self, f) for f in ("rotation", "quaternion", "body_rate")},
        )


def _state_of(buf: np.ndarray, noisy: bool = False) -> QuadState:
    """A QuadState over a copy of a state vector (STATE_SIZE or (N, STATE_SIZE)), its fields views
    made on first use (:class:`_StateView`): about a microsecond, where QuadState's constructor
    costs a microsecond per field. ``noisy``: the state carries measurement noise."""
    st = object.__new__(_StateView)
    d = st.__dict__
    d["_buf"] = buf.copy()
    if noisy:
        d["_noisy"] = True
    return st


class _Commands:
    """Commands to the kernels' rows (:data:`quadfl.sim.engine.stepping.CMD_SIZE`: f (4), tau_B (3), u, u')."""

    def __init__(self, params: QuadParams, rotor):
        self.params = params
        self.rotor = rotor
        self.mixer = np.asarray(params.mixer, float)
        self._B = self.mixer.tolist()

    def fill(self, row: np.ndarray, command) -> None:
        """One command into ``row`` (9,) or N commands into rows (N, 9)."""
        if type(command) is np.ndarray and command.shape == (4,) and row.ndim == 1:  # the common case, quickly
            row[0:4] = command
            row[9] = 1.0  # the kernel derives (u, tau_B) = B f (eq. 1) in this order
            return
        row[..., 9] = 0.0
        forces = getattr(command, "rotor_forces", None)
        if forces is not None:  # a Command (or the paper's ControlOutput)
            row[..., 0:4] = forces
            row[..., 4:7] = command.torque
            row[..., 7] = command.thrust
            row[..., 8] = getattr(command, "thrust_rate", math.nan)
            return
        if isinstance(command, Wrench):
            u = np.asarray(command.thrust, float)
            tau = np.asarray(command.torque, float)
            row[..., 0:4] = (
                self.params.rotor_forces(u, tau)
                if u.ndim == 0
                else np.stack([self.params.rotor_forces(a, b) for a, b in zip(u, tau)])
            )
            row[..., 4:7] = tau
            row[..., 7] = u
            row[..., 8] = math.nan
            return
        if isinstance(command, RotorSpeeds):
            if self.rotor is None:
                raise SimulatorError("a RotorSpeeds command needs a plant vehicle with a rotor model ([vehicle.rotor])")
            omega = np.asarray(command.omega, float)
            forces = self.rotor.k_eta * omega * omega
        else:
            forces = np.asarray(command, float)
        if forces.shape[-1:] != (4,) or forces.shape[:-1] != row.shape[:-1]:
            raise SimulatorError(f"a command of rotor forces has shape {row.shape[:-1] + (4,)}, got {forces.shape}")
        row[..., 0:4] = forces
        B = self.mixer  # (u, tau_B) of eq. (1), logged: element by element, one order for 1 and N vehicles
        with np.errstate(all="ignore"):  # a non-finite command is refused by the kernel, not here
            for r in range(4):
                w = (
                    B[r, 0] * forces[..., 0]
                    + B[r, 1] * forces[..., 1]
                    + B[r, 2] * forces[..., 2]
                    + B[r, 3] * forces[..., 3]
                )
                row[..., 7 if r == 0 else 3 + r] = w
        row[..., 8] = math.nan


# ---- N vehicles -------------------------------------------------------------------------------------


class BatchSimulator:
    """N vehicles of ``scenario`` stepped together by the caller: (N, 4) rotor forces per :meth:`step`.

    Parameters
    ----------
    scenario : as :class:`~quadfl.sim.run.simulator.Simulator`'s.
    n : the number of vehicles ("lanes").
    overrides : name (one of :data:`quadfl.sim.run.batch.PARAMETERS`) -> (N,) per-lane values (initial
        state, plant parameters, realism), as :func:`quadfl.sim.run.batch.simulate_batch` takes them.
    engine : ``"mujoco"`` (a ``mujoco.batch.Batch`` of N simulations on ``nthread`` threads) or
        ``"analytic"`` (the compiled RK4, one lane after another).
    record : keep each lane's full log (memory: N x (n + 1) x 35 floats) for :meth:`log`.
    rotor_forces : the rotor state at t = 0 with rotor lag, (4,) or (N, 4) [N] (default each lane's
        plant's hover split; a batch driver gives its controller model's, as ``simulate()`` does).
    on_row : (MuJoCo) called after each physics step's log row is written (row ``t / dt`` of every live lane,
        or row 0 without ``record``), with the mask (N,) of the lanes that recorded it: a driver's
        online figures (:mod:`quadfl.sim.run.batch.driver`).

    Lane i equals ``Simulator(*quadfl.sim.run.batch.case(scenario, overrides, i))`` stepped with the same
    commands, bit for bit. Each lane runs its own clock (:attr:`t`); a lane ends when it fails
    (:attr:`terminated`, with :attr:`diverged`, :attr:`nonfinite` and :attr:`singular` saying why)
    or records its last row (:attr:`truncated`); ended lanes are no longer stepped (their commands
    ignored, their state frozen) until :meth:`reset` restarts them.
    """

    def __init__(
        self,
        scenario: Scenario | str | Path,
        n: int,
        overrides: dict | None = None,
        engine: str = "mujoco",
        *,
        nthread: int = 2,
        record: bool = False,
        rotor_forces: npt.ArrayLike | None = None,
        on_row: Callable[[np.ndarray], None] | None = None,
    ):
        from quadfl.sim.engine import _batch_configs, reference_table
        from quadfl.sim.plant import plant_effects
        from quadfl.sim.run.batch.overrides import check_overrides, per_simulation_inputs
        from quadfl.sim.run.effects import uses_effects

        sc = as_scenario(scenario)
        if engine not in ENGINES:
            raise ScenarioError(f"engine: unknown engine {engine!r} (one of {', '.join(ENGINES)})")
        self.scenario, self.engine, self.n = sc, engine, int(n)
        self.ov = check_overrides(overrides or {}, self.n, dt=sc.dt)
        self.steps = sc.n_steps
        self.dt = sc.dt
        self.every = sc.realism.control_every(sc.dt)
        self.control_dt = self.every * sc.dt
        self.record = bool(record)
        self.inputs = inputs = per_simulation_inputs(sc, self.ov, self.n, sc.plant_vehicle.params)
        self.effects = plant_effects(sc)
        self._full = self.record
        n_ = self.n
        if engine == "mujoco":
            holder = SimpleNamespace(params=sc.vehicle.params, gains=sc.gains)
            sims = [(K.LAW_PAPER, holder, None, "external", np.zeros(K.LGAINS_SIZE))] * n_
            self._cfg = _batch_configs(sc, inputs, sims, n_, self.every)
        else:
            self._cfg = self._analytic_configs()
        self.extended = sc.realism.active or sc.plant is not None or uses_effects(sc) or bool(self.ov)
        self._reft = reference_table(sc.reference.sample(np.arange(self.steps + 1) * sc.dt))
        delay = int(self._cfg[:, K.C_DELAY].max()) if n_ else 0
        from quadfl.sim.engine import check_delay_memory, work_size

        check_delay_memory(delay, self.steps, n_, sc.dt)
        self._base = work_size(delay, self.steps)
        self._est = None
        if sc.realism.estimator is not None:  # each lane's estimator block, its streams refilled as it reads
            from quadfl.sim.plant.estimator import EstimatorStreams
            from quadfl.sim.run.drivers import _batch_estimators

            self._est = _batch_estimators(sc, inputs, self._cfg, n_, slots=self._est_slots())
        self._wk = np.zeros((n_, self._base + (self._est[0].size if self._est else 0)))
        self._est_streams = None
        if self._est:
            for i, setup in enumerate(self._est):
                setup.attach(self._cfg[i], self._wk[i], self._base)
            self._est_streams = EstimatorStreams(self._est, self._wk, self._base, self._est_slots())
        self._log = np.full((n_, self.steps + 1 if self._full else 1, K.NCOL_EST if self._est else K.NCOL), np.nan)
        self._cmd = np.zeros((n_, K.CMD_SIZE))
        self._meas = np.zeros((n_, K.STATE_SIZE))
        self._ks = np.zeros(n_, dtype=np.int64)
        self._alive = np.zeros(n_, dtype=np.bool_)
        self._codes = np.zeros(n_, dtype=np.int64)
        self._seeds = np.asarray(inputs["seeds"], dtype=np.int64).copy()
        self._scratch = np.zeros(96)
        self._commands = _Commands(sc.vehicle.params, self.effects.rotor if self.effects is not None else None)
        self._noise_on = bool(np.any(self._cfg[:, K.C_NOISE] != 0.0))
        self._gust_on = bool(np.any(self._cfg[:, K.C_WIND] != 0.0))
        full_tables = self.steps if engine != "mujoco" else None
        self._streams = _LaneStreams(self._seeds, self._noise_on, self._gust_on, self.every, full_tables)
        self._stack = ExitStack()
        self._b = None
        self._on_row = on_row
        self._kern = _kernels()
        self._fshape = (self.n, 4)
        if engine == "mujoco":
            self._build_batch(nthread, rotor_forces)
        self.reset()

    def _est_slots(self) -> int:
        """Blocks in a lane's sensor tables: a MuJoCo lane reads one row a call, an analytic lane up to
        a control period's (one kernel call a period)."""
        return 2 if self.engine == "mujoco" else 2 + -(-self.every // K.EST_BLOCK)

    def _analytic_configs(self) -> np.ndarray:
        """Each lane's configuration for the analytic plant (its case's, as a single Simulator's)."""
        from quadfl.sim.plant import plant_effects
        from quadfl.sim.run.batch.overrides import case
        from quadfl.sim.run.drivers import run_config

        rows = np.empty((self.n, K.CFG_SIZE))
        for i in range(self.n):
            sc, plant = case(self.scenario, self.ov, i)
            params = plant if plant is not None else (sc.plant.params if sc.plant is not None else sc.vehicle.params)
            rows[i] = run_config(
                sc, "analytic", params, plant_effects(sc), sc.realism, params=sc.vehicle.params, gains=sc.gains
            )
        return rows

    def _build_batch(self, nthread: int, rotor_forces: npt.ArrayLike | None) -> None:
        from quadfl.sim.run.batch.physics import build_batch

        sc, inputs = self.scenario, self.inputs
        if inputs.get("effects") is not None:
            from quadfl.sim.plant import mujoco_effects

            mujoco_effects.install_callback()  # one line where it is unavailable
        self._rotor0 = np.broadcast_to(sc.plant_vehicle.params.hover_forces, (self.n, 4)).copy()
        if "plant" in inputs and inputs["plant"] is not None:
            self._rotor0 = np.array([self._lane_params(i).hover_forces for i in range(self.n)])
        if rotor_forces is not None:
            self._rotor0 = np.broadcast_to(np.asarray(rotor_forces, float), (self.n, 4)).copy()
        from quadfl.sim.run.batch.lanes import lane_slices, slice_inputs

        # Lanes in groups, each on its own Batch (one thread) stepped on its own thread, where there are
        # threads and simulations enough (the compiled batch's lanes, lane_slices): one group's kernels
        # then run while the others' physics does. One Batch on nthread threads otherwise, and for a
        # driver's on_row or an estimator (their streams and figures are the whole batch's).
        groups = [slice(0, self.n)]
        if nthread != 1 and self._on_row is None and self._est is None:
            groups = lane_slices(self.n, nthread, None)
        one = len(groups) == 1
        self._com = np.asarray(sc.plant_vehicle.params.com, float)
        self._init = inputs["initial"]
        self._groups: list[_Group] = []
        for sl in groups:
            m = sl.stop - sl.start
            share = inputs if one else slice_inputs(inputs, sl)
            b = build_batch(sc, share, m, nthread if one else 1, self._rotor0[sl])
            self._groups.append(_Group(self, sl, b))
        self._b = self._groups[0].b if one else None
        self._body = int(self._groups[0].b.model.jnt_bodyid[0])  # the vehicle's free body
        self._workers: _Workers | None = None if one else _Workers(len(groups) - 1)
        self._fresh = True  # build_batch left every lane at its initial state

    def _lane_params(self, i: int) -> QuadParams:
        from quadfl.sim.run.batch.overrides import case

        sc, plant = case(self.scenario, self.ov, i)
        return plant if plant is not None else (sc.plant.params if sc.plant is not None else sc.vehicle.params)

    def close(self) -> None:
        """Stop the groups' threads."""
        stack = getattr(self, "_stack", None)
        if stack is not None:
            stack.close()
        workers = getattr(self, "_workers", None)
        if workers is not None:
            workers.close()
            self._workers = None

    def __del__(self) -> None:
        self.close()

    # -- lanes ---------------------------------------------------------------------------------------

    def _lanes(self, lanes) -> np.ndarray:
        if lanes is None:
            return np.arange(self.n)
        a = np.asarray(lanes)
        if a.dtype == bool:
            if a.shape != (self.n,):
                raise SimulatorError(f"lanes: a mask of shape ({self.n},), got {a.shape}")
            return np.flatnonzero(a)
        return np.unique(a.astype(np.int64))

    def reset(self, lanes=None, seeds: npt.ArrayLike | None = None, *, initial: QuadState | None = None) -> QuadState:
        """Restart ``lanes`` (a boolean mask (N,) or indices; default all) at t = 0 and return the
        state of every lane (the others' unchanged). ``seeds``: new seeds of the reset lanes' noise
        and gust streams (one per lane reset), default each lane's own. ``initial``: new initial
        states of the reset lanes (fields (lanes reset, 3), in lane order), kept as theirs."""
        from quadfl.model.rotor import commanded_rotor_speeds
        from quadfl.sim.plant import mujoco_state

        idx = self._lanes(lanes)
        if seeds is not None:
            self._seeds[idx] = np.broadcast_to(np.asarray(seeds, dtype=np.int64), idx.shape)
        if initial is not None:
            for f in ("position", "velocity", "attitude", "attitude_rate"):
                self.inputs["initial"][f][idx] = np.broadcast_to(np.asarray(getattr(initial, f), float), (len(idx), 3))
        wk, cfg, init = self._wk, self._cfg, self.inputs["initial"]
        wk[idx] = 0.0
        wk[idx, K.W_YAW] = init["attitude"][idx, 2]
        if self._est:
            from quadfl.sim.plant.estimator import EstimatorSetup

            assert self._est_streams is not None
            r = self.scenario.realism
            g = self.scenario.plant_vehicle.params.g
            for i in idx.tolist():
                st = QuadState(*(init[f][i] for f in ("position", "velocity", "attitude", "attitude_rate")))
                setup = EstimatorSetup(r, self.dt, g, st, int(self._seeds[i]), self.steps, self._est_slots())
                setup.attach(cfg[i], wk[i], self._base)
                self._est_streams.restart(i, int(self._seeds[i]))
        self._ks[idx] = 0
        self._codes[idx] = K.OK
        self._log[idx] = np.nan
        self._streams.reset(idx, self._seeds)
        sel = np.zeros(self.n, dtype=np.bool_)
        sel[idx] = True
        kern = _kernels()
        if self.engine == "mujoco":
            import mujoco

            wk[idx, K.W_FAPP : K.W_FAPP + 4] = self._rotor0[idx]  # the forces before step 0 (the accelerometer's)
            for grp in self._groups:
                lo = grp.lo
                loc = idx[(idx >= lo) & (idx < grp.hi)] - lo  # the group's lanes reset, in its own numbering
                if not self._fresh and len(loc):
                    grp.b.reset(ids=loc.tolist(), stage=mujoco.mjtStage.mjSTAGE_NONE.value)
                    for i in loc.tolist():
                        st = QuadState(
                            *(init[f][lo + i] for f in ("position", "velocity", "attitude", "attitude_rate"))
                        )
                        grp.qpos[i], grp.qvel[i] = mujoco_state(st, self._com)
                    if self.inputs["lag"] is not None:
                        grp.act[loc] = self._rotor0[loc + lo]
                    fx = self.inputs.get("effects")
                    if fx is not None:
                        grp.act[loc] = np.array(
                            [commanded_rotor_speeds(fx["rotor"][lo + i], self._rotor0[lo + i]) for i in loc.tolist()]
                        )
                failed = kern.batch_observe(
                    grp.ks, grp.qpos, grp.qvel, grp.act, grp.warn, grp.cfg, grp.wk, grp.noise, grp.gust, grp.meas, sel[grp.lo : grp.hi],
                    grp.codes,
                )  # fmt: skip
                # the step every lane of the group is at while all are live together (-1: they are not)
                grp.sync = 0 if len(loc) == grp.hi - lo and not failed and not bool((grp.codes != K.OK).any()) else -1
            self._fresh = False
        else:
            for i in idx.tolist():
                z = wk[i, K.W_X : K.W_X + 16]
                z[:12] = np.concatenate([init[f][i] for f in ("position", "velocity", "attitude", "attitude_rate")])
                lane_fx = self._lane_effects(i)
                rotor0 = self._lane_params(i).hover_forces
                z[12:] = commanded_rotor_speeds(lane_fx.rotor, rotor0) if lane_fx is not None else rotor0
                wk[i, K.W_FAPP : K.W_FAPP + 4] = rotor0
                kern.analytic_observe(
                    0, cfg[i], wk[i], self._streams.lane_noise(i), self._streams.lane_gust(i), self._meas[i]
                )
        self._alive[idx] = True
        return _state_of(self._meas, self._noise_on)

    def stop(self, lanes) -> None:
        """End ``lanes`` (a boolean mask (N,) or indices) now, as a driver ends a lane its controller
        lost: no longer stepped, its state frozen, until :meth:`reset` restarts it (:attr:`done`, neither
        :attr:`terminated` nor :attr:`truncated`)."""
        self._alive[self._lanes(lanes)] = False
        for g in getattr(self, "_groups", ()):
            g.sync = -1

    def _lane_effects(self, i: int):
        from quadfl.sim.plant import plant_effects
        from quadfl.sim.run.batch.overrides import case

        return plant_effects(case(self.scenario, self.ov, i)[0])

    # -- stepping ------------------------------------------------------------------------------------

    def step(self, commands: Any) -> QuadState:
        """Hold ``commands`` ((N, 4) rotor forces [N], a batched Command, a :class:`Wrench` or
        :class:`RotorSpeeds` of (N, ...) arrays) over one control period on every live lane; return
        every lane's state (N, ...) at its next control step (ended lanes: their last)."""
        cmd = self._cmd
        if type(commands) is np.ndarray and commands.shape == self._fshape and commands.dtype == np.float64:
            cmd[:, 0:4] = commands  # rotor forces, the common case, quickly: the kernel derives (u, tau_B)
            cmd[:, 9] = 1.0  # of eq. (1) in the order of _Commands.fill
        else:
            self._commands.fill(cmd, commands)
        kern = self._kern
        ks, alive, codes, cfg, wk = self._ks, self._alive, self._codes, self._cfg, self._wk
        steps, streams = self.steps, self._streams
        if self.engine != "mujoco":
            kern.batch_analytic_period(
                ks, steps, cmd, cfg, wk, self._reft, streams.noise, streams.gust, self._log, self._full,
                self._scratch, self._meas, alive, codes,
            )  # fmt: skip
            if self._est_streams is not None:
                self._est_streams.refill()
            self._end_finished()
            return _state_of(self._meas, self._noise_on)
        workers = self._workers
        if workers is None:
            self._period(self._groups[0])
        else:  # the other groups on their threads, the first here
            workers.run(self._period, self._groups[1:])
            try:
                self._period(self._groups[0])
            finally:
                workers.wait()
        return _state_of(self._meas, self._noise_on)

    def _period(self, g: _Group) -> None:
        """One control period of group ``g``'s live lanes on its Batch (its command rows filled)."""
        kern, steps, every, streams = self._kern, self.steps, self.every, self._streams
        ks, alive, codes, cfg, wk, cmd, meas, log = g.ks, g.alive, g.codes, g.cfg, g.wk, g.cmd, g.meas, g.log
        qpos, qvel, ctrl, act, xfrc, air, warn, noise, gust = (
            g.qpos, g.qvel, g.ctrl, g.act, g.xfrc, g.air, g.warn, g.noise, g.gust,
        )  # fmt: skip
        b, body, reft, full, on_row, est = g.b, self._body, self._reft, self._full, self._on_row, self._est_streams
        all_ks, all_alive, lo, hi = self._ks, self._alive, g.lo, g.hi
        sync = g.sync
        for j in range(every):
            if j > 0:
                streams.refill(all_ks, all_alive, lo, hi)
                if kern.batch_observe(ks, qpos, qvel, act, warn, cfg, wk, noise, gust, meas, alive, codes):
                    sync = -1  # a lane failed
                if est is not None:
                    est.refill()
            streams.refill_gust(all_ks, all_alive, lo, hi)
            if kern.batch_act(ks, cmd, ctrl, act, xfrc, body, air, cfg, wk, reft, gust, log, full, alive, codes):
                sync = -1
            if on_row is not None:
                on_row(alive)
            if 0 <= sync < steps:  # every lane live at step sync, before the last row: no masks
                b.step()
                ks += 1
                sync += 1
                continue
            sync = -1
            live = alive & (ks < steps)
            ks[alive & (ks == steps)] = steps + 1  # their last row recorded: the lane is over
            b.step(ids=None if bool(live.all()) else np.flatnonzero(live).tolist())
            ks[live] += 1
            alive &= ks <= steps
            if not alive.any():
                break
        streams.refill(all_ks, all_alive, lo, hi)
        if kern.batch_observe(ks, qpos, qvel, act, warn, cfg, wk, noise, gust, meas, alive, codes):
            sync = -1
        if est is not None:
            est.refill()
        g.sync = sync
        if sync < 0:
            alive &= ks <= steps  # lanes whose last row is recorded are over (not failed)

    def _end_finished(self) -> None:
        """Lanes whose last row is recorded are over (not failed)."""
        self._alive &= self._ks <= self.steps

    # -- what the caller reads -------------------------------------------------------------------

    @property
    def t(self) -> np.ndarray:
        """Each lane's time [s] (N,)."""
        return np.minimum(self._ks, self.steps) * self.dt

    @property
    def terminated(self) -> np.ndarray:
        """Lanes whose step failed (N,) bool."""
        return self._codes != K.OK

    @property
    def truncated(self) -> np.ndarray:
        """Lanes that recorded their last row (the scenario's duration) (N,) bool."""
        return (self._codes == K.OK) & (self._ks > self.steps)

    @property
    def diverged(self) -> np.ndarray:
        """Lanes ended by MuJoCo's warnings or a state beyond the divergence limit (N,) bool."""
        c = self._codes
        return (c == K.BAD_QACC) | (c == K.BAD_CTRL) | (c == K.BAD_QPOS) | (c == K.NONFINITE_STATE)

    @property
    def nonfinite(self) -> np.ndarray:
        """Lanes ended by a non-finite command (N,) bool."""
        return self._codes == K.NONFINITE_CMD

    @property
    def singular(self) -> np.ndarray:
        """Lanes whose attitude is at the Euler angles' singularity, |cos theta| below
        :data:`quadfl.control.paper.SINGULAR_TOLERANCE` (alpha' is undefined there) (N,) bool."""
        return np.abs(self._meas[:, K.S_TRIG + 3]) < K.SINGULAR_TOLERANCE

    @property
    def done(self) -> np.ndarray:
        """Lanes no longer stepped (terminated or truncated) (N,) bool."""
        return ~self._alive

    def messages(self) -> list[str]:
        """Each lane's failure message ("" where none), as :func:`~quadfl.sim.run.simulate.simulate` words it."""
        out = []
        for i in range(self.n):
            code = int(self._codes[i])
            out.append(
                ""
                if code == K.OK
                else _message(code, float(min(self._ks[i], self.steps) * self.dt), self._cfg[i], self._wk[i])
            )
        return out

    def log(self, lane: int) -> SimLog:
        """Lane ``lane``'s :class:`~quadfl.log.SimLog` so far (``record=True`` only)."""
        from quadfl.sim.engine import log_arrays
        from quadfl.sim.run.simulate import run_metadata

        if not self._full:
            raise SimulatorError("BatchSimulator(..., record=True) keeps the lanes' logs")
        k, code = int(self._ks[lane]), int(self._codes[lane])
        rows = min(k, self.steps + 1)
        from quadfl.sim.run.batch.overrides import case
        from quadfl.sim.run.effects import uses_effects

        sc, plant = case(self.scenario, self.ov, lane)
        extended = sc.realism.active or plant is not None or sc.plant is not None or uses_effects(sc)
        arrays = log_arrays(self._log[lane], rows, extended, self.effects is not None)
        if code != K.OK:
            status, msg = _failure_status(code), self.messages()[lane]
        elif k > self.steps:
            status, msg = ExitStatus.COMPLETED, ""
        else:
            status, msg = ExitStatus.INTERRUPTED, f"stepped to t = {rows * self.dt:.4f} s"
        pp = plant if plant is not None else (sc.plant.params if sc.plant is not None else sc.vehicle.params)
        md = run_metadata(sc, self.engine, "held", _External(), sc.vehicle.params, pp, extended, status, msg)
        return SimLog(arrays=arrays, metadata=md)


class _LaneStreams:
    """Each lane's measurement-noise and gust streams in blocks, step-major (NOISE_BLOCK, N, dim) as
    :class:`quadfl.sim.engine.NoiseBlocks`, but refilled lane by lane: each lane runs its own clock."""

    def __init__(self, seeds: np.ndarray, noise: bool, gust: bool, every: int, steps: int | None = None):
        from quadfl.sim.engine import NOISE_BLOCK

        n = len(seeds)
        self.every = every
        self.block = NOISE_BLOCK
        # steps: whole tables (the analytic batch runs a control period inside one kernel call)
        self.steps = steps
        rows_noise = NOISE_BLOCK if steps is None else steps // every + 1
        rows_gust = NOISE_BLOCK if steps is None else steps + 2
        self.noise = np.zeros((rows_noise if noise else 1, n, 12))
        self.gust = np.zeros((rows_gust if gust else 1, n, 3))
        self._on = (noise, gust)
        self._rngs: list[list[Any]] = [[None] * n, [None] * n]
        self._drawn = np.zeros((2, n), dtype=np.int64)  # blocks drawn so far, per stream and lane

    def reset(self, idx: np.ndarray, seeds: np.ndarray) -> None:
        from quadfl.sim.engine import GUST_STREAM, MEASUREMENT_STREAM, stream_generator

        for s, (on, stream, arr) in enumerate(
            ((self._on[0], MEASUREMENT_STREAM, self.noise), (self._on[1], GUST_STREAM, self.gust))
        ):
            if not on:
                continue
            for i in idx.tolist():
                g = stream_generator(int(seeds[i]), stream)
                self._rngs[s][i] = g
                if self.steps is None:
                    arr[:, i] = g.standard_normal((self.block, arr.shape[2]))
                else:  # the whole table, block by block (quadfl.sim.engine.noise_table)
                    rows = arr.shape[0]
                    blocks = [g.standard_normal((self.block, arr.shape[2])) for _ in range(-(-rows // self.block))]
                    arr[:, i] = np.concatenate(blocks)[:rows]
                self._drawn[s, i] = 1

    def _next(self, s: int, arr: np.ndarray, lanes: np.ndarray) -> None:
        for i in lanes.tolist():
            arr[:, i] = self._rngs[s][i].standard_normal((self.block, arr.shape[2]))
            self._drawn[s, i] += 1

    def refill(self, ks: np.ndarray, alive: np.ndarray, lo: int = 0, hi: int | None = None) -> None:
        """Before observing step ks: lanes (of lo:hi) whose noise row (k // every) starts a new block."""
        if not self._on[0] or self.steps is not None:
            return
        ks, alive = ks[lo:hi], alive[lo:hi]
        rows = ks // self.every
        due = alive & (ks % self.every == 0) & (rows > 0) & (rows // self.block >= self._drawn[0, lo:hi])
        if due.any():
            self._next(0, self.noise, np.flatnonzero(due) + lo)

    def refill_gust(self, ks: np.ndarray, alive: np.ndarray, lo: int = 0, hi: int | None = None) -> None:
        """Before acting at step ks: lanes (of lo:hi) whose gust row k + 1 starts a new block."""
        if not self._on[1] or self.steps is not None:
            return
        ks, alive = ks[lo:hi], alive[lo:hi]
        due = alive & ((ks + 1) // self.block >= self._drawn[1, lo:hi])
        if due.any():
            self._next(1, self.gust, np.flatnonzero(due) + lo)

    def lane_noise(self, i: int) -> np.ndarray:
        return np.ascontiguousarray(self.noise[:, i])

    def lane_gust(self, i: int) -> np.ndarray:
        return np.ascontiguousarray(self.gust[:, i])


class _Group:
    """A group of a BatchSimulator's lanes (``sl``) on its own ``mujoco.batch.Batch`` ``b``: the Batch's
    live arrays and views of the simulator's per-lane arrays, as the kernels take them."""

    def __init__(self, sim: BatchSimulator, sl: slice, b):
        inputs = sim.inputs
        self.lo, self.hi, self.b = sl.start, sl.stop, b
        m = sl.stop - sl.start
        self.qpos, self.qvel, self.ctrl, self.xfrc = b.qpos, b.qvel, b.ctrl, b.xfrc_applied
        effects = inputs.get("effects")
        self.act = b.act if (inputs["lag"] is not None or effects is not None) else np.zeros((m, 0))
        self.air = np.zeros((m, 0))
        if effects is not None and inputs["wind"] is not None:
            from quadfl.sim.plant.mujoco_effects import wind_slice

            self.air = b.userdata[:, wind_slice(b.model)]
        self.warn = b.warning[:, :, 1]  # (m, mjNWARNING) warning counters, a live view
        self.ks, self.alive, self.codes = sim._ks[sl], sim._alive[sl], sim._codes[sl]
        self.cfg, self.wk, self.cmd, self.meas, self.log = (
            sim._cfg[sl],
            sim._wk[sl],
            sim._cmd[sl],
            sim._meas[sl],
            sim._log[sl],
        )
        self.noise, self.gust = sim._streams.noise[:, sl], sim._streams.gust[:, sl]
        self.sync = -1  # the step all its lanes are at while all are live together (-1: they are not)


class _Workers:
    """Threads that run a call on groups, one group each, while the caller runs its own (a group's
    kernels hold the GIL; its ``Batch.step`` releases it, so the others' kernels run meanwhile)."""

    def __init__(self, count: int):
        import queue
        import threading

        self._jobs: list[queue.SimpleQueue] = [queue.SimpleQueue() for _ in range(count)]
        self._done: queue.SimpleQueue = queue.SimpleQueue()
        self._threads = [threading.Thread(target=self._serve, args=(q,), daemon=True) for q in self._jobs]
        for t in self._threads:
            t.start()
        self._pending = 0

    def _serve(self, jobs) -> None:
        while True:
            job = jobs.get()
            if job is None:
                return
            fn, arg = job
            try:
                fn(arg)
                self._done.put(None)
            except BaseException as exc:  # raised in the caller's thread by wait()
                self._done.put(exc)

    def run(self, fn, args: list) -> None:
        for q, a in zip(self._jobs, args):
            q.put((fn, a))
        self._pending = len(args)

    def wait(self) -> None:
        errors = [self._done.get() for _ in range(self._pending)]
        self._pending = 0
        for e in errors:
            if e is not None:
                raise e

    def close(self) -> None:
        for q in self._jobs:
            q.put(None)

"""The Python-driven loop of a batched controller (``batched = True``, :mod:`quadfl.control.api`): its
``step`` on arrays with a leading N axis, on one ``Batch``, between the compiled read-out and MuJoCo's
step, in the order of the single held loop (:func:`quadfl.sim.run.simulate.simulate`).
"""

from __future__ import annotations

from typing import Any

import mujoco
import numpy as np
from mujoco import batch as mjbatch

from quadfl.log import ExitStatus
from quadfl.model.state import QuadState
from quadfl.scenario.format import Scenario
from quadfl.sim.plant.noise import GUST_STREAM, MEASUREMENT_STREAM, BatchNoiseStream, GustStream, add_noise, drag_force
from quadfl.sim.run.batch.results import result_buffers
from quadfl.trajectory.reference import ReferenceSample

__all__ = ["batched_loop"]


DIVERGENCE_LIMIT = 1e6  # as quadfl.sim.run.loop.DIVERGENCE_LIMIT
_WARNINGS = [
    int(w)
    for w in (
        mujoco.mjtWarning.mjWARN_BADQACC,
        mujoco.mjtWarning.mjWARN_BADCTRL,
        mujoco.mjtWarning.mjWARN_BADQPOS,
        mujoco.mjtWarning.mjWARN_BADQVEL,
    )
]


def _colmax(f: np.ndarray) -> np.ndarray:
    return np.maximum(np.maximum(f[:, 0], f[:, 1]), np.maximum(f[:, 2], f[:, 3]))


def _colmin(f: np.ndarray) -> np.ndarray:
    return np.minimum(np.minimum(f[:, 0], f[:, 1]), np.minimum(f[:, 2], f[:, 3]))


def _as_shape(x, shape) -> np.ndarray:
    """``x`` as a float array of ``shape`` (broadcast if it is not already)."""
    a = np.asarray(x, float)
    return a if a.shape == shape else np.broadcast_to(a, shape)


def batched_loop(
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
    Batch; yields the ids to step (None: all), returns the results dict of
    :func:`quadfl.sim.run.batch.lanes.run_group`.

    The steps and their order are those of the single held loop (:func:`quadfl.sim.run.loop.run_held`
    with a :class:`~quadfl.control.CheckedController`): read-out (the compiled kernel of every run,
    :func:`quadfl.sim.engine.readout.batch_readout`), noise, the lost-track check, the controller on all N rows
    (rows of simulations that have ended keep their frozen state; their commands are ignored), the
    command's shape and finiteness, rotor limits, wind, the record, the step, MuJoCo's warnings and
    the divergence check. A non-finite row ends that simulation as diverged; SingularityError or
    DivergenceError raised by ``step`` ends every simulation still running, with its message.
    """
    loop = _BatchedLoop(scenario, record, envelope_points, inputs, n, b, progress, controller, lost, label)
    return (yield from loop.run())


class _BatchedLoop:
    """:func:`batched_loop`'s state and its steps, one method each (:meth:`run` calls them in order)."""

    def __init__(
        self,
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
        from quadfl.sim.engine import kernels as K
        from quadfl.sim.engine.cache import load

        self.n, self.b, self.progress, self.controller, self.lost, self.label = n, b, progress, controller, lost, label
        dt = scenario.dt
        self.steps = steps = scenario.n_steps
        self.every = every = scenario.realism.control_every(dt)
        self.control_dt = every * dt
        self.t_grid = np.arange(steps + 1) * dt
        self.ref = ref = scenario.reference.sample(self.t_grid)
        self.qpos, self.qvel, self.ctrl = b.qpos, b.qvel, b.ctrl
        self.warn = b.warning[:, :, 1]  # (N, mjNWARNING) counters, live
        self.act = b.act if inputs["lag"] is not None else None
        self.xfrc: Any = b.xfrc_applied if inputs["wind"] is not None else None
        self.body = int(b.model.jnt_bodyid[0])  # the vehicle's free body
        com = np.asarray(scenario.plant_vehicle.params.com, float)
        self.veh = np.zeros(K.VEH_SIZE)
        self.veh[K.V_COM : K.V_COM + 3] = com
        self.has_com = bool(np.any(com != 0.0))
        self.readout = load().batch_readout
        self.states = np.zeros((n, K.STATE_SIZE))
        seeds = inputs["seeds"]
        self.noise_std = inputs["noise"]
        self.noise = BatchNoiseStream(seeds, MEASUREMENT_STREAM, 12) if self.noise_std is not None else None
        self.wind = wind = inputs["wind"]
        self.gust = (
            GustStream(BatchNoiseStream(seeds, GUST_STREAM, 3), wind["gust_std"], dt, wind["gust_time"])
            if wind is not None
            else None
        )
        self.limits: tuple[np.ndarray, np.ndarray] | None = inputs["limits"]  # (lo, hi), each (N, 4)

        self.yaw = inputs["initial"]["attitude"][:, 2].copy()
        self.alive = np.ones(n, dtype=bool)
        self.rows = np.full(n, steps + 1, dtype=np.int64)
        self.status = np.array([ExitStatus.COMPLETED.value] * n, dtype=object)
        self.messages = [""] * n

        self.full = record == "full"
        # Online metrics (acc): updated only where the simulation is alive at that row.
        self.arrays, self.acc, self.env_every, self.env_rows, self.envelope = result_buffers(
            n, steps, self.full, envelope_points
        )
        self.report = max(1, steps // 100)

        # The reference of every step as (N, 5, 3) and (N, 3) read-only views (one trajectory for all).
        self.ref_n = ReferenceSample(
            position=np.broadcast_to(ref.position[:, None], (steps + 1, n, 5, 3)),
            yaw=np.broadcast_to(ref.yaw[:, None], (steps + 1, n, 3)),
        )
        # The command held between control steps (set at step 0, always a control step).
        self.forces: Any = None
        self.thrust: Any = None
        self.torque: Any = None
        self.thrust_rate: Any = None

    def end(self, newly, k, st, msg):
        """End the simulations ``newly`` (a mask) at row k with status ``st`` and message ``msg``."""
        for i in np.flatnonzero(newly):
            self.status[i] = st.value
            self.messages[i] = msg
        self.rows[newly] = k
        self.alive[newly] = False

    def run(self):
        """The loop generator (see :func:`batched_loop`)."""
        steps, t_grid, alive, ctrl = self.steps, self.t_grid, self.alive, self.ctrl
        self.controller.reset()
        with np.errstate(all="ignore"):  # frozen (failed) simulations may carry non-finite values
            for k in range(steps + 1):
                t = t_grid[k]
                state = self.read_out()
                if k % self.every == 0 and self.control(k, t, state):
                    break
                applied, saturated, held = self.actuate(state)
                self.record(k, t, state, applied, saturated)
                if k == steps:
                    break

                # --- step the simulations still alive: the driver calls b.step(ids) and resumes here
                if alive.all():
                    ctrl[:] = held
                    yield None
                else:
                    ctrl[:] = np.where(alive[:, None], held, 0.0)
                    yield np.flatnonzero(alive)
                self.check_step(k)
                if self.progress is not None and (k + 1) % self.report == 0:
                    self.progress(k + 1)
                if not alive.any():
                    break
        return self.results()

    def read_out(self) -> QuadState:
        """The true state of every simulation (the compiled read-out), as a batched QuadState."""
        from quadfl.sim.engine import kernels as K

        n, states = self.n, self.states
        self.readout(self.qpos, self.qvel, self.veh, self.has_com, self.yaw, states)
        return QuadState.measured(
            states[:, K.S_P : K.S_P + 3].copy(),
            states[:, K.S_V : K.S_V + 3].copy(),
            states[:, K.S_A : K.S_A + 3].copy(),
            states[:, K.S_AD : K.S_AD + 3].copy(),
            rotation=states[:, K.S_R : K.S_R + 9].reshape(n, 3, 3).copy(),
            quaternion=states[:, K.S_Q : K.S_Q + 4].copy(),
            body_rate=states[:, K.S_W : K.S_W + 3].copy(),
        )

    def control(self, k: int, t, state: QuadState) -> bool:
        """A control step: noise, the lost-track check, the controller's step, the command's checks.
        Returns True where the loop stops (the controller raised, or no simulation is left)."""
        from quadfl.errors import DivergenceError, QuadflError, SingularityError

        n, alive, lost, label, end = self.n, self.alive, self.lost, self.label, self.end
        noise = self.noise
        measured = add_noise(state, noise.next(), self.noise_std) if noise is not None else state
        if lost is not None:  # CheckedController's lost-track test, before the step
            e = measured.position - self.ref.position[k, 0]
            err = np.sqrt(e[:, 0] * e[:, 0] + e[:, 1] * e[:, 1] + e[:, 2] * e[:, 2])
            newly = alive & ~(err <= lost)
            for i in np.flatnonzero(newly):
                end(
                    np.arange(n) == i,
                    k,
                    ExitStatus.DIVERGED,
                    f"lost track at t = {t:.4f} s: |p - p_r| = {err[i]:.3g} m > {lost:g} m",
                )
        r_k = ReferenceSample(position=self.ref_n.position[k], yaw=self.ref_n.yaw[k])
        try:
            out = self.controller.step(t, measured, r_k, self.control_dt)
        except SingularityError as exc:
            end(alive.copy(), k, ExitStatus.SINGULAR, str(exc))
            return True
        except DivergenceError as exc:
            end(alive.copy(), k, ExitStatus.DIVERGED, str(exc))
            return True
        except QuadflError:
            raise
        except Exception as exc:
            from quadfl.control.loader import ControllerError, _one_line

            raise ControllerError(
                f"controller {label} raised {type(exc).__name__} at t = {t:.4f} s: {_one_line(exc)}"
            ) from None
        forces = self.forces = self.command(out, t)
        # A non-finite command ends its simulation (never reaching ctrl).
        if not np.isfinite(forces).all():
            end(
                alive & ~np.isfinite(forces).all(axis=1),
                k,
                ExitStatus.DIVERGED,
                f"controller {label} commanded non-finite rotor forces at t = {t:.4f} s",
            )
        return not alive.any()

    def command(self, out, t) -> np.ndarray:
        """The rotor forces (N, 4) of the controller's Command ``out``, checked; its thrust, torque and
        thrust rate held for the record."""
        from quadfl.control.loader import ControllerError, _one_line

        n, label = self.n, self.label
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
            self.thrust = _as_shape(out.thrust, (n,))
            self.torque = _as_shape(out.torque, (n, 3))
            self.thrust_rate = _as_shape(getattr(out, "thrust_rate", np.nan), (n,))
        except (TypeError, ValueError) as exc:
            raise ControllerError(
                f"controller {label}: thrust (N,), torque (N, 3) and thrust_rate (N,) of "
                f"a batched Command: {_one_line(exc)}"
            ) from None
        return forces

    def actuate(self, state: QuadState):
        """(applied, saturated, held): rotor limits on the held command, the wind force into
        ``xfrc_applied`` (the gust advanced), and the forces applied (the rotor state with lag)."""
        forces, gust = self.forces, self.gust
        applied = forces
        saturated = None
        if self.limits is not None:
            lo, hi = self.limits
            applied = np.clip(forces, lo, hi)
            ne = applied != forces
            saturated = (ne[:, 0] | ne[:, 1]) | (ne[:, 2] | ne[:, 3])
        if gust is not None:
            wind = self.wind
            self.xfrc[:, self.body, :3] = drag_force(state.velocity, wind["velocity"] + gust.value, wind["drag"])
            gust.advance()
        held = applied
        if self.act is not None:
            applied = self.act.copy()
        return applied, saturated, held

    def record(self, k: int, t, state: QuadState, applied, saturated) -> None:
        """Row k of the simulations alive at k: the online metrics, the envelope, the full log."""
        forces, ref, alive, steps = self.forces, self.ref, self.alive, self.steps
        w = alive
        err_v = state.position - ref.position[k, 0]
        e0, e1, e2 = err_v[:, 0], err_v[:, 1], err_v[:, 2]
        err = np.sqrt(e0 * e0 + e1 * e1 + e2 * e2)
        a = self.acc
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
        np.minimum(a["mincos"], np.cos(state.attitude[:, 0]) * np.cos(state.attitude[:, 1]), out=a["mincos"], where=w)
        if k % self.env_every == 0:
            self.envelope[:, k // self.env_every] = np.where(alive, err, np.nan)
        if self.full:
            arrays = self.arrays
            arrays["t"][:, k] = t
            arrays["position"][:, k] = state.position
            arrays["velocity"][:, k] = state.velocity
            arrays["attitude"][:, k] = state.attitude
            arrays["attitude_rate"][:, k] = state.attitude_rate
            arrays["thrust"][:, k] = self.thrust
            arrays["thrust_rate"][:, k] = self.thrust_rate
            arrays["torque"][:, k] = self.torque
            arrays["rotor_forces"][:, k] = forces
            arrays["ref_position"][:, k] = ref.position[k, 0]
            arrays["ref_yaw"][:, k] = ref.yaw[k, 0]
            arrays["applied_forces"][:, k] = applied
            if saturated is not None:
                arrays["saturated"][:, k] = saturated

    def check_step(self, k: int) -> None:
        """After the step into k + 1: MuJoCo's warnings (simulate.check_plant's order and messages), then
        the divergence limit, per simulation; one whole-array test per step, per simulation only when
        it fails."""
        warn, alive, qpos, qvel = self.warn, self.alive, self.qpos, self.qvel
        if warn[:, _WARNINGS].any():
            t1 = self.t_grid[k + 1]
            warned = warn[:, _WARNINGS].any(axis=1) & alive
            for i in np.flatnonzero(warned):
                what = (
                    "a bad acceleration"
                    if warn[i, _WARNINGS[0]]
                    else "a bad control (NaN, inf or huge ctrl)"
                    if warn[i, _WARNINGS[1]]
                    else "a bad position or velocity"
                )
                self.status[i] = ExitStatus.DIVERGED.value
                self.messages[i] = f"diverged at t = {t1:.4f} s: MuJoCo reported {what}"
            self.rows[warned] = k + 1
            alive &= ~warned
        # NaN fails <=: one whole-array test per step; per simulation only when it fails.
        if not (np.abs(qvel).max() <= DIVERGENCE_LIMIT and np.abs(qpos).max() <= DIVERGENCE_LIMIT):
            ok = (np.abs(qvel).max(axis=1) <= DIVERGENCE_LIMIT) & (np.abs(qpos).max(axis=1) <= DIVERGENCE_LIMIT)
            self.end(
                alive & ~ok,
                k + 1,
                ExitStatus.DIVERGED,
                f"diverged at t = {self.t_grid[k + 1]:.4f} s: state left the finite range "
                f"(|x| > {DIVERGENCE_LIMIT:g} or non-finite)",
            )

    def results(self) -> dict:
        """The results dict (see :func:`quadfl.sim.run.batch.lanes.run_group`), rows after each failure NaN."""
        rows, steps, arrays = self.rows, self.steps, self.arrays
        if self.full:
            for i in np.flatnonzero(rows < steps + 1):
                for arr in arrays.values():
                    arr[i, rows[i] :] = False if arr.dtype == bool else np.nan
        return {
            "status": self.status,
            "messages": self.messages,
            "rows": rows,
            "acc": self.acc,
            "envelope": self.envelope,
            "env_t": self.t_grid[self.env_rows],
            "arrays": arrays,
        }

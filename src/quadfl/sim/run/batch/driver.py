"""A batched controller (``batched = True``, :mod:`quadfl.control.api`) flown as a Python driver over
:class:`~quadfl.sim.run.batch.stepped.BatchSimulator`: reset, then at each control step the state
arrays of every lane observed, the controller's ``step`` called once on arrays with a leading N axis,
and its (N, 4) rotor commands stepped over the control period.

The plant's side (the read-out, measurement noise, rotor limits, rotor lag, wind and gusts, the log
rows, MuJoCo's warnings and the divergence check) is the BatchSimulator's: the compiled stages of the
single held loop (:func:`quadfl.sim.run.loop.run_held`), so simulation i equals its single run bit
for bit where the controller's arithmetic is elementwise. The driver adds what a
:class:`~quadfl.control.CheckedController` adds to a single run (the lost-track check, the
command's shape, the controller's exceptions) and the batch's online figures, from each log row.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from quadfl.log import ExitStatus
from quadfl.scenario.format import Scenario
from quadfl.sim.engine import kernels as K
from quadfl.sim.run.batch.results import result_buffers
from quadfl.sim.run.batch.stepped import BatchSimulator, _failure_status, _state_of
from quadfl.trajectory.reference import ReferenceSample

__all__ = ["run_batched"]


def _colmax(f: np.ndarray) -> np.ndarray:
    return np.maximum(np.maximum(f[:, 0], f[:, 1]), np.maximum(f[:, 2], f[:, 3]))


def _colmin(f: np.ndarray) -> np.ndarray:
    return np.minimum(np.minimum(f[:, 0], f[:, 1]), np.minimum(f[:, 2], f[:, 3]))


def _as_shape(x, shape) -> np.ndarray:
    """``x`` as a float array of ``shape`` (broadcast if it is not already)."""
    a = np.asarray(x, float)
    return a if a.shape == shape else np.broadcast_to(a, shape)


class _BatchedCommand:
    """A batched controller's Command, checked: rotor forces (N, 4) [N], thrust (N,) [N], torque (N, 3)
    [N m] and thrust rate (N,) [N/s] (NaN where the controller gives none), as the log records them."""

    __slots__ = ("rotor_forces", "thrust", "torque", "thrust_rate")

    def __init__(self, out, n: int, t: float, label: str):
        from quadfl.control.loader import ControllerError, _one_line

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
        self.rotor_forces = np.asarray(forces, dtype=float)
        try:
            self.thrust = _as_shape(out.thrust, (n,))
            self.torque = _as_shape(out.torque, (n, 3))
            self.thrust_rate = _as_shape(getattr(out, "thrust_rate", np.nan), (n,))
        except (TypeError, ValueError) as exc:
            raise ControllerError(
                f"controller {label}: thrust (N,), torque (N, 3) and thrust_rate (N,) of "
                f"a batched Command: {_one_line(exc)}"
            ) from None


class _Figures:
    """The batch's online figures (:func:`quadfl.sim.run.batch.results.result_buffers`' accumulators and
    envelope), updated from each log row the BatchSimulator writes (its ``on_row``), only where the
    simulation recorded that row. The lanes run in lock step, so the row is the driver's step k."""

    def __init__(self, n: int, steps: int, t_grid: np.ndarray, envelope_points: int, full: bool):
        _arrays, self.acc, self.env_every, self.env_rows, self.envelope = result_buffers(
            n, steps, False, envelope_points
        )
        self.steps, self.t_grid, self.full = steps, t_grid, full
        self.log: Any = None  # the BatchSimulator's log (N, rows, NCOL), set once it is built
        self.limits = False  # rotor limits in some simulation: the saturation count, set with the log
        self.k = 0  # the row the next call records

    def __call__(self, alive: np.ndarray) -> None:
        k, a, w = self.k, self.acc, alive
        self.k = k + 1
        row = self.log[:, k] if self.full else self.log[:, 0]
        p, rp = row[:, K.L_P : K.L_P + 3], row[:, K.L_RP : K.L_RP + 3]
        e0, e1, e2 = p[:, 0] - rp[:, 0], p[:, 1] - rp[:, 1], p[:, 2] - rp[:, 2]
        err = np.sqrt(e0 * e0 + e1 * e1 + e2 * e2)
        forces, applied = row[:, K.L_F : K.L_F + 4], row[:, K.L_APP : K.L_APP + 4]
        np.add(a["sumsq"], err * err, out=a["sumsq"], where=w)
        np.maximum(a["max_err"], err, out=a["max_err"], where=w)
        np.copyto(a["final_err"], err, where=w)
        np.copyto(a["final_yaw"], row[:, K.L_A + 2] - row[:, K.L_RYAW], where=w)
        np.copyto(a["final_t"], self.t_grid[k], where=w)
        np.maximum(a["fmax"], _colmax(forces), out=a["fmax"], where=w)
        np.minimum(a["fmin"], _colmin(forces), out=a["fmin"], where=w)
        np.maximum(a["amax"], _colmax(applied), out=a["amax"], where=w)
        np.minimum(a["amin"], _colmin(applied), out=a["amin"], where=w)
        if self.limits and k < self.steps:
            a["sat"] += (row[:, K.L_SAT] == 1.0) & alive
        tilt = np.cos(row[:, K.L_A]) * np.cos(row[:, K.L_A + 1])
        np.minimum(a["mincos"], tilt, out=a["mincos"], where=w)
        if k % self.env_every == 0:
            self.envelope[:, k // self.env_every] = np.where(alive, err, np.nan)


def run_batched(
    scenario: Scenario,
    overrides: dict,
    n: int,
    nthread: int,
    record: str,
    envelope_points: int,
    progress,
    controller,
    lost: float | None,
    label: str,
    rotor0: np.ndarray,
) -> dict:
    """The results dict of a batch part (:func:`quadfl.sim.run.batch.results.merge_parts`) of ``n``
    simulations of ``scenario`` with ``overrides``, flown by the batched ``controller`` (with the
    lost-track limit ``lost`` [m] or None, named ``label``) on a BatchSimulator of ``nthread`` threads,
    the rotor state starting at ``rotor0`` [N].

    The order per control step is that of the single held loop with a CheckedController: the lost-track
    test on the measured state, the controller's step on all N rows (lanes that have ended keep their
    frozen state; their commands are ignored), the command's shape, then the period stepped (a
    non-finite command ends its lane in the step, before its row). SingularityError or
    DivergenceError raised by ``step`` ends every simulation still running, with its message.
    """
    from quadfl.errors import DivergenceError, QuadflError, SingularityError
    from quadfl.sim.engine import failure, log_arrays

    full = record == "full"
    steps, dt = scenario.n_steps, scenario.dt
    t_grid = np.arange(steps + 1) * dt
    ref = scenario.reference.sample(t_grid)
    # The reference of every step as (N, 5, 3) and (N, 3) read-only views (one trajectory for all).
    ref_position = np.broadcast_to(ref.position[:, None], (steps + 1, n, 5, 3))
    ref_yaw = np.broadcast_to(ref.yaw[:, None], (steps + 1, n, 3))
    figures = _Figures(n, steps, t_grid, envelope_points, full)
    bs = BatchSimulator(
        scenario, n, overrides, "mujoco", nthread=nthread, record=full, rotor_forces=rotor0, on_row=figures
    )
    try:
        figures.log, figures.limits = bs._log, bs.inputs["limits"] is not None
        status = np.array([ExitStatus.COMPLETED.value] * n, dtype=object)
        messages = [""] * n
        rows = np.full(n, steps + 1, dtype=np.int64)
        alive, report, control_dt = bs._alive, max(1, steps // 100), bs.control_dt

        def end(newly: np.ndarray, k: int, st: ExitStatus, msg: str) -> None:
            for i in np.flatnonzero(newly).tolist():
                status[i], messages[i] = st.value, msg
            rows[newly] = k
            bs.stop(newly)

        controller.reset()
        state = _state_of(bs._meas, bs._noise_on)  # the constructor's reset: every lane at t = 0
        k = 0
        with np.errstate(all="ignore"):  # frozen (failed) simulations may carry non-finite values
            while alive.any():
                t = t_grid[k]
                if lost is not None:  # CheckedController's lost-track test, before the step
                    e = state.position - ref.position[k, 0]
                    err = np.sqrt(e[:, 0] * e[:, 0] + e[:, 1] * e[:, 1] + e[:, 2] * e[:, 2])
                    for i in np.flatnonzero(alive & ~(err <= lost)).tolist():
                        msg = f"lost track at t = {t:.4f} s: |p - p_r| = {err[i]:.3g} m > {lost:g} m"
                        end(np.arange(n) == i, k, ExitStatus.DIVERGED, msg)
                r_k = ReferenceSample(position=ref_position[k], yaw=ref_yaw[k])
                try:
                    out = controller.step(t, state, r_k, control_dt)
                except SingularityError as exc:
                    end(alive.copy(), k, ExitStatus.SINGULAR, str(exc))
                    break
                except DivergenceError as exc:
                    end(alive.copy(), k, ExitStatus.DIVERGED, str(exc))
                    break
                except QuadflError:
                    raise
                except Exception as exc:
                    from quadfl.control.loader import ControllerError, _one_line

                    raise ControllerError(
                        f"controller {label} raised {type(exc).__name__} at t = {t:.4f} s: {_one_line(exc)}"
                    ) from None
                command = _BatchedCommand(out, n, t, label)
                if not alive.any():
                    break
                state = bs.step(command)
                k0, k = k, figures.k  # the next row to record: the next control step (or past the end)
                if progress is not None:
                    for m in range(k0 + 1, min(k, steps) + 1):
                        if m % report == 0:
                            progress(m)
        codes, ks = bs._codes, bs._ks
        for i in np.flatnonzero(codes != K.OK).tolist():  # ended by the plant's stages: their kernel's message
            at = int(min(ks[i], steps))
            rows[i] = at
            status[i] = _failure_status(int(codes[i])).value
            messages[i] = str(failure(int(codes[i]), float(t_grid[at]), bs._wk[i], bs._cfg[i], label))
        arrays = {}
        if full:
            log = bs._log
            arrays = log_arrays(log.reshape(n * (steps + 1), log.shape[-1]), n * (steps + 1), True)
            arrays = {name: v.reshape(n, steps + 1, *v.shape[1:]) for name, v in arrays.items()}
        return {
            "status": status,
            "messages": messages,
            "rows": rows,
            "acc": figures.acc,
            "envelope": figures.envelope,
            "env_t": t_grid[figures.env_rows],
            "arrays": arrays,
        }
    finally:
        bs.close()

"""The fallback for controllers neither compiled nor batched: one :func:`quadfl.sim.run.simulate.simulate`
per simulation (``case(scenario, overrides, i)``), its log folded into the batch's results.
"""

from __future__ import annotations

import numpy as np

from quadfl.log import LOG_ARRAYS, ExitStatus
from quadfl.model.params import QuadParams
from quadfl.scenario.format import Scenario
from quadfl.sim.run.batch.overrides import case
from quadfl.sim.run.batch.results import result_buffers

__all__ = ["run_per_simulation"]


def run_per_simulation(
    scenario: Scenario, ov: dict, n: int, controller, params: QuadParams, record: str, envelope_points: int, progress
) -> dict:
    """The results dict of :func:`quadfl.sim.run.batch.lanes.run_group` from one :func:`quadfl.sim.run.simulate.simulate` per simulation
    (``case(scenario, ov, i)``): for controllers neither compiled nor batched, and for plants with
    latency or an estimator (``controller`` may then be a list, one per simulation). The figures are the
    compiled batch's (:func:`quadfl.sim.engine.record.accumulate`), computed from each log in the same order."""
    from quadfl.sim.run.simulate import simulate

    steps = scenario.n_steps
    t_grid = np.arange(steps + 1) * scenario.dt
    status = np.array([ExitStatus.COMPLETED.value] * n, dtype=object)
    messages = [""] * n
    rows = np.full(n, steps + 1, dtype=np.int64)
    full = record == "full"
    arrays, acc, env_every, env_rows, envelope = result_buffers(n, steps, full, envelope_points)
    for i in range(n):
        sc, plant = case(scenario, ov, i)
        ctrl = controller[i] if isinstance(controller, list) else controller  # one per simulation
        own = getattr(ctrl, "params", None) if isinstance(controller, list) else None
        log = simulate(sc, "mujoco", params=own or params, controller=ctrl, plant_params=plant)
        m = log.n
        status[i], messages[i], rows[i] = log.metadata["status"], log.metadata["message"], m
        if full:
            for name in LOG_ARRAYS:
                arrays[name][i, :m] = log.arrays[name]
            arrays["applied_forces"][i, :m] = log.arrays.get("applied_forces", log.arrays["rotor_forces"])
            if "saturated" in log.arrays:
                arrays["saturated"][i, :m] = log.arrays["saturated"]
            from quadfl.log import EFFECT_ARRAYS

            for (
                name
            ) in EFFECT_ARRAYS:  # rotor speeds and the estimate (quadfl.sim.run.effects), where the runs have them
                if name in log.arrays:
                    if name not in arrays:
                        arrays[name] = np.full((n, steps + 1, *EFFECT_ARRAYS[name][0]), np.nan)
                    arrays[name][i, :m] = log.arrays[name]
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

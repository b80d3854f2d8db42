"""Compiled batches in lanes: a batch split into groups, each on its own ``Batch`` (one thread) and
its own thread, each running the compiled loop (:func:`quadfl.sim.run.drivers.batch_group_loop`) for its
simulations while the other lanes' physics runs (:func:`run_lanes`); or one Batch stepped on its
own threads (:func:`run_group`).
"""

from __future__ import annotations

import os
import threading

import numpy as np
from mujoco import batch as mjbatch

from quadfl.model.params import QuadParams
from quadfl.scenario.format import Scenario
from quadfl.sim.run.batch.physics import Stopped, drive

__all__ = ["LANE_MIN", "LANES_PER_THREAD", "lane_slices", "slice_inputs", "run_group", "run_lanes", "side_by_side"]


def lane_slices(n: int, nthread: int, group: bool | None) -> list[slice]:
    """The lanes of a compiled batch, each on its own Batch (nthread=1) and thread (:func:`run_lanes`):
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


def slice_inputs(inputs: dict, g: slice) -> dict:
    def cut(v):
        if isinstance(v, dict):
            return {k: cut(x) for k, x in v.items()}
        if isinstance(v, tuple):
            return tuple(cut(x) for x in v)
        if v is None:
            return None
        return v[g]

    return {k: cut(v) for k, v in inputs.items()}


def run_group(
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
    """The closed loop of ``n`` simulations on one Batch, stepped here; see :func:`quadfl.sim.run.batch.simulate_batch`."""
    from quadfl.sim.run.drivers import batch_group_loop  # the compiled loop

    return drive(batch_group_loop(scenario, params, record, envelope_points, inputs, n, b, progress, controller), b)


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
        real = [e for e in errors if e is not None and not isinstance(e, Stopped)]
        if real:
            raise real[0]
        return [f.result() for f in futures]


LANE_MIN = 16
"""Fewest simulations per lane for :func:`lane_slices` to split a batch by default: below it a lane's
``Batch.step`` is too short for the other lanes' laws to hide behind it."""

LANES_PER_THREAD = 1
"""Lanes per thread. Two per thread let the OS balance lanes across cores when one core is slowed
by other work, but on the 2-core machine they measured no better at N = 1024 and worse at N = 64
(1.12 vs 1.10 x bare ``Batch.step``, best of 8): one lane per thread."""


def run_lanes(
    args: tuple[Scenario, QuadParams, str, int], shares: list, sizes: list, batches: list, progress, controllers: list
) -> list[dict]:
    """Several groups ("lanes"), each on its own Batch (nthread=1) and its own thread: a lane runs its
    compiled law for its simulations, then its ``Batch.step``, which releases the GIL, so each lane's
    law runs while the other lanes' physics does, and the law runs on every core. The kernels hold
    the GIL, so two lanes' laws never run at once (they need not: a lane's law is about 5 % of its
    physics). Loops are set up and run to their first step here, in the calling thread; an exception
    in a lane (or Ctrl-C here) stops every lane at its next step and is raised here."""
    from quadfl.sim.run.drivers import batch_group_loop

    abort = threading.Event()
    lanes = []  # (index, loop, batch, the first step's ids) of each loop still running
    results: list = [None] * len(batches)
    for j, (sh, m, b, c) in enumerate(zip(shares, sizes, batches, controllers)):
        loop = batch_group_loop(*args, sh, m, b, progress if j == 0 else None, c)
        try:
            lanes.append((j, loop, b, next(loop)))
        except StopIteration as stop:
            results[j] = stop.value
    calls = [lambda loop=loop, b=b, ids=ids: drive(loop, b, abort, ids, True) for _, loop, b, ids in lanes]
    for (j, *_), res in zip(lanes, side_by_side(calls, len(calls), abort)):
        results[j] = res
    return results

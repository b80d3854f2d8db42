"""Monte Carlo sweeps: N closed-loop runs of a base scenario with sampled parameters.

A spec (TOML) names a base scenario, N, a seed and distributions over initial state, plant
parameters and realism toggles (names in :data:`quadfl.sim.run.batch.PARAMETERS`)::

    scenario = "sim1"            # built-in name or a TOML path (relative to the spec)
    n = 1000
    seed = 1
    chunk = 100                  # simulations per task: one mujoco.batch.Batch each
    band = 0.1                   # m; a run converged if it completed with final |p - p_r| < band
    # duration = 5.0             # optional overrides of the scenario's horizon / step [s]
    # controller = "se3"         # paper (default), small-angle, se3, pid or "FILE.py:CLASS" (relative
                                 # to the spec); built-ins and batched controllers run as batches, others
                                 # one simulation after another (slower)

    [realism]                    # optional: replaces the scenario's [realism] table (same keys)
    rotor_limits = [0.0, 15.0]

    [vary]
    "plant.mass" = { uniform = [1.6, 2.4] }
    "initial.position.x" = { normal = [0.0, 0.1] }       # mean, std
    "realism.rotor_lag" = { list = [0.01, 0.02, 0.04] }  # drawn uniformly from the list

Every draw is checked where the spec is read, before any run, as the scenario's own tables are
(:func:`check_samples`): each sampled plant by :class:`quadfl.model.params.QuadParams` (a rigid body MuJoCo
can simulate), initial states and wind as ``[initial]`` and ``[realism]`` bound them; parameters the
plant vehicle cannot vary (an imported MJCF's gears, explicit rotor positions) are refused by name
(:func:`quadfl.sim.run.batch.check_plant_variation`), and the memory the sweep needs is bounded
(:func:`sweep_memory`). Errors are one line naming the key and, for a draw, its index and value.

All samples are drawn up front from one generator (seed, parameters in sorted-name order), and every
run's noise seed from a second one, so the table does not depend on how the runs are chunked or where
they execute: in-process (default) or on a Dask cluster (``scheduler="tcp://HOST:PORT"``), row for
row the same. Each run is reproducible alone: ``quadfl.sim.run.batch.case(scenario, overrides, i)``.
"""

from __future__ import annotations

import csv
import json
import math
import os
from collections.abc import Callable
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np

from quadfl.errors import QuadflError, ScenarioError, did_you_mean
from quadfl.scenario.format import MAX_STEPS, Scenario, check_duration, load_scenario, parse_flown_realism
from quadfl.scenario.realism import Realism
from quadfl.sim.run.batch import PARAMETERS, case, check_plant_variation, simulate_batch

__all__ = [
    "SweepSpec",
    "load_spec",
    "parse_spec",
    "sample",
    "check_samples",
    "run_case",
    "run_sweep",
    "SweepResult",
    "write_outputs",
    "format_summary",
]

_SPEC_KEYS = {
    "scenario",
    "n",
    "seed",
    "chunk",
    "band",
    "duration",
    "dt",
    "realism",
    "vary",
    "name",
    "envelope_points",
    "controller",
}
_DISTRIBUTIONS = ("uniform", "normal", "list")
MAX_RUNS = 10_000_000

# Parameters whose sampled values must be positive (> 0) or non-negative (>= 0). The plant's own
# numbers (mass, inertia entries, arm length, c) are checked by QuadParams, per sample (check_samples).
_POSITIVE = {"plant.inertia_scale", "realism.wind.gust_time"}
_NONNEGATIVE = {
    "realism.noise.position",
    "realism.noise.velocity",
    "realism.noise.attitude",
    "realism.noise.attitude_rate",
    "realism.wind.gust_std",
    "realism.wind.drag",
}

METRIC_COLUMNS = (
    "converged",
    "final_position_error",
    "rms_position_error",
    "max_position_error",
    "final_yaw_error",
    "peak_rotor_force",
    "min_rotor_force",
    "peak_applied_force",
    "min_applied_force",
    "time_in_saturation",
    "max_tilt",
    "final_time",
)


@dataclass(frozen=True)
class SweepSpec:
    """A validated sweep spec. ``data`` is the parsed TOML (what a Dask task receives)."""

    name: str
    scenario: Scenario
    n: int
    seed: int
    chunk: int
    band: float
    envelope_points: int
    vary: dict[str, tuple[str, tuple]]
    data: dict
    base_dir: str
    controller: str = "paper"
    """The spec's ``controller`` as written; :attr:`controller_ref` resolves a file against the spec's folder."""
    controller_ref: str = "paper"


def _int(value: Any, key: str, minimum: int) -> int:
    if isinstance(value, bool) or not isinstance(value, int) or value < minimum:
        raise ScenarioError(f"{key}: expected an integer >= {minimum}, got {_short(value)}")
    return value


def _number(value: Any, key: str) -> float:
    """A finite float; an int beyond float64 (TOML integers are unbounded in tomllib) is refused too."""
    if not isinstance(value, bool) and isinstance(value, int | float):
        try:
            x = float(value)
        except OverflowError:
            x = math.inf
        if math.isfinite(x):
            return x
    raise ScenarioError(f"{key}: expected a finite number, got {_short(value)}")


def _name(name: Any) -> str:
    """A key as a message shows it: as written when plain text, else its (shortened) repr."""
    text = str(name)
    return text if text.isprintable() and 0 < len(text) <= 60 else _short(text)


def _distribution(name: str, value: Any) -> tuple[str, tuple]:
    key = f"vary.{_name(name)}"
    if name not in PARAMETERS:
        raise ScenarioError(
            f"{key}: unknown parameter; {did_you_mean(name, PARAMETERS, 'parameters')} (see quadfl.sim.run.batch.PARAMETERS)"
        )
    expected = "expected one of { uniform = [lo, hi] }, { normal = [mean, std] }, { list = [...] }"
    if not isinstance(value, dict) or len(value) != 1:
        raise ScenarioError(f"{key}: {expected}, got {_short(value)}")
    if next(iter(value)) not in _DISTRIBUTIONS:
        kind = next(iter(value))
        raise ScenarioError(
            f"{key}: {expected}; unknown distribution {_short(kind)}, "
            f"{did_you_mean(kind, _DISTRIBUTIONS, 'distributions')}"
        )
    kind, args = next(iter(value.items()))
    if not isinstance(args, list):
        raise ScenarioError(f"{key}.{kind}: expected a list, got {_short(args)}")
    if kind == "list":
        if not args:
            raise ScenarioError(f"{key}.list: needs at least one value")
        vals = tuple(_number(v, f"{key}.list") for v in args)
        if name == "realism.seed" and any(v != int(v) or not 0 <= v <= 2**53 for v in vals):
            raise ScenarioError(f"{key}.list: seeds must be integers from 0 to 2^53 (held exactly as samples)")
        return kind, vals
    if name == "realism.seed":
        raise ScenarioError(f"{key}: seeds take a list, not {kind}")
    if len(args) != 2:
        raise ScenarioError(f"{key}.{kind}: expected 2 numbers, got {_short(args)}")
    a, b = (_number(v, f"{key}.{kind}") + 0.0 for v in args)  # -0.0 as 0.0: numpy refuses its sign bit
    if kind == "uniform" and not a <= b:
        raise ScenarioError(f"{key}.uniform: need lo <= hi, got {[a, b]}")
    if kind == "uniform" and not math.isfinite(b - a):
        raise ScenarioError(f"{key}.uniform: the range {[a, b]} overflows float64 (hi - lo is not finite)")
    if kind == "normal" and b < 0:
        raise ScenarioError(f"{key}.normal: std must be >= 0, got {b}")
    return kind, (a, b)


def _short(value: Any, limit: int = 60) -> str:
    """``repr(value)`` cut to ``limit`` characters (a hostile value must not make a long line)."""
    text = repr(value)
    return text if len(text) <= limit else text[: limit - 3] + "..."


def parse_spec(data: dict, base_dir: str | Path = ".", source: str = "<spec>", check: bool = True) -> SweepSpec:
    """Validate a parsed sweep spec; errors are one line naming the key.

    With ``check`` (default) every run's sampled values are drawn and checked as the
    scenario's own tables are (:func:`check_samples`), and the memory the sweep needs is bounded
    (:func:`sweep_memory`), so that a spec no run can take is refused before any run; a task
    (in-process or on Dask), given an already-checked spec, skips both.
    """
    if not isinstance(data, dict):
        raise ScenarioError(f"spec: expected a table of keys, got {type(data).__name__}")
    unknown = set(data) - _SPEC_KEYS
    if unknown:
        first = sorted(map(str, unknown))[0]
        raise ScenarioError(f"{_name(first)}: unknown key in {source}; {did_you_mean(first, _SPEC_KEYS, 'keys')}")
    for key in ("scenario", "n"):
        if key not in data:
            raise ScenarioError(f"{key}: missing key in {source}")
    n = _int(data["n"], "n", 1)
    if n > MAX_RUNS:
        raise ScenarioError(f"n: {n} runs exceeds the limit of {MAX_RUNS}")
    seed = _int(data.get("seed", 0), "seed", 0)
    chunk = _int(data.get("chunk", 64), "chunk", 1)
    band = _number(data.get("band", 0.1), "band")
    if band <= 0:
        raise ScenarioError(f"band: must be positive, got {band}")
    envelope_points = _int(data.get("envelope_points", 201), "envelope_points", 2)
    vary_table = data.get("vary", {})
    if not isinstance(vary_table, dict):
        raise ScenarioError("vary: expected a table of parameter = { distribution = [...] }")
    vary = {name: _distribution(name, value) for name, value in vary_table.items()}
    lag = vary.get("realism.rotor_lag")
    if lag is not None:
        low = min(lag[1]) if lag[0] == "list" else (lag[1][0] if lag[0] == "uniform" else -1.0)
        if not low > 0:
            raise ScenarioError(
                "vary.realism.rotor_lag: values must be > 0 (use a uniform range or a list of positive values)"
            )
    name = data.get("name")
    if name is not None and not isinstance(name, str):
        raise ScenarioError(f"name: expected a string, got {_short(name)}")
    # The scenario last: its reference is compiled symbolically (about a second).
    base_dir = Path(base_dir)
    ref = data["scenario"]
    if not isinstance(ref, str) or not ref:
        raise ScenarioError(f"scenario: expected a built-in name or a path, got {_short(ref)}")
    path = base_dir / ref
    try:
        scenario = load_scenario(path if ref.endswith(".toml") and path.is_file() else ref)
    except OSError as exc:  # e.g. a name too long for the file system (pathlib's is_file raises it)
        raise ScenarioError(f"scenario: cannot read {_short(ref)}: {exc.strerror or type(exc).__name__}") from None
    duration = data.get("duration")
    dt = data.get("dt")
    if duration is not None:
        duration = _number(duration, "duration")
        # A waypoint course not at rest at its end must not be run past it (as its own file refuses).
        check_duration(scenario.reference, duration, "duration")
    if dt is not None:
        dt = _number(dt, "dt")
    # The memory bound before the new horizon is checked (that samples the reference at every step).
    step = dt if dt is not None else scenario.dt
    horizon = (duration if duration is not None else scenario.duration) / step if step > 0 else math.nan
    if check and 0 < horizon <= MAX_STEPS:  # else with_overrides refuses the horizon
        _check_memory(n, len(vary), int(round(horizon)), envelope_points, chunk, None)
    scenario = _with_overrides(scenario, duration, dt)
    if "realism" in data:
        scenario = replace(scenario, realism=_spec_realism(data["realism"], scenario))
    if check:  # (a Dask worker, whose CPUs are not the sweep's lanes, skips it)
        _check_memory(n, len(vary), scenario.n_steps, envelope_points, chunk, None)
    # What the plant vehicle cannot vary (an MJCF's gears, explicit rotor positions), by name.
    check_plant_variation(scenario.plant_vehicle, vary, key="vary.")
    name = name if name is not None else f"sweep-{scenario.name}"
    # The spec's controller, else the scenario's own [controller] (its path already absolute), else the paper's.
    controller = data.get("controller", scenario.controller or "paper")
    ref = _controller_ref(controller, base_dir)
    make_sweep_controller(ref, scenario)  # a missing file or class, a failing constructor: one line now
    spec = SweepSpec(
        name=name,
        scenario=scenario,
        n=n,
        seed=seed,
        chunk=chunk,
        band=band,
        envelope_points=envelope_points,
        vary=vary,
        data=data,
        base_dir=str(base_dir),
        controller=controller,
        controller_ref=ref,
    )
    if check:
        check_samples(spec, sample(spec))
    return spec


def _spec_realism(table: Any, scenario: Scenario) -> Realism:
    """A spec's ``[realism]`` table, checked as the scenario file's own table is: with the plant
    vehicle's rotor radius (the ground effect's default) and aerodynamics (wind without ``drag``), the
    same refusals of a rotor lag beside a rotor model and of a ground effect without one, and the
    vehicle's own rotor limits where the table gives none."""
    flown = scenario.plant_vehicle
    realism = parse_flown_realism(table, scenario.dt, flown)
    if realism.rotor_limits is None and flown.params.rotor_limits is not None:
        realism = replace(realism, rotor_limits=flown.params.rotor_limits)
    return realism


MAX_SWEEP_BYTES = 8 * 2**30
"""Largest memory [bytes] a sweep may need in the process that runs and assembles it (the table, the
error envelope and the running chunks' references, see :func:`sweep_memory`), and at most
:data:`quadfl.sim.run.simulate.MAX_RUN_BYTES_FRACTION` of the memory available when it is read, as for a
single run; a larger spec is refused before any run."""


REFERENCE_BYTES_PER_STEP = 296
"""Bytes per step [B] a running chunk holds whatever N: the time grid, the reference sampled at every
step (position and 4 derivatives, yaw and 2: 18 numbers) and the kernels' copy of it, 37 float64
(measured with tracemalloc: 296.8 B a step at 1e5 and 2e5 steps)."""


CHUNK_BYTES = 1024
"""Bytes [B] of one chunk's bookkeeping besides its rows (its task, its part's arrays and dicts, its
copy of the envelope times: measured with tracemalloc, 335 B a chunk plus the envelope times, 400
chunks of 1 run against one of 400)."""


def sweep_memory(
    n: int, n_varied: int, steps: int, envelope_points: int, lanes: int = 1, chunk: int | None = None
) -> int:
    """Estimated bytes a sweep needs in the process that runs and assembles it.

    The table (:data:`METRIC_COLUMNS`, the varied values and about eight more columns, 8 bytes a
    cell), three copies of the (n, m) error envelope (the chunks' parts, their concatenation, the
    percentiles' working copy; m its samples per run as :func:`quadfl.sim.run.batch.simulate_batch` takes
    them), for each of ``lanes`` chunks running at once, :data:`REFERENCE_BYTES_PER_STEP` per step,
    and for each of the n / ``chunk`` chunks (None: n) :data:`CHUNK_BYTES` and its envelope times. A
    sweep records metrics, never full logs: nothing grows as n x steps beyond the envelope, whose
    m <= envelope_points.
    """
    every = max(1, steps // max(1, envelope_points - 1))
    m = steps // every + 1
    chunks = -(-n // (chunk or n))
    return (
        8 * n * (len(METRIC_COLUMNS) + n_varied + 8)
        + 3 * 8 * n * m
        + lanes * REFERENCE_BYTES_PER_STEP * (steps + 1)
        + chunks * (CHUNK_BYTES + 8 * m)
    )


def _lanes(n: int, chunk: int, threads: int | None) -> int:
    """Chunks an in-process sweep runs at once, at most (see :func:`_run_in_process`)."""
    threads = threads if threads else (os.cpu_count() or 1)
    return max(1, min(-(-n // chunk), threads * CHUNKS_PER_THREAD))


def _check_memory(
    n: int, n_varied: int, steps: int, envelope_points: int, chunk: int, threads: int | None, key: str = "n"
) -> None:
    from quadfl.sim.run.simulate import MAX_RUN_BYTES_FRACTION, _available_bytes

    lanes = _lanes(n, chunk, threads)
    need = sweep_memory(n, n_varied, steps, envelope_points, lanes, chunk)
    avail = _available_bytes()
    limit = MAX_SWEEP_BYTES if avail is None else min(MAX_SWEEP_BYTES, int(MAX_RUN_BYTES_FRACTION * avail))
    if need > limit:
        of = "" if limit == MAX_SWEEP_BYTES else f" ({MAX_RUN_BYTES_FRACTION:.0%} of the memory available)"
        raise ScenarioError(
            f"{key}: {n} runs of {steps} steps with envelope_points = {envelope_points}, {lanes} chunk(s) "
            f"at once, need about {need / 2**30:.3g} GiB (table, error envelope, each chunk's reference), "
            f"above the limit of {limit / 2**30:.3g} GiB{of}; lower n, envelope_points, the horizon "
            "or --threads, or raise chunk"
        )


def _with_overrides(scenario: Scenario, duration: float | None, dt: float | None) -> Scenario:
    """``scenario.with_overrides``, its messages naming the spec's keys (not the --duration / --dt options)."""
    try:
        return scenario.with_overrides(duration=duration, dt=dt)
    except ScenarioError as exc:
        text = str(exc)
        for option in ("--duration", "--dt"):
            if text.startswith(option + ":"):
                raise ScenarioError(option[2:] + text[len(option) :]) from None
        raise


def _controller_ref(value: Any, base_dir: Path) -> str:
    """The spec's ``controller`` with a FILE.py:CLASS path made relative to the spec's folder."""
    from quadfl.control import REGISTRY

    if not isinstance(value, str) or not value:
        raise ScenarioError(
            f'controller: expected a built-in name ({", ".join(REGISTRY)}) or "FILE.py:CLASS", got {value!r}'
        )
    if value in REGISTRY:
        return value
    from quadfl.control.policy import is_policy_spec, resolve_policy_path

    if is_policy_spec(value):  # policy:FILE.zip, onnx:FILE.onnx, torchscript:FILE.pt
        try:
            return resolve_policy_path(value, base_dir, key="controller")
        except QuadflError as exc:
            raise ScenarioError(str(exc)) from None
    path, sep, cls = value.rpartition(":")
    if not sep or not path or not cls:
        raise ScenarioError(
            f"controller: unknown controller {value!r}; choose one of {', '.join(REGISTRY)} or FILE.py:CLASS"
        )
    file = Path(path)
    return f"{file if file.is_absolute() else base_dir / file}:{cls}"


def make_sweep_controller(ref: str, scenario: Scenario):
    """The sweep's controller instance (built with the scenario's vehicle and gains); errors name the
    ``controller`` key."""
    from quadfl.control import resolve_controller

    own = scenario.controller is not None and ref == scenario.controller  # its [controller] options apply
    return resolve_controller(
        ref,
        scenario.vehicle.params,
        scenario.gains,
        option="controller",
        options=scenario.controller_options if own else None,
        gains_given=scenario.gains_given,
    )


def controller_mode(spec: SweepSpec) -> str:
    """How the sweep runs its controller: one of :data:`quadfl.sim.run.batch.BATCH_MODES`."""
    from quadfl.sim.run.batch import batch_mode

    return batch_mode(make_sweep_controller(spec.controller_ref, spec.scenario))


def load_spec(path: str | Path) -> SweepSpec:
    """Read and validate a sweep spec file (read by :func:`quadfl.scenario.format.read_toml`: its size and
    nesting bounded before parsing)."""
    from quadfl.scenario.format import read_toml

    path = Path(path)
    data = read_toml(path, what="spec")
    return parse_spec(data, path.parent, str(path))


def sample(spec: SweepSpec) -> dict[str, np.ndarray]:
    """The per-run values (N,) of every varied parameter, plus each run's noise seed."""
    rng = np.random.default_rng([spec.seed, 0])
    out: dict[str, np.ndarray] = {}
    for name in sorted(spec.vary):
        kind, args = spec.vary[name]
        if kind == "uniform":
            v = rng.uniform(args[0], args[1], spec.n)
        elif kind == "normal":
            v = rng.normal(args[0], args[1], spec.n)
        else:
            v = np.asarray(args, float)[rng.integers(0, len(args), spec.n)]
        if not np.isfinite(v).all():  # e.g. uniform over [-1e308, 1e308]: hi - lo overflows
            i = int(np.argmax(~np.isfinite(v)))
            raise ScenarioError(
                f"vary.{name}: sample {i} is {v[i]!r}, not finite ({kind} over {list(args)[:4]} overflows float64)"
            )
        bad = (v <= 0) if name in _POSITIVE else (v < 0) if name in _NONNEGATIVE else None
        if bad is not None and bad.any():
            need = "> 0" if name in _POSITIVE else ">= 0"
            raise ScenarioError(
                f"vary.{name}: sampled value {v[bad][0]:.4g} is not {need} (a normal draw can be; narrow it or use uniform)"
            )
        out[name] = v
    if "realism.seed" not in out:
        out["realism.seed"] = np.random.default_rng([spec.seed, 1]).integers(0, 2**31 - 1, spec.n).astype(float)
    lo = out.get("realism.rotor_limits.min")
    hi = out.get("realism.rotor_limits.max")
    base = spec.scenario.realism.rotor_limits
    if lo is not None or hi is not None:
        # the scenario's limits, (f_min, f_max) or one pair per rotor: a sampled bound replaces every
        # rotor's (quadfl.sim.run.batch.case), so it must clear the other bound of each rotor
        lim = None if base is None else np.broadcast_to(np.asarray(base, float).reshape(-1, 2), (4, 2))
        lo_v = lo if lo is not None else np.full(spec.n, lim[:, 0].max() if lim is not None else -np.inf)
        hi_v = hi if hi is not None else np.full(spec.n, lim[:, 1].min() if lim is not None else np.inf)
        if np.any(lo_v >= hi_v):
            raise ScenarioError("vary.realism.rotor_limits: a sampled f_min is not below f_max")
    return out


def check_samples(spec: SweepSpec, values: dict[str, np.ndarray]) -> None:
    """Refuse, before any run, sampled values that no run can take, as the scenario's own tables
    refuse them: one-line :class:`ScenarioError` naming the parameter and the first bad sample
    (its index and value).

    Initial states within :data:`quadfl.scenario.format.INITIAL_LIMIT` and finite values
    (:func:`quadfl.sim.run.batch.check_overrides`, the batch's own check); every sampled plant (mass,
    inertia tensor, c, arm length) a rigid body that MuJoCo can simulate, checked by
    :class:`quadfl.model.params.QuadParams` itself (the plant a run builds, :func:`quadfl.sim.run.batch.plant_params`):
    a positive definite tensor with I1 + I2 >= I3, numbers above mjMINVAL and within range, a
    non-singular allocation; wind only with drag, as ``[realism.wind]`` requires.
    """
    from quadfl.sim.run.batch import check_overrides

    _check_supports(spec)
    check_overrides(values, spec.n, key="vary.", dt=spec.scenario.dt)
    r = spec.scenario.realism
    wind = {
        **{f"realism.wind.velocity.{a}": r.wind_velocity[j] for j, a in enumerate("xyz")},
        "realism.wind.gust_std": r.gust_std,
    }
    aero = spec.scenario.plant_vehicle.aero is not None  # wind reaches it through the air velocity
    if not aero and any(k in spec.vary for k in (*wind, "realism.wind.drag")):
        drag = values.get("realism.wind.drag", np.full(spec.n, r.drag))
        for name, base in wind.items():  # as [realism.wind] refuses wind without drag
            bad = (values[name] != 0 if name in values else np.full(spec.n, base != 0)) & (drag == 0)
            if bad.any():
                i = int(np.argmax(bad))
                which = "realism.wind.drag" if "realism.wind.drag" in spec.vary else name
                raise ScenarioError(
                    f"vary.{which}: sample {i} has {name} = {values.get(name, np.full(spec.n, base))[i]:.6g} "
                    "with drag 0; wind acts through drag: give realism.wind.drag > 0 [N s^2/m^2]"
                )
    _check_plants(spec, values)


def _check_supports(spec: SweepSpec) -> None:
    """Each bounded distribution's support (a uniform's [lo, hi], a list's least and greatest value)
    within the range a scenario file allows for the parameter
    (:func:`quadfl.sim.run.batch.overrides.parameter_bounds`): a draw is held to the bounds the same
    number in a scenario file is. A normal distribution has no bounds: its samples are checked."""
    from quadfl.sim.run.batch.overrides import check_support

    for name, (kind, args) in sorted(spec.vary.items()):
        if kind == "normal":
            continue
        text = f"{kind} = {_short(list(args), 40)} reaches"
        check_support(name, min(args), max(args), key="vary.", dt=spec.scenario.dt, what=text)


PLANT_CHECK_BLOCK = 4096
"""Samples per block of the plant check (the (n, k) table of distinct plants is built block by block)."""

MAX_PLANT_SAMPLES = 200_000
"""Most distinct sampled plants a spec may draw. Each is checked by QuadParams itself, about 0.1 ms
a plant (100,000 plants took 9.5 s), so the check before any run stays under about 20 s; list
distributions repeat plants, and count once per distinct combination."""


def distinct_plants(spec: SweepSpec) -> int:
    """An upper bound on the distinct plants a spec draws: the product of its ``plant.*`` lists'
    lengths, n for any uniform or normal draw (capped at n); 0 when no plant parameter varies."""
    kinds = [spec.vary[k] for k in spec.vary if k.startswith("plant.")]
    if not kinds:
        return 0
    bound = 1
    for kind, args in kinds:
        bound = min(spec.n, bound * (len(set(args)) if kind == "list" else spec.n))
    return bound


def _check_plants(spec: SweepSpec, values: dict[str, np.ndarray]) -> None:
    """Each distinct sampled plant through QuadParams (see :func:`check_samples`)."""
    from quadfl.sim.run.batch import plant_params

    _check_effect_samples(spec, values)
    names = sorted(k for k in values if k.startswith("plant.") and not k.startswith(("plant.rotor.", "plant.aero.")))
    if not names:
        return
    distinct = distinct_plants(spec)
    if distinct > MAX_PLANT_SAMPLES:
        raise ScenarioError(
            f"n: {spec.n} runs draw up to {distinct} distinct plants ({', '.join(f'vary.{k}' for k in names)}), "
            f"more than the {MAX_PLANT_SAMPLES} checked before a sweep (each as a [plant] table is, about "
            "0.1 ms a plant); lower n, split the sweep (different seeds) or draw the plant from lists"
        )
    nominal = spec.scenario.plant_vehicle.params
    for start in range(0, spec.n, PLANT_CHECK_BLOCK):
        block = np.stack([values[k][start : start + PLANT_CHECK_BLOCK] for k in names], axis=1)
        _, first = np.unique(block, axis=0, return_index=True)  # list draws repeat: each plant once a block
        for j in np.sort(first):
            row = block[j]
            try:
                plant_params(nominal, dict(zip(names, row.tolist())))
            except (ValueError, QuadflError) as exc:  # VehicleError (a ValueError) naming its key
                raise ScenarioError(_sample_error(spec, names, row, start + int(j), exc)) from None


def _check_effect_samples(spec: SweepSpec, values: dict[str, np.ndarray]) -> None:
    """Each distinct sample of the ``plant.rotor.*`` / ``plant.aero.*`` values through the rotor and
    aerodynamic models' own checks, refused with the sample's index before any run."""
    from quadfl.sim.run.batch.overrides import _effects_plant

    names = sorted(k for k in values if k.startswith(("plant.rotor.", "plant.aero.")))
    if not names:
        return
    block = np.stack([values[k] for k in names], axis=1)
    _, first = np.unique(block, axis=0, return_index=True)
    for j in np.sort(first)[:MAX_PLANT_SAMPLES]:
        try:
            _effects_plant(spec.scenario, dict(zip(names, block[j].tolist())))
        except ScenarioError as exc:
            given = ", ".join(f"{n} = {v:.6g}" for n, v in zip(names, block[j]))
            raise ScenarioError(f"vary.{names[0]}: sample {int(j)} ({given}) is refused: {exc}") from None


_INERTIA_NAMES = ("plant.Ixx", "plant.Iyy", "plant.Izz", "plant.Ixy", "plant.Ixz", "plant.Iyz", "plant.inertia_scale")


def _sample_error(spec: SweepSpec, names: list[str], row: np.ndarray, i: int, exc: Exception) -> str:
    """``vary.plant.X: sample i (plant.X = v, ...) is refused, as a [plant] table would be: REASON``."""
    key = getattr(exc, "key", "")
    if key in ("inertia",) or key in {n[len("plant.") :] for n in _INERTIA_NAMES}:
        culprits = [n for n in names if n in _INERTIA_NAMES]
    elif key == "allocation":
        culprits = [n for n in names if n in ("plant.c", "plant.arm_length")]
    else:
        culprits = [n for n in names if n == f"plant.{key}"]
    culprits = culprits or names
    given = ", ".join(f"{n} = {v:.6g}" for n, v in zip(names, row) if n in culprits)
    hint = (
        " (a normal draw can be; narrow it or use uniform)"
        if any(spec.vary[n][0] == "normal" for n in culprits)
        else ""
    )
    reason = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
    return f"vary.{culprits[0]}: sample {i} ({given}) is refused, as a [plant] table would be: {reason}{hint}"


def run_case(spec: SweepSpec, i: int):
    """Run i of a sweep as a single run: ``simulate(sc, plant_params=pp)`` reproduces its row exactly.

    Returns ``(scenario, plant_params)`` (see :func:`quadfl.sim.run.batch.case`).
    """
    if not 0 <= i < spec.n:
        raise IndexError(f"run {i} is not in 0..{spec.n - 1}")
    return case(spec.scenario, sample(spec), i)


# ---- execution --------------------------------------------------------------------------------

_SPEC_CACHE: dict[str, SweepSpec] = {}


def _spec_from(data: dict, base_dir: str) -> SweepSpec:
    key = json.dumps([data, base_dir], sort_keys=True, default=str)
    spec = _SPEC_CACHE.get(key)
    if spec is None:
        spec = _SPEC_CACHE[key] = parse_spec(data, base_dir, check=False)  # checked where the sweep started
    return spec


def run_chunk(
    data: dict,
    base_dir: str,
    start: int,
    overrides: dict[str, np.ndarray],
    nthread: int,
    progress: Callable[[int], None] | None = None,
) -> dict:
    """One task: simulations start .. start + len of the spec as one Batch; returns columns."""
    spec = _spec_from(data, base_dir)
    n = len(next(iter(overrides.values())))
    controller = make_sweep_controller(spec.controller_ref, spec.scenario)
    res = simulate_batch(
        spec.scenario,
        n,
        overrides,
        controller=controller,
        nthread=nthread,
        record="metrics",
        band=spec.band,
        envelope_points=spec.envelope_points,
        progress=progress,
    )
    # A failed run's failure time: singular at row k (t_k, k rows recorded) or diverged on the step
    # into row k (k rows recorded through t_(k-1)): rows * dt either way.
    fail_time = np.where(res.status == "completed", np.nan, res.rows * spec.scenario.dt)
    return {
        "start": start,
        "status": res.status,
        "messages": res.messages,
        "metrics": res.metrics,
        "failure_time": fail_time,
        "envelope_t": res.envelope_t,
        "envelope": res.envelope,
    }


@dataclass
class SweepResult:
    """The table (one row per run) and the error envelope."""

    spec: SweepSpec
    columns: dict[str, np.ndarray]
    envelope_t: np.ndarray
    envelope: np.ndarray
    wall_time: float

    @property
    def parameters(self) -> list[str]:
        return sorted(self.spec.vary)


def _chunks(spec: SweepSpec, values: dict[str, np.ndarray]):
    for start in range(0, spec.n, spec.chunk):
        stop = min(spec.n, start + spec.chunk)
        yield start, {k: v[start:stop] for k, v in values.items()}


def run_sweep(
    spec: SweepSpec, *, threads: int | None = None, scheduler: str | None = None, client=None, progress: bool = False
) -> SweepResult:
    """Run every simulation of ``spec``: in-process, or as Dask tasks (``scheduler`` address or a ``client``)."""
    import time

    t0 = time.perf_counter()
    if scheduler is None and client is None:  # parse_spec assumed all CPUs; --threads may differ
        _check_memory(
            spec.n,
            len(spec.vary),
            spec.scenario.n_steps,
            spec.envelope_points,
            spec.chunk,
            threads,
            key="--threads" if threads else "n",
        )
    values = sample(spec)
    chunks = list(_chunks(spec, values))
    steps = spec.scenario.n_steps
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=spec.n, desc=spec.name, unit="run", leave=False, smoothing=0.1)
    parts = []
    try:
        if scheduler is None and client is None:
            nthread = threads if threads is not None else (os.cpu_count() or 1)
            from quadfl.diagnostics import mujoco_warnings_routed

            with mujoco_warnings_routed():  # MuJoCo's warnings as Python warnings, not MUJOCO_LOG.TXT
                parts = _run_in_process(spec, chunks, nthread, steps, bar)
        else:
            parts = _run_dask(spec, chunks, threads or 1, scheduler, client, bar)
    finally:
        if bar is not None:
            bar.close()
    parts.sort(key=lambda p: p["start"])
    return _assemble(spec, values, parts, time.perf_counter() - t0)


CHUNKS_PER_THREAD = 2
"""In-process sweeps of a compiled controller: chunks run at once per thread. With more lanes than
cores the OS balances them, so that a core slowed by other work delays the sweep by less than its
whole share, and the chunks' set-up overlaps the others' physics."""


def _run_in_process(spec: SweepSpec, chunks: list, nthread: int, steps: int, bar) -> list[dict]:
    """The chunks in this process. A compiled controller's chunks run side by side, each one Batch
    on one thread (a lane, as inside :func:`quadfl.sim.run.batch.simulate_batch`), up to
    :data:`CHUNKS_PER_THREAD` per thread, taken in order as lanes finish: every core stays
    busy until the last chunk ends, instead of idling at the end of each chunk while its slowest
    lane finishes, and a chunk's set-up overlaps the others' physics. Other controllers (their
    Python runs hold the GIL) run one chunk after another on ``nthread`` threads. The table does
    not depend on which (each run has its own inputs and seeds)."""
    import threading

    from quadfl.sim.run import batch as B

    lock = threading.Lock()
    stop = threading.Event()

    def ticker(size: int):
        done = [0.0]

        def tick(k):
            if stop.is_set():  # another chunk failed, or Ctrl-C
                raise B.Stopped
            if bar is not None:
                with lock:
                    new = size * k / steps
                    bar.update(new - done[0])
                    done[0] = new

        def finish():
            if bar is not None:
                with lock:
                    bar.update(size - done[0])

        return tick, finish

    mode = B.batch_mode(make_sweep_controller(spec.controller_ref, spec.scenario))
    workers = min(len(chunks), nthread * CHUNKS_PER_THREAD) if mode == "compiled" and nthread > 1 else 1
    if workers <= 1:
        parts = []
        for start, ov in chunks:
            tick, finish = ticker(len(ov["realism.seed"]))
            parts.append(run_chunk(spec.data, spec.base_dir, start, ov, nthread, tick))
            finish()
        return parts

    def one(start, ov):
        tick, finish = ticker(len(ov["realism.seed"]))
        part = run_chunk(spec.data, spec.base_dir, start, ov, 1, tick)
        finish()
        return part

    _spec_from(spec.data, spec.base_dir)  # parsed once here, not by the first chunks at once
    return B.side_by_side([lambda start=start, ov=ov: one(start, ov) for start, ov in chunks], workers, stop)


SCHEDULER_TIMEOUT_S = 3.0
"""Seconds to wait for a Dask scheduler to answer before ``--scheduler`` fails (Dask's own default
connect timeout is 30 s, and the client retries: an unreachable address took 11.4 s to fail)."""


def connect(scheduler: str, timeout: float = SCHEDULER_TIMEOUT_S):
    """A ``dask.distributed.Client`` of the scheduler at ``scheduler``, or one line naming the address:
    no answer within ``timeout`` seconds, a malformed address, or a peer that does not speak Dask's
    protocol."""
    try:
        from dask.distributed import Client
    except ImportError:
        raise ScenarioError(
            "--scheduler: dask.distributed is not installed (pip install 'dask[distributed]')"
        ) from None
    import warnings

    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # distributed's own warnings must not precede the line
            return Client(scheduler, timeout=timeout)
    except (OSError, TimeoutError) as exc:
        reason = _one_line(exc)
        raise ScenarioError(f"--scheduler: cannot connect to {scheduler!r} within {timeout:g} s ({reason})") from None
    except MemoryError:  # a peer's reply read as a Dask frame header of absurd length
        raise ScenarioError(f"--scheduler: {scheduler!r} answered, but not as a Dask scheduler") from None
    except Exception as exc:  # ValueError or TypeError for a malformed address, ...
        raise ScenarioError(
            f"--scheduler: cannot connect to {scheduler!r} ({type(exc).__name__}: {_one_line(exc)})"
        ) from None


def _one_line(exc: BaseException, limit: int = 200) -> str:
    text = " ".join(str(exc).split()) or type(exc).__name__
    return text if len(text) <= limit else text[: limit - 3] + "..."


def _run_dask(spec, chunks, nthread, scheduler, client, bar):
    try:
        from dask.distributed import as_completed
    except ImportError:
        raise ScenarioError(
            "--scheduler: dask.distributed is not installed (pip install 'dask[distributed]')"
        ) from None
    own = client is None
    if own:
        client = connect(scheduler)
    try:
        futures = [
            client.submit(run_chunk, spec.data, spec.base_dir, start, ov, nthread, None, pure=False)
            for start, ov in chunks
        ]
        parts = []
        for fut in as_completed(futures):
            part = fut.result()
            parts.append(part)
            if bar is not None:
                bar.update(len(part["status"]))
        return parts
    finally:
        if own:
            client.close()


def _assemble(spec, values, parts, wall) -> SweepResult:
    n = spec.n
    cols: dict[str, np.ndarray] = {"run": np.arange(n)}
    for name in sorted(values):
        cols[name] = values[name].astype(np.int64) if name == "realism.seed" else values[name]
    status = np.concatenate([p["status"] for p in parts])
    cols["status"] = status
    cols["failure"] = np.where(status == "completed", "none", status)
    cols["failure_time"] = np.concatenate([p["failure_time"] for p in parts])
    for m in METRIC_COLUMNS:
        cols[m] = np.concatenate([p["metrics"][m] for p in parts])
    cols["message"] = np.array(sum((list(p["messages"]) for p in parts), []), dtype=object)
    env = np.concatenate([p["envelope"] for p in parts], axis=0)
    return SweepResult(spec=spec, columns=cols, envelope_t=parts[0]["envelope_t"], envelope=env, wall_time=wall)


# ---- outputs -----------------------------------------------------------------------------------


def _fmt(v) -> str:
    if isinstance(v, (bool, np.bool_)):
        return "true" if v else "false"
    if isinstance(v, (float, np.floating)):
        return "" if not np.isfinite(v) else repr(float(v))
    return str(v)


def format_summary(res: SweepResult) -> str:
    """Lines for the terminal: failure and convergence rates, error and force statistics over completed runs."""
    c = res.columns
    n = len(c["run"])
    ok = c["status"] == "completed"
    lines = [
        f"{res.spec.name}: {n} runs of {res.spec.scenario.name} ({res.spec.scenario.duration:g} s, dt {res.spec.scenario.dt:g} s), "
        f"wall time {res.wall_time:.1f} s",
        f"  controller: {res.spec.controller} ({controller_mode(res.spec)})",
        f"  varied: {', '.join(res.parameters) or 'nothing'}",
        f"  completed {ok.sum()} / {n}; singular {(c['failure'] == 'singular').sum()}, diverged {(c['failure'] == 'diverged').sum()}",
        f"  converged (final |e_p| < {res.spec.band:g} m): {c['converged'].sum()} / {n} ({100 * c['converged'].mean():.1f} %)",
    ]
    if ok.any():

        def q(name, scale=1.0):
            v = c[name][ok] * scale
            return f"median {np.median(v):.3g}, 95 % {np.percentile(v, 95):.3g}, max {v.max():.3g}"

        lines += [
            f"  final |e_p| [m]: {q('final_position_error')}",
            f"  RMS |e_p| [m]: {q('rms_position_error')}",
            f"  max |e_p| [m]: {q('max_position_error')}",
            f"  |final yaw error| [rad]: {_absq(c['final_yaw_error'][ok])}",
            f"  peak commanded rotor force [N]: {q('peak_rotor_force')}",
            f"  min commanded rotor force [N]: median {np.median(c['min_rotor_force'][ok]):.3g}, min {c['min_rotor_force'][ok].min():.3g}",
            f"  time in saturation [s]: {q('time_in_saturation')}",
            f"  max tilt [deg]: {q('max_tilt', 180 / np.pi)}",
        ]
    return "\n".join(lines)


def sweep_metadata(res: SweepResult) -> dict:
    """What ran: the scenario, the controller (as the spec names it, and how it ran), N, the seed,
    the versions. Written as metadata.json (deterministic: no wall time)."""
    import mujoco

    from quadfl import __version__

    spec = res.spec
    return {
        "name": spec.name,
        "scenario": spec.scenario.name,
        "controller": spec.controller,
        "controller_mode": controller_mode(spec),
        "n": spec.n,
        "seed": spec.seed,
        "duration": spec.scenario.duration,
        "dt": spec.scenario.dt,
        "varied": res.parameters,
        "quadfl_version": __version__,
        "mujoco_version": mujoco.__version__,
    }


def _absq(v: np.ndarray) -> str:
    a = np.abs(v)
    return f"median {np.median(a):.3g}, 95 % {np.percentile(a, 95):.3g}, max {a.max():.3g}"


def write_outputs(res: SweepResult, out_dir: str | Path, plots: bool = True) -> list[Path]:
    """runs.csv (+ runs.parquet with pyarrow), summary.txt, envelope.npz and the plots."""
    out = Path(out_dir)
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise ScenarioError(f"--out: cannot create {str(out)!r}: {exc.strerror or exc}") from None
    written = []
    c = res.columns
    names = list(c)
    path = out / "runs.csv"
    with open(path, "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(names)
        for i in range(len(c["run"])):
            w.writerow([_fmt(c[k][i]) for k in names])
    written.append(path)
    try:
        import pyarrow as pa
        import pyarrow.parquet as pq
    except ImportError:
        pass
    else:
        table = pa.table({k: (v.astype(str) if v.dtype == object else v) for k, v in c.items()})
        pq.write_table(table, out / "runs.parquet")
        written.append(out / "runs.parquet")
    summary = format_summary(res)
    (out / "summary.txt").write_text(summary + "\n")
    written.append(out / "summary.txt")
    env = res.envelope
    with np.errstate(all="ignore"):
        import warnings

        with warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)  # all-NaN columns once every run has failed
            pct = np.nanpercentile(env, [5, 50, 95], axis=0) if env.size else np.zeros((3, 0))
    np.savez(out / "envelope.npz", t=res.envelope_t, p5=pct[0], median=pct[1], p95=pct[2])
    written.append(out / "envelope.npz")
    (out / "spec.json").write_text(json.dumps(res.spec.data, indent=2, default=str))
    written.append(out / "spec.json")
    (out / "metadata.json").write_text(json.dumps(sweep_metadata(res), indent=2) + "\n")
    written.append(out / "metadata.json")
    if plots:
        written += _plots(res, out, pct)
    return written


def _plots(res: SweepResult, out: Path, pct: np.ndarray) -> list[Path]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    c = res.columns
    ok = c["status"] == "completed"
    files = []
    fig, ax = plt.subplots(figsize=(7, 4))
    ax.fill_between(res.envelope_t, pct[0], pct[2], alpha=0.3, label="5-95 %")
    ax.plot(res.envelope_t, pct[1], label="median")
    ax.axhline(res.spec.band, color="k", ls=":", lw=1, label=f"band {res.spec.band:g} m")
    ax.set_yscale("log")
    ax.set_xlabel("t [s]")
    ax.set_ylabel("|p - p_r| [m]")
    ax.set_title(f"{res.spec.name}: position error envelope ({len(c['run'])} runs)")
    ax.legend()
    files.append(_save(fig, out / "envelope.png"))
    for name, label, fname in (
        ("final_position_error", "final |p - p_r| [m]", "hist_final_error.png"),
        ("peak_rotor_force", "peak commanded rotor force [N]", "hist_peak_force.png"),
    ):
        fig, ax = plt.subplots(figsize=(6, 4))
        v = c[name][ok]
        if len(v):
            ax.hist(v, bins=min(50, max(5, len(v) // 10)))
        ax.set_xlabel(label)
        ax.set_ylabel("runs (completed)")
        files.append(_save(fig, out / fname))
    params = [p for p in res.parameters if p != "realism.seed"]
    if params:
        cols = min(3, len(params))
        rows = math.ceil(len(params) / cols)
        fig, axes = plt.subplots(rows, cols, figsize=(4.5 * cols, 3.2 * rows), squeeze=False)
        failed = c["status"] != "completed"
        not_conv = ~c["converged"].astype(bool)
        for ax, p in zip(axes.flat, params):
            x = c[p]
            edges = np.unique(np.quantile(x, np.linspace(0, 1, 11)))
            if len(edges) < 2:
                edges = np.array([x.min() - 0.5, x.max() + 0.5])
            idx = np.clip(np.searchsorted(edges, x, side="right") - 1, 0, len(edges) - 2)
            mid = 0.5 * (edges[:-1] + edges[1:])
            cnt = np.bincount(idx, minlength=len(mid))
            with np.errstate(all="ignore"):
                ax.plot(mid, np.bincount(idx, failed, len(mid)) / cnt, "o-", label="failed (singular/diverged)")
                ax.plot(mid, np.bincount(idx, not_conv, len(mid)) / cnt, "s--", label="not converged")
            ax.set_xlabel(p)
            ax.set_ylabel("rate")
            ax.set_ylim(-0.05, 1.05)
        for ax in list(axes.flat)[len(params) :]:
            ax.axis("off")
        axes.flat[0].legend(fontsize=8)
        fig.suptitle("failure rate against each swept parameter")
        files.append(_save(fig, out / "failure_rate.png"))
    return files


def _save(fig, path: Path) -> Path:
    import matplotlib.pyplot as plt

    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path

"""Monte Carlo sweeps: N closed-loop runs of a base scenario with sampled parameters.

A spec (TOML) names a base scenario, N, a seed and distributions over initial state, plant
parameters and realism toggles (names in :data:`quadfl.batch.PARAMETERS`)::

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

All samples are drawn up front from one generator (seed, parameters in sorted-name order), and every
run's noise seed from a second one, so the table does not depend on how the runs are chunked or where
they execute: in-process (default) or on a Dask cluster (``scheduler="tcp://HOST:PORT"``), row for
row the same. Each run is reproducible alone: ``quadfl.batch.case(scenario, overrides, i)``.
"""

from __future__ import annotations

import csv
import json
import math
import os
import tomllib
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any, Callable

import numpy as np

from .batch import PARAMETERS, case, simulate_batch
from .errors import ScenarioError
from .scenarios import Scenario, load_scenario, parse_realism

__all__ = ["SweepSpec", "load_spec", "parse_spec", "sample", "run_case", "run_sweep", "SweepResult", "write_outputs", "format_summary"]

_SPEC_KEYS = {"scenario", "n", "seed", "chunk", "band", "duration", "dt", "realism", "vary", "name", "envelope_points",
              "controller"}
_DISTRIBUTIONS = ("uniform", "normal", "list")
MAX_RUNS = 10_000_000

# Parameters whose sampled values must be positive (> 0) or non-negative (>= 0).
_POSITIVE = {"plant.mass", "plant.Ixx", "plant.Iyy", "plant.Izz", "plant.inertia_scale", "plant.arm_length", "plant.c",
             "realism.wind.gust_time"}
_NONNEGATIVE = {"realism.noise.position", "realism.noise.velocity", "realism.noise.attitude",
                "realism.noise.attitude_rate", "realism.wind.gust_std", "realism.wind.drag"}

METRIC_COLUMNS = ("converged", "final_position_error", "rms_position_error", "max_position_error", "final_yaw_error",
                  "peak_rotor_force", "min_rotor_force", "peak_applied_force", "min_applied_force",
                  "time_in_saturation", "max_tilt", "final_time")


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
        raise ScenarioError(f"{key}: expected an integer >= {minimum}, got {value!r}")
    return value


def _number(value: Any, key: str) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value):
        raise ScenarioError(f"{key}: expected a finite number, got {value!r}")
    return float(value)


def _distribution(name: str, value: Any) -> tuple[str, tuple]:
    key = f"vary.{name}"
    if name not in PARAMETERS:
        close = [p for p in PARAMETERS if p.split(".")[-1] == name.split(".")[-1]] or sorted(PARAMETERS)[:4]
        raise ScenarioError(f"{key}: unknown parameter; e.g. {', '.join(close[:4])} (see quadfl.batch.PARAMETERS)")
    if not isinstance(value, dict) or len(value) != 1 or next(iter(value)) not in _DISTRIBUTIONS:
        raise ScenarioError(f"{key}: expected one of {{ uniform = [lo, hi] }}, {{ normal = [mean, std] }}, {{ list = [...] }}")
    kind, args = next(iter(value.items()))
    if not isinstance(args, list):
        raise ScenarioError(f"{key}.{kind}: expected a list, got {args!r}")
    if kind == "list":
        if not args:
            raise ScenarioError(f"{key}.list: needs at least one value")
        vals = tuple(_number(v, f"{key}.list") for v in args)
        if name == "realism.seed" and any(v != int(v) or v < 0 for v in vals):
            raise ScenarioError(f"{key}.list: seeds must be non-negative integers")
        return kind, vals
    if name == "realism.seed":
        raise ScenarioError(f"{key}: seeds take a list, not {kind}")
    if len(args) != 2:
        raise ScenarioError(f"{key}.{kind}: expected 2 numbers, got {args!r}")
    a, b = (_number(v, f"{key}.{kind}") for v in args)
    if kind == "uniform" and not a <= b:
        raise ScenarioError(f"{key}.uniform: need lo <= hi, got {[a, b]}")
    if kind == "normal" and b < 0:
        raise ScenarioError(f"{key}.normal: std must be >= 0, got {b}")
    return kind, (a, b)


def parse_spec(data: dict, base_dir: str | Path = ".", source: str = "<spec>") -> SweepSpec:
    """Validate a parsed sweep spec; errors are one line naming the key."""
    unknown = set(data) - _SPEC_KEYS
    if unknown:
        raise ScenarioError(f"{sorted(unknown)[0]}: unknown key in {source}; use {', '.join(sorted(_SPEC_KEYS))}")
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
            raise ScenarioError("vary.realism.rotor_lag: values must be > 0 (use a uniform range or a list of positive values)")
    # The scenario last: its reference is compiled symbolically (about a second).
    base_dir = Path(base_dir)
    ref = data["scenario"]
    if not isinstance(ref, str):
        raise ScenarioError(f"scenario: expected a built-in name or a path, got {ref!r}")
    path = base_dir / ref
    scenario = load_scenario(path if ref.endswith(".toml") and path.is_file() else ref)
    duration = data.get("duration")
    dt = data.get("dt")
    if duration is not None:
        duration = _number(duration, "duration")
    if dt is not None:
        dt = _number(dt, "dt")
    scenario = scenario.with_overrides(duration=duration, dt=dt)
    if "realism" in data:
        scenario = replace(scenario, realism=parse_realism(data["realism"], scenario.dt))
    name = str(data.get("name", f"sweep-{scenario.name}"))
    controller = data.get("controller", "paper")
    ref = _controller_ref(controller, base_dir)
    make_sweep_controller(ref, scenario)  # a missing file or class, a failing constructor: one line now
    return SweepSpec(name=name, scenario=scenario, n=n, seed=seed, chunk=chunk, band=band,
                     envelope_points=envelope_points, vary=vary, data=data, base_dir=str(base_dir),
                     controller=controller, controller_ref=ref)


def _controller_ref(value: Any, base_dir: Path) -> str:
    """The spec's ``controller`` with a FILE.py:CLASS path made relative to the spec's folder."""
    from .controllers import REGISTRY

    if not isinstance(value, str) or not value:
        raise ScenarioError(f"controller: expected a built-in name ({', '.join(REGISTRY)}) or \"FILE.py:CLASS\", got {value!r}")
    if value in REGISTRY:
        return value
    path, sep, cls = value.rpartition(":")
    if not sep or not path or not cls:
        raise ScenarioError(f"controller: unknown controller {value!r}; choose one of {', '.join(REGISTRY)} or FILE.py:CLASS")
    file = Path(path)
    return f"{file if file.is_absolute() else base_dir / file}:{cls}"


def make_sweep_controller(ref: str, scenario: Scenario):
    """The sweep's controller instance (built with the scenario's vehicle and gains); errors name the
    ``controller`` key."""
    from .controllers import resolve_controller

    return resolve_controller(ref, scenario.vehicle.params, scenario.gains, option="controller")


def controller_mode(spec: SweepSpec) -> str:
    """How the sweep runs its controller: one of :data:`quadfl.batch.BATCH_MODES`."""
    from .batch import batch_mode

    return batch_mode(make_sweep_controller(spec.controller_ref, spec.scenario))


def load_spec(path: str | Path) -> SweepSpec:
    """Read and validate a sweep spec file."""
    path = Path(path)
    if not path.is_file():
        raise ScenarioError(f"spec: no such file {str(path)!r}")
    try:
        data = tomllib.loads(path.read_text())
    except tomllib.TOMLDecodeError as exc:
        raise ScenarioError(f"spec: {str(path)!r} is not valid TOML ({exc})") from None
    except OSError as exc:
        raise ScenarioError(f"spec: cannot read {str(path)!r}: {exc.strerror}") from None
    except UnicodeDecodeError as exc:
        raise ScenarioError(f"spec: {str(path)!r} is not UTF-8 text (byte {exc.start})") from None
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
        bad = (v <= 0) if name in _POSITIVE else (v < 0) if name in _NONNEGATIVE else None
        if bad is not None and bad.any():
            need = "> 0" if name in _POSITIVE else ">= 0"
            raise ScenarioError(f"vary.{name}: sampled value {v[bad][0]:.4g} is not {need} (a normal draw can be; narrow it or use uniform)")
        out[name] = v
    if "realism.seed" not in out:
        out["realism.seed"] = np.random.default_rng([spec.seed, 1]).integers(0, 2**31 - 1, spec.n).astype(float)
    lo = out.get("realism.rotor_limits.min")
    hi = out.get("realism.rotor_limits.max")
    base = spec.scenario.realism.rotor_limits
    if lo is not None or hi is not None:
        lo_v = lo if lo is not None else np.full(spec.n, base[0] if base else -np.inf)
        hi_v = hi if hi is not None else np.full(spec.n, base[1] if base else np.inf)
        if np.any(lo_v >= hi_v):
            raise ScenarioError("vary.realism.rotor_limits: a sampled f_min is not below f_max")
    return out


def run_case(spec: SweepSpec, i: int):
    """Run i of a sweep as a single run: ``simulate(sc, plant_params=pp)`` reproduces its row exactly.

    Returns ``(scenario, plant_params)`` (see :func:`quadfl.batch.case`).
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
        spec = _SPEC_CACHE[key] = parse_spec(data, base_dir)
    return spec


def run_chunk(data: dict, base_dir: str, start: int, overrides: dict[str, np.ndarray], nthread: int,
              progress: Callable[[int], None] | None = None) -> dict:
    """One task: simulations start .. start + len of the spec as one Batch; returns columns."""
    spec = _spec_from(data, base_dir)
    n = len(next(iter(overrides.values())))
    controller = make_sweep_controller(spec.controller_ref, spec.scenario)
    res = simulate_batch(spec.scenario, n, overrides, controller=controller, nthread=nthread, record="metrics",
                         band=spec.band, envelope_points=spec.envelope_points, progress=progress)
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


def run_sweep(spec: SweepSpec, *, threads: int | None = None, scheduler: str | None = None, client=None,
              progress: bool = False) -> SweepResult:
    """Run every simulation of ``spec``: in-process, or as Dask tasks (``scheduler`` address or a ``client``)."""
    import time

    t0 = time.perf_counter()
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
    on one thread (a lane, as inside :func:`quadfl.batch.simulate_batch`), up to
    :data:`CHUNKS_PER_THREAD` per thread, taken in order as lanes finish: every core stays
    busy until the last chunk ends, instead of idling at the end of each chunk while its slowest
    lane finishes, and a chunk's set-up overlaps the others' physics. Other controllers (their
    Python runs hold the GIL) run one chunk after another on ``nthread`` threads. The table does
    not depend on which (each run has its own inputs and seeds)."""
    import threading

    from . import batch as B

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


def _run_dask(spec, chunks, nthread, scheduler, client, bar):
    try:
        from dask.distributed import Client, as_completed
    except ImportError:
        raise ScenarioError("--scheduler: dask.distributed is not installed (pip install 'dask[distributed]')") from None
    own = client is None
    if own:
        try:
            client = Client(scheduler, timeout=10)
        except Exception as exc:  # OSError, TimeoutError, ValueError for a bad address
            raise ScenarioError(f"--scheduler: cannot connect to {scheduler!r} ({type(exc).__name__}: {exc})") from None
    try:
        futures = [client.submit(run_chunk, spec.data, spec.base_dir, start, ov, nthread, None, pure=False)
                   for start, ov in chunks]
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

    from . import __version__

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
    for name, label, fname in (("final_position_error", "final |p - p_r| [m]", "hist_final_error.png"),
                               ("peak_rotor_force", "peak commanded rotor force [N]", "hist_peak_force.png")):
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
        for ax in list(axes.flat)[len(params):]:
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

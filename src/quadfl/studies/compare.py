"""The comparison benchmark: every controller on every trajectory, one table, plots and videos.

``quadfl compare [--controllers paper,small-angle,se3,pid,FILE.py:CLASS] [--suite NAME ...] --out DIR``

Each (trajectory, controller) pair is one closed-loop run of the trajectory's scenario file from its
initial state (the same for every controller) on the same plant and parameters, with the
scenario's gains given to every controller (the baselines match their gains to them, see
:mod:`quadfl.control.tuning`). A run that goes singular, diverges, or loses track
(|p - p_r| > :data:`LOST_TRACK_LIMIT`) stops there and is reported as failed with the reason; its
figures are over the part that was flown.

Outputs in DIR: ``comparison.csv`` (one row per run), ``comparison.md`` (one table per trajectory,
with its plot), ``plots/<trajectory>.png`` (position error and tilt against time) and, with
``video=True``, ``videos/<trajectory>.mp4`` (all controllers' vehicles in one scene). All but the
videos are deterministic: two runs write identical files.
"""

from __future__ import annotations

import csv
import re
import sys
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import asdict, dataclass, field, fields
from pathlib import Path

import numpy as np

from quadfl.control import CheckedController, ControllerError, controller_label, resolve_controller
from quadfl.control.gains import CG1
from quadfl.diagnostics import mujoco_warnings_routed
from quadfl.errors import QuadflError
from quadfl.log import ExitStatus, SimLog
from quadfl.model.kinematics import wrap_angle
from quadfl.model.params import PAPER_PARAMS, QuadParams
from quadfl.model.vehicle import Vehicle
from quadfl.scenario.format import builtin_names, load_scenario
from quadfl.sim.metrics import (
    LOST_TRACK_LIMIT,
    SETTLE_FLOOR,
    SETTLE_FRACTION,
    position_settling_time,
    saturation,
    significant,
    tilt_angle,
)
from quadfl.sim.run.batch import batch_mode, simulate_logs
from quadfl.sim.run.simulate import simulate

__all__ = [
    "DEFAULT_SUITE",
    "DEFAULT_CONTROLLERS",
    "LOST_TRACK_LIMIT",
    "SETTLE_FRACTION",
    "SETTLE_FLOOR",
    "RunSummary",
    "Comparison",
    "summarize_run",
    "run_comparison",
    "write_report",
]

DEFAULT_SUITE = (
    "sim1",
    "sim2-cg1",
    "suite-helix",
    "suite-figure8",
    "suite-fast-circle",
    "suite-step",
    "suite-loop",
    "suite-waypoints",
)
DEFAULT_CONTROLLERS = ("paper", "small-angle", "se3", "pid")
# LOST_TRACK_LIMIT (|e_p| [m] beyond which a run has lost track) and the settling band
# SETTLE_FRACTION, SETTLE_FLOOR have their one home in quadfl.sim.metrics (also used by quadfl run).
YAW_UNDEFINED_THETA = 89.0
"""[deg] Past this |theta| the XYZ yaw psi of a run is reported as n/a (Euler angles near their singularity)."""


@dataclass(frozen=True)
class RunSummary:
    """Figures of one run. Lengths in m, angles in deg, forces in N, times in s; NaN where undefined.

    rms/max/final_error: |p - p_r| over the flown part. late_rms_error: RMS of |p - p_r| over the
    second half of the horizon (the tracking error once the start-up transient is over; NaN for a
    run that stopped early). yaw_rms/yaw_final: psi - psi_r wrapped to
    [-180, 180) deg. settling_time: the last time |e_p| is outside the settling band (0 if never;
    NaN if still outside at the end). peak_force: max |f_i| commanded; peak_applied_force: max |f_i|
    the rotors gave (the commands clipped to the rotor limits; = peak_force without limits);
    saturated_time: time with a clipped command (:func:`quadfl.sim.metrics.saturation`). vehicle: the
    simulated vehicle's name. effort: int sum f_i^2 dt [N^2 s] of the forces the rotors gave
    (the log's ``applied_forces`` where it has them: the held commands clipped to the rotor limits, or
    the lagged rotors' forces; else the held commands). max_tilt: max angle between body and world z. failure: "" or the reason. max_abs_theta: max
    |theta| (the Euler pitch whose cos(theta) = 0 is the singularity of J and of the paper's N).
    """

    trajectory: str
    controller: str
    status: str
    end_time: float
    rms_error: float
    max_error: float
    final_error: float
    late_rms_error: float
    yaw_rms: float
    yaw_final: float
    settling_time: float
    peak_force: float
    effort: float
    max_tilt: float
    failure: str = ""
    max_abs_theta: float = float("nan")
    vehicle: str = ""
    peak_applied_force: float = float("nan")
    saturated_time: float = float("nan")

    @property
    def completed(self) -> bool:
        return self.status == ExitStatus.COMPLETED.value

    def brief(self) -> str:
        """The per-run progress text: 'RMS |e_p| 0.0123 m, peak f 0.0879 N' (significant digits, so
        a 28 g vehicle's forces do not read 0), or the failure."""
        if not self.completed:
            return self.failure
        return f"RMS |e_p| {_sig(self.rms_error)} m, peak f {_sig(self.peak_force)} N"


def _sig(value: float, digits: int = 3) -> str:
    """``value`` to ``digits`` significant digits ('0.0879', '552', '1.23e+04'); '–' if not finite."""
    return "–" if not np.isfinite(value) else significant(value, digits)


def _short_reason(message: str) -> str:
    return " ".join(message.split(";")[0].split())


def summarize_run(trajectory: str, controller: str, log: SimLog | None, failure: str = "") -> RunSummary:
    """The figures of :class:`RunSummary` from a log (None: the run could not start)."""
    nan = float("nan")
    if log is None or log.n == 0:
        return RunSummary(
            trajectory,
            controller,
            "error",
            nan,
            nan,
            nan,
            nan,
            nan,
            nan,
            nan,
            nan,
            nan,
            nan,
            nan,
            failure or "no samples",
        )
    t = log.t
    err = np.linalg.norm(log.position_error, axis=1)
    yaw = wrap_angle(log.yaw_error)
    settle = position_settling_time(log)  # the one definition (quadfl.sim.metrics); NaN for a failed run
    forces = log.rotor_forces
    dt = float(log.metadata.get("dt", t[1] - t[0] if len(t) > 1 else 0.0))
    # Row k is held over [t_k, t_k + dt); the last row of a completed run is never applied. The effort
    # is of what the rotors gave (applied_forces: clipped, lagged), where the log has it.
    given = log.arrays.get("applied_forces", forces)
    applied = given[:-1] if len(given) > 1 else given[:0]
    late = t >= 0.5 * float(log.metadata.get("duration", t[-1]))
    late_rms = float(np.sqrt(np.mean(err[late] ** 2))) if log.status is ExitStatus.COMPLETED and late.any() else nan
    if failure == "" and log.status is not ExitStatus.COMPLETED:
        failure = _short_reason(log.message) or log.status.value
    return RunSummary(
        trajectory=trajectory,
        controller=controller,
        status=log.status.value,
        end_time=float(t[-1]),
        rms_error=float(np.sqrt(np.mean(err**2))),
        max_error=float(err.max()),
        final_error=float(err[-1]),
        late_rms_error=late_rms,
        yaw_rms=float(np.degrees(np.sqrt(np.mean(yaw**2)))),
        yaw_final=float(np.degrees(yaw[-1])),
        settling_time=settle,
        peak_force=float(np.abs(forces).max()),
        effort=float(np.nansum(applied**2) * dt),  # a NaN row was never applied
        max_tilt=float(np.degrees(tilt_angle(log.attitude).max())),
        failure=failure,
        max_abs_theta=float(np.degrees(np.abs(log.attitude[:, 1]).max())),
        vehicle=str((log.metadata.get("plant_vehicle") or log.metadata.get("vehicle") or {}).get("name", "")),
        peak_applied_force=_peak_applied(log),
        saturated_time=saturation(log)[1],
    )


def _peak_applied(log: SimLog) -> float:
    """max |f_i| the rotors gave: ``applied_forces`` (NaN rows never applied are skipped), else the commands."""
    applied = np.abs(log.arrays.get("applied_forces", log.rotor_forces))
    return float(np.nanmax(applied)) if np.isfinite(applied).any() else float("nan")


@dataclass
class Comparison:
    """All runs: ``rows`` in (trajectory, controller) order, ``logs[(trajectory, controller)]``."""

    trajectories: list[str]
    controllers: list[str]
    rows: list[RunSummary] = field(default_factory=list)
    logs: dict[tuple[str, str], SimLog] = field(default_factory=dict)
    descriptions: dict[str, str] = field(default_factory=dict)
    durations: dict[str, float] = field(default_factory=dict)
    engine: str = "mujoco"
    wall_seconds: dict[tuple[str, str], float] = field(default_factory=dict)
    vehicles: dict[str, str] = field(default_factory=dict)
    """Per trajectory: the vehicle flown, in words (:func:`_vehicle_text`)."""

    def row(self, trajectory: str, controller: str) -> RunSummary:
        return next(r for r in self.rows if r.trajectory == trajectory and r.controller == controller)


def _unique_labels(specs: Sequence[str]) -> list[str]:
    """Labels of the controller specs, told apart by what differs: the class name of FILE.py:CLASS,
    or ``file:CLASS`` (the file's stem) where two files hold classes of one name; a repeated spec
    gets ``-2``, ``-3``."""
    short = [controller_label(spec) for spec in specs]
    labels = []
    for spec, label in zip(specs, short):
        if short.count(label) > 1 and ":" in spec and spec.rpartition(":")[0]:
            label = f"{Path(spec.rpartition(':')[0]).stem}:{label}"
        labels.append(label)
    out: list[str] = []
    seen: dict[str, int] = {}
    for label in labels:
        seen[label] = seen.get(label, 0) + 1
        out.append(label if seen[label] == 1 else f"{label}-{seen[label]}")
    return out


def _trajectory_labels(names: Sequence[str], scenarios: Sequence) -> list[str]:
    """Labels of the suite's trajectories (they name files): a built-in by itself, a TOML file by its
    stem; where two would share a label, the vehicle is added if theirs differ, else the file's
    folder, else ``-2``, ``-3``."""
    base = [name if name in builtin_names() else re.sub(r"[^A-Za-z0-9_.-]+", "_", Path(name).stem) for name in names]
    labels = list(base)
    for i, label in enumerate(base):
        same = [j for j, b in enumerate(base) if b == label]
        if len(same) < 2:
            continue
        vehicles = {scenarios[j].vehicle.name for j in same}
        folders = {Path(names[j]).parent.name for j in same}
        if len(vehicles) == len(same):
            labels[i] = f"{label}-{scenarios[i].vehicle.name}"
        elif len(folders) == len(same) and Path(names[i]).parent.name:
            labels[i] = f"{Path(names[i]).parent.name}-{label}"
    labels = [re.sub(r"[^A-Za-z0-9_.-]+", "_", label) for label in labels]
    out: list[str] = []
    seen: dict[str, int] = {}
    for label in labels:
        seen[label] = seen.get(label, 0) + 1
        out.append(label if seen[label] == 1 else f"{label}-{seen[label]}")
    return out


def run_comparison(
    controllers: Sequence[str] = DEFAULT_CONTROLLERS,
    suite: Sequence[str] = DEFAULT_SUITE,
    *,
    engine: str = "mujoco",
    duration: float | None = None,
    params: QuadParams | None = None,
    vehicle: Vehicle | None = None,
    on_run: Callable[[RunSummary, float], None] | None = None,
    batch: bool = True,
    nthread: int = 2,
    notice: Callable[[str], None] | None = None,
    options: Mapping[str, Mapping[str, object]] | None = None,
) -> Comparison:
    """Run every controller (registry name or FILE.py:CLASS) on every trajectory (scenario name or file).

    Scenarios and controllers are all resolved before the first run, so a bad name fails at once.
    ``duration`` [s] caps every trajectory's horizon (default: the scenario files' durations).
    ``on_run(summary, wall_seconds)`` is called after each run (progress printing).
    ``params`` is the controllers' vehicle model; by default each trajectory's own ``[vehicle]``.
    ``vehicle`` flies every trajectory on that vehicle instead (its limits too, unless a trajectory's
    ``[realism]`` sets its own).

    With ``batch`` (default) and the MuJoCo engine each trajectory's compiled controllers (the
    built-ins) run as one ``mujoco.batch`` Batch of one simulation each (``nthread`` threads), a
    batched user controller (``batched = True``) in a Batch of its own; every log equals its
    sequential run bit for bit (``batch=False`` runs one after another). Other controllers run one
    after another; ``notice`` (default: a line on stderr) says so once.

    ``options`` maps a controller (its spec as given in ``controllers``) to keyword arguments of its
    constructor (``quadfl compare --controller-option CONTROLLER:KEY=VALUE``); the other controllers
    are built without them.
    """
    if not controllers:
        raise QuadflError("--controllers: give at least one controller")
    if not suite:
        raise QuadflError("--suite: give at least one trajectory")
    # Build each controller once up front (with the paper's CG1; each run gets its scenario's
    # gains): an error in any spec is reported before the scenarios are parsed and run.
    options = {spec: dict(kw) for spec, kw in (options or {}).items() if kw}
    for spec in options:
        if spec not in controllers:
            raise QuadflError(f"--controller-option: controller {spec!r} is not among --controllers")

    def opts(spec: str) -> tuple[dict | None, dict | None]:
        kw = options.get(spec)
        return (kw, {k: f"--controller-option {spec}:{k}" for k in kw}) if kw else (None, None)

    for spec in controllers:
        kw, sources = opts(spec)
        resolve_controller(spec, params or PAPER_PARAMS, CG1, option="--controllers", options=kw, sources=sources)
    loaded = []
    for name in suite:
        sc = load_scenario(name).with_overrides(engine=engine)
        if vehicle is not None:
            sc = sc.with_vehicle(vehicle)
        if duration is not None and duration < sc.duration:
            sc = sc.with_overrides(duration=max(1, round(duration / sc.dt)) * sc.dt)
        loaded.append(sc)
    # A built-in is named by itself; a TOML file by its file stem (names become file names), told
    # apart by vehicle or folder where two files share a stem.
    scenarios = list(zip(_trajectory_labels(suite, loaded), loaded))
    labels = _unique_labels(controllers)
    comp = Comparison(trajectories=[n for n, _ in scenarios], controllers=labels, engine=engine)
    batched = batch and engine == "mujoco"
    jobs = []  # per trajectory: (scenario, controllers, modes)
    noticed = set()
    for name, sc in scenarios:
        comp.descriptions[name] = sc.description
        comp.durations[name] = sc.duration
        comp.vehicles[name] = _vehicle_text(sc)
        vehicle_params = sc.vehicle.params if params is None else params
        ctrls = [
            CheckedController(
                resolve_controller(
                    spec,
                    vehicle_params,
                    sc.gains,
                    option="--controllers",
                    gains_given=sc.gains_given,
                    options=opts(spec)[0],
                    sources=opts(spec)[1],
                ),
                label=label,
                max_position_error=LOST_TRACK_LIMIT,
            )
            for spec, label in zip(controllers, labels)
        ]
        modes = [batch_mode(c) if batched else "per-simulation" for c in ctrls]
        for label, mode in zip(labels, modes):
            if batched and mode == "per-simulation" and label not in noticed:
                noticed.add(label)
                (notice or _stderr_notice)(
                    f"controller {label} has no batched step (batched = True): it runs one "
                    "simulation after another, slower than a batch"
                )
        jobs.append((sc, ctrls, modes, vehicle_params))
    # The batches of the trajectories run on ``nthread`` threads, longest first (Batch.step releases the
    # GIL; each Batch steps its few simulations on one thread, so no thread waits on another per step).
    # The controllers without a batch run afterwards on this thread, one simulation after another.
    # MuJoCo's warnings (the batches' models compiled and stepped) as Python warnings, not MUJOCO_LOG.TXT
    with mujoco_warnings_routed():
        order = sorted(range(len(jobs)), key=lambda i: -jobs[i][0].n_steps)
        pool = None
        futures: dict = {}
        if batched and any(m != "per-simulation" for job in jobs for m in job[2]):
            from quadfl.sim.engine.cache import load

            load()  # build or import the kernels once, before the threads start
            if nthread > 1 and len(jobs) > 1:
                from concurrent.futures import ThreadPoolExecutor

                pool = ThreadPoolExecutor(min(nthread, len(jobs)))
                futures = {i: pool.submit(_batch_job, *jobs[i]) for i in order}
            else:
                futures = {i: _batch_job(*jobs[i]) for i in order}
        try:
            # Rows in suite order, each trajectory as soon as its batches are done (progress).
            for i, ((name, _), (sc, ctrls, _modes, vehicle_params)) in enumerate(zip(scenarios, jobs)):
                done = futures.get(i)
                # index -> (log, failure, wall); every index has its future where there is a pool
                results = dict((done.result() if pool is not None and done is not None else done) or {})
                if len(results) < len(ctrls) and pool is not None:
                    pool.shutdown(wait=True)  # no model is compiled while batches are built on other threads
                for j, ctrl in enumerate(ctrls):
                    if j in results:
                        continue
                    t1 = time.perf_counter()
                    try:
                        results[j] = (simulate(sc, engine, params=vehicle_params, controller=ctrl), "")
                    except ControllerError as exc:
                        results[j] = (None, f"controller error: {exc}")
                    results[j] = (*results[j], time.perf_counter() - t1)
                for j, label in enumerate(labels):
                    log, failure, wall = results[j]
                    if log is not None:
                        comp.logs[(name, label)] = log
                    summary = summarize_run(name, label, log, failure=failure)
                    comp.wall_seconds[(name, label)] = wall
                    comp.rows.append(summary)
                    if on_run is not None:
                        on_run(summary, wall)
        finally:
            if pool is not None:
                pool.shutdown(wait=True, cancel_futures=True)
    return comp


def _vehicle_text(sc) -> str:
    """'crazyflie (m = 0.028 kg, hover 0.0687 N per rotor, rotor limits [0, 0.0879] N)'."""
    v = sc.plant_vehicle
    p = v.params
    hover = [float(f) for f in p.hover_forces]
    per = (
        f"hover {_sig(hover[0])} N per rotor"
        if max(hover) - min(hover) <= 1e-12 * max(map(abs, hover))
        else "hover [" + ", ".join(_sig(f) for f in hover) + "] N"
    )
    lim = getattr(sc.realism, "rotor_limits", None)
    if lim is None:
        lim_text = "no rotor limits"
    else:
        arr = np.broadcast_to(np.asarray(lim, float), (4, 2))
        lim_text = (
            "rotor limits [" + ", ".join(_sig(x) for x in arr[0]) + "] N"
            if np.all(arr == arr[0])
            else "rotor limits [" + ", ".join("[" + ", ".join(_sig(x) for x in row) + "]" for row in arr) + "] N"
        )
    from quadfl.sim.metrics import plant_effects_text

    md = {"plant_vehicle": v.metadata(), "realism": sc.realism.as_dict()}
    effects = plant_effects_text(md)
    return f"{v.name} (m = {_sig(p.mass)} kg, {per}, {lim_text})" + (f"; plant effects: {effects}" if effects else "")


def _batch_job(sc, ctrls, modes, vehicle_params) -> dict[int, tuple]:
    """One trajectory's compiled and batched controllers as batches (``batch.simulate_logs``, each Batch on
    one thread): controller index -> (log, "", wall seconds per run). Empty if a batched controller
    raised (those runs are then made one by one, so that the error names its row)."""
    t0 = time.perf_counter()
    together = [j for j, m in enumerate(modes) if m != "per-simulation"]
    if not together:
        return {}
    try:
        logs = simulate_logs(sc, [ctrls[j] for j in together], params=vehicle_params, nthread=1)
    except ControllerError:
        return {}
    wall = (time.perf_counter() - t0) / len(together)
    return {j: (log, "", wall) for j, log in zip(together, logs)}


def _stderr_notice(text: str) -> None:
    import sys

    print(f"quadfl: notice: {text}", file=sys.stderr, flush=True)


# ---- output -------------------------------------------------------------------------------------

_COLUMNS = [
    ("rms_error", "RMS ‖e_p‖ [m]", "{:.3g}"),
    ("max_error", "max ‖e_p‖ [m]", "{:.3g}"),
    ("final_error", "final ‖e_p‖ [m]", "{:.2e}"),
    ("late_rms_error", "RMS ‖e_p‖ 2nd half [m]", "{:.2e}"),
    ("yaw_rms", "RMS yaw err [deg]", "{:.2g}"),
    ("yaw_final", "final yaw err [deg]", "{:.2g}"),
    ("settling_time", "settling [s]", "{:.2f}"),
    ("peak_force", "peak rotor force [N]", "{:.3g}"),  # significant digits: a Crazyflie's 0.0879 N
    ("peak_applied_force", "peak applied [N]", "{:.3g}"),
    ("saturated_time", "saturated [s]", "{:.3g}"),
    ("effort", "∫Σf_i² dt [N² s]", "{:.3g}"),
    ("max_tilt", "max tilt [deg]", "{:.3g}"),
]


def _fmt(value: float, spec: str) -> str:
    return "–" if not np.isfinite(value) else spec.format(value)


def _csv_value(v):
    if isinstance(v, float):
        return "nan" if not np.isfinite(v) else repr(v)
    return v


def write_csv(comp: Comparison, path: Path) -> Path:
    names = [f.name for f in fields(RunSummary)]
    with open(path, "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(names)
        for r in comp.rows:
            d = asdict(r)
            w.writerow([_csv_value(d[n]) for n in names])
    return path


def format_markdown(comp: Comparison, plots: dict[str, str] | None = None, videos: dict[str, str] | None = None) -> str:
    lines = [
        "# Controller comparison",
        "",
        f"Engine: {comp.engine}. Controllers: {', '.join(comp.controllers)}. Every controller starts each trajectory "
        "from the scenario's initial state, with the scenario's gains (baselines matched to them).",
        f"A run is stopped as failed when the law is singular, the state diverges, or |e_p| > {LOST_TRACK_LIMIT:g} m; "
        "its figures (marked †) cover the part flown.",
        f"Settling: last time ‖e_p‖ > max({SETTLE_FRACTION:.0%} of ‖e_p(0)‖, {SETTLE_FLOOR * 100:g} cm); – = not settled. "
        "Yaw error is psi - psi_r in the XYZ Euler angles, wrapped; n/a where |theta| came within "
        f"{90 - YAW_UNDEFINED_THETA:g} deg of 90 deg (there the Euler angles jump and psi is not defined). "
        "Peak rotor force: max over rotors and time of the magnitude of the commanded f_i; peak applied: of what "
        "the rotors gave (the commands clipped to the vehicle's rotor limits); saturated: time with a clipped command; "
        "∫Σf_i² dt: the control effort of the forces the rotors gave (= the commands' without rotor limits). "
        "RMS over the whole run is dominated by the start-up transient; the 2nd-half RMS is the tracking "
        "error after it. Best completed value of each RMS column in bold.",
        "",
    ]
    head = "| controller | status | " + " | ".join(c[1] for c in _COLUMNS) + " |"
    sep = "|" + "---|" * (len(_COLUMNS) + 2)
    for traj in comp.trajectories:
        rows = [r for r in comp.rows if r.trajectory == traj]
        best = {}
        for key in ("rms_error", "late_rms_error"):
            done = [getattr(r, key) for r in rows if r.completed and np.isfinite(getattr(r, key))]
            best[key] = min(done) if done else None
        lines += [f"## {traj} ({comp.durations.get(traj, float('nan')):g} s)", "", comp.descriptions.get(traj, ""), ""]
        if traj in comp.vehicles:
            lines += [f"Vehicle: {comp.vehicles[traj]}.", ""]
        lines += [head, sep]
        for r in rows:
            cells = []
            yaw_na = r.max_abs_theta >= YAW_UNDEFINED_THETA
            for key, _, spec in _COLUMNS:
                text = _fmt(getattr(r, key), spec)
                if yaw_na and key.startswith("yaw"):
                    text = "n/a"
                if best.get(key) is not None and r.completed and getattr(r, key) == best[key]:
                    text = f"**{text}**"
                cells.append(text + ("†" if not r.completed and text not in ("–", "n/a") else ""))
            status = r.status
            lines.append(f"| {r.controller} | {status} | " + " | ".join(cells) + " |")
        failed = [r for r in rows if r.failure]
        if failed:
            lines.append("")
            lines += [f"- {r.controller}: {r.failure}" for r in failed]
        if plots and traj in plots:
            lines += ["", f"![{traj}]({plots[traj]})"]
        if videos and traj in videos:
            lines += ["", f"Video: [{videos[traj]}]({videos[traj]})"]
        lines.append("")
    return "\n".join(lines)


_COLOURS = ["tab:blue", "tab:orange", "tab:green", "tab:red", "tab:purple", "tab:brown", "tab:pink", "tab:gray"]


def plot_series(comp: Comparison, traj: str) -> list[tuple]:
    """What :func:`plot_trajectory` draws of ``traj``: per controller (label, colour, t [s], |e_p| [m],
    tilt [deg], failed), each series thinned to its min/max envelope per bucket narrower than a pixel
    column (:func:`quadfl.viz.plots._decimate`: peaks and the failure point are kept at their samples)."""
    from quadfl.viz.plots import _decimate

    series = []
    for i, label in enumerate(comp.controllers):
        log = comp.logs.get((traj, label))
        if log is None or log.n == 0:
            continue
        err = np.linalg.norm(log.position_error, axis=1)
        # log axis floor: 9 decades below the run's largest error (an exact 0 at the start would
        # otherwise pull the axis down), not a fixed length that a small vehicle's errors could reach
        top = float(np.nanmax(err)) if np.isfinite(err).any() else 1.0
        err = np.maximum(err, max(top, 1e-300) * 1e-9)
        tilt = np.degrees(tilt_angle(log.attitude))
        idx = _decimate(log.t, err, tilt)
        series.append(
            (
                label,
                _COLOURS[i % len(_COLOURS)],
                log.t[idx],
                err[idx],
                tilt[idx],
                log.status is not ExitStatus.COMPLETED,
            )
        )
    return series


def plot_title(traj: str, vehicle: str, controllers: Sequence[str]) -> str:
    """'suite-loop — vehicle: paper, controllers: paper, se3': what was flown and by whom, so that
    neither a vehicle nor a controller called "paper" reads as the other."""
    parts = ([f"vehicle: {vehicle}"] if vehicle else []) + (
        [f"controllers: {', '.join(controllers)}"] if controllers else []
    )
    return f"{traj} — {', '.join(parts)}" if parts else traj


def draw_trajectory_plot(
    traj: str, series: list[tuple], path: Path, horizon: float | None = None, vehicle: str = ""
) -> Path:
    """Position error |e_p| (log scale) and tilt against time, one line per controller; x marks a
    failure (its last sample). ``series`` from :func:`plot_series`; runs in a figure worker.
    ``horizon`` [s]: the x axis spans [0, horizon] (a failed run's line stops where it failed);
    ``vehicle``: named in the title (:func:`plot_title`)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (ax_e, ax_t) = plt.subplots(2, 1, figsize=(8, 6), sharex=True)
    for label, colour, t, err, tilt, failed in series:
        ax_e.semilogy(t, err, color=colour, lw=1.2, label=label)
        ax_t.plot(t, tilt, color=colour, lw=1.2, label=label)
        if failed:
            ax_e.plot(t[-1], err[-1], "x", color=colour, ms=10, mew=2)
            ax_t.plot(t[-1], tilt[-1], "x", color=colour, ms=10, mew=2)
    ax_e.set_ylabel("|p - p_r| [m]")
    title = plot_title(traj, vehicle, [s[0] for s in series])
    ax_e.set_title(f"{title}\nposition error and tilt (x = run failed)", fontsize=10)
    if horizon is not None and np.isfinite(horizon) and horizon > 0:
        ax_t.set_xlim(0.0, float(horizon))
    ax_e.grid(True, which="both", alpha=0.3)
    ax_e.legend(loc="best", fontsize=8)
    if any(np.nanmax(tilt, initial=0.0) > 45.0 for _, _, _, _, tilt, _ in series):
        ax_t.axhline(90.0, color="k", lw=0.6, ls="--")  # 90 deg: the Euler singularity, drawn where a run nears it
    ax_t.set_ylabel("tilt [deg]")
    ax_t.set_xlabel("t [s]")
    ax_t.grid(True, alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=110, metadata={"Software": None})
    plt.close(fig)
    return Path(path)


def plot_trajectory(comp: Comparison, traj: str, path: Path) -> Path:
    """Position error |e_p| (log scale) and tilt against time, one line per controller; x marks a failure."""
    return draw_trajectory_plot(traj, plot_series(comp, traj), path, *_plot_context(comp, traj))


def _plot_context(comp: Comparison, traj: str) -> tuple[float | None, str]:
    """(horizon [s], vehicle name) of a trajectory's plot."""
    names = sorted({r.vehicle for r in comp.rows if r.trajectory == traj and r.vehicle})
    return comp.durations.get(traj), ", ".join(names)


def start_plot_workers(workers: int | None = None):
    """Processes that draw the comparison's plots, started (and importing matplotlib) before the runs;
    None where one worker is asked for (``QUADFL_FIGURE_WORKERS=1``) or no process starts. Linux forks
    them (before the batch threads exist); elsewhere they spawn."""
    import multiprocessing
    from concurrent.futures import ProcessPoolExecutor

    from quadfl.viz.plots import _start_worker, figure_workers

    n = min(2, figure_workers() if workers is None else workers)
    if n <= 1:
        return None
    method = "fork" if sys.platform.startswith("linux") else "spawn"
    try:
        pool = ProcessPoolExecutor(n, mp_context=multiprocessing.get_context(method), initializer=_start_worker)
        for _ in range(n):
            pool.submit(int)
    except (OSError, RuntimeError, ValueError):
        return None
    return pool


def write_report(
    comp: Comparison, out_dir: str | Path, *, video: bool = False, progress: bool = False, workers=None
) -> dict[str, Path]:
    """Write CSV, Markdown, plots (and videos) to ``out_dir``; returns the paths by kind. ``workers``
    (from :func:`start_plot_workers`) draws the plots in parallel processes and is shut down here."""
    out = Path(out_dir)
    try:
        (out / "plots").mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise QuadflError(f"--out: cannot create {str(out)!r}: {exc.strerror or exc}") from None
    paths: dict[str, Path] = {}
    plots = {}
    try:
        jobs = []
        for traj in comp.trajectories:
            path = out / "plots" / f"{traj}.png"
            if workers is None:
                plot_trajectory(comp, traj, path)
            else:
                jobs.append(
                    workers.submit(
                        draw_trajectory_plot, traj, plot_series(comp, traj), path, *_plot_context(comp, traj)
                    )
                )
            plots[traj] = f"plots/{traj}.png"
        for job in jobs:
            job.result()
    finally:
        if workers is not None:
            workers.shutdown(wait=True)
    videos = {}
    if video:
        from quadfl.viz.render import render_video

        (out / "videos").mkdir(exist_ok=True)
        for traj in comp.trajectories:
            logs = [
                comp.logs[(traj, c)] for c in comp.controllers if (traj, c) in comp.logs and comp.logs[(traj, c)].n > 1
            ]
            labels = [c for c in comp.controllers if (traj, c) in comp.logs and comp.logs[(traj, c)].n > 1]
            if logs:
                # The fixed wide camera frames every vehicle's path (they separate when one fails).
                result = render_video(
                    logs, out / "videos" / f"{traj}.mp4", camera="wide", labels=labels, progress=progress
                )
                videos[traj] = f"videos/{traj}.mp4"
                paths[f"video {traj}"] = result.path
    paths["csv"] = write_csv(comp, out / "comparison.csv")
    md = out / "comparison.md"
    md.write_text(format_markdown(comp, plots, videos))
    paths["markdown"] = md
    return paths

"""The closed-loop runner: one loop, two plants (MuJoCo or analytic), one log format.

* ``engine="mujoco"``: the controller reads the MuJoCo state, writes rotor forces to ``ctrl``, and
  the forces are held over each ``mj_step`` (RK4).
* ``engine="analytic"``: eqs. (3)-(4) by fixed-step RK4. By default (``analytic_control="continuous"``)
  the law is evaluated inside every RK4 stage, with u and u' integrated as part of the state: the ideal
  continuous-time closed loop. With ``analytic_control="held"`` it is sampled and held like MuJoCo.

A run that goes singular or diverges stops there and returns its partial log with the reason in
``metadata["status"]`` / ``metadata["message"]``.
"""

from __future__ import annotations

import math
from contextlib import nullcontext
from typing import Literal

import mujoco
import numpy as np

from quadfl import __version__
from quadfl.control.api import Controller
from quadfl.control.gains import Gains
from quadfl.control.paper import (
    ControlOutput,
    FeedbackLinearizationController,
)
from quadfl.diagnostics import mujoco_warnings_routed
from quadfl.errors import DivergenceError, SingularityError
from quadfl.log import LOG_ARRAYS, ExitStatus, SimLog
from quadfl.log import available_bytes as _available_bytes  # noqa: F401  (its old name here)
from quadfl.model.params import QuadParams
from quadfl.model.state import QuadState
from quadfl.scenario.format import ENGINES, Scenario
from quadfl.scenario.memory import (  # the run's memory budget (EFFECT_ROW_BYTES: its old name here)
    EFFECT_ROW_BYTES,  # noqa: F401
    MAX_RUN_BYTES_FRACTION,
    RUN_BYTES_PER_ROW,
    check_steps_memory,
    estimate_run_bytes,
    log_bytes,
)
from quadfl.sim.engine import compiled_law
from quadfl.sim.run.loop import DIVERGENCE_LIMIT

__all__ = [
    "simulate",
    "run_metadata",
    "DIVERGENCE_LIMIT",
    "estimate_run_bytes",
    "log_bytes",
    "check_run_memory",
    "RUN_BYTES_PER_ROW",
    "MAX_RUN_BYTES_FRACTION",
    "hover_shortfall",
    "first_nonfinite_row",
    "controller_gains",
]


class _Recorder:
    def __init__(self, n: int):
        self.arrays = {name: np.full((n, *shape), np.nan) for name, (shape, _) in LOG_ARRAYS.items()}
        self.rows = 0

    def record(
        self, k: int, t: float, state: QuadState, out: ControlOutput, ref_pos: np.ndarray, ref_yaw: float
    ) -> None:
        a = self.arrays
        a["t"][k] = t
        a["position"][k] = state.position
        a["velocity"][k] = state.velocity
        a["attitude"][k] = state.attitude
        a["attitude_rate"][k] = state.attitude_rate
        a["thrust"][k] = out.thrust
        a["thrust_rate"][k] = getattr(out, "thrust_rate", np.nan)
        a["torque"][k] = out.torque
        a["rotor_forces"][k] = out.rotor_forces
        a["ref_position"][k] = ref_pos
        a["ref_yaw"][k] = ref_yaw
        self.rows = k + 1

    def result(self) -> dict[str, np.ndarray]:
        """The recorded rows (the buffers themselves when every row was recorded: no second copy)."""
        return {k: v if len(v) == self.rows else v[: self.rows].copy() for k, v in self.arrays.items()}


def check_run_memory(scenario: Scenario) -> None:
    """Refuse (one-line :class:`~quadfl.errors.ScenarioError`, before anything is allocated) a run
    whose log would exceed :data:`quadfl.log.MAX_LOG_BYTES` (``load_log`` could not read it back:
    no render, no plot) or whose memory estimate (:func:`estimate_run_bytes`) exceeds
    :data:`MAX_RUN_BYTES_FRACTION` of the memory available now."""
    from quadfl.sim.engine import work_size
    from quadfl.sim.run.effects import uses_effects

    r = scenario.realism
    delay = r.latency_steps(scenario.dt) if r is not None else 0
    extra = 8 * work_size(delay, scenario.n_steps) if delay > 0 else 0  # the latency's delay line
    check_steps_memory(scenario.n_steps, scenario.duration, scenario.dt, uses_effects(scenario), extra)


def hover_shortfall(scenario: Scenario, plant_params: QuadParams | None = None) -> str:
    """ "" if the plant's rotors can hold it up, else the reason in words: the most thrust their limits
    give, sum_i max(B_0i lo_i, B_0i hi_i) [N], is below m g."""
    from quadfl.control.flatness import rotor_limits

    params = plant_params if plant_params is not None else scenario.plant_vehicle.params
    try:
        lim, _ = rotor_limits(scenario, params)
    except Exception:  # a reason is an extra: never let it hide the run's own outcome
        return ""
    if lim is None:
        return ""
    row = np.asarray(params.mixer, float)[0]
    most = float(np.sum(np.maximum(row * lim[:, 0], row * lim[:, 1])))
    weight = float(params.mass * params.g)
    if not most < weight:
        return ""
    return (
        f"the vehicle cannot hover: its rotor limits give at most {most:.4g} N of thrust, "
        f"less than its weight m g = {weight:.4g} N"
    )


_FINITE_CHECKED = (
    "position",
    "velocity",
    "attitude",
    "attitude_rate",
    "thrust",
    "thrust_rate",
    "torque",
    "rotor_forces",
    "applied_forces",
    "ref_position",
    "ref_yaw",
)


def first_nonfinite_row(arrays: dict[str, np.ndarray]) -> tuple[int, str] | None:
    """(row, array name) of the first row holding a NaN or inf in any logged quantity, or None.

    ``thrust_rate`` may be NaN throughout: a controller without a thrust rate (the Command default)."""
    first = None
    for name in _FINITE_CHECKED:
        arr = arrays.get(name)
        if arr is None or len(arr) == 0:
            continue
        with np.errstate(over="ignore", invalid="ignore"):
            total = np.add.reduce(arr, axis=None)
        if math.isfinite(total):  # a finite sum: every entry is finite (one pass, no array of flags)
            continue
        ok = np.isfinite(arr)
        if name == "thrust_rate" and not ok.any() and not np.isinf(arr).any():
            continue  # NaN in every row: undefined for this controller
        if ok.all():
            continue
        bad = ~ok.reshape(len(arr), -1).all(axis=1)
        row = int(np.argmax(bad))
        if first is None or row < first[0]:
            first = (row, name)
    return first


def simulate(
    scenario: Scenario,
    engine: str | None = None,
    *,
    analytic_control: Literal["continuous", "held"] = "continuous",
    params: QuadParams | None = None,
    controller: Controller | None = None,
    progress: bool = False,
    plant_params: QuadParams | None = None,
    max_position_error: float | None = None,
) -> SimLog:
    """Run ``scenario`` closed loop and return its log (partial, with a status, if it failed).

    ``max_position_error`` [m]: stop the run as diverged ("lost track") once |p - p_r| exceeds it
    (``quadfl run`` and ``quadfl compare`` use :data:`quadfl.sim.metrics.LOST_TRACK_LIMIT`). A failed
    run's message says when the vehicle cannot hover (:func:`hover_shortfall`). A run whose log
    holds a NaN or inf (a controller's thrust or torque, say) never completes: it ends as diverged
    with the rows before the first such row. A run whose log would not fit in memory is refused
    before it starts (:func:`check_run_memory`). MuJoCo's warnings come back as Python
    ``RuntimeWarning`` ``"MuJoCo: ..."`` (:func:`quadfl.diagnostics.mujoco_warnings_routed`); MuJoCo
    writes no ``MUJOCO_LOG.TXT``.

    ``controller`` defaults to the paper's law with the scenario's gains and ``params`` (default: the
    scenario's ``[vehicle]``); any object implementing :class:`~quadfl.control.api.Controller` can
    take its place. The continuous analytic mode needs the paper's law (it integrates u, u' inside
    RK4); other controllers run held. The plant is the scenario's ``[plant]`` vehicle if it has one,
    else its ``[vehicle]``; ``plant_params`` overrides the plant's parameters (model mismatch).
    """
    engine = engine or scenario.engine
    if engine not in ENGINES:
        raise ValueError(f"unknown engine {engine!r}")
    if analytic_control not in ("continuous", "held"):
        raise ValueError(f"unknown analytic_control {analytic_control!r}")
    check_run_memory(scenario)
    n = scenario.n_steps
    dt = scenario.dt
    t_grid = np.arange(n + 1) * dt
    ref = scenario.reference.sample(t_grid)
    recorder = _Recorder(0)  # the Python loops size it (the compiled engine returns its own arrays)
    params = scenario.vehicle.params if params is None else params
    if plant_params is None and scenario.plant is not None:
        plant_params = scenario.plant.params
    if controller is None:
        controller = FeedbackLinearizationController(scenario.gains, params)
    from quadfl.control import check_flown

    check_flown(controller, scenario)  # a learned policy's contract: the scenario's control rate and vehicle
    if getattr(controller, "batched", False) is True:  # a batched controller (control_api): a batch of one
        from quadfl.control.loader import SingleFromBatched

        controller = SingleFromBatched(controller)
    controller.reset()
    is_paper_law = isinstance(controller, FeedbackLinearizationController)
    # Realism toggles (scenario [realism]) or a plant that differs from the controller's model
    # (``plant_params``): the extended held loop (applied forces and saturation logged).
    realism = getattr(scenario, "realism", None)
    extended = (realism is not None and realism.active) or plant_params is not None
    plant_params = params if plant_params is None else plant_params
    mode = (
        "held"
        if engine == "mujoco" or not is_paper_law or (realism is not None and realism.active)
        else analytic_control
    )
    from quadfl.sim.run.effects import compiled_effects, uses_effects

    # The effects plant (rotor speeds, aerodynamics, ground effect, latency, an estimator): held, in the
    # compiled engine where it has them (compiled_effects), else in quadfl.sim.run.loop.run_held.
    effects = uses_effects(scenario)
    if effects:
        extended, mode = True, "held"
    compiled = compiled_law(controller) is not None and (not effects or compiled_effects(scenario, engine))
    lost_track = None if max_position_error is None else float(max_position_error)
    if lost_track is not None and not compiled and mode == "held":
        # The Python held loop: the lost-track check of compare's CheckedController (the compiled
        # engine checks the same in its kernel, the continuous mode in quadfl.sim.run.loop.ClosedLoopOde).
        from quadfl.control.loader import CheckedController

        if isinstance(controller, CheckedController):
            lim = controller.max_position_error
            controller = CheckedController(
                controller.inner,
                label=controller.label,
                max_position_error=lost_track if lim is None else min(lim, lost_track),
            )
        else:
            controller = CheckedController(controller, max_position_error=lost_track)
    status, message = ExitStatus.COMPLETED, ""
    failed_at: float | None = None  # [s] the time the failure message names (one step after the last row)

    bar = nullcontext()
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=n, desc=f"{scenario.name} [{engine}]", unit="step", unit_scale=True, leave=False)
    try:
        # MuJoCo's warnings (a model compiled, a bad control stepped) as Python warnings, not MUJOCO_LOG.TXT
        with bar as pbar, mujoco_warnings_routed():
            if compiled:
                # The paper's law (exact or small-angle): the compiled engine (quadfl.sim.engine).
                from quadfl.sim.run.drivers import run_single

                recorder.arrays, err = run_single(
                    engine, mode, controller, scenario, t_grid, ref, plant_params, extended, pbar, lost_track=lost_track
                )
                recorder.rows = len(recorder.arrays["t"])
                if err is not None:
                    raise err
            else:  # the Python loop: held (with the plant effects where the run has them) or continuous
                from quadfl.sim.run.loop import run_held

                recorder = _Recorder(n + 1)
                continuous = mode == "continuous"
                run_held(
                    engine,
                    controller,
                    scenario,
                    t_grid,
                    ref,
                    recorder,
                    plant_params,
                    pbar,
                    extended and not continuous,
                    continuous=continuous,
                    lost_track=lost_track if continuous else None,
                )
    except SingularityError as exc:
        status, message, failed_at = ExitStatus.SINGULAR, str(exc), exc.t
    except DivergenceError as exc:
        status, message, failed_at = ExitStatus.DIVERGED, str(exc), exc.t
    except KeyboardInterrupt:
        status, message = ExitStatus.INTERRUPTED, "interrupted by the user"

    arrays = recorder.result()
    del recorder
    bad = first_nonfinite_row(arrays) if status is ExitStatus.COMPLETED else None
    if bad is not None:
        row, name = bad
        t_bad = float(arrays["t"][row])
        who = (
            "the state"
            if name in ("position", "velocity", "attitude", "attitude_rate")
            else (
                "the reference"
                if name.startswith("ref_")
                else f"controller {getattr(controller, 'label', None) or getattr(controller, 'name', type(controller).__name__)}"
            )
        )
        status = ExitStatus.DIVERGED
        message = f"non-finite {name} at t = {t_bad:.4f} s ({who} gave NaN or inf); the log ends before it"
        failed_at = t_bad
        arrays = {k: v[:row] for k, v in arrays.items()}
    if status is not ExitStatus.COMPLETED and status is not ExitStatus.INTERRUPTED:
        why = hover_shortfall(scenario, plant_params)
        if why:
            message = f"{message}; {why}"
    metadata = run_metadata(scenario, engine, mode, controller, params, plant_params, extended, status, message)
    if failed_at is not None:
        metadata["failure_time"] = float(failed_at)
    return SimLog(arrays=arrays, metadata=metadata)


def controller_gains(controller) -> Gains | None:
    """The paper-style gains the controller flies with (its ``gains`` attribute, a
    :class:`~quadfl.control.gains.Gains`: the paper's law, small-angle, and the baselines se3 and pid, whose
    gains are matched to them), else None: a controller that holds none (a user's own) does not use
    them, and its log and summary name no gains."""
    gains = getattr(controller, "gains", None)
    return gains if isinstance(gains, Gains) else None


def run_metadata(
    scenario: Scenario,
    engine: str,
    mode: str,
    controller,
    params: QuadParams,
    plant_params: QuadParams,
    extended: bool,
    status: ExitStatus,
    message: str,
) -> dict:
    """A run's log metadata (what :func:`simulate` records; the batch runner builds the same for the
    runs it returns as logs). ``plant_params`` is the plant's (``params`` where there is no mismatch)."""
    gains = controller_gains(controller)
    return {
        "scenario": scenario.name,
        "description": scenario.description,
        "engine": engine,
        "control": mode,
        "dt": scenario.dt,
        "duration": scenario.duration,
        "controller": getattr(controller, "name", type(controller).__name__),
        **({"gains": gains.as_dict()} if gains is not None else {}),
        "reference": dict(scenario.reference.expressions),
        "initial": {
            k: np.asarray(getattr(scenario.initial, k)).tolist()
            for k in ("position", "velocity", "attitude", "attitude_rate")
        },
        "params": params.as_dict(),
        "vehicle": scenario.vehicle.metadata(),
        **({"plant_vehicle": scenario.plant.metadata()} if scenario.plant is not None else {}),
        "cross_validated": scenario.plant_vehicle.cross_validated,
        "status": status.value,
        "message": message,
        **(
            {
                "plant_params": {k: v for k, v in plant_params.as_dict().items() if k != "g"},
                "realism": scenario.realism.as_dict(),
            }
            if extended
            else {}
        ),
        "quadfl_version": __version__,
        "mujoco_version": mujoco.__version__,
    }

"""The compiled drivers: a single run (its loop compiled whole) and a batch's lanes (a Python loop
around ``Batch.step`` and the engine's kernels); the kernels' configuration, tables and read-out are
built in :mod:`quadfl.sim.engine`.

* MuJoCo, one run (:func:`run_single`): the whole loop compiled (:func:`quadfl.sim.engine.steps.mujoco_run`:
  each step's stages, the check of the step, the read-out, the estimator, the delay line, the law,
  limits, noise from pre-drawn streams, wind, the write to ``ctrl`` and the log row, then MuJoCo's C
  ``mj_step`` called from the compiled loop), in chunks of 1000 steps; with rotor speeds
  on the plant of :mod:`quadfl.sim.run.effects` (the wrench from :mod:`quadfl.sim.plant.mujoco_effects`'
  compiled passive callback).
* Analytic plant: the whole RK4 loop is compiled, held (with every realism toggle: the same stages,
  :func:`quadfl.sim.engine.steps.analytic_held_run`) or continuous (the law inside every RK4 stage).
* MuJoCo, a batch (:func:`batch_group_loop`): Python calls ``Batch.step`` and one compiled function
  per step that runs the same per-vehicle kernel for each live simulation, so every simulation equals
  its single run bit for bit.

Above the plants (:mod:`quadfl.sim.plant`, :mod:`quadfl.sim.run.effects`) and the engine; called by
:func:`quadfl.sim.run.simulate.simulate` and :mod:`quadfl.sim.run.batch.lanes`.
"""

from __future__ import annotations

import numpy as np

from quadfl.model.params import QuadParams
from quadfl.model.state import QuadState
from quadfl.sim.engine import (
    GUST_STREAM,
    MEASUREMENT_STREAM,
    NOISE_BLOCK,
    NoiseBlocks,
    _batch_configs,
    _batch_laws,
    _batch_metric_buffers,
    _batch_results,
    _effects_config,
    _hover_forces,
    _init_work,
    _limits,
    _policy_block,
    compiled_law,
    failure,
    law_gains_vector,
    log_arrays,
    make_config,
    noise_table,
    reference_table,
    vehicle_vector,
    work_size,
)
from quadfl.sim.engine import kernels as K
from quadfl.sim.engine.cache import load as _kernels
from quadfl.sim.plant.estimator import EstimatorSetup, EstimatorStreams

__all__ = ["run_config", "run_single", "batch_group_loop"]


def run_config(
    scenario,
    engine: str,
    plant_params: QuadParams,
    effects,
    realism,
    *,
    law: int = K.LAW_PAPER,
    params: QuadParams,
    gains,
    lost_track: float | None = None,
    law_gains: np.ndarray | None = None,
    estimated: bool = False,
) -> np.ndarray:
    """The configuration row (kernels.C_*) of one run's stages: the one builder of the compiled single
    run (:func:`run_single`) and the stepped simulators (:mod:`quadfl.sim.run.simulator`).

    ``realism``: the run's toggles (a default :class:`~quadfl.scenario.realism.Realism` for a run on the
    paper's exact path); ``effects``: the plant's :class:`~quadfl.sim.plant.PlantEffects` or None;
    ``law``, ``params``, ``gains``, ``law_gains`` and ``lost_track``: the compiled law's (the paper's
    with the scenario's vehicle and gains where the command comes from outside, which leaves them unused);
    ``estimated``: the run has an estimator, whose accelerometer on MuJoCo with effects feels the
    rotors' and the air's wrench (:func:`quadfl.sim.engine._effects_config`)."""
    r = realism
    dt = scenario.dt
    cfg = make_config(
        dt=dt,
        every=r.control_every(dt),
        law=law,
        params=params,
        gains=gains,
        plant_vehicle=vehicle_vector(plant_params, _limits(r)),
        limits=r.rotor_limits is not None,
        rotor_lag=r.rotor_lag,
        noise_std=r.noise_std,
        wind_velocity=r.wind_velocity,
        drag=r.drag,
        gust_std=r.gust_std,
        gust_time=r.gust_time,
        lost_track=lost_track,
        check_warnings=engine == "mujoco",
        has_com=False if engine != "mujoco" else None,
        law_gains=law_gains,
        rotor=None if effects is None else effects.rotor,
        air=effects is not None and effects.aero is not None,
        effects=None if effects is None or engine == "mujoco" else effects,
        effects_params=plant_params,
        delay=r.latency_steps(dt),
    )
    if estimated and effects is not None and engine == "mujoco":
        _effects_config(cfg, effects, plant_params)
    return cfg


def run_single(
    engine: str,
    mode: str,
    controller,
    scenario,
    t_grid: np.ndarray,
    ref,
    plant_params: QuadParams,
    extended: bool,
    pbar=None,
    lost_track: float | None = None,
) -> tuple[dict[str, np.ndarray], Exception | None]:
    """One closed-loop run of a compiled controller (see :func:`compiled_law`); returns the log arrays
    and the exception that ended it early (None if it completed).

    ``mode`` is "held" or "continuous" (analytic only); ``extended`` says whether the scenario's
    realism toggles (or a plant-parameter override) are in play, as in :func:`quadfl.sim.run.simulate.simulate`.
    ``lost_track`` [m]: a lost-track limit (the tighter of it and a CheckedController's own).
    """
    spec = compiled_law(controller)
    if spec is None:
        raise ValueError(f"controller {getattr(controller, 'name', type(controller).__name__)} has no compiled kernel")
    law, fl, lost, label = spec
    if lost_track is not None:
        lost = lost_track if lost is None else min(lost, lost_track)
    if mode != "held" and law not in (K.LAW_PAPER, K.LAW_SMALL_ANGLE):
        raise ValueError(f"controller {label}: the analytic continuous mode is the paper's law only; run it held")
    n = len(t_grid) - 1
    dt = scenario.dt
    r = scenario.realism
    if not extended or r is None:
        from quadfl.scenario.realism import Realism

        r = Realism()
    every = r.control_every(dt)
    fl.reset()
    from quadfl.sim.plant import plant_effects

    effects = plant_effects(scenario) if getattr(scenario, "plant_vehicle", None) is not None else None
    if effects is not None and engine != "mujoco" and mode != "held":
        raise ValueError("the analytic plant with rotor speeds runs held (analytic_control='held')")
    estimated = getattr(r, "estimator", None) is not None  # the law reads the estimator (quadfl.sim.engine.estimator)
    cfg = run_config(
        scenario, engine, plant_params, effects, r, law=law, params=fl.params, gains=fl.gains, lost_track=lost,
        law_gains=law_gains_vector(law, fl), estimated=estimated,
    )  # fmt: skip
    base = work_size(r.latency_steps(dt), n)
    est = EstimatorSetup(r, dt, plant_params.g, scenario.initial, r.seed, n) if estimated else None
    wk = np.zeros(base + (est.size if est is not None else 0) + _policy_block(law, fl))
    if est is not None:
        est.attach(cfg, wk, base)
    _init_work(law, fl, wk)
    wk[K.W_YAW] = float(np.asarray(scenario.initial.attitude, float)[2])
    reft = reference_table(ref)
    # Not filled: the kernels write every column of each row they record, before the stop step
    # (quadfl.sim.engine.record.record; the continuous loop all but the applied forces, saturation
    # and rotor speeds, which are replaced below or not read), and rows from the stop on are dropped.
    log = np.empty((n + 1, K.NCOL if est is None else K.NCOL_EST))
    noise = noise_table(r.seed, MEASUREMENT_STREAM, 12, n // every + 1) if r.has_noise else np.zeros((1, 12))
    gust = noise_table(r.seed, GUST_STREAM, 3, n + 2) if cfg[K.C_WIND] != 0.0 else np.zeros((1, 3))
    rotor0 = getattr(fl.params, "hover_forces", None)
    rotor0 = np.full(4, fl.params.hover_thrust / 4.0) if rotor0 is None else np.asarray(rotor0, float)
    wk[K.W_FAPP : K.W_FAPP + 4] = rotor0  # the forces "applied before step 0" (the accelerometer's at k = 0)
    if engine == "mujoco" and effects is not None:
        code, k = _run_mujoco_effects(scenario, plant_params, effects, rotor0, cfg, wk, reft, noise, gust, log, n, pbar)
        t = t_grid[min(k, n)]
    elif engine == "mujoco":
        code, k = _run_mujoco(scenario, plant_params, extended, r, rotor0, cfg, wk, reft, noise, gust, log, n, pbar)
        t = t_grid[min(k, n)]
    else:
        if effects is not None:  # z[12:16] holds the rotor speeds (quadfl.sim.plant.AnalyticPlant with effects)
            from quadfl.model.rotor import commanded_rotor_speeds

            rotor0 = commanded_rotor_speeds(effects.rotor, rotor0)
        code, k, t = _run_analytic(mode, scenario, t_grid, rotor0, cfg, wk, reft, noise, gust, log, n, pbar)
    if law == K.LAW_PID:
        fl.integral = wk[K.W_INT : K.W_INT + 3].tolist()
    elif mode == "held":
        fl.thrust, fl.thrust_rate = np.asarray(wk[K.W_EXT]), np.asarray(wk[K.W_EXT + 1])
    rows = n + 1 if code == K.OK else k
    err = None if code == K.OK else failure(code, float(t), wk, cfg, label)
    arrays = log_arrays(log, rows, extended, effects is not None)
    if extended and mode != "held":
        # The continuous loop runs only without realism toggles (a plant mismatch alone): the rotors
        # produce exactly the commanded forces, which its kernel does not copy into L_APP.
        arrays["applied_forces"] = arrays["rotor_forces"].copy()
        arrays["saturated"] = np.zeros(rows, dtype=bool)
    return arrays, err


def _run_analytic(mode: str, scenario, t_grid, rotor0, cfg, wk, reft, noise, gust, log, n: int, pbar):
    """(exit code, stop step, failure time) of a run on the analytic plant, its whole loop compiled:
    held (z = (x, rotor forces), every realism toggle) or continuous (z = (x, u, u'), the law in every
    RK4 stage; the failure time is the failing stage's)."""
    if mode == "held":
        z = wk[K.W_X : K.W_X + 16]
        z[:12] = scenario.initial.as_vector()
        z[12:] = rotor0
        scratch = np.zeros(96)
        run = _kernels().analytic_held_run
        code, k = _chunks(lambda a, b: run(a, b, n, cfg, wk, reft, noise, gust, log, scratch), wk, n, pbar)
        return code, k, t_grid[min(k, n)]
    dt = scenario.dt
    z = wk[K.W_X : K.W_X + 14]
    z[:12] = scenario.initial.as_vector()
    z[12], z[13] = wk[K.W_EXT], wk[K.W_EXT + 1]
    ref_half = reference_table(scenario.reference.sample(t_grid[:-1] + 0.5 * dt)) if n else np.zeros((1, 18))
    scratch = np.zeros(96)
    run = _kernels().analytic_continuous_run
    code, k = _chunks(lambda a, b: run(a, b, n, cfg, wk, reft, ref_half, log, scratch), wk, n, pbar)
    t = wk[K.W_T] if code in (K.SINGULAR, K.NONFINITE_CMD) else t_grid[min(k, n)]  # the stage's time
    wk[K.W_EXT] = wk[K.W_LU]
    return code, k, t


def _chunks(run, wk: np.ndarray, n: int, pbar, size: int = 1000) -> tuple[int, int]:
    """Run a compiled loop over steps 0..n in chunks (progress, Ctrl-C between chunks)."""
    k = 0
    while k <= n:
        stop = min(n + 1, k + size)
        code = run(k, stop)
        if code != K.OK:
            return code, int(wk[K.W_STOP])
        if pbar is not None:
            pbar.update(min(stop, n) - min(k, n))
        k = stop
    return K.OK, n + 1


def _run_mujoco(scenario, plant_params, extended, r, rotor0, cfg, wk, reft, noise, gust, log, n, pbar):
    """(exit code, stop step) of a run on the plant vehicle's MuJoCo model (rotor lag: act = forces)."""
    from quadfl.sim.plant import build_plant

    plant = build_plant(scenario, "mujoco", plant_params, extended, r.rotor_lag)
    plant.reset(scenario.initial)
    if r.rotor_lag > 0:
        plant.data.act[:] = rotor0
    com = getattr(plant, "com_B", None)
    return _mujoco_loop(plant, com, np.zeros(0), cfg, wk, reft, noise, gust, log, n, pbar)


def _run_mujoco_effects(scenario, plant_params, effects, rotor0, cfg, wk, reft, noise, gust, log, n, pbar):
    """:func:`_run_mujoco` on the rotor-speed plant of :mod:`quadfl.sim.run.effects` (act = omega, the
    wrench from the compiled passive callback, installed once per process when the model is built;
    the kernel writes each step's wind into the model's userdata)."""
    from quadfl.model.rotor import commanded_rotor_speeds
    from quadfl.sim.plant import build_plant
    from quadfl.sim.plant import mujoco_effects as E

    plant = build_plant(scenario, "mujoco", plant_params, True, 0.0, effects)
    check_passive_callback()
    plant.reset(scenario.initial, commanded_rotor_speeds(effects.rotor, rotor0))
    air = plant.data.userdata[E.wind_slice(plant.model)]
    return _mujoco_loop(plant, plant.params.com, air, cfg, wk, reft, noise, gust, log, n, pbar)


def _mujoco_loop(plant, com, air, cfg, wk, reft, noise, gust, log, n, pbar):
    """The step loop of a single MuJoCo run, compiled (:func:`quadfl.sim.engine.steps.mujoco_run`:
    each step's stages, then ``mj_step`` called from the loop), in chunks (progress, Ctrl-C between
    them); the read-out's COM offset ``com`` (body frame, or None) goes into the configuration.
    Returns (code, stop step)."""
    if com is not None and np.any(np.asarray(com) != 0.0):
        cfg[K.C_PVEH + K.V_COM : K.C_PVEH + K.V_COM + 3] = np.asarray(com, float)
        cfg[K.C_COM] = 1.0
    else:
        cfg[K.C_COM] = 0.0
    model, data = plant.model, plant.data
    qpos, qvel, ctrl, act = data.qpos, data.qvel, data.ctrl, data.act
    xfrc, warn = data.xfrc_applied[int(plant.body_id)], data.warning.number
    fn, m, d, run = mj_step_address(), int(model._address), int(data._address), _kernels().mujoco_run
    code, k = _chunks(
        lambda a, b: run(a, b, n, fn, m, d, qpos, qvel, ctrl, act, xfrc, air, warn, cfg, wk, reft, noise, gust, log),
        wk,
        n,
        pbar,
    )
    return code, min(k, n)


_MUJOCO: list = []  # (MuJoCo's library as ctypes loads it, the address of its mj_step), once per process


def _mujoco_library() -> tuple:
    """MuJoCo's C library, the one the ``mujoco`` package loaded (loading it again by its path gives
    the same library, the same globals and callbacks), and the address of its ``mj_step``."""
    if not _MUJOCO:
        import ctypes
        from pathlib import Path

        import mujoco

        folder = Path(mujoco.__file__).parent
        found = sorted(p for pat in ("libmujoco.so*", "libmujoco*.dylib", "mujoco.dll") for p in folder.glob(pat))
        if not found:
            raise RuntimeError(f"MuJoCo's library not found in {folder}")
        lib = ctypes.CDLL(str(found[0]))
        _MUJOCO.append((lib, int(ctypes.cast(lib.mj_step, ctypes.c_void_p).value or 0)))
    return _MUJOCO[0]


def mj_step_address() -> int:
    """The address of MuJoCo's C ``mj_step`` in the library the ``mujoco`` package loaded (the compiled
    loop calls it directly: :func:`quadfl.sim.engine.steps.plant_step`)."""
    return _mujoco_library()[1]


def check_passive_callback() -> None:
    """Refuse, in one line, a compiled loop whose MuJoCo library is not the one whose ``mjcb_passive``
    the bindings set (the rotors' and the air's wrench would silently be missing from its steps).

    Raises
    ------
    ScenarioError
        Where the library's ``mjcb_passive`` is not the callback installed through ``mujoco``.
    """
    import ctypes

    import mujoco

    from quadfl.errors import ScenarioError

    installed = mujoco.get_mjcb_passive()
    try:
        want = None if installed is None else ctypes.cast(installed, ctypes.c_void_p).value
    except ctypes.ArgumentError:  # a Python callback: the bindings call it through their own trampoline
        return
    lib = _mujoco_library()[0]
    if ctypes.c_void_p.in_dll(lib, "mjcb_passive").value != want:
        raise ScenarioError(
            f"vehicle.rotor: the MuJoCo library quadfl's compiled loop calls ({lib._name}) is not the one the "
            "mujoco package's passive-force callback is installed in; reinstall mujoco"
        )


def batch_group_loop(
    scenario, params: QuadParams, record: str, envelope_points: int, inputs: dict, n: int, b, progress, controller=None
):
    """Generator: the closed loop of ``n`` simulations on one ``mujoco.batch.Batch`` ``b``; yields the
    ids to step (None: all) and returns the results dict of a lane (:mod:`quadfl.sim.run.batch.lanes`).

    ``controller``: one that :func:`compiled_law` accepts (its parameters, gains and reset state are
    every simulation's), or a sequence of ``n`` such controllers, one per simulation (each row of the
    configuration carries its own law, gains, model and lost-track limit); default the paper's law
    with ``params`` and the scenario's gains. Every simulation runs the single run's kernel
    (:func:`quadfl.sim.engine.steps.mujoco_vehicle_step`) with its own configuration row and law state, so it
    equals its single run bit for bit. ``inputs`` are quadfl.sim.run.batch's per-simulation inputs (initial
    state, limits, lag, noise, wind, seeds).
    """
    from quadfl.log import ExitStatus

    sims = _batch_laws(scenario, params, controller, n)
    labels = [sp[3] for sp in sims]
    dt = scenario.dt
    steps = scenario.n_steps
    every = scenario.realism.control_every(dt)
    t_grid = np.arange(steps + 1) * dt
    reft = reference_table(scenario.reference.sample(t_grid))
    lag, noise_std, wind = inputs["lag"], inputs["noise"], inputs["wind"]
    seeds = inputs["seeds"]
    cfg = _batch_configs(scenario, inputs, sims, n, every)
    delay = int(cfg[:, K.C_DELAY].max()) if n else 0
    base = work_size(delay, steps)
    setups = _batch_estimators(scenario, inputs, cfg, n) if scenario.realism.estimator is not None else []
    tail = max([_policy_block(sp[0], sp[1]) for sp in sims] + [0])  # a policy's block, at the end of each row
    wk = np.zeros((n, base + (setups[0].size if setups else 0) + tail))  # checked against the memory by simulate_batch
    for i, (law, holder, *_rest) in enumerate(sims):
        _init_work(law, holder, wk[i])
        wk[i, K.W_FAPP : K.W_FAPP + 4] = _hover_forces(holder.params)
    for i, setup in enumerate(setups):
        setup.attach(cfg[i], wk[i], base)
    streams = EstimatorStreams(setups, wk, base, 2) if setups else None  # one row a step: two blocks suffice
    wk[:, K.W_YAW] = inputs["initial"]["attitude"][:, 2]
    noise = NoiseBlocks(seeds, MEASUREMENT_STREAM, 12) if noise_std is not None else None
    gust = NoiseBlocks(seeds, GUST_STREAM, 3) if wind is not None else None
    noise_blk = noise.block if noise is not None else np.zeros((1, n, 12))
    gust_blk = gust.block if gust is not None else np.zeros((1, n, 3))
    full = record == "full"
    log = np.full((n, steps + 1 if full else 1, K.NCOL_EST if setups else K.NCOL), np.nan)
    acc, env_every, env_rows, envelope = _batch_metric_buffers(n, steps, envelope_points)
    alive = np.ones(n, dtype=np.bool_)
    codes = np.zeros(n, dtype=np.int64)
    rows = np.full(n, steps + 1, dtype=np.int64)
    status = np.array([ExitStatus.COMPLETED.value] * n, dtype=object)
    messages = [""] * n
    qpos, qvel, ctrl, xfrc = b.qpos, b.qvel, b.ctrl, b.xfrc_applied
    effects = inputs.get("effects")
    act = b.act if lag is not None or effects is not None else np.zeros((n, 0))
    air = np.zeros((n, 0))  # each step's wind for the aerodynamics' callback (quadfl.sim.plant.mujoco_effects)
    if effects is not None and wind is not None:
        from quadfl.sim.plant.mujoco_effects import wind_slice

        air = b.userdata[:, wind_slice(b.model)]
    body = int(b.model.jnt_bodyid[0])
    report = max(1, steps // 100)
    kern = _kernels().batch_step
    ids = None  # the simulations to step: None while all are alive (updated when some fail)
    for k in range(steps + 1):
        if noise is not None and k > 0 and k % every == 0 and (k // every) % NOISE_BLOCK == 0:
            noise.refill()
        if gust is not None and (k + 1) % NOISE_BLOCK == 0:
            gust.refill()
        warn = b.warning[:, :, 1]  # (N, mjNWARNING) warning counters after the last step
        if kern(
            k,
            steps,
            qpos,
            qvel,
            ctrl,
            act,
            xfrc,
            body,
            air,
            warn,
            cfg,
            wk,
            reft,
            noise_blk,
            gust_blk,
            log,
            full,
            acc,
            envelope,
            env_every,
            alive,
            codes,
            rows,
        ):
            for i in np.flatnonzero((codes != K.OK) & (status == ExitStatus.COMPLETED.value)).tolist():
                exc = failure(int(codes[i]), float(t_grid[rows[i]]), wk[i], cfg[i], labels[i])
                status[i] = (ExitStatus.SINGULAR if codes[i] == K.SINGULAR else ExitStatus.DIVERGED).value
                messages[i] = str(exc)
            ids = np.flatnonzero(alive)
        if streams is not None:
            streams.refill()
        if k == steps or (ids is not None and not len(ids)):
            break
        yield ids
        if progress is not None and (k + 1) % report == 0:
            progress(k + 1)
    return _batch_results(
        status, messages, rows, log, acc, envelope, t_grid[env_rows], full, n, steps, effects is not None
    )


def _batch_estimators(scenario, inputs: dict, cfg: np.ndarray, n: int, slots: int = 2) -> list[EstimatorSetup]:
    """Each simulation's estimator (its seed and initial state), with what its accelerometer needs in
    its configuration row: the plant's mass and mixer (and with rotor speeds its effects block), as
    a single run of the simulation has them (:func:`quadfl.sim.run.batch.case`)."""
    r = scenario.realism
    nominal = scenario.plant_vehicle.params
    init = inputs["initial"]
    fx, plant = inputs.get("effects"), inputs.get("plant")
    out = []
    for i in range(n):
        params = fx["params"][i] if fx is not None else nominal
        veh = vehicle_vector(params)
        row = cfg[i]
        row[K.C_PVEH + K.V_M] = float(plant["mass"][i]) if plant is not None and fx is None else params.mass
        row[K.C_PVEH + K.V_B : K.C_PVEH + K.V_B + 16] = veh[K.V_B : K.V_B + 16]
        if fx is not None:
            from quadfl.sim.plant import PlantEffects

            _effects_config(row, PlantEffects(fx["rotor"][i], fx["aero"][i], fx["ground"][i]), params)
        state = QuadState(init["position"][i], init["velocity"][i], init["attitude"][i], init["attitude_rate"][i])
        out.append(EstimatorSetup(r, scenario.dt, nominal.g, state, int(inputs["seeds"][i]), scenario.n_steps, slots))
    return out

"""The compiled engine: the kernels of :mod:`quadfl.sim.engine.kernels` and what their drivers
(:mod:`quadfl.sim.run.drivers`: a single run, a batch's lanes; :mod:`quadfl.sim.run.simulator`: the stepped
simulators) hand them: the configuration row (:func:`make_config`, :func:`vehicle_vector`, the law's
gains), the work vector's size and law state, the reference and noise tables, the estimator's setup
and streams, a batch's configuration rows, laws and metric buffers, and the read-out of the kernels'
log and exit codes (:func:`log_arrays`, :func:`failure`).

Plant effects (:mod:`quadfl.sim.run.effects`): rotor speeds, aerodynamics, ground effect and latency run
in the kernels on both plants (configuration block ``C_SPEED`` ... ``C_DELAY``; on MuJoCo the wrench
comes from :mod:`quadfl.sim.plant.mujoco_effects`' compiled passive callback, whose wind the step kernel
writes; the latency's ring buffer extends the work vector, :func:`work_size`); the estimator is
compiled too (:mod:`quadfl.sim.engine.estimator`, :class:`EstimatorSetup`).

Controllers the engine compiles (:func:`compiled_law`): the paper's law
(:class:`~quadfl.control.paper.FeedbackLinearizationController`, exact or small-angle thrust model, also
as :class:`~quadfl.control.SmallAngleFeedbackLinearization`), the baselines
:class:`~quadfl.control.GeometricController` (SE(3)) and :class:`~quadfl.control.CascadedPID`
(with its integral state) and a learned MLP policy, each also wrapped in a
:class:`~quadfl.control.CheckedController` (its lost-track limit is checked in the kernel). The
baselines run held (the analytic continuous mode is the paper's law only). Others run in
:mod:`quadfl.sim.run.simulate`'s Python loop.

Part of :mod:`quadfl.sim`, below the plants: imports :mod:`quadfl.control`, :mod:`quadfl.model` and
the base modules of :mod:`quadfl.sim` (:mod:`~quadfl.log`, :mod:`~quadfl.scenario.memory`,
:mod:`~quadfl.scenario.realism`, :mod:`~quadfl.sim.plant.estimator`), never a plant or a runner.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from quadfl.control.gains import Gains
from quadfl.errors import DivergenceError, SingularityError
from quadfl.model.params import QuadParams
from quadfl.model.state import QuadState
from quadfl.sim.engine import kernels as K
from quadfl.sim.engine.cache import load as _kernels

__all__ = [
    "vehicle_vector",
    "gains_vector",
    "law_gains_vector",
    "make_config",
    "compiled_law",
    "NoiseBlocks",
    "NoiseStream",
    "noise_table",
    "stream_generator",
    "warm_up",
]

# The seeded random streams, one home for the Python stages and the kernels' tables: simulation seed s
# draws stream j from default_rng([s, j]) (stream_generator), in blocks of NOISE_BLOCK samples.
NOISE_BLOCK = 256
"""Noise and gust samples are drawn from each simulation's generator in blocks of this many steps."""
MEASUREMENT_STREAM, GUST_STREAM = 0, 1
"""Streams of the measurement noise and of the gusts (:mod:`quadfl.sim.plant.noise`)."""
IMU_STREAM, FIX_STREAM = 2, 3
"""Streams of the estimator's IMU and fix (:mod:`quadfl.sim.plant.estimator`)."""


# ---- packing ------------------------------------------------------------------------------------


def vehicle_vector(params: QuadParams, limits=None) -> np.ndarray:
    """The kernels' vehicle layout (kernels.V_*) of ``params``: m, g, I, I^-1, diagonal flag, B, B^-1,
    c_B, m g, rotor limits lo, hi (``limits``: None, (lo, hi) or (4, 2); default unlimited)."""
    v = np.zeros(K.VEH_SIZE)
    v[K.V_M], v[K.V_G] = params.mass, params.g
    inertia = np.asarray(params.inertia, float)
    v[K.V_I : K.V_I + 9] = inertia.ravel()
    inv = getattr(params, "inertia_inverse", None)
    v[K.V_IINV : K.V_IINV + 9] = (np.linalg.inv(inertia) if inv is None else np.asarray(inv, float)).ravel()
    diagonal = getattr(params, "inertia_is_diagonal", None)
    if diagonal is None:
        diagonal = bool(np.all(inertia == np.diag(np.diag(inertia))))
    v[K.V_DIAG] = 1.0 if diagonal else 0.0
    v[K.V_B : K.V_B + 16] = np.asarray(params.mixer, float).ravel()
    v[K.V_BINV : K.V_BINV + 16] = np.asarray(params.mixer_inverse, float).ravel()
    v[K.V_COM : K.V_COM + 3] = np.asarray(getattr(params, "com_B", (0.0, 0.0, 0.0)), float)
    v[K.V_HOVER] = params.hover_thrust
    lim = (
        np.array([[-math.inf, math.inf]] * 4) if limits is None else np.broadcast_to(np.asarray(limits, float), (4, 2))
    )
    v[K.V_LO : K.V_LO + 4] = lim[:, 0]
    v[K.V_HI : K.V_HI + 4] = lim[:, 1]
    return v


def gains_vector(gains: Gains) -> np.ndarray:
    """The kernels' gains layout: K_1..K_4 diagonals (row-major (4, 3)), k_psi1, k_psi2."""
    return np.concatenate([np.asarray(gains.K, float).ravel(), np.asarray(gains.k_psi, float)])


def law_gains_vector(law: int, controller) -> np.ndarray:
    """The kernels' baseline-gains layout (kernels.LGAINS_SIZE) of a baseline instance's own gains
    (zeros for the paper's law, whose gains are :func:`gains_vector`)."""
    v = np.zeros(K.LGAINS_SIZE)
    if law == K.LAW_SE3:
        v[:12] = np.concatenate([controller.k_x, controller.k_v, controller.k_R, controller.k_W])
    elif law == K.LAW_PID:
        v[:15] = np.concatenate([controller.k_d, controller.k_p, controller.k_i, controller.k_R, controller.k_W])
        v[15] = controller.integral_limit
    elif law == K.LAW_POLICY:  # a learned MLP policy's constants (quadfl.sim.engine.policy_law)
        v[:] = K.law_constants(controller)
    return v


def make_config(
    *,
    dt: float,
    every: int,
    law: int,
    params: QuadParams,
    gains: Gains,
    plant_vehicle: np.ndarray,
    limits: bool = False,
    rotor_lag: float = 0.0,
    noise_std=(0.0, 0.0, 0.0, 0.0),
    wind_velocity=(0.0, 0.0, 0.0),
    drag: float = 0.0,
    gust_std: float = 0.0,
    gust_time: float = 1.0,
    lost_track: float | None = None,
    check_warnings: bool = False,
    check_command: bool = True,
    has_com: bool | None = None,
    law_gains: np.ndarray | None = None,
    rotor=None,
    air: bool = False,
    effects=None,
    effects_params: QuadParams | None = None,
    delay: int = 0,
) -> np.ndarray:
    """One run's configuration vector (kernels.C_*); ``law_gains``: a baseline's (:func:`law_gains_vector`).

    ``rotor``: the plant's :class:`~quadfl.model.rotor.RotorModel` (MuJoCo with rotor speeds,
    :mod:`quadfl.sim.plant.mujoco_effects`): commands become speeds sqrt(f / k_eta) within its thrust range.
    ``air``: the plant has aerodynamics, so the wind (and gusts) are tracked even without ``drag``.
    ``delay``: the latency in steps (the law reads the state of ``delay`` steps ago; the work vector
    then needs :func:`delay_rows` more states).
    ``effects``: the analytic plant's :class:`~quadfl.sim.plant.PlantEffects` (rotor speeds as states,
    the wrench of :func:`quadfl.sim.plant.effects_wrench`), with ``effects_params`` the plant's
    parameters (hub positions, COM, reaction-torque signs); it implies ``rotor`` = ``effects.rotor``."""
    c = np.zeros(K.CFG_SIZE)
    c[K.C_DT], c[K.C_EVERY] = dt, every
    c[K.C_CDT] = every * dt
    c[K.C_LAW] = law
    c[K.C_LIM] = 1.0 if limits else 0.0
    c[K.C_LAG], c[K.C_TAU] = (1.0 if rotor_lag > 0 else 0.0), rotor_lag
    std = [float(x) for x in noise_std]
    c[K.C_NOISE] = 1.0 if any(x > 0 for x in std) else 0.0
    c[K.C_NSTD : K.C_NSTD + 4] = std
    if drag > 0 or (air and (any(float(w) != 0.0 for w in wind_velocity) or gust_std > 0)):
        # Gust: first-order Gauss-Markov, g_(k+1) = a g_k + sigma sqrt(1 - a^2) xi (realism.GustStream).
        a = math.exp(-dt / float(gust_time))
        c[K.C_WIND], c[K.C_DRAG] = 1.0, drag
        c[K.C_WVEL : K.C_WVEL + 3] = wind_velocity
        c[K.C_GA], c[K.C_GB], c[K.C_GSIG] = a, float(gust_std) * math.sqrt(1.0 - a * a), gust_std
    c[K.C_LOST] = 0.0 if lost_track is None else lost_track
    c[K.C_WARN] = 1.0 if check_warnings else 0.0
    c[K.C_CHECKCMD] = 1.0 if check_command else 0.0
    c[K.C_GAINS : K.C_GAINS + K.GAINS_SIZE] = gains_vector(gains)
    c[K.C_VEH : K.C_VEH + K.VEH_SIZE] = vehicle_vector(params)
    c[K.C_PVEH : K.C_PVEH + K.VEH_SIZE] = plant_vehicle
    if law_gains is not None:
        c[K.C_LGAINS : K.C_LGAINS + K.LGAINS_SIZE] = law_gains
    if has_com is None:
        has_com = bool(np.any(plant_vehicle[K.V_COM : K.V_COM + 3] != 0.0))
    c[K.C_COM] = 1.0 if has_com else 0.0
    c[K.C_DELAY] = int(delay)
    if effects is not None:
        rotor = effects.rotor
    if rotor is not None:
        c[K.C_SPEED], c[K.C_KETA] = 1.0, rotor.k_eta
        c[K.C_FMIN], c[K.C_FMAX] = rotor.thrust_limits
    if effects is not None:
        if effects_params is None:
            raise ValueError("make_config: effects need effects_params (the plant's QuadParams)")
        _effects_config(c, effects, effects_params)
    return c


def _effects_config(c: np.ndarray, effects, params: QuadParams) -> None:
    """The analytic plant's effects block of ``c`` (kernels.C_KM ... C_TAUM), as
    :class:`quadfl.sim.plant.AnalyticPlant` with effects reads them from ``effects`` and ``params``."""
    rotor = effects.rotor
    c[K.C_KM], c[K.C_TAUM] = rotor.k_m, rotor.tau_m
    c[K.C_YAWS : K.C_YAWS + 4] = np.asarray(params.rotor_yaw_signs, float)
    hubs_B = np.asarray(params.rotor_positions, float) - np.asarray(params.com, float)  # from the COM [m]
    c[K.C_HUBS : K.C_HUBS + 12] = hubs_B.ravel()
    aero = effects.aero
    if aero is not None:
        c[K.C_AERO_ON] = 1.0
        c[K.C_AERO : K.C_AERO + 7] = (aero.c_Dx, aero.c_Dy, aero.c_Dz, aero.k_d, aero.k_z, aero.k_flap, aero.k_h)
    ground = effects.ground
    if ground is not None:
        c[K.C_GROUND_ON] = 1.0
        c[K.C_GROUND : K.C_GROUND + 3] = (ground.rotor_radius, ground.floor_height, ground.min_height_ratio)


def work_size(delay: int, n: int) -> int:
    """Length of a run's work vector: :data:`~quadfl.sim.engine.layout.WORK_SIZE`, and with a latency of
    ``delay`` steps over ``n`` steps the ring buffer of min(delay, n) + 1 states
    (:func:`quadfl.sim.engine.stages.delayed`)."""
    return K.WORK_SIZE + (min(int(delay), int(n)) + 1) * K.STATE_SIZE if delay > 0 else K.WORK_SIZE


def check_delay_memory(delay: int, steps: int, n: int, dt: float) -> None:
    """Refuse (one line) a batch of ``n`` simulations whose latency's delay lines (n x :func:`work_size`,
    ``delay`` the longest latency in steps) would take more than half the memory available now: a
    long latency over a long run in many simulations. :func:`quadfl.sim.run.batch.simulate_batch` checks
    the whole batch (all lanes) before it builds any."""
    if delay <= 0:
        return
    from quadfl.errors import ScenarioError
    from quadfl.scenario.memory import MAX_RUN_BYTES_FRACTION, available_bytes

    need = 8 * n * work_size(delay, steps)
    avail = available_bytes()
    if avail is not None and need > MAX_RUN_BYTES_FRACTION * avail:
        raise ScenarioError(
            f"realism.latency: {delay * dt:g} s ({delay} steps) over {steps} steps in {n} simulations needs "
            f"{need / 2**30:.3g} GiB of delay lines, more than {MAX_RUN_BYTES_FRACTION:.0%} of the "
            f"{avail / 2**30:.3g} GiB available; shorten the latency or the run, or run fewer at once"
        )


def reference_table(ref) -> np.ndarray:
    """(n, 18) rows of p_r^(0..4) (5 x 3) and psi_r^(0..2) from a ReferenceSample of shape (n, ...)."""
    pos = np.asarray(ref.position, float)
    return np.ascontiguousarray(np.concatenate([pos.reshape(len(pos), 15), np.asarray(ref.yaw, float)], axis=1))


def stream_generator(seed: int, stream: int) -> np.random.Generator:
    """The generator of stream ``stream`` of the simulation seeded ``seed``: ``default_rng([seed, stream])``."""
    return np.random.default_rng([int(seed), stream])


class NoiseStream:
    """Standard normal samples (dim,) per step from stream ``stream`` of the simulation seeded ``seed``
    (:func:`stream_generator`), drawn in blocks of :data:`NOISE_BLOCK` (the sequence does not depend on
    the block size): the measurement noise and gusts of :mod:`quadfl.sim.plant.noise`, and the IMU and
    fix of :mod:`quadfl.sim.plant.estimator`."""

    def __init__(self, seed: int, stream: int, dim: int):
        self._rng = stream_generator(seed, stream)
        self._dim = dim
        self._block = np.empty((0, dim))
        self._i = 0

    def next(self) -> np.ndarray:
        if self._i == len(self._block):
            self._block = self._rng.standard_normal((NOISE_BLOCK, self._dim))
            self._i = 0
        out = self._block[self._i]
        self._i += 1
        return out


def noise_table(seed: int, stream: int, dim: int, rows: int) -> np.ndarray:
    """The first ``rows`` samples (rows, dim) of one simulation's stream, drawn block by block exactly
    as :class:`quadfl.sim.plant.noise.NoiseStream` draws them."""
    # One draw of the whole blocks: the generator fills in order, so it gives the samples of the
    # NoiseStream's draws one block at a time, bit for bit (without a list of blocks and its copy).
    blocks = -(-rows // NOISE_BLOCK)
    return stream_generator(seed, stream).standard_normal((blocks * NOISE_BLOCK, dim))[:rows]


class NoiseBlocks:
    """N simulations' streams side by side, one block (NOISE_BLOCK, N, dim) at a time: block b of
    simulation i, ``block[:, i]``, holds samples b * NOISE_BLOCK ... of its single stream
    (:func:`noise_table`). Step-major, so that one step's samples of all simulations are adjacent
    in memory: simulation-major blocks put each simulation's row of a step 24 kB from the next
    one's, a cache and TLB miss per simulation and step (measured: +0.3 us per sim-step)."""

    def __init__(self, seeds, stream: int, dim: int):
        self._rngs = [stream_generator(s, stream) for s in np.asarray(seeds).tolist()]
        self.block = np.empty((NOISE_BLOCK, len(self._rngs), dim))
        self._draw = np.empty((NOISE_BLOCK, dim))
        self.refill()

    def refill(self) -> None:
        for i, g in enumerate(self._rngs):
            g.standard_normal(out=self._draw)  # the same numbers as g.standard_normal((NOISE_BLOCK, dim))
            self.block[:, i] = self._draw


# ---- which controllers compile -------------------------------------------------------------------


def compiled_law(controller) -> tuple[int, Any, float | None, str] | None:
    """(law code, the controller that holds the law's parameters and state, lost-track limit, label)
    if the engine can run ``controller`` compiled, else None.

    The controller object is a FeedbackLinearizationController (kernels.LAW_PAPER, LAW_SMALL_ANGLE),
    a GeometricController (LAW_SE3) or a CascadedPID (LAW_PID) -- exactly those classes, not
    subclasses, which may change the law.
    """
    from quadfl.control.paper import FeedbackLinearizationController
    from quadfl.control.pid import CascadedPID
    from quadfl.control.se3 import GeometricController

    lost, label = None, getattr(controller, "name", type(controller).__name__)
    checked = type(controller).__name__ == "CheckedController" and hasattr(controller, "inner")
    if checked:
        lost, label = controller.max_position_error, controller.label
        controller = controller.inner
    inner = controller
    policy = _compiled_policy(inner)
    if policy is not None:  # a learned MLP policy (quadfl.control.policy): quadfl.sim.engine.policy_law
        return K.LAW_POLICY, policy, lost, getattr(policy, "name", label) if not checked else label
    if type(inner) is GeometricController:
        return K.LAW_SE3, inner, lost, label
    if type(inner) is CascadedPID:
        return K.LAW_PID, inner, lost, label
    if type(inner).__name__ == "SmallAngleFeedbackLinearization" and hasattr(inner, "_inner"):
        inner = inner._inner
    if type(inner) is not FeedbackLinearizationController:
        return None
    law = {"exact": K.LAW_PAPER, "small-angle": K.LAW_SMALL_ANGLE}.get(inner.thrust_model)
    if law is None:
        return None
    return law, inner, lost, label


def _compiled_policy(controller):
    """The PolicyController (through a SingleFromBatched) whose network the engine runs, or None."""
    if type(controller).__name__ == "SingleFromBatched":
        controller = controller.inner
    if type(controller).__name__ != "PolicyController":  # by name: other laws load no policy module
        return None
    from quadfl.control.policy import PolicyController

    if type(controller) is PolicyController and controller.program is not None:
        return controller
    return None


def _policy_block(law: int, ctrl) -> int:
    """Numbers a law needs at the end of the work vector (a policy's block, quadfl.sim.engine.policy_law)."""
    return K.block_size(ctrl) if law == K.LAW_POLICY else 0


def _init_work(law: int, ctrl, wk: np.ndarray) -> None:
    """The law's state (after ``ctrl.reset()``) into the work vector: the paper's (u, u'), the PID's
    integral, a policy's block at the end."""
    if law == K.LAW_POLICY:
        K.init_block(ctrl, wk)
    elif law == K.LAW_PID:
        wk[..., K.W_INT : K.W_INT + 3] = np.asarray(ctrl.integral, float)
    elif law in (K.LAW_PAPER, K.LAW_SMALL_ANGLE):
        wk[..., K.W_EXT], wk[..., K.W_EXT + 1] = float(ctrl.thrust), float(ctrl.thrust_rate)


# ---- messages -----------------------------------------------------------------------------------


def _state_of(s: np.ndarray) -> QuadState:
    return QuadState(s[0:3].copy(), s[3:6].copy(), s[6:9].copy(), s[9:12].copy())


def failure(code: int, t: float, wk: np.ndarray, cfg: np.ndarray, label: str) -> Exception:
    """The exception a Python loop would have raised for a kernel's exit code at time t [s]."""
    from quadfl.control.paper import describe_singularity

    if code == K.SINGULAR:
        law = int(cfg[K.C_LAW])
        # The messages of quadfl.control.se3 and .pid (tests check they agree).
        if law == K.LAW_SE3 and wk[K.W_WHY] == K.SE3_FREE_FALL:
            msg = f"singular SE(3) command at t = {t:.4f} s: desired force |F| = {wk[K.W_ERR]:.3g} N (free fall)"
        elif law == K.LAW_SE3:
            msg = f"singular SE(3) command at t = {t:.4f} s: thrust axis parallel to the heading b1d"
        elif law == K.LAW_PID:
            msg = f"singular PID command at t = {t:.4f} s: desired thrust vector ~ 0 (free fall)"
        else:
            msg = describe_singularity(t, _state_of(wk[K.W_MEAS : K.W_MEAS + 12]), wk[K.W_EXT])
        return SingularityError(msg, t=t)
    if code == K.BAD_QACC:
        return DivergenceError(f"diverged at t = {t:.4f} s: MuJoCo reported a bad acceleration", t=t)
    if code == K.BAD_CTRL:
        return DivergenceError(f"diverged at t = {t:.4f} s: MuJoCo reported a bad control (NaN, inf or huge ctrl)", t=t)
    if code == K.BAD_QPOS:  # MuJoCo reset the simulation (it would go on from rest): simulate.check_plant's message
        return DivergenceError(f"diverged at t = {t:.4f} s: MuJoCo reported a bad position or velocity", t=t)
    if code == K.NONFINITE_CMD:
        return DivergenceError(f"controller {label} commanded non-finite rotor forces at t = {t:.4f} s", t=t)
    if code == K.LOST_TRACK:
        lim = cfg[K.C_LOST]
        return DivergenceError(f"lost track at t = {t:.4f} s: |p - p_r| = {wk[K.W_ERR]:.3g} m > {lim:g} m", t=t)
    return DivergenceError(
        f"diverged at t = {t:.4f} s: state left the finite range (|x| > {K.DIVERGENCE_LIMIT:g} or non-finite)", t=t
    )


# ---- single runs ----------------------------------------------------------------------------------


_LOG_COLUMNS = {  # quadfl.log.LOG_ARRAYS: name -> (first column of the kernels' log, width; 0: a scalar)
    "t": (K.L_T, 0),
    "position": (K.L_P, 3),
    "velocity": (K.L_V, 3),
    "attitude": (K.L_A, 3),
    "attitude_rate": (K.L_AD, 3),
    "thrust": (K.L_U, 0),
    "thrust_rate": (K.L_UD, 0),
    "torque": (K.L_TAU, 3),
    "rotor_forces": (K.L_F, 4),
    "ref_position": (K.L_RP, 3),
    "ref_yaw": (K.L_RYAW, 0),
}


def log_arrays(log: np.ndarray, rows: int, extended: bool, speeds: bool = False) -> dict[str, np.ndarray]:
    """The log dict (quadfl.log.LOG_ARRAYS, plus applied_forces and saturated when ``extended``,
    and rotor_speeds when ``speeds`` (a plant with rotor speeds);
    :class:`quadfl.log.SimLog` derives quaternion and body_rate from attitude and attitude_rate).

    The arrays are C-contiguous views of one buffer, filled in one compiled pass over the log rows
    (:func:`quadfl.sim.engine.record.split_columns`)."""
    columns = dict(_LOG_COLUMNS)
    if extended:
        columns["applied_forces"] = (K.L_APP, 4)
    if speeds:
        columns["rotor_speeds"] = (K.L_OMEGA, 4)
    if log.shape[-1] >= K.NCOL_EST:  # a run with an estimator: what the controller read
        for j, name in enumerate(("position", "velocity", "attitude", "attitude_rate")):
            columns[f"estimate_{name}"] = (K.L_EST + 3 * j, 3)
    groups = np.empty((len(columns), 3), np.int64)  # (first column, width, offset in widths)
    offset = 0
    for g, (col, width) in enumerate(columns.values()):
        groups[g] = col, max(width, 1), offset
        offset += max(width, 1)
    flat = np.empty(rows * offset)
    # the kernel's wrapper does not check the layout: hand it C-contiguous float rows
    _kernels().split_columns(np.ascontiguousarray(log[:rows], dtype=float), rows, groups, flat)
    out = {}
    for (name, (_, width)), (_, w, o) in zip(columns.items(), groups.tolist(), strict=True):
        block = flat[rows * o : rows * (o + w)]
        out[name] = block.reshape(rows, width) if width else block
        if name == "applied_forces":
            out["saturated"] = log[:rows, K.L_SAT] == 1.0
    return out


def _limits(r):
    """The realism's rotor limits as (lo, hi) or (4, 2), or None."""
    if r.rotor_limits is None:
        return None
    lim = np.asarray(r.rotor_limits, float)
    return lim if lim.shape == (4, 2) else lim.reshape(2)


def warm_up() -> None:
    """Compile (or load from the cache) every kernel the engine calls, by running each once."""
    from quadfl.control.gains import CG1
    from quadfl.model.params import PAPER_PARAMS

    cfg = make_config(
        dt=0.001, every=1, law=K.LAW_PAPER, params=PAPER_PARAMS, gains=CG1, plant_vehicle=vehicle_vector(PAPER_PARAMS)
    )
    wk = np.zeros(K.WORK_SIZE)
    wk[K.W_EXT] = PAPER_PARAMS.hover_thrust
    ref = np.zeros((2, 18))
    log = np.zeros((2, K.NCOL))
    z = np.zeros(1)
    qpos = np.array([0.0, 0, 0, 1, 0, 0, 0])
    warn = np.zeros(16, np.int32)[1::2]  # strided, as MjData.warning.number
    _kernels().mujoco_run_step(
        0,
        qpos,
        np.zeros(6),
        np.zeros(4),
        z,
        np.zeros(6),
        np.zeros(0),
        warn,
        cfg,
        wk,
        ref,
        np.zeros((1, 12)),
        np.zeros((1, 3)),
        log,
    )


# ---- batches ----------------------------------------------------------------------------------------


def _hover_forces(params) -> np.ndarray:
    """The law's hover split [N] (what a run starts its rotors at)."""
    rotor0 = getattr(params, "hover_forces", None)
    return np.full(4, params.hover_thrust / 4.0) if rotor0 is None else np.asarray(rotor0, float)


def _batch_laws(scenario, params: QuadParams, controller, n: int) -> list[tuple]:
    """Per simulation: (law, the law's holder, lost-track limit, label, law gains) of its controller
    (:func:`quadfl.sim.run.drivers.batch_group_loop`'s ``controller``); each distinct controller reset once."""
    from quadfl.control.paper import FeedbackLinearizationController

    if controller is None:
        controller = FeedbackLinearizationController(scenario.gains, params)
    per_sim = list(controller) if isinstance(controller, (list, tuple)) else [controller] * n
    if len(per_sim) != n:
        raise ValueError(f"{len(per_sim)} controllers for {n} simulations")
    specs = {}  # id(controller) -> (law, the law's holder, lost-track limit, label, law gains): each reset once
    for c in per_sim:
        if id(c) not in specs:
            spec = compiled_law(c)
            if spec is None:
                raise ValueError(f"controller {getattr(c, 'name', type(c).__name__)} has no compiled kernel")
            spec[1].reset()
            specs[id(c)] = (*spec, law_gains_vector(spec[0], spec[1]))
    return [specs[id(c)] for c in per_sim]


def _batch_configs(scenario, inputs: dict, sims: list[tuple], n: int, every: int) -> np.ndarray:
    """The (N, CFG_SIZE) configuration rows of a batch: each simulation's law (``sims``, from
    :func:`_batch_laws`), plant read-out (COM offset, rotor limits) and realism (``inputs``)."""
    dt = scenario.dt
    vehicle = getattr(scenario, "plant_vehicle", None)
    com = (
        np.asarray(vehicle.params.com, float) if vehicle is not None and hasattr(vehicle.params, "com") else np.zeros(3)
    )
    limits, lag, noise_std, wind = inputs["limits"], inputs["lag"], inputs["noise"], inputs["wind"]
    cfg = np.empty((n, K.CFG_SIZE))
    for i in range(n):
        pveh = np.zeros(K.VEH_SIZE)
        pveh[K.V_COM : K.V_COM + 3] = com
        pveh[K.V_LO : K.V_LO + 4], pveh[K.V_HI : K.V_HI + 4] = -math.inf, math.inf
        if limits is not None:
            pveh[K.V_LO : K.V_LO + 4] = limits[0][i]
            pveh[K.V_HI : K.V_HI + 4] = limits[1][i]
        w = (
            {}
            if wind is None
            else dict(
                wind_velocity=wind["velocity"][i],
                drag=float(wind["drag"][i]),
                gust_std=float(wind["gust_std"][i]),
                gust_time=float(wind["gust_time"][i]),
            )
        )
        law, holder, lost, _, law_gains = sims[i]
        fx = inputs.get("effects")
        speed = {} if fx is None else dict(rotor=fx["rotor"][i], air=fx["aero"][i] is not None)
        cfg[i] = make_config(
            dt=dt,
            every=every,
            law=law,
            params=holder.params,
            gains=holder.gains,
            plant_vehicle=pveh,
            limits=limits is not None,
            rotor_lag=0.0 if lag is None else float(lag[i]),
            noise_std=(0.0,) * 4 if noise_std is None else noise_std[i],
            lost_track=lost,
            check_warnings=True,
            delay=int(inputs["delay"][i]) if "delay" in inputs else 0,
            law_gains=law_gains,
            **w,
            **speed,
        )
    return cfg


def _batch_metric_buffers(n: int, steps: int, envelope_points: int):
    """(acc, env_every, env_rows, envelope): the kernels' metric accumulators (N, ACC_SIZE) before any
    row (:func:`quadfl.sim.engine.record.accumulate`) and the error envelope's sampling and buffer."""
    acc = np.zeros((n, K.ACC_SIZE))
    acc[:, K.A_FINALERR] = acc[:, K.A_FINALYAW] = acc[:, K.A_FINALT] = np.nan
    acc[:, K.A_FMAX] = acc[:, K.A_AMAX] = -np.inf
    acc[:, K.A_FMIN] = acc[:, K.A_AMIN] = acc[:, K.A_MINCOS] = np.inf
    env_every = max(1, steps // max(1, envelope_points - 1))
    env_rows = np.arange(0, steps + 1, env_every)
    envelope = np.full((n, len(env_rows)), np.nan)
    return acc, env_every, env_rows, envelope


def _batch_results(
    status, messages, rows, log, acc, envelope, env_t, full: bool, n: int, steps: int, speeds: bool = False
) -> dict:
    """A lane's results dict (quadfl.sim.run.batch's parts) from the kernels' log and accumulators
    (``speeds``: the plant has rotor speeds, logged as ``rotor_speeds``)."""
    arrays = {}
    if full:
        arrays = log_arrays(log.reshape(n * (steps + 1), log.shape[-1]), n * (steps + 1), True, speeds)
        arrays = {k: v.reshape(n, steps + 1, *v.shape[1:]) for k, v in arrays.items()}
    a = acc
    acc_out = {
        "sumsq": a[:, K.A_SUMSQ].copy(),
        "max_err": a[:, K.A_MAXERR].copy(),
        "final_err": a[:, K.A_FINALERR].copy(),
        "final_yaw": a[:, K.A_FINALYAW].copy(),
        "fmax": a[:, K.A_FMAX].copy(),
        "fmin": a[:, K.A_FMIN].copy(),
        "amax": a[:, K.A_AMAX].copy(),
        "amin": a[:, K.A_AMIN].copy(),
        "sat": a[:, K.A_SAT].astype(np.int64),
        "mincos": a[:, K.A_MINCOS].copy(),
        "final_t": a[:, K.A_FINALT].copy(),
    }
    return {
        "status": status,
        "messages": messages,
        "rows": rows,
        "acc": acc_out,
        "envelope": envelope,
        "env_t": env_t,
        "arrays": arrays,
    }


FL_NAME = "feedback-linearization"

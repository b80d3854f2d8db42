"""The compiled engine: drivers of the kernels in :mod:`quadfl.sim.engine.kernels` for single runs and batches.

* MuJoCo, one run: Python calls ``mj_step`` and one compiled function per step
  (:func:`quadfl.sim.engine.steps.mujoco_run_step`: the check of the step, the read-out, the law, limits,
  noise from pre-drawn streams, wind, the write to ``ctrl`` and the log row).
* Analytic plant: the whole RK4 loop is compiled, held (with every realism toggle) or continuous
  (the law inside every RK4 stage).
* MuJoCo, a batch: Python calls ``Batch.step`` and one compiled function per step that runs the same
  per-vehicle kernel for each live simulation, so every simulation equals its single run bit for bit.

Plant effects (:mod:`quadfl.sim.effects`): rotor speeds, aerodynamics, ground effect
and latency run here on both plants (configuration block ``C_SPEED`` ... ``C_DELAY``; on MuJoCo the
wrench comes from :mod:`quadfl.sim.mujoco_effects`' compiled passive callback, whose wind the step
kernel writes; the latency's ring buffer extends the work vector, :func:`work_size`); an estimator
runs in :func:`quadfl.sim.effects.run_effects`.

Controllers the engine compiles (:func:`compiled_law`): the paper's law
(:class:`~quadfl.control.paper.FeedbackLinearizationController`, exact or small-angle thrust model, also
as :class:`~quadfl.control.SmallAngleFeedbackLinearization`) and the baselines
:class:`~quadfl.control.GeometricController` (SE(3)) and :class:`~quadfl.control.CascadedPID`
(with its integral state), each also wrapped in a :class:`~quadfl.control.CheckedController`
(its lost-track limit is checked in the kernel). The baselines run held (the analytic continuous mode
is the paper's law only). Others run in :mod:`quadfl.sim.simulate`'s Python loop.

Part of :mod:`quadfl.sim`: imports :mod:`quadfl.control`, :mod:`quadfl.model` and the base modules.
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
    "run_single",
    "NoiseBlocks",
    "noise_table",
    "warm_up",
]

NOISE_BLOCK = 256  # as quadfl.sim.realism.NOISE_BLOCK: samples are drawn per simulation in blocks of this many steps
MEASUREMENT_STREAM, GUST_STREAM = 0, 1  # as quadfl.sim.realism
IMU_STREAM, FIX_STREAM = 2, 3  # as quadfl.sim.estimation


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
    :mod:`quadfl.sim.mujoco_effects`): commands become speeds sqrt(f / k_eta) within its thrust range.
    ``air``: the plant has aerodynamics, so the wind (and gusts) are tracked even without ``drag``.
    ``delay``: the latency in steps (the law reads the state of ``delay`` steps ago; the work vector
    then needs :func:`delay_rows` more states).
    ``effects``: the analytic plant's :class:`~quadfl.sim.effects.PlantEffects` (rotor speeds as states,
    the wrench of :func:`quadfl.sim.effects.effects_wrench`), with ``effects_params`` the plant's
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
    :class:`quadfl.sim.effects.AnalyticEffectsPlant` reads them from ``effects`` and ``params``."""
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


# ---- the estimator's configuration, work block and streams ------------------------------------------


def _stream_rows(samples: int) -> int:
    """Rows of a stream table holding ``samples`` rows, whole blocks of K.EST_BLOCK."""
    return -(-max(int(samples), 1) // K.EST_BLOCK) * K.EST_BLOCK


class EstimatorSetup:
    """One simulation's compiled estimator: its configuration ``ecfg`` (K.ECFG_SIZE, cfg[C_E:]), its
    kind (K.EST_EKF, K.EST_CF) and its initial work block ``block`` (without the stream tables'
    numbers when ``refill``), built from :class:`quadfl.sim.estimation.StateEstimator`'s own start
    (its turn-on biases, priors, assumed noise and gains), so the kernels start where it starts.

    ``steps``: the run's physics steps (full tables: every sample's numbers drawn at once);
    ``refill``: tables of that many blocks each, refilled as the simulation reads on
    (:class:`EstimatorStreams`)."""

    def __init__(self, realism, dt: float, g: float, initial: QuadState, seed: int, steps: int, refill: int = 0):
        from quadfl.sim.estimation import ComplementaryFilter, StateEstimator

        est = StateEstimator(realism.imu, realism.fix, realism.estimator, dt, seed, initial, g=g)
        self.seed = int(seed)
        f = est.filter
        c = np.zeros(K.ECFG_SIZE)
        c[K.EC_IMUSTEPS], c[K.EC_FIXSTEPS], c[K.EC_DT], c[K.EC_G] = est.imu_steps, est.fix_steps, dt, g
        imu, fix = realism.imu, realism.fix
        c[K.EC_GN], c[K.EC_AN] = imu.gyro_noise, imu.accel_noise
        c[K.EC_WG], c[K.EC_WA] = est.sensor._walk_g, est.sensor._walk_a
        c[K.EC_PN], c[K.EC_QN] = fix.position_noise, fix.attitude_noise
        if isinstance(f, ComplementaryFilter):
            self.kind = K.EST_CF
            c[K.EC_KA], c[K.EC_ALPHA], c[K.EC_BETA] = f._k_a, f._alpha, f._beta_per_s
        else:
            self.kind = K.EST_EKF
            c[K.EC_SG], c[K.EC_SA], c[K.EC_SGW], c[K.EC_SAW] = f._sg, f._sa, f._sgw, f._saw
            c[K.EC_RP], c[K.EC_RA] = f._R[0, 0], f._R[3, 3]
        npend = est.imu_steps // est.fix_steps + 1  # fixes between two IMU samples, at most
        if refill:
            imu_rows = fix_rows = refill * K.EST_BLOCK
        else:
            imu_rows = _stream_rows(steps // est.imu_steps + 2)  # row 0: the turn-on biases
            fix_rows = _stream_rows(steps // est.fix_steps + 1)
        c[K.EC_IMUROWS], c[K.EC_FIXROWS], c[K.EC_NPEND], c[K.EC_REFILL] = imu_rows, fix_rows, npend, 1.0 * bool(refill)
        self.ecfg = c
        self.imu_base = K.EW_PEND + 8 * npend
        self.fix_base = self.imu_base + 12 * imu_rows
        self.size = self.fix_base + 6 * fix_rows
        b = np.zeros(self.size)
        b[K.EW_K0] = -1.0
        b[K.EW_JIMU] = 1.0  # row 0 gave the turn-on biases
        b[K.EW_YAW] = est._yaw
        b[K.EW_TBG : K.EW_TBG + 3] = est.sensor.gyro_bias
        b[K.EW_TBA : K.EW_TBA + 3] = est.sensor.accel_bias
        b[K.EW_P : K.EW_P + 3], b[K.EW_V : K.EW_V + 3], b[K.EW_Q : K.EW_Q + 4] = f.p_W, f.v_W, f.q_WB
        if not isinstance(f, ComplementaryFilter):  # the EKF's prior covariance
            b[K.EW_COV : K.EW_COV + 225] = f.P.ravel()
        if not refill:
            b[self.imu_base : self.fix_base] = noise_table(seed, IMU_STREAM, 12, imu_rows).ravel()
            b[self.fix_base :] = noise_table(seed, FIX_STREAM, 6, fix_rows).ravel()
        self.block = b

    def attach(self, cfg: np.ndarray, wk: np.ndarray, base: int) -> None:
        """Point ``cfg`` at the block written into ``wk`` at offset ``base``."""
        cfg[K.C_EST], cfg[K.C_EOFF] = self.kind, base
        cfg[K.C_E : K.C_E + K.ECFG_SIZE] = self.ecfg
        wk[base : base + self.size] = self.block


class EstimatorStreams:
    """The IMU and fix streams of N simulations' estimators (``wk`` (N, ...), their blocks at
    ``base``), refilled block by block as each reads on: a table of ``slots`` blocks holds blocks
    b .. b + slots - 1 around the next row; :meth:`refill` draws the next ones of each simulation
    whose reading moved into a new block (one simulation reads at most one row a physics step, so
    between two refills it reads at most ``slots - 1`` blocks: ``slots`` = 2 + rows a call may read
    / K.EST_BLOCK)."""

    def __init__(self, setups: list[EstimatorSetup], wk: np.ndarray, base: int, slots: int):
        self.wk, self.base, self.slots = wk, base, slots
        self.imu_base = base + setups[0].imu_base if setups else 0
        self.fix_base = base + setups[0].fix_base if setups else 0
        n = len(setups)
        self._rng = [[_generator(s.seed, IMU_STREAM), _generator(s.seed, FIX_STREAM)] for s in setups]
        self._drawn = np.zeros((n, 2), dtype=np.int64)
        for i in range(n):
            self.restart(i, setups[i].seed)

    def restart(self, i: int, seed: int) -> None:
        """Simulation i's streams from their start (a reset of its block): its first ``slots`` blocks."""
        self._rng[i] = [_generator(seed, IMU_STREAM), _generator(seed, FIX_STREAM)]
        self._drawn[i] = 0
        for _ in range(self.slots):
            self._draw(i, 0)
            self._draw(i, 1)

    def _draw(self, i: int, which: int) -> None:
        dim, base = (12, self.imu_base) if which == 0 else (6, self.fix_base)
        b = int(self._drawn[i, which])
        o = base + (b % self.slots) * K.EST_BLOCK * dim
        view = self.wk[i, o : o + K.EST_BLOCK * dim].reshape(K.EST_BLOCK, dim)
        self._rng[i][which].standard_normal(out=view)
        self._drawn[i, which] = b + 1

    def refill(self) -> None:
        """Draw each simulation's next blocks where its next row moved past a block boundary."""
        nxt = self.wk[:, [self.base + K.EW_JIMU, self.base + K.EW_JFIX]].astype(np.int64) // K.EST_BLOCK
        need = nxt + self.slots > self._drawn
        if not need.any():
            return
        for i, which in zip(*np.nonzero(need)):
            while self._drawn[i, which] < nxt[i, which] + self.slots:
                self._draw(int(i), int(which))


def check_delay_memory(delay: int, steps: int, n: int, dt: float) -> None:
    """Refuse (one line) a batch of ``n`` simulations whose latency's delay lines (n x :func:`work_size`,
    ``delay`` the longest latency in steps) would take more than half the memory available now: a
    long latency over a long run in many simulations. :func:`quadfl.sim.batch.simulate_batch` checks
    the whole batch (all lanes) before it builds any."""
    if delay <= 0:
        return
    from quadfl.errors import ScenarioError
    from quadfl.sim.memory import MAX_RUN_BYTES_FRACTION, available_bytes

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


def _generator(seed: int, stream: int) -> np.random.Generator:
    return np.random.default_rng([int(seed), stream])


def noise_table(seed: int, stream: int, dim: int, rows: int) -> np.ndarray:
    """The first ``rows`` samples (rows, dim) of one simulation's stream, drawn block by block exactly
    as :class:`quadfl.sim.realism.NoiseStream` draws them."""
    rng = _generator(seed, stream)
    blocks = [rng.standard_normal((NOISE_BLOCK, dim)) for _ in range(-(-rows // NOISE_BLOCK))]
    return np.ascontiguousarray(np.concatenate(blocks)[:rows])


class NoiseBlocks:
    """N simulations' streams side by side, one block (NOISE_BLOCK, N, dim) at a time: block b of
    simulation i, ``block[:, i]``, holds samples b * NOISE_BLOCK ... of its single stream
    (:func:`noise_table`). Step-major, so that one step's samples of all simulations are adjacent
    in memory: simulation-major blocks put each simulation's row of a step 24 kB from the next
    one's, a cache and TLB miss per simulation and step (measured: +0.3 us per sim-step)."""

    def __init__(self, seeds, stream: int, dim: int):
        self._rngs = [_generator(s, stream) for s in np.asarray(seeds).tolist()]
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
    from quadfl.control.policy import PolicyController

    if type(controller).__name__ == "SingleFromBatched":
        controller = controller.inner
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


def log_arrays(log: np.ndarray, rows: int, extended: bool, speeds: bool = False) -> dict[str, np.ndarray]:
    """The log dict (quadfl.sim.log.LOG_ARRAYS, plus applied_forces and saturated when ``extended``,
    and rotor_speeds when ``speeds`` (a plant with rotor speeds);
    :class:`quadfl.sim.log.SimLog` derives quaternion and body_rate from attitude and attitude_rate)."""
    L = log[:rows]
    out = {
        "t": L[:, K.L_T].copy(),
        "position": L[:, K.L_P : K.L_P + 3].copy(),
        "velocity": L[:, K.L_V : K.L_V + 3].copy(),
        "attitude": L[:, K.L_A : K.L_A + 3].copy(),
        "attitude_rate": L[:, K.L_AD : K.L_AD + 3].copy(),
        "thrust": L[:, K.L_U].copy(),
        "thrust_rate": L[:, K.L_UD].copy(),
        "torque": L[:, K.L_TAU : K.L_TAU + 3].copy(),
        "rotor_forces": L[:, K.L_F : K.L_F + 4].copy(),
        "ref_position": L[:, K.L_RP : K.L_RP + 3].copy(),
        "ref_yaw": L[:, K.L_RYAW].copy(),
    }
    if extended:
        out["applied_forces"] = L[:, K.L_APP : K.L_APP + 4].copy()
        out["saturated"] = L[:, K.L_SAT] == 1.0
    if speeds:
        out["rotor_speeds"] = L[:, K.L_OMEGA : K.L_OMEGA + 4].copy()
    if log.shape[-1] >= K.NCOL_EST:  # a run with an estimator: what the controller read
        for j, name in enumerate(("position", "velocity", "attitude", "attitude_rate")):
            out[f"estimate_{name}"] = L[:, K.L_EST + 3 * j : K.L_EST + 3 * j + 3].copy()
    return out


def _limits(r):
    """The realism's rotor limits as (lo, hi) or (4, 2), or None."""
    if r.rotor_limits is None:
        return None
    lim = np.asarray(r.rotor_limits, float)
    return lim if lim.shape == (4, 2) else lim.reshape(2)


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
    realism toggles (or a plant-parameter override) are in play, as in :func:`quadfl.sim.simulate.simulate`.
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
        from quadfl.sim.realism import Realism

        r = Realism()
    every = r.control_every(dt)
    fl.reset()
    from quadfl.sim.effects import plant_effects

    effects = plant_effects(scenario) if getattr(scenario, "plant_vehicle", None) is not None else None
    if effects is not None and engine != "mujoco" and mode != "held":
        raise ValueError("the analytic plant with rotor speeds runs held (analytic_control='held')")
    cfg = make_config(
        dt=dt,
        every=every,
        law=law,
        params=fl.params,
        gains=fl.gains,
        plant_vehicle=vehicle_vector(plant_params, _limits(r)),
        limits=r.rotor_limits is not None,
        rotor_lag=r.rotor_lag,
        noise_std=r.noise_std,
        wind_velocity=r.wind_velocity,
        drag=r.drag,
        gust_std=r.gust_std,
        gust_time=r.gust_time,
        lost_track=lost,
        check_warnings=engine == "mujoco",
        has_com=False if engine != "mujoco" else None,
        law_gains=law_gains_vector(law, fl),
        rotor=None if effects is None else effects.rotor,
        air=effects is not None and effects.aero is not None,
        effects=None if effects is None or engine == "mujoco" else effects,
        effects_params=plant_params,
        delay=r.latency_steps(dt),
    )
    base = work_size(r.latency_steps(dt), n)
    est = None
    if getattr(r, "estimator", None) is not None:  # the law reads the estimator (quadfl.sim.engine.estimator)
        est = EstimatorSetup(r, dt, plant_params.g, scenario.initial, r.seed, n)
        if effects is not None and engine == "mujoco":  # the accelerometer feels the rotors' and the air's wrench
            _effects_config(cfg, effects, plant_params)
    wk = np.zeros(base + (est.size if est is not None else 0) + _policy_block(law, fl))
    if est is not None:
        est.attach(cfg, wk, base)
    _init_work(law, fl, wk)
    wk[K.W_YAW] = float(np.asarray(scenario.initial.attitude, float)[2])
    reft = reference_table(ref)
    log = np.full((n + 1, K.NCOL if est is None else K.NCOL_EST), np.nan)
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
        if effects is not None:  # z[12:16] holds the rotor speeds (quadfl.sim.effects.AnalyticEffectsPlant)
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


def mujoco_plant(scenario, plant_params: QuadParams, extended: bool, rotor_lag: float):
    """The run's MuJoCo plant, built as quadfl.sim.simulate / quadfl.sim.realism build it."""
    from quadfl.sim import plants

    dt = scenario.dt
    vehicle = getattr(scenario, "plant_vehicle", None)
    if not hasattr(plants, "make_mujoco_plant"):
        return (
            plants.MujocoPlant(dt, model=plants.build_mujoco_model(dt, plant_params, rotor_lag))
            if extended
            else plants.MujocoPlant(dt)
        )
    if extended:
        return plants.make_mujoco_plant(dt, vehicle, plant_params, rotor_lag)
    return plants.make_mujoco_plant(dt, vehicle)


def _run_mujoco(scenario, plant_params, extended, r, rotor0, cfg, wk, reft, noise, gust, log, n, pbar):
    """(exit code, stop step) of a run on the plant vehicle's MuJoCo model (rotor lag: act = forces)."""
    plant = mujoco_plant(scenario, plant_params, extended, r.rotor_lag)
    plant.reset(scenario.initial)
    if r.rotor_lag > 0:
        plant.data.act[:] = rotor0
    com = getattr(plant, "com_B", None)
    return _mujoco_loop(plant, com, np.zeros(0), cfg, wk, reft, noise, gust, log, n, pbar)


def _run_mujoco_effects(scenario, plant_params, effects, rotor0, cfg, wk, reft, noise, gust, log, n, pbar):
    """:func:`_run_mujoco` on the rotor-speed plant of :mod:`quadfl.sim.effects` (act = omega, the
    wrench from the compiled passive callback, installed once per process when the model is built;
    the kernel writes each step's wind into the model's userdata)."""
    from quadfl.model.rotor import commanded_rotor_speeds
    from quadfl.sim import mujoco_effects as E
    from quadfl.sim.effects import MujocoEffectsPlant

    plant = MujocoEffectsPlant(scenario.dt, scenario.plant_vehicle, plant_params, effects)
    plant.reset(scenario.initial, commanded_rotor_speeds(effects.rotor, rotor0))
    air = plant.data.userdata[E.wind_slice(plant.model)]
    return _mujoco_loop(plant, plant.params.com, air, cfg, wk, reft, noise, gust, log, n, pbar)


def _mujoco_loop(plant, com, air, cfg, wk, reft, noise, gust, log, n, pbar):
    """The step loop of a single MuJoCo run: the compiled step kernel, then ``mj_step``; the read-out's
    COM offset ``com`` (body frame, or None) goes into the configuration. Returns (code, stop step)."""
    import mujoco

    if com is not None and np.any(np.asarray(com) != 0.0):
        cfg[K.C_PVEH + K.V_COM : K.C_PVEH + K.V_COM + 3] = np.asarray(com, float)
        cfg[K.C_COM] = 1.0
    else:
        cfg[K.C_COM] = 0.0
    model, data = plant.model, plant.data
    qpos, qvel, ctrl, act = data.qpos, data.qvel, data.ctrl, data.act
    xfrc, warn = data.xfrc_applied[int(plant.body_id)], data.warning.number
    step, kern = mujoco.mj_step, _kernels().mujoco_run_step
    code = K.OK
    k = 0
    for k in range(n + 1):
        code = kern(k, qpos, qvel, ctrl, act, xfrc, air, warn, cfg, wk, reft, noise, gust, log)
        if code or k == n:
            break
        step(model, data)
        if pbar is not None and k % 1000 == 999:
            pbar.update(1000)
    return code, k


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


def batch_group_loop(
    scenario, params: QuadParams, record: str, envelope_points: int, inputs: dict, n: int, b, progress, controller=None
):
    """Generator: the closed loop of ``n`` simulations on one ``mujoco.batch.Batch`` ``b``; yields the
    ids to step (None: all) and returns the results dict of a lane (:mod:`quadfl.sim.batch.lanes`).

    ``controller``: one that :func:`compiled_law` accepts (its parameters, gains and reset state are
    every simulation's), or a sequence of ``n`` such controllers, one per simulation (each row of the
    configuration carries its own law, gains, model and lost-track limit); default the paper's law
    with ``params`` and the scenario's gains. Every simulation runs the single run's kernel
    (:func:`quadfl.sim.engine.steps.mujoco_vehicle_step`) with its own configuration row and law state, so it
    equals its single run bit for bit. ``inputs`` are quadfl.sim.batch's per-simulation inputs (initial
    state, limits, lag, noise, wind, seeds).
    """
    from quadfl.sim.log import ExitStatus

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
    air = np.zeros((n, 0))  # each step's wind for the aerodynamics' callback (quadfl.sim.mujoco_effects)
    if effects is not None and wind is not None:
        from quadfl.sim.mujoco_effects import wind_slice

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


def _hover_forces(params) -> np.ndarray:
    """The law's hover split [N] (what a run starts its rotors at)."""
    rotor0 = getattr(params, "hover_forces", None)
    return np.full(4, params.hover_thrust / 4.0) if rotor0 is None else np.asarray(rotor0, float)


def _batch_estimators(scenario, inputs: dict, cfg: np.ndarray, n: int, slots: int = 2) -> list[EstimatorSetup]:
    """Each simulation's estimator (its seed and initial state), with what its accelerometer needs in
    its configuration row: the plant's mass and mixer (and with rotor speeds its effects block), as
    a single run of the simulation has them (:func:`quadfl.sim.batch.case`)."""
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
            from quadfl.sim.effects import PlantEffects

            _effects_config(row, PlantEffects(fx["rotor"][i], fx["aero"][i], fx["ground"][i]), params)
        state = QuadState(init["position"][i], init["velocity"][i], init["attitude"][i], init["attitude_rate"][i])
        out.append(EstimatorSetup(r, scenario.dt, nominal.g, state, int(inputs["seeds"][i]), scenario.n_steps, slots))
    return out


def _batch_laws(scenario, params: QuadParams, controller, n: int) -> list[tuple]:
    """Per simulation: (law, the law's holder, lost-track limit, label, law gains) of its controller
    (:func:`batch_group_loop`'s ``controller``); each distinct controller reset once."""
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
    """A lane's results dict (quadfl.sim.batch's parts) from the kernels' log and accumulators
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

"""Identify a vehicle from recorded flights: thrust map, hover command, RotorPy's aerodynamics, motor
time constant and inertia, each with its standard error, and the models compared on held-out flights.

Everything here works on plain arrays (:class:`FlightData`), in quadfl's frames: world z up, gravity
(0, 0, -g), body frame x forward, z along the thrust; R_WB maps body to world. The translational model
is RotorPy's force (``quadfl.model.rotor.body_wrench_B``, the force part) with the rotor thrust given by
a map of the normalised motor command x_i in [0, 1]:

    m (p'' + g e3) = R_WB F_B,
    F_B = sum_i (f(x_i) + k_h (v_ai,x^2 + v_ai,y^2)) e3 - sum_i w_i K_d v_ai - |v_a| C_D v_a,

with f(x) = a + b x + c x^2 (thrust model ``quadratic``, as sysid.tools fits it) or f(x) = c x^2
(``square``: the rotor speed proportional to the command, f = k_eta w^2), the rotor speed
w_i = sqrt(f(x_i) / k_eta), the air velocity v_a = R^T (p' - wind), the hub air velocity
v_ai = v_a + omega_B x r_i, K_d = diag(k_d, k_d, k_z), C_D = diag(c_Dx, c_Dy, c_Dz). The residual force
is f_a = m (p'' + g e3) - R_WB e3 sum_i f(x_i) [N], world frame: what the aerodynamics must explain.

What the data cannot give comes from the base vehicle (:class:`BaseVehicle`): the mass (every force
above scales with it: a mass 10 % high makes the thrust map and every drag coefficient 10 % high and
leaves the wind estimates unchanged), the rotor geometry, and k_eta (a log of motor commands has no
rotor speeds, so only the product k_d w is seen; k_d is given for the base's k_eta). k_flap acts only
on the moments and is not fitted from forces.

Fits use :func:`scipy.optimize.least_squares`; standard errors come from its Jacobian,
cov = s^2 (J^T J)^-1 with s^2 the residual variance, multiplied by the residuals' integrated
autocorrelation time (samples of a flight are not independent: the residual force fluctuates over
tenths of a second). A coefficient the flights do not determine (the column-normalised Jacobian's
condition number beyond :data:`COND_LIMIT`, or a coefficient smaller than its standard error) is
dropped from the fit and reported, and keeps the base's value.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import numpy.typing as npt

from quadfl.errors import QuadflError

__all__ = [
    "IdentifyError",
    "FlightData",
    "BaseVehicle",
    "ForceFit",
    "MotorFit",
    "HeldOut",
    "ModelScore",
    "THRUST_MODELS",
    "AERO_MODELS",
    "AERO_TERMS",
    "COND_LIMIT",
    "fit_force",
    "predict_force_W",
    "residual_force_W",
    "thrust_per_rotor",
    "hover_command",
    "leave_one_flight_out",
    "fit_motor_inertia",
    "lag_commands",
    "derivative",
    "integrated_autocorrelation",
    "smooth",
    "base_vehicle",
    "flight_data",
    "motor_order",
    "identify",
    "Identification",
    "vehicle_tables",
    "vehicle_toml",
    "report_lines",
    "IDENTIFICATION_HEADER",
    "identification_comments",
    "DEFAULT_MODELS",
    "PWM_RANGE",
]

FloatArray = npt.NDArray[np.float64]

THRUST_MODELS: dict[str, tuple[str, ...]] = {"quadratic": ("a", "b", "c"), "square": ("c",)}
"""Thrust maps f(x) per rotor [N] of the normalised command x: a + b x + c x^2, or c x^2."""

AERO_TERMS = ("c_Dx", "c_Dy", "c_Dz", "k_d", "k_z", "k_h")
"""RotorPy's force coefficients (``[vehicle.aero]`` keys; k_flap is a moment and is not among them)."""

AERO_MODELS: dict[str, tuple[str, ...]] = {
    "none": (),
    "rotor-drag": ("k_d", "k_z"),
    "frame-drag": ("c_Dx", "c_Dy", "c_Dz"),
    "rotorpy": AERO_TERMS,
}
"""The aerodynamic models compared: no aerodynamics, RotorPy's rotor drag (H-force and induced inflow,
linear in the air speed), its frame drag (quadratic), and all of its force terms."""

CONSTANT_MODEL = "constant"
"""The yardstick beside :data:`AERO_MODELS`: a constant world-frame force per flight, fitted on each flight."""

COND_LIMIT = 1e5
"""Largest condition number of the column-normalised Jacobian a fit may have; beyond it the coefficient
with the largest share of the weakest direction is dropped (the flights cannot tell it from the others)."""

MIN_T_RATIO = 1.0
"""A fitted aerodynamic coefficient smaller than this many standard errors is dropped as not determined."""

MOTOR_COND_LIMIT = 1e3
"""Largest condition number of the motor and inertia fit's column-normalised Jacobian."""

MOTOR_MIN_R2 = 0.5
"""Smallest R^2 of the angular acceleration the motor and inertia fit must reach to be believed."""

MAX_NFEV = 100
"""Most model evaluations of one force fit (the fits converge in a few tens)."""

BURN_IN_S = 0.25
"""Seconds at the start of each flight left out of the fits: the lagged commands start from the first
command (the motors' state before it is unknown), and their error decays as exp(-t / tau_m)."""

E3 = np.array([0.0, 0.0, 1.0])


class IdentifyError(QuadflError):
    """The flights cannot support a fit: one line saying why."""


@dataclass(frozen=True)
class FlightData:
    """One recorded flight for the fits, on a time base t, in quadfl's frames.

    Attributes
    ----------
    name : label (the file's name).
    t : (n,) time [s], increasing.
    velocity_W : (n, 3) p' [m/s], world frame.
    acceleration_W : (n, 3) p'' [m/s^2], world frame (the derivative of the velocity, or an accelerometer's
        specific force turned to the world frame with gravity added back).
    R_WB : (n, 3, 3) body -> world rotation.
    omega_B : (n, 3) body rate [rad/s], body frame.
    commands : (n, 4) normalised motor commands in [0, 1], in the base vehicle's rotor order, or None.
    wind_W : (n, 3) wind velocity [m/s], world frame, or None: unknown (a constant horizontal wind is
        fitted per flight; the vertical wind is taken as 0).
    source_residual_W : (n, 3) the residual force as the source computed it [N] (Neural-Fly's ``fa``), or None.
    """

    name: str
    t: FloatArray
    velocity_W: FloatArray
    acceleration_W: FloatArray
    R_WB: FloatArray
    omega_B: FloatArray
    commands: FloatArray | None = None
    wind_W: FloatArray | None = None
    source_residual_W: FloatArray | None = None

    @property
    def n(self) -> int:
        return int(self.t.shape[0])

    @property
    def wind_known(self) -> bool:
        return self.wind_W is not None


@dataclass(frozen=True)
class BaseVehicle:
    """What the logs cannot give: mass, geometry, k_eta, the inertia and the base's aerodynamics.

    Attributes
    ----------
    mass : m [kg].
    g : gravity [m/s^2].
    rotor_positions_B : (4, 3) hubs from the COM, body frame [m].
    yaw_signs : (4,) the sign of each rotor's reaction torque about body z.
    c : k_m / k_eta, reaction torque per unit thrust [m].
    inertia : (3, 3) about the COM, body frame [kg m^2].
    k_eta : f = k_eta w^2 [N s^2/rad^2]: turns the thrust into the rotor speed of the aerodynamics.
    tau_m : motor time constant [s] (used where the flights do not determine it).
    aero : {key: value} the base's ``[vehicle.aero]`` (0 for a key it lacks).
    mass_source : where the mass came from (``--mass``, the base vehicle), for the report.
    """

    mass: float
    g: float
    rotor_positions_B: FloatArray
    yaw_signs: FloatArray
    c: float
    inertia: FloatArray
    k_eta: float
    tau_m: float
    aero: dict[str, float] = field(default_factory=dict)
    mass_source: str = ""


# ---- signals -----------------------------------------------------------------------------------------


def derivative(t: FloatArray, y: FloatArray, window_s: float = 0.1) -> FloatArray:
    """dy/dt along axis 0: a Savitzky-Golay derivative (cubic over ``window_s``) on a uniform time base,
    else the second-order finite difference of :func:`numpy.gradient` on t."""
    t = np.asarray(t, float)
    y = np.asarray(y, float)
    dt = np.diff(t)
    h = float(np.median(dt))
    n = _savgol_window(t, window_s)
    if n is not None:
        from scipy.signal import savgol_filter

        return savgol_filter(y, n, 3, deriv=1, delta=h, axis=0, mode="interp")
    return np.gradient(y, t, axis=0)


def _savgol_window(t: FloatArray, window_s: float) -> int | None:
    """The odd number of samples (>= 5) spanning ``window_s`` on a uniform time base (steps within 5 % of
    their median), or None where the base is not uniform or too short."""
    if len(t) < 7:
        return None
    dt = np.diff(t)
    h = float(np.median(dt))
    if not (h > 0 and np.all(np.abs(dt - h) <= 0.05 * h)):
        return None
    n = max(5, int(round(window_s / h)) | 1)
    limit = len(t) if len(t) % 2 else len(t) - 1
    return min(n, limit)


def lag_commands(t: FloatArray, commands: FloatArray, tau: float) -> FloatArray:
    """Commands through first-order motors x_m' = (x - x_m) / tau, held between samples (exact for a
    zero-order hold): x_m[k+1] = x_m[k] + (1 - exp(-(t[k+1] - t[k]) / tau)) (x[k] - x_m[k]), x_m[0] = x[0].
    The rotor speed is proportional to the lagged command, as RotorPy's motors are."""
    x = np.asarray(commands, float)
    if tau <= 0:
        return x.copy()
    dt = np.diff(t)
    alpha = 1.0 - np.exp(-dt / tau)
    if len(dt) and np.all(np.abs(dt - dt[0]) <= 1e-9 * abs(dt[0])):  # uniform: one linear filter
        from scipy.signal import lfilter

        a = float(alpha[0])
        out = np.empty_like(x)
        out[0] = x[0]
        out[1:] = lfilter([a], [1.0, -(1.0 - a)], x[:-1], axis=0, zi=((1.0 - a) * x[0])[None, :])[0]
        return out
    out = np.empty_like(x)
    out[0] = x[0]
    for k in range(len(alpha)):
        out[k + 1] = out[k] + alpha[k] * (x[k] - out[k])
    return out


def integrated_autocorrelation(r: FloatArray, max_lag: int = 500) -> float:
    """tau_int = 1 + 2 sum_k rho_k of a residual series (up to the first non-positive rho_k): how many
    samples count as one independent one. 1 for white residuals."""
    r = np.asarray(r, float) - np.mean(r)
    var = float(r @ r)
    if var <= 0 or len(r) < 4:
        return 1.0
    n = len(r)
    m = 1 << int(math.ceil(math.log2(2 * n)))
    f = np.fft.rfft(r, m)
    acf = np.fft.irfft(f * np.conj(f), m)[: min(max_lag, n - 1) + 1] / var
    total = 1.0
    for k in range(1, len(acf)):
        if acf[k] <= 0:
            break
        total += 2.0 * acf[k]
    return max(total, 1.0)


def thrust_per_rotor(thrust_model: str, coef: dict[str, float], x: FloatArray) -> FloatArray:
    """f(x) [N] of each rotor: a + b x + c x^2 (``quadratic``) or c x^2 (``square``)."""
    x = np.asarray(x, float)
    return coef.get("a", 0.0) + coef.get("b", 0.0) * x + coef["c"] * x * x


def hover_command(thrust_model: str, coef: dict[str, float], mass: float, g: float, n_rotors: int = 4) -> float:
    """The command x_h in [0, 1] at which the rotors carry the weight, n f(x_h) = m g (NaN if none does)."""
    target = mass * g / n_rotors
    a, b, c = coef.get("a", 0.0) - target, coef.get("b", 0.0), coef["c"]
    roots = np.roots([c, b, a]) if c != 0 else np.array([-a / b]) if b != 0 else np.array([])
    real = [float(r.real) for r in np.atleast_1d(roots) if abs(r.imag) < 1e-12 and -1e-9 <= r.real <= 1 + 1e-9]
    return min(real, key=lambda r: abs(r - 0.5)) if real else float("nan")


# ---- the force model ---------------------------------------------------------------------------------


@dataclass
class _Prepared:
    """Per-flight arrays of the force model that do not depend on the parameters."""

    flight: FlightData
    measured_W: FloatArray  # m (p'' + g e3), (n, 3) [N]
    x: FloatArray  # (n, 4) lagged commands
    omega_cross_r: FloatArray  # (n, 4, 3) omega_B x r_i
    keep: npt.NDArray[np.bool_]  # (n,) the rows the fits use (after the burn-in)


def _prepare(flights: Sequence[FlightData], base: BaseVehicle, tau: float) -> list[_Prepared]:
    out = []
    for f in flights:
        if f.commands is None:
            raise IdentifyError(f"{f.name}: no motor commands (pwm or actuator outputs): the thrust map needs them")
        measured = base.mass * (f.acceleration_W + base.g * E3)
        x = lag_commands(f.t, f.commands, tau)
        wr = np.cross(f.omega_B[:, None, :], base.rotor_positions_B[None, :, :])
        keep = f.t - f.t[0] >= min(BURN_IN_S, 0.25 * (f.t[-1] - f.t[0]))
        out.append(_Prepared(f, measured, x, wr, keep))
    return out


def _force_B(
    p: _Prepared, base: BaseVehicle, thrust_model: str, coef: dict[str, float], wind_W: FloatArray
) -> tuple[FloatArray, FloatArray]:
    """(F_B (n, 3) [N] of the rotors and the air, sum of f(x_i) (n,) [N])."""
    f = thrust_per_rotor(thrust_model, coef, p.x)  # (n, 4)
    total = f.sum(axis=1)
    F = np.zeros((p.flight.n, 3))
    F[:, 2] = total
    aero = [k for k in AERO_TERMS if coef.get(k, 0.0) != 0.0]
    if aero:
        R = p.flight.R_WB
        v_a = np.einsum("nji,nj->ni", R, p.flight.velocity_W - wind_W)  # R^T (v - w)
        hub = v_a[:, None, :] + p.omega_cross_r  # (n, 4, 3)
        if any(k in coef for k in ("k_d", "k_z")):
            w = np.sqrt(np.maximum(f, 0.0) / base.k_eta)  # rotor speeds (n, 4)
            kd, kz = coef.get("k_d", 0.0), coef.get("k_z", 0.0)
            F[:, 0] -= kd * np.einsum("ni,ni->n", w, hub[:, :, 0])
            F[:, 1] -= kd * np.einsum("ni,ni->n", w, hub[:, :, 1])
            F[:, 2] -= kz * np.einsum("ni,ni->n", w, hub[:, :, 2])
        if coef.get("k_h", 0.0) != 0.0:
            F[:, 2] += coef["k_h"] * (hub[:, :, 0] ** 2 + hub[:, :, 1] ** 2).sum(axis=1)
        speed = np.linalg.norm(v_a, axis=1)
        for i, k in enumerate(("c_Dx", "c_Dy", "c_Dz")):
            if coef.get(k, 0.0) != 0.0:
                F[:, i] -= coef[k] * speed * v_a[:, i]
    return F, total


def _force_jacobian_B(
    p: _Prepared, base: BaseVehicle, coef: dict[str, float], wind_W: FloatArray, names: Sequence[str], wind_free: bool
) -> tuple[FloatArray, FloatArray]:
    """(F_B (n, 3) [N] of :func:`_force_B`, dF_B / d(names, w_x, w_y) (n, 3, k)): the force and its exact
    derivatives with respect to the coefficients ``names`` and, where ``wind_free``, the flight's
    horizontal wind (w_x, w_y) [m/s] (the last two columns).

    With the rotor speeds w_i = sqrt(f(x_i) / k_eta), the force is linear in the aerodynamic coefficients
    and in the thrust map except through w_i (rotor drag k_d w_i v_ai): d w_i / d theta = f'_theta / (2 k_eta w_i)
    (0 where f <= 0, as the clipped square root is flat there). The wind enters through v_a = R^T (v - w):
    d v_a / d w_j = -(row j of R) for every hub."""
    x = p.x
    f = thrust_per_rotor("", coef, x)  # (n, 4)
    R = p.flight.R_WB
    n = p.flight.n
    v_a = np.einsum("nji,nj->ni", R, p.flight.velocity_W - wind_W)
    hub = v_a[:, None, :] + p.omega_cross_r  # (n, 4, 3)
    positive = f > 0
    w = np.sqrt(np.where(positive, f, 0.0) / base.k_eta)
    kd, kz, kh = coef.get("k_d", 0.0), coef.get("k_z", 0.0), coef.get("k_h", 0.0)
    cd = np.array([coef.get("c_Dx", 0.0), coef.get("c_Dy", 0.0), coef.get("c_Dz", 0.0)])
    speed = np.linalg.norm(v_a, axis=1)
    sw_hub = np.einsum("ni,nik->nk", w, hub)  # sum_i w_i hub_i (n, 3)
    hxy2 = (hub[:, :, 0] ** 2 + hub[:, :, 1] ** 2).sum(axis=1)
    F = np.zeros((n, 3))
    F[:, 2] = f.sum(axis=1)
    F[:, 0] -= kd * sw_hub[:, 0]
    F[:, 1] -= kd * sw_hub[:, 1]
    F[:, 2] -= kz * sw_hub[:, 2]
    F[:, 2] += kh * hxy2
    F -= (cd[None, :] * speed[:, None]) * v_a
    cols = len(names) + (2 if wind_free else 0)
    J = np.zeros((n, 3, cols))
    with np.errstate(divide="ignore", invalid="ignore"):
        dw_df = np.where(positive, 0.5 / (base.k_eta * np.where(w > 0, w, 1.0)), 0.0)  # (n, 4)
    basis = {"a": np.ones_like(x), "b": x, "c": x * x}
    for j, k in enumerate(names):
        if k in basis:
            df = basis[k]
            J[:, 2, j] = df.sum(axis=1)
            if kd or kz:
                dhub = np.einsum("ni,nik->nk", dw_df * df, hub)
                J[:, 0, j] -= kd * dhub[:, 0]
                J[:, 1, j] -= kd * dhub[:, 1]
                J[:, 2, j] -= kz * dhub[:, 2]
        elif k == "k_d":
            J[:, 0, j] = -sw_hub[:, 0]
            J[:, 1, j] = -sw_hub[:, 1]
        elif k == "k_z":
            J[:, 2, j] = -sw_hub[:, 2]
        elif k == "k_h":
            J[:, 2, j] = hxy2
        else:  # c_Dx, c_Dy, c_Dz
            axis = ("c_Dx", "c_Dy", "c_Dz").index(k)
            J[:, axis, j] = -speed * v_a[:, axis]
    if wind_free:
        sum_w = w.sum(axis=1)
        with np.errstate(divide="ignore", invalid="ignore"):
            unit = np.where(speed[:, None] > 0, v_a / np.where(speed > 0, speed, 1.0)[:, None], 0.0)
        for q in range(2):
            d = -R[:, q, :]  # d v_a / d w_q (n, 3), the same at every hub
            col = len(names) + q
            J[:, 0, col] -= kd * sum_w * d[:, 0]
            J[:, 1, col] -= kd * sum_w * d[:, 1]
            J[:, 2, col] -= kz * sum_w * d[:, 2]
            J[:, 2, col] += 2.0 * kh * np.einsum("nik,nk->n", hub[:, :, :2], d[:, :2])
            # d(|v| v_k) = |v| d_k + v_k (u . d)
            ud = np.einsum("nk,nk->n", unit, d)
            J[:, :, col] -= cd[None, :] * (speed[:, None] * d + v_a * ud[:, None])
    return F, J


def _wind(p: _Prepared, fitted: FloatArray | None) -> FloatArray:
    if p.flight.wind_W is not None:
        return p.flight.wind_W
    w = np.zeros(3) if fitted is None else np.array([fitted[0], fitted[1], 0.0])
    return np.broadcast_to(w, (p.flight.n, 3))


# ---- fits --------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class ForceFit:
    """A fitted force model.

    Attributes
    ----------
    thrust_model : a key of :data:`THRUST_MODELS`.
    aero_model : a key of :data:`AERO_MODELS`, or ``"constant"``.
    coef : the thrust map's a, b, c [N] and the fitted aerodynamic coefficients (RotorPy's units).
    stderr : standard error of each entry of ``coef`` (autocorrelation-corrected).
    winds : {flight: (w_x, w_y, 0)} fitted per flight [m/s] where the wind was unknown; the constant
        model's per-flight force [N] in ``constants``.
    wind_stderr : {flight: (se_x, se_y)} [m/s].
    constants : {flight: (3,)} the constant model's per-flight world-frame force [N].
    dropped : {coefficient: why it is not determined}.
    condition : condition number of the column-normalised Jacobian at the solution.
    rms_W : (3,) RMS of the force residual over the fitted flights, world x, y, z [N].
    tau_int : the residuals' integrated autocorrelation time (samples) that inflates the variances.
    n_samples : residual rows (samples x 3).
    tau_m : the motor time constant the commands were lagged by [s].
    """

    thrust_model: str
    aero_model: str
    coef: dict[str, float]
    stderr: dict[str, float]
    winds: dict[str, tuple[float, float, float]]
    wind_stderr: dict[str, tuple[float, float]]
    constants: dict[str, tuple[float, float, float]]
    dropped: dict[str, str]
    condition: float
    rms_W: tuple[float, float, float]
    tau_int: float
    n_samples: int
    tau_m: float

    def aero_table(self, base: BaseVehicle) -> dict[str, float]:
        """``[vehicle.aero]``: the fitted coefficients, the base's for those not fitted or not determined."""
        out = {k: float(base.aero.get(k, 0.0)) for k in (*AERO_TERMS, "k_flap")}
        out.update({k: v for k, v in self.coef.items() if k in AERO_TERMS})
        return out


def _unpack(
    z: FloatArray, names: Sequence[str], scales: FloatArray, n_free: int, per: int
) -> tuple[dict[str, float], FloatArray]:
    theta = z[: len(names)] * scales
    coef = dict(zip(names, theta.tolist()))
    extra = z[len(names) :].reshape(n_free, per) if n_free else np.zeros((0, per))
    return coef, extra


def _scales(names: Sequence[str], base: BaseVehicle, flights: Sequence[_Prepared]) -> FloatArray:
    """Typical magnitudes of the coefficients (the solver works on coefficient / scale ~ 1)."""
    weight = base.mass * base.g / 4
    v = np.sqrt(np.mean([np.mean(np.sum(p.flight.velocity_W**2, axis=1)) for p in flights]) + 1.0)
    w_hover = math.sqrt(weight / base.k_eta)
    table = {
        "a": weight,
        "b": weight,
        "c": weight,
        "c_Dx": 0.02 * base.mass * base.g / v**2,
        "c_Dy": 0.02 * base.mass * base.g / v**2,
        "c_Dz": 0.02 * base.mass * base.g / v**2,
        "k_d": 0.02 * base.mass * base.g / (4 * w_hover * v),
        "k_z": 0.02 * base.mass * base.g / (4 * w_hover * v),
        "k_h": 0.02 * base.mass * base.g / (4 * v**2),
    }
    return np.array([table[k] for k in names])


def _solve(
    prepared: Sequence[_Prepared],
    base: BaseVehicle,
    thrust_model: str,
    names: Sequence[str],
    constant: bool,
    fixed: dict[str, float] | None = None,
    z0: FloatArray | None = None,
    jacobian: str = "gauss-newton",
    guess: _Guess | ForceFit | None = None,
):
    """least_squares over ``names`` (scaled) plus the per-flight unknowns: the horizontal wind of each
    flight without a known wind (aerodynamic models), or a constant force (``constant``), from ``z0``,
    else from ``guess``'s coefficients, winds and constants where it has them (a warm start: a fit of
    the same model on other flights or with one more coefficient), else from typical magnitudes.

    ``jacobian``: ``"gauss-newton"`` (:func:`_gauss_newton`, warm-started from ``guess``, where no
    per-flight wind is fitted; a fit with fitted winds takes the ``"analytic"`` path), ``"analytic"``
    (scipy's MINPACK Levenberg-Marquardt with :func:`_force_jacobian_B`, one model evaluation per
    iteration) or ``"finite-difference"`` (forward differences, one evaluation per coefficient: the
    slower reference the analytic one is checked and timed against)."""
    from scipy.optimize import least_squares

    fixed = dict(fixed or {})
    scales = _scales(names, base, prepared) if names else np.zeros(0)
    has_aero = any(k in AERO_TERMS for k in (*names, *fixed))
    if constant:
        free = list(range(len(prepared)))
        per = 3
    else:
        free = [i for i, p in enumerate(prepared) if p.flight.wind_W is None] if has_aero else []
        per = 2
    slot = {i: j for j, i in enumerate(free)}
    weight = base.mass * base.g
    # Gauss-Newton where the flights' unknowns enter linearly or not at all (given winds, constants);
    # a fitted wind multiplies the drag coefficients, whose products have several local optima: those
    # fits keep MINPACK's path from the default start.
    use_gn = jacobian == "gauss-newton" and (constant or not free)

    def residuals(z: FloatArray) -> FloatArray:
        coef, extra = _unpack(z, names, scales, len(free), per)
        coef = {**fixed, **coef}
        out = []
        for i, p in enumerate(prepared):
            e = extra[slot[i]] if i in slot else None
            if constant:
                F_B, _ = _force_B(p, base, thrust_model, coef, _wind(p, None))
                assert e is not None  # every flight has its constant
                pred = np.einsum("nij,nj->ni", p.flight.R_WB, F_B) + (np.asarray(e) * weight)[None, :]
            else:
                F_B, _ = _force_B(p, base, thrust_model, coef, _wind(p, e))
                pred = np.einsum("nij,nj->ni", p.flight.R_WB, F_B)
            out.append((p.measured_W - pred)[p.keep].ravel())
        return np.concatenate(out) / weight

    n_names = len(names)
    n_z = n_names + len(free) * per
    if z0 is None:
        z0 = np.zeros(n_z)
        for j, k in enumerate(names):
            if k in ("a", "b"):
                z0[j] = 0.0
            elif k == "c":
                # hover near x ~ 0.5 for a square map: c = 4 * (m g / 4) * ... ~ 4 weight/4
                z0[j] = 4.0
            elif k in AERO_TERMS:
                z0[j] = 1.0
        if guess is not None and use_gn:
            for j, k in enumerate(names):
                if k in guess.coef:
                    z0[j] = guess.coef[k] / scales[j]
            for j, i in enumerate(free):
                name = prepared[i].flight.name
                if constant and name in guess.constants:
                    z0[n_names + j * per : n_names + (j + 1) * per] = np.asarray(guess.constants[name]) / weight
                elif not constant and name in guess.winds:
                    z0[n_names + j * per : n_names + (j + 1) * per] = guess.winds[name][:2]
    # Each flight's own unknowns touch only its rows: the forward differences perturb the same unknown
    # of every flight at once (one evaluation for all flights' winds instead of one per flight).
    rows = [3 * int(p.keep.sum()) for p in prepared]
    start = np.cumsum([0, *rows])
    n_c = len(names)

    def jac(z: FloatArray) -> FloatArray:
        r0 = residuals(z)
        J = np.empty((r0.size, n_z))
        for k in range(n_c):
            h = 1.5e-8 * max(1.0, abs(z[k]))
            dz = z.copy()
            dz[k] += h
            J[:, k] = (residuals(dz) - r0) / h
        for q in range(per if slot else 0):
            dz = z.copy()
            cols = [n_c + j * per + q for j in range(len(free))]
            hs = 1.5e-8 * np.maximum(1.0, np.abs(z[cols]))
            dz[cols] += hs
            d = residuals(dz) - r0
            J[:, n_c:] = J[:, n_c:] if q else 0.0
            for i, j in slot.items():
                J[start[i] : start[i + 1], n_c + j * per + q] = d[start[i] : start[i + 1]] / hs[j]
        return J

    def jac_analytic(z: FloatArray) -> FloatArray:
        coef, extra = _unpack(z, names, scales, len(free), per)
        coef = {**fixed, **coef}
        J = np.zeros((int(start[-1]), n_z))
        for i, p in enumerate(prepared):
            e = extra[slot[i]] if i in slot else None
            wind_free = not constant and i in slot
            _, dF = _force_jacobian_B(p, base, coef, _wind(p, None if constant else e), names, wind_free)
            block = -np.matmul(p.flight.R_WB[p.keep], dF[p.keep]) / weight  # (m, 3, k)
            rows = slice(int(start[i]), int(start[i + 1]))
            J[rows, :n_c] = (block[:, :, :n_c] * scales).reshape(-1, n_c)
            if wind_free:
                c0 = n_c + slot[i] * per
                J[rows, c0 : c0 + 2] = block[:, :, n_c:].reshape(-1, 2)
            if constant:  # the constant's rows: d r / d e = -1 on its own axis
                c0 = n_c + slot[i] * per
                J[rows, c0 : c0 + 3] = np.tile(-np.eye(3), (int(p.keep.sum()), 1))
        return J

    if jacobian not in SOLVERS:
        raise IdentifyError(f"jacobian {jacobian!r}: choose one of {', '.join(SOLVERS)}")
    if use_gn:

        def both(z: FloatArray) -> tuple[FloatArray, FloatArray]:
            coef, extra = _unpack(z, names, scales, len(free), per)
            coef = {**fixed, **coef}
            J = np.zeros((int(start[-1]), n_z))
            r = np.empty(int(start[-1]))
            for i, p in enumerate(prepared):
                e = extra[slot[i]] if i in slot else None
                wind_free = not constant and i in slot
                F, dF = _force_jacobian_B(p, base, coef, _wind(p, None if constant else e), names, wind_free)
                R = p.flight.R_WB[p.keep]
                pred = np.einsum("nij,nj->ni", R, F[p.keep])
                if constant:
                    assert e is not None
                    pred = pred + (np.asarray(e) * weight)[None, :]
                rows = slice(int(start[i]), int(start[i + 1]))
                r[rows] = ((p.measured_W[p.keep] - pred) / weight).ravel()
                block = -np.matmul(R, dF[p.keep]) / weight  # (m, 3, k)
                J[rows, :n_c] = (block[:, :, :n_c] * scales).reshape(-1, n_c)
                if wind_free:
                    c0 = n_c + slot[i] * per
                    J[rows, c0 : c0 + 2] = block[:, :, n_c:].reshape(-1, 2)
                if constant:
                    c0 = n_c + slot[i] * per
                    J[rows, c0 : c0 + 3] = np.tile(-np.eye(3), (int(p.keep.sum()), 1))
            return r, J

        return _gauss_newton(both, z0), scales, free, per
    sol = least_squares(
        residuals,
        z0,
        jac=jac if jacobian == "finite-difference" else jac_analytic,
        method="lm",
        x_scale="jac",
        xtol=1e-10,
        ftol=1e-10,
        gtol=1e-10,
        max_nfev=MAX_NFEV,
    )
    return sol, scales, free, per


SOLVERS = ("gauss-newton", "analytic", "finite-difference")
"""The force fits' solvers: ``gauss-newton`` (:func:`_gauss_newton`, exact Jacobian, warm-started; the
default), ``analytic`` (scipy's MINPACK Levenberg-Marquardt with the exact Jacobian) and
``finite-difference`` (the same with forward differences): the slower references it is checked against."""

GN_STEP_TOL = 1e-6
"""The Gauss-Newton fit stops when its next step is below this many standard errors of every unknown
(the optimum then moves by far less than the precision any number is reported to)."""


GRAM_ROWS = 512
"""Rows per block of :func:`_gram`: small enough that BLAS multiplies each block on one thread."""


def _gram(J: FloatArray, r: FloatArray | None = None) -> tuple[FloatArray, FloatArray]:
    """(J^T J, J^T r) summed over blocks of :data:`GRAM_ROWS` rows. The same sums as ``J.T @ J``, but
    a tall product handed to a multi-threaded BLAS whole spends most of its time waiting for threads
    when the cores are busy (tens to hundreds of ms for 45 000 x 10 on two loaded cores, against ~1 ms)."""
    k = J.shape[1]
    G = np.zeros((k, k))
    g = np.zeros(k)
    for s in range(0, J.shape[0], GRAM_ROWS):
        b = J[s : s + GRAM_ROWS]
        G += b.T @ b
        if r is not None:
            g += b.T @ r[s : s + GRAM_ROWS]
    return G, g


@dataclass
class _Solution:
    """What :func:`_stderr` and the fits read of a solution: z, the residuals and the Jacobian there."""

    x: FloatArray
    fun: FloatArray
    jac: FloatArray


def _gauss_newton(both: Callable[[FloatArray], tuple[FloatArray, FloatArray]], z0: FloatArray) -> _Solution:
    """Levenberg-Marquardt on the normal equations of the column-normalised Jacobian, from ``z0``: each
    iteration one evaluation of the residuals and their exact Jacobian (``both``), the damping raised only
    when a step fails to lower the cost. Stops when the next undamped step is below :data:`GN_STEP_TOL`
    standard errors of every unknown (cov = s^2 (J^T J)^-1), or after :data:`MAX_NFEV` evaluations. A
    problem linear in z ends after two evaluations (one from a start at its optimum)."""
    z = np.asarray(z0, float).copy()
    r, J = both(z)
    cost = float(r @ r)
    lam = 0.0
    for _ in range(MAX_NFEV):
        G, g = _gram(J, r)
        d = np.sqrt(np.maximum(np.diag(G), 0.0))
        d[d == 0] = 1.0
        Gn = G / np.outer(d, d)
        gn = g / d
        Gn_inv = np.linalg.pinv(Gn)
        s2 = cost / max(r.size - z.size, 1)
        se_n = np.sqrt(np.maximum(np.diag(Gn_inv), 0.0) * s2)  # standard errors in the normalised unknowns
        step_gn = -Gn_inv @ gn
        if np.all(np.abs(step_gn) <= GN_STEP_TOL * np.maximum(se_n, 1e-300)):
            break
        done = False
        while True:
            step_n = step_gn if lam == 0.0 else -np.linalg.solve(Gn + lam * np.eye(z.size), gn)
            z_new = z + step_n / d
            r_new, J_new = both(z_new)
            cost_new = float(r_new @ r_new)
            if np.isfinite(cost_new) and cost_new <= cost * (1 + 1e-14):
                z, r, J, cost = z_new, r_new, J_new, cost_new
                lam = 0.0 if lam <= 1e-3 else lam / 10.0
                break
            lam = max(10.0 * lam, 1e-4)
            if lam > 1e12:
                done = True
                break
        if done:
            break
    return _Solution(z, r, J)


@dataclass(frozen=True)
class _Guess:
    """A warm start: coefficients, per-flight winds (w_x, w_y, 0) and constants [N], by flight name."""

    coef: dict[str, float]
    winds: dict[str, tuple[float, ...]]
    constants: dict[str, tuple[float, ...]]


def _guess_of(
    z: FloatArray,
    names: Sequence[str],
    scales: FloatArray,
    free: Sequence[int],
    per: int,
    prepared: Sequence[_Prepared],
    constant: bool,
    weight: float,
) -> _Guess:
    """The :class:`_Guess` of a solution z of :func:`_solve`."""
    coef, extra = _unpack(z, names, scales, len(free), per)
    winds: dict[str, tuple[float, ...]] = {}
    constants: dict[str, tuple[float, ...]] = {}
    for j, i in enumerate(free):
        name = prepared[i].flight.name
        if constant:
            constants[name] = tuple(float(v) for v in extra[j] * weight)
        else:
            winds[name] = (float(extra[j][0]), float(extra[j][1]), 0.0)
    return _Guess(coef, winds, constants)


def _stderr(sol, n_flights_rows: Sequence[int]) -> tuple[FloatArray, float, float]:
    """(standard errors of z, condition number of the column-normalised J, tau_int)."""
    J = sol.jac
    r = sol.fun
    n, p = J.shape
    dof = max(n - p, 1)
    s2 = float(r @ r) / dof
    # autocorrelation of each flight's residual rows (x, y, z interleaved: take each axis's series)
    taus: list[float] = []
    start = 0
    for rows in n_flights_rows:
        block = r[start : start + 3 * rows].reshape(rows, 3)
        taus.extend(integrated_autocorrelation(block[:, k]) for k in range(3))
        start += 3 * rows
    tau = float(np.mean(taus)) if taus else 1.0
    G = _gram(J)[0]
    cond = _normalised_condition(G)
    try:
        cov = np.linalg.pinv(G) * s2 * tau
        se = np.sqrt(np.maximum(np.diag(cov), 0.0))
    except np.linalg.LinAlgError:
        se = np.full(p, np.inf)
    return se, cond, tau


def _normalised_gram(G: FloatArray) -> FloatArray:
    """J_n^T J_n of the column-normalised J_n = J / |J_:k| from G = J^T J (a zero column left as is)."""
    norms = np.sqrt(np.maximum(np.diag(G), 0.0))
    norms[norms == 0] = 1.0
    return G / np.outer(norms, norms)


def _normalised_condition(G: FloatArray) -> float:
    """The condition number of the column-normalised J, sqrt of its Gram matrix's eigenvalue ratio
    (the singular values of J_n are the square roots of those of J_n^T J_n: the same number as an SVD of
    the tall J_n, from a k x k matrix)."""
    ev = np.linalg.eigvalsh(_normalised_gram(G))
    return float(math.sqrt(ev[-1] / ev[0])) if ev[0] > 0 else math.inf


def fit_force(
    flights: Sequence[FlightData],
    base: BaseVehicle,
    thrust_model: str = "quadratic",
    aero_model: str = "rotorpy",
    tau_m: float | None = None,
    drop_undetermined: bool = True,
    jacobian: str = "gauss-newton",
    start: ForceFit | None = None,
) -> ForceFit:
    """Fit the thrust map and the aerodynamic coefficients of ``aero_model`` (or a constant force per
    flight, ``"constant"``) to ``flights``, with the wind fitted per flight where it is unknown.

    Undetermined aerodynamic coefficients (condition number beyond :data:`COND_LIMIT`, or smaller than
    :data:`MIN_T_RATIO` standard errors) are dropped one at a time and the fit repeated; each is
    named in :attr:`ForceFit.dropped` with the reason. ``jacobian``: see :data:`SOLVERS`; ``start``: a fit
    to start from (the Gauss-Newton solver's warm start, e.g. the same model on more flights)."""
    if thrust_model not in THRUST_MODELS:
        raise IdentifyError(f"thrust model {thrust_model!r}: choose one of {', '.join(THRUST_MODELS)}")
    constant = aero_model == CONSTANT_MODEL
    if not constant and aero_model not in AERO_MODELS:
        raise IdentifyError(f"aero model {aero_model!r}: choose one of {', '.join(AERO_MODELS)} or constant")
    if not flights:
        raise IdentifyError("no flights to fit")
    tau = base.tau_m if tau_m is None else tau_m
    prepared = _prepare(flights, base, tau)
    aero = [] if constant else list(AERO_MODELS[aero_model])
    dropped: dict[str, str] = {}
    guess: _Guess | ForceFit | None = start if jacobian == "gauss-newton" else None
    while True:
        names = [*THRUST_MODELS[thrust_model], *aero]
        sol, scales, free, per = _solve(prepared, base, thrust_model, names, constant, jacobian=jacobian, guess=guess)
        if jacobian == "gauss-newton":  # the next fit (one coefficient fewer) starts from this one
            guess = _guess_of(sol.x, names, scales, free, per, prepared, constant, base.mass * base.g)
        se_z, cond, tau_int = _stderr(sol, [int(p.keep.sum()) for p in prepared])
        n_thrust = len(THRUST_MODELS[thrust_model])
        if not drop_undetermined or not aero:
            break
        if cond > COND_LIMIT:
            j = n_thrust + _weakest_aero(sol, n_thrust, len(aero))
            dropped[names[j]] = (
                f"not determined: the flights cannot tell it from the others (condition number {cond:.3g})"
            )
            aero.remove(names[j])
            continue
        neg = [j for j in range(len(aero)) if sol.x[n_thrust + j] < 0]
        if neg:
            j = min(neg, key=lambda j: sol.x[n_thrust + j] / max(se_z[n_thrust + j], 1e-300))
            dropped[aero[j]] = (
                f"not determined: fitted negative, {sol.x[n_thrust + j] * scales[n_thrust + j]:.3g} +- "
                f"{se_z[n_thrust + j] * scales[n_thrust + j]:.3g} (a drag coefficient is >= 0; the model "
                "does not describe these flights along it)"
            )
            aero.pop(j)
            continue
        t_ratio = np.abs(sol.x[n_thrust : len(names)]) / np.maximum(se_z[n_thrust : len(names)], 1e-300)
        if t_ratio.size and float(t_ratio.min()) < MIN_T_RATIO:
            j = int(np.argmin(t_ratio))
            dropped[aero[j]] = (
                f"not determined: {sol.x[n_thrust + j] * scales[n_thrust + j]:.3g} +- "
                f"{se_z[n_thrust + j] * scales[n_thrust + j]:.3g} (smaller than its standard error)"
            )
            aero.pop(j)
            continue
        break
    coef, extra = _unpack(sol.x, names, scales, len(free), per)
    se = dict(zip(names, (se_z[: len(names)] * scales).tolist()))
    weight = base.mass * base.g
    winds: dict[str, tuple[float, float, float]] = {}
    wind_se: dict[str, tuple[float, float]] = {}
    constants: dict[str, tuple[float, float, float]] = {}
    for j, i in enumerate(free):
        name = prepared[i].flight.name
        e = extra[j]
        se_e = se_z[len(names) + j * per : len(names) + (j + 1) * per]
        if constant:
            constants[name] = tuple(float(v) for v in e * weight)  # type: ignore[assignment]
        else:
            winds[name] = (float(e[0]), float(e[1]), 0.0)
            wind_se[name] = (float(se_e[0]), float(se_e[1]))
    r = sol.fun.reshape(-1, 3) * weight
    return ForceFit(
        thrust_model=thrust_model,
        aero_model=aero_model,
        coef=coef,
        stderr=se,
        winds=winds,
        wind_stderr=wind_se,
        constants=constants,
        dropped=dropped,
        condition=cond,
        rms_W=tuple(float(v) for v in np.sqrt(np.mean(r**2, axis=0))),  # type: ignore[arg-type]
        tau_int=tau_int,
        n_samples=int(sol.fun.size),
        tau_m=tau,
    )


def _weakest_aero(sol, n_thrust: int, n_aero: int) -> int:
    """Among the aerodynamic columns, the one with the largest share of the weakest direction."""
    J = sol.jac
    _, vecs = np.linalg.eigh(_normalised_gram(_gram(J)[0]))  # ascending: column 0 is the weakest direction
    v = np.abs(vecs[n_thrust : n_thrust + n_aero, 0])
    return int(np.argmax(v))


def predict_force_W(
    fit: ForceFit, flight: FlightData, base: BaseVehicle, wind: FloatArray | None = None
) -> tuple[FloatArray, FloatArray]:
    """(the predicted m (p'' + g e3) (n, 3) [N], world frame, the predicted thrust sum f(x_i) (n,) [N]) on
    ``flight``: its known wind, else ``wind`` (3,), else the fit's wind for it, else calm."""
    p = _prepare([flight], base, fit.tau_m)[0]
    if flight.wind_W is not None:
        w = flight.wind_W
    elif wind is not None:
        w = np.broadcast_to(np.asarray(wind, float), (flight.n, 3))
    elif flight.name in fit.winds:
        w = np.broadcast_to(np.asarray(fit.winds[flight.name]), (flight.n, 3))
    else:
        w = np.zeros((flight.n, 3))
    F_B, total = _force_B(p, base, fit.thrust_model, fit.coef, w)
    pred = np.einsum("nij,nj->ni", flight.R_WB, F_B)
    if flight.name in fit.constants:
        pred = pred + np.asarray(fit.constants[flight.name])[None, :]
    return pred, total


def residual_force_W(fit: ForceFit, flight: FlightData, base: BaseVehicle) -> FloatArray:
    """The measured residual force f_a = m (p'' + g e3) - R e3 sum f(x_i) [N] (n, 3), world frame, with
    ``fit``'s thrust map."""
    p = _prepare([flight], base, fit.tau_m)[0]
    f = thrust_per_rotor(fit.thrust_model, fit.coef, p.x).sum(axis=1)
    return p.measured_W - flight.R_WB[:, :, 2] * f[:, None]


# ---- model choice on held-out flights -----------------------------------------------------------------


@dataclass(frozen=True)
class HeldOut:
    """One held-out flight's score: RMSE (3,) [N] of the residual-force prediction, world x, y, z."""

    flight: str
    rmse_W: tuple[float, float, float]


@dataclass(frozen=True)
class ModelScore:
    """A model's leave-one-flight-out score.

    Attributes
    ----------
    thrust_model, aero_model : the model.
    rmse_W : (3,) RMSE of the residual force over every held-out sample, world x, y, z [N].
    r2_W : (3,) R^2 of the same: 1 - SSE / SS of the measured residual force (about its mean over all
        held-out samples), the measured residual taken with the reference thrust map (the same for every
        model, so the R^2 of different models compare).
    per_flight : each held-out flight's RMSE.
    free_per_flight : unknowns fitted on the held-out flight itself (its wind, or its constant force).
    """

    thrust_model: str
    aero_model: str
    rmse_W: tuple[float, float, float]
    r2_W: tuple[float, float, float]
    per_flight: tuple[HeldOut, ...]
    free_per_flight: int

    @property
    def rmse(self) -> float:
        """sqrt(sum of the three axes' MSE) [N]: the model's single figure."""
        return float(np.sqrt(np.sum(np.square(self.rmse_W))))


def _fit_held_out(fit: ForceFit, flight: FlightData, base: BaseVehicle, jacobian: str = "gauss-newton") -> FloatArray:
    """The force prediction on a flight the fit never saw: its own per-flight unknowns (the wind of an
    aerodynamic model where it is unknown, the constant of the constant model) fitted on it, every
    coefficient frozen."""
    from scipy.optimize import least_squares

    p = _prepare([flight], base, fit.tau_m)[0]
    weight = base.mass * base.g
    if fit.aero_model == CONSTANT_MODEL:
        pred, _ = predict_force_W(_without_constants(fit), flight, base, np.zeros(3))
        const = np.mean((p.measured_W - pred)[p.keep], axis=0)
        return pred + const[None, :]
    has_aero = any(k in AERO_TERMS for k in fit.coef)
    if flight.wind_W is not None or not has_aero:
        return predict_force_W(fit, flight, base, np.zeros(3))[0]

    def res(z):
        F_B, _ = _force_B(p, base, fit.thrust_model, fit.coef, _wind(p, z))
        return ((p.measured_W - np.einsum("nij,nj->ni", flight.R_WB, F_B))[p.keep] / weight).ravel()

    def jac(z):
        _, dF = _force_jacobian_B(p, base, fit.coef, _wind(p, z), (), True)
        return (-np.einsum("nij,njk->nik", flight.R_WB[p.keep], dF[p.keep]) / weight).reshape(-1, 2)

    sol_x = least_squares(
        res, np.zeros(2), jac="2-point" if jacobian == "finite-difference" else jac, method="trf", x_scale=1.0
    ).x
    F_B, _ = _force_B(p, base, fit.thrust_model, fit.coef, _wind(p, sol_x))
    return np.einsum("nij,nj->ni", flight.R_WB, F_B)


def _without_constants(fit: ForceFit) -> ForceFit:
    from dataclasses import replace

    return replace(fit, constants={})


def leave_one_flight_out(
    flights: Sequence[FlightData],
    base: BaseVehicle,
    models: Sequence[tuple[str, str]],
    reference: ForceFit,
    tau_m: float | None = None,
    progress: Callable[[str], None] | None = None,
    jacobian: str = "gauss-newton",
) -> list[ModelScore]:
    """Score each (thrust model, aero model) by leaving each flight out in turn: fit on the others,
    predict the held-out flight's force (its own wind or constant fitted on it, see
    :func:`_fit_held_out`), and pool the residual-force errors over all held-out flights.
    ``reference``: the fit whose thrust map defines the measured residual force of the R^2."""
    if len(flights) < 2:
        raise IdentifyError("leaving one flight out needs at least two flights")
    measured = [
        residual_force_W(reference, f, base)[p.keep] for f, p in zip(flights, _prepare(flights, base, reference.tau_m))
    ]
    pooled = np.concatenate(measured)
    ss = np.sum((pooled - pooled.mean(axis=0)) ** 2, axis=0)
    scores = []
    for thrust_model, aero_model in models:
        if progress is not None:
            progress(f"{thrust_model} + {aero_model}")
        errors = []
        per = []
        # The Gauss-Newton folds start from the model's fit on every flight (a few steps away).
        warm = jacobian == "gauss-newton" and (
            aero_model == CONSTANT_MODEL or not AERO_MODELS[aero_model] or all(f.wind_known for f in flights)
        )
        whole = fit_force(flights, base, thrust_model, aero_model, tau_m=tau_m) if warm else None
        for j, held in enumerate(flights):
            train = [f for i, f in enumerate(flights) if i != j]
            fit = fit_force(train, base, thrust_model, aero_model, tau_m=tau_m, jacobian=jacobian, start=whole)
            pred = _fit_held_out(fit, held, base, jacobian)
            keep = _prepare([held], base, fit.tau_m)[0].keep
            e = (base.mass * (held.acceleration_W + base.g * E3) - pred)[keep]
            errors.append(e)
            per.append(HeldOut(held.name, tuple(float(v) for v in np.sqrt(np.mean(e**2, axis=0)))))  # type: ignore[arg-type]
        err = np.concatenate(errors)
        sse = np.sum(err**2, axis=0)
        if aero_model == CONSTANT_MODEL:
            free = 3
        elif AERO_MODELS[aero_model] and any(f.wind_W is None for f in flights):
            free = 2
        else:
            free = 0
        scores.append(
            ModelScore(
                thrust_model=thrust_model,
                aero_model=aero_model,
                rmse_W=tuple(float(v) for v in np.sqrt(sse / len(err))),  # type: ignore[arg-type]
                r2_W=tuple(float(v) for v in 1.0 - sse / np.where(ss > 0, ss, np.nan)),  # type: ignore[arg-type]
                per_flight=tuple(per),
                free_per_flight=free,
            )
        )
    return scores


# ---- motors and inertia ------------------------------------------------------------------------------


@dataclass(frozen=True)
class MotorFit:
    """The motor time constant and the inertia from the angular acceleration, or why not.

    Attributes
    ----------
    accepted : whether the flights support the fit (condition number and R^2 within bounds).
    reason : why not (empty when accepted).
    tau_m, tau_m_se : motor time constant and its standard error [s].
    inertia_ratio, inertia_ratio_se : (3,) I_base / I for roll and pitch; for yaw (c / I_zz) over the
        base's (the reaction torque coefficient c and I_zz are seen only as their ratio).
    condition : condition number of the column-normalised Jacobian.
    r2 : (3,) R^2 of the angular acceleration about body x, y, z.
    """

    accepted: bool
    reason: str
    tau_m: float
    tau_m_se: float
    inertia_ratio: tuple[float, float, float]
    inertia_ratio_se: tuple[float, float, float]
    condition: float
    r2: tuple[float, float, float]


def smooth(t: FloatArray, y: FloatArray, window_s: float = 0.1) -> FloatArray:
    """y through the Savitzky-Golay smoother of :func:`derivative` (the same window and order), so that a
    prediction compared with a derivative has passed the same filter; unchanged off a uniform time base."""
    t = np.asarray(t, float)
    y = np.asarray(y, float)
    n = _savgol_window(t, window_s)
    if n is None:
        return y
    from scipy.signal import savgol_filter

    return savgol_filter(y, n, 3, deriv=0, axis=0, mode="interp")


GAIN_BOUNDS = (0.05, 20.0)
"""Bounds of the motor fit's inertia gains I_base / I (a base inertia 20 times off is not a base)."""


def _linear_gains(b: list[FloatArray], meas: list[FloatArray]) -> FloatArray:
    """Per axis, the least-squares gain and per-flight biases of meas ~ g b + bias_flight: the linear
    unknowns of the motor fit for a given tau. Returns (3, 1 + flights): gain, then the biases."""
    out = np.zeros((3, 1 + len(b)))
    for a in range(3):
        # with the biases free, the gain is the regression of the per-flight centred series
        bc = np.concatenate([u[:, a] - u[:, a].mean() for u in b])
        mc = np.concatenate([m[:, a] - m[:, a].mean() for m in meas])
        den = float(bc @ bc)
        g = float(bc @ mc) / den if den > 0 else 1.0
        g = min(max(g, GAIN_BOUNDS[0]), GAIN_BOUNDS[1])  # a bound that binds holds the gain there
        out[a, 0] = g
        out[a, 1:] = [float(np.mean(m[:, a] - g * u[:, a])) for m, u in zip(meas, b)]
    return out


def _motor_projected(basis, meas, keep, scale, z0, lower, upper, res, jac):
    """The motor fit by variable projection: the gains and biases enter linearly
    (:func:`_linear_gains`), so least_squares searches tau alone, the residual at each tau being the one
    of its best gains and biases; then the full problem's least_squares takes one last look from that
    point (with :func:`jac`: exact in the linear unknowns, one difference in tau), which gives the
    Jacobian of the standard errors and the same optimum as a search over every unknown at once."""
    from scipy.optimize import least_squares

    def full(z_tau: float) -> FloatArray:
        b = [u[k] for u, k in zip(basis(z_tau), keep)]
        lin = _linear_gains(b, meas)
        z = np.empty(z0.size)
        z[0] = z_tau
        z[1:4] = lin[:, 0]
        for i in range(len(b)):
            z[4 + 3 * i : 7 + 3 * i] = lin[:, 1 + i]
        return z

    outer = least_squares(lambda q: res(full(float(q[0]))), z0[:1], bounds=(lower[:1], upper[:1]))
    start = np.clip(full(float(outer.x[0])), lower, upper)
    return least_squares(res, start, jac=jac, bounds=(lower, upper), tr_solver="lsmr")


def fit_motor_inertia(
    flights: Sequence[FlightData],
    base: BaseVehicle,
    force_fit: ForceFit,
    window_s: float = 0.05,
    jacobian: str = "gauss-newton",
) -> MotorFit:
    """Fit tau_m and the per-axis gains g = I_base / I (yaw: (c / I_zz) / (c / I_zz)_base) of

        omega' = g * I_base^-1 (M - omega x I_base omega) + b_flight

    to the angular acceleration over each sample interval, with M RotorPy's moment about the COM
    (:func:`quadfl.model.rotor.body_wrench_B`: thrust and rotor drag at the hubs, reaction torques,
    flapping) of the rotor speeds sqrt(f(x_lag(tau)) / k_eta), with ``force_fit``'s thrust map,
    aerodynamics and winds (k_flap the base's), the base's geometry and c, and b a constant per flight
    and axis (trim, COM offset). The measured side is the difference of the body rates over each
    interval (its exact mean angular acceleration), the predicted side the trapezoid mean of the model
    over it; both pass the same Savitzky-Golay smoother over ``window_s`` (:func:`smooth`), so the
    filter's lag and attenuation bias neither tau_m nor the gains. Refused (``accepted`` False, with the reason) without
    motor commands, when the column-normalised Jacobian's condition number exceeds
    :data:`MOTOR_COND_LIMIT`, or when the fit explains less than :data:`MOTOR_MIN_R2` of the angular
    acceleration about an axis. ``jacobian``: ``"analytic"`` (exact in the gains and biases, one forward
    difference in tau_m) or ``"finite-difference"`` (scipy's 2-point scheme over every unknown)."""
    from scipy.optimize import least_squares

    from quadfl.model.rotor import AeroModel, RotorModel, body_wrench_B

    usable = [f for f in flights if f.commands is not None and f.n >= 7]
    nan3 = (math.nan, math.nan, math.nan)
    if not usable:
        return MotorFit(False, "no flight has motor commands", math.nan, math.nan, nan3, nan3, math.nan, nan3)
    rotor = RotorModel(k_eta=base.k_eta, k_m=base.c * base.k_eta, tau_m=1.0, rotor_speed_min=0.0, rotor_speed_max=1e6)
    aero = AeroModel(**force_fit.aero_table(base))
    I = np.asarray(base.inertia, float)
    Iinv_diag = 1.0 / np.diag(I)
    # The mean angular acceleration over each sample interval (exact), against the trapezoid mean of the
    # prediction over it; both pass the same smoother, which attenuates the noise of the differences.
    meas = [smooth(f.t[:-1], np.diff(f.omega_B, axis=0) / np.diff(f.t)[:, None], window_s) for f in usable]
    gyro = [np.cross(f.omega_B, f.omega_B @ I.T) for f in usable]
    v_air = []
    for f in usable:
        if f.wind_W is not None:
            w = f.wind_W
        else:
            w = np.broadcast_to(np.asarray(force_fit.winds.get(f.name, (0.0, 0.0, 0.0))), (f.n, 3))
        v_air.append(np.einsum("nji,nj->ni", f.R_WB, f.velocity_W - w))

    cache: dict[float, list[FloatArray]] = {}

    def basis(z0: float) -> list[FloatArray]:
        """Per flight, the smoothed trapezoid mean of I_base^-1 (M - omega x I_base omega) with the commands
        lagged by tau = z0 / 100 s: the prediction with unit gains and no bias (the last few kept)."""
        if z0 in cache:
            return cache[z0]
        tau = z0 * 0.01
        out = []
        for i, f in enumerate(usable):
            assert f.commands is not None
            x = lag_commands(f.t, f.commands, tau)
            speeds = np.sqrt(np.maximum(thrust_per_rotor(force_fit.thrust_model, force_fit.coef, x), 0.0) / base.k_eta)
            _, M = body_wrench_B(rotor, aero, base.rotor_positions_B, base.yaw_signs, v_air[i], f.omega_B, speeds)
            pred = (M - gyro[i]) * Iinv_diag
            out.append(smooth(f.t[:-1], 0.5 * (pred[1:] + pred[:-1]), window_s))
        if len(cache) > 4:
            cache.pop(next(iter(cache)))
        cache[z0] = out
        return out

    def model(z):
        # The gains and biases enter linearly (the smoother is linear): gains * basis(tau) + bias.
        return [z[1:4] * b + z[4 + 3 * i : 7 + 3 * i] for i, b in enumerate(basis(float(z[0])))]

    scale = np.concatenate([np.std(m, axis=0) for m in meas]).reshape(-1, 3).mean(axis=0)
    scale = np.where(scale > 0, scale, 1.0)

    keep = [f.t[:-1] - f.t[0] >= min(BURN_IN_S, 0.25 * (f.t[-1] - f.t[0])) for f in usable]
    meas = [m[k] for m, k in zip(meas, keep)]
    model_all = model

    def kept(z):  # the same model on the kept rows
        return [p[k] for p, k in zip(model_all(z), keep)]

    def res(z):
        return np.concatenate([((m - p) / scale).ravel() for m, p in zip(meas, kept(z))])

    rows = [3 * int(k.sum()) for k in keep]
    start = np.cumsum([0, *rows])

    def jac(z):
        """d res / dz: exact in the gains and biases (linear), a forward difference in tau (one more
        evaluation of the rotors' moment, where the finite-difference Jacobian takes one per unknown)."""
        z0 = float(z[0])
        h = 1.4901161193847656e-08 * max(1.0, abs(z0))
        h = h if z0 + h <= 50.0 else -h  # stay inside the bound, as scipy's 2-point scheme does
        b0 = [b[k] for b, k in zip(basis(z0), keep)]
        b1 = [b[k] for b, k in zip(basis(z0 + h), keep)]
        J = np.zeros((int(start[-1]), z.size))
        for i, (u, w) in enumerate(zip(b0, b1)):
            r = slice(int(start[i]), int(start[i + 1]))
            J[r, 0] = (-(z[1:4] * (w - u) / h) / scale).ravel()
            for a in range(3):
                col = np.zeros_like(u)
                col[:, a] = -u[:, a] / scale[a]
                J[r, 1 + a] = col.ravel()
                bias = np.zeros_like(u)
                bias[:, a] = -1.0 / scale[a]
                J[r, 4 + 3 * i + a] = bias.ravel()
        return J

    z0 = np.concatenate([[base.tau_m / 0.01 if base.tau_m > 0 else 3.0], [1.0, 1.0, 1.0], np.zeros(3 * len(usable))])
    lower = np.r_[1e-3, [GAIN_BOUNDS[0]] * 3, [-np.inf] * (3 * len(usable))]
    upper = np.r_[50.0, [GAIN_BOUNDS[1]] * 3, [np.inf] * (3 * len(usable))]
    if jacobian in ("gauss-newton", "analytic"):
        sol = _motor_projected(basis, meas, keep, scale, z0, lower, upper, res, jac)
    else:
        sol = least_squares(res, z0, jac="2-point", bounds=(lower, upper))
    se, cond, _ = _stderr(sol, [int(k.sum()) for k in keep])
    pred = np.concatenate(kept(sol.x))
    m_all = np.concatenate(meas)
    sse = np.sum((m_all - pred) ** 2, axis=0)
    ss = np.sum((m_all - m_all.mean(axis=0)) ** 2, axis=0)
    r2 = tuple(float(v) for v in 1.0 - sse / np.where(ss > 0, ss, np.nan))
    reason = ""
    if not cond <= MOTOR_COND_LIMIT:
        reason = (
            f"condition number {cond:.3g} > {MOTOR_COND_LIMIT:g}: the excitation cannot separate tau_m and the inertia"
        )
    elif not min(r2) >= MOTOR_MIN_R2:
        axis = "xyz"[int(np.nanargmin(r2))]
        reason = (
            f"the rotors' moment explains R^2 = {min(r2):.2f} of the angular acceleration about body {axis} "
            f"(< {MOTOR_MIN_R2}): too little excitation or too noisy a derivative"
        )
    return MotorFit(
        accepted=not reason,
        reason=reason,
        tau_m=float(sol.x[0] * 0.01),
        tau_m_se=float(se[0] * 0.01),
        inertia_ratio=tuple(float(v) for v in sol.x[1:4]),  # type: ignore[arg-type]
        inertia_ratio_se=tuple(float(v) for v in se[1:4]),  # type: ignore[arg-type]
        condition=cond,
        r2=r2,  # type: ignore[arg-type]
    )


# ---- from recorded flights to a vehicle ---------------------------------------------------------------

PWM_RANGE = (0.0, 2000.0)
"""Pulse widths [us] taken as a zero and a full motor command where a log has ``pwm`` and no
``motor_commands``: x = pwm / 2000. The thrust map is quadratic in x, so any affine normalisation gives
the same fit; this one only sets where the rotor limits (x = 0, 1) fall. (The shared Neural-Fly logs
hover near pwm = 1000, which a 1000-2000 us range would put at a zero command.)"""

PX4_QUAD_X_FLU = np.array([[1.0, -1.0], [-1.0, 1.0], [1.0, 1.0], [-1.0, -1.0]])
"""PX4's quadrotor-X motor channels 1..4 (front-right, rear-left, front-left, rear-right) as (x, y)
directions in the body FLU frame: the order of a log's motors where its parameters give no geometry."""


def base_vehicle(vehicle, mass: float | None = None, mass_source: str = "") -> BaseVehicle:
    """The :class:`BaseVehicle` of a quadfl :class:`~quadfl.model.vehicle.Vehicle` (its rotor model gives
    k_eta and tau_m; one line when it has none), the mass replaced by ``mass`` where given."""
    from quadfl.model.vehicle import AERO_KEYS

    p = vehicle.params
    if vehicle.rotor is None:
        raise IdentifyError(
            f"--vehicle: {vehicle.name} has no rotor model ([vehicle.rotor] k_eta, ...): the aerodynamics need "
            "the rotor speeds; give a preset with one (crazyflie, iris, hummingbird) or a [vehicle.rotor] table"
        )
    aero = {k: float(getattr(vehicle.aero, k)) for k in AERO_KEYS} if vehicle.aero is not None else {}
    return BaseVehicle(
        mass=float(p.mass if mass is None else mass),
        g=float(p.g),
        rotor_positions_B=np.asarray(p.rotor_positions, float) - np.asarray(p.com, float),
        yaw_signs=np.asarray(p.rotor_yaw_signs, float),
        c=float(p.c),
        inertia=np.asarray(p.inertia, float),
        k_eta=float(vehicle.rotor.k_eta),
        tau_m=float(vehicle.rotor.tau_m),
        aero=aero,
        mass_source=mass_source or (f"--vehicle {vehicle.name}" if mass is None else "--mass"),
    )


def motor_order(log, base: BaseVehicle, channels: int) -> tuple[int, ...]:
    """The log's motor channel (0-based) of each of the base's rotors: by the closest direction in the
    body xy plane, the channels' positions from PX4's ``CA_ROTOR{i}_PX/PY`` parameters (FRD, turned to
    FLU) where the log has them, else :data:`PX4_QUAD_X_FLU`."""
    params = log.flight.get("parameters") or {}
    pos: list[tuple[float, float]] = []
    for i in range(channels):
        px, py = params.get(f"CA_ROTOR{i}_PX"), params.get(f"CA_ROTOR{i}_PY")
        if px is None or py is None:
            pos = []
            break
        pos.append((float(px), -float(py)))
    chan = np.array(pos) if pos else PX4_QUAD_X_FLU[:channels]
    rotors = base.rotor_positions_B[:, :2]
    cos = (rotors / np.linalg.norm(rotors, axis=1, keepdims=True)) @ (
        chan / np.linalg.norm(chan, axis=1, keepdims=True)
    ).T
    from scipy.optimize import linear_sum_assignment

    rows, cols = linear_sum_assignment(-cos)
    order = [0] * len(rows)
    for r, c in zip(rows, cols):
        order[r] = int(c)
    return tuple(order)


def flight_data(log, name: str, base: BaseVehicle, wind=None, motors: tuple[int, ...] | None = None) -> FlightData:
    """A :class:`~quadfl.flight.log.FlightLog` as :class:`FlightData`: the acceleration from the
    accelerometer (``specific_force``) where the log has it, else the estimator's ``acceleration``, else
    the derivative of the velocity (:func:`derivative`); the motor commands (``motor_commands``, else
    ``pwm`` normalised by :data:`PWM_RANGE`) in the base's rotor order (``motors``, else
    :func:`motor_order`); ``wind`` a :class:`~quadfl.flight.flightset.Wind` or None (unknown)."""
    from scipy.spatial.transform import Rotation

    q = np.asarray(log.quaternion, float)
    R = Rotation.from_quat(q[:, [1, 2, 3, 0]]).as_matrix()
    t = np.asarray(log.t, float)
    if log.has("specific_force"):
        acc = np.einsum("nij,nj->ni", R, log["specific_force"]) - base.g * E3
    elif log.has("acceleration"):
        acc = np.asarray(log["acceleration"], float)
    else:
        acc = derivative(t, np.asarray(log.velocity, float))
    commands = None
    if log.has("motor_commands"):
        raw = np.asarray(log["motor_commands"], float)
    elif log.has("pwm"):
        raw = (np.asarray(log["pwm"], float) - PWM_RANGE[0]) / (PWM_RANGE[1] - PWM_RANGE[0])
    else:
        raw = None
    if raw is not None:
        if raw.shape[1] != 4:
            raise IdentifyError(f"{name}: {raw.shape[1]} motor channels; the fits are for four rotors")
        order = motors if motors is not None else motor_order(log, base, raw.shape[1])
        commands = raw[:, list(order)]
    wind_W = None if wind is None else wind.sample(t)
    return FlightData(
        name=name,
        t=t,
        velocity_W=np.asarray(log.velocity, float),
        acceleration_W=acc,
        R_WB=R,
        omega_B=np.asarray(log.body_rate, float),
        commands=commands,
        wind_W=wind_W,
        source_residual_W=np.asarray(log["residual_force"], float) if log.has("residual_force") else None,
    )


@dataclass(frozen=True)
class Identification:
    """Everything ``quadfl identify`` found.

    Attributes
    ----------
    base : the base vehicle (with the mass used).
    force : the chosen force model's fit on every flight.
    scores : the leave-one-flight-out scores of every model compared (empty with one flight).
    motor : the motor and inertia fit (accepted or refused, with the reason).
    hover_command : x_h with 4 f(x_h) = m g [-].
    undetermined : {quantity: why the flights cannot determine it}.
    flights : the flights' names.
    seconds : wall time of the fits [s].
    """

    base: BaseVehicle
    force: ForceFit
    scores: tuple[ModelScore, ...]
    motor: MotorFit
    hover_command: float
    undetermined: dict[str, str]
    flights: tuple[str, ...]
    seconds: float


DEFAULT_MODELS: tuple[tuple[str, str], ...] = (
    ("quadratic", "none"),
    ("quadratic", CONSTANT_MODEL),
    ("quadratic", "rotor-drag"),
    ("quadratic", "frame-drag"),
    ("quadratic", "rotorpy"),
    ("square", "rotorpy"),
)
"""The models ``quadfl identify`` compares on held-out flights (thrust map, aerodynamics)."""


BLAS_THREADS = 1
"""BLAS threads during :func:`identify`: its products are tall and thin (45 000 x 10 for six flights),
where threads gain little on an idle machine and, on busy cores, spend most of the fits' time waiting
for each other (15 s against 4 s for six flights on two loaded cores). Applied through threadpoolctl
where it is installed; without it the library's default stands."""


def _blas_threads(limit: int | None):
    """A context that limits BLAS to ``limit`` threads (threadpoolctl), or changes nothing (``None``, or
    threadpoolctl absent)."""
    from contextlib import nullcontext

    if limit is None:
        return nullcontext()
    try:
        from threadpoolctl import threadpool_limits
    except ImportError:
        return nullcontext()
    return threadpool_limits(limits=limit, user_api="blas")


def identify(
    flights: Sequence[FlightData],
    base: BaseVehicle,
    models=DEFAULT_MODELS,
    jacobian: str = "gauss-newton",
    blas_threads: int | None = BLAS_THREADS,
) -> Identification:
    """:func:`_identify` with BLAS limited to ``blas_threads`` threads (None: the library's default; see
    :data:`BLAS_THREADS`)."""
    with _blas_threads(blas_threads):
        return _identify(flights, base, models, jacobian)


def _identify(
    flights: Sequence[FlightData], base: BaseVehicle, models=DEFAULT_MODELS, jacobian: str = "gauss-newton"
) -> Identification:
    """Fit every model, score them by leaving each flight out, choose the physical model (not the
    per-flight constant, which describes no vehicle) with the smallest held-out RMSE, refit it on
    every flight, then fit the motors and inertia with it. ``jacobian``: the force fits' solver (see
    :data:`SOLVERS`; ``"analytic"`` and ``"finite-difference"`` are the slower references)."""
    import time

    start = time.perf_counter()
    undetermined: dict[str, str] = {
        "k_eta": "the logs have motor commands, not rotor speeds: k_eta is the base's, and k_d, k_z are given for it",
        "k_flap": "a moment: not fitted from the forces (the base's value is kept)",
        "mass": f"not in the logs: {base.mass:g} kg from {base.mass_source}; every force coefficient scales with it",
    }
    reference = fit_force(flights, base, "quadratic", "none", jacobian=jacobian)
    physical = [m for m in models if m[1] != CONSTANT_MODEL]
    if len(flights) >= 2:
        scores = leave_one_flight_out(flights, base, models, reference, jacobian=jacobian)
        best = min((s for s in scores if s.aero_model != CONSTANT_MODEL), key=lambda s: s.rmse)
        choice = (best.thrust_model, best.aero_model)
    else:
        scores = []
        choice = physical[-1] if physical else ("quadratic", "rotorpy")
        undetermined["model choice"] = "one flight: no flight to hold out; the richest model is fitted"
    force = fit_force(flights, base, *choice, jacobian=jacobian)
    for k, why in force.dropped.items():
        undetermined[k] = why
    if all(f.wind_W is None for f in flights) and force.coef.keys() & set(AERO_TERMS):
        undetermined["vertical wind"] = "taken as 0 on every flight without a given wind"
    motor = fit_motor_inertia(flights, base, force, jacobian=jacobian)
    if not motor.accepted:
        undetermined["tau_m, inertia"] = motor.reason
    else:
        undetermined["I_zz"] = "seen only as c / I_zz (the reaction torque coefficient c is not measured)"
    x_h = hover_command(force.thrust_model, force.coef, base.mass, base.g)
    return Identification(
        base=base,
        force=force,
        scores=tuple(scores),
        motor=motor,
        hover_command=x_h,
        undetermined=undetermined,
        flights=tuple(f.name for f in flights),
        seconds=time.perf_counter() - start,
    )


def vehicle_tables(result: Identification, vehicle) -> dict[str, Any]:
    """The ``[vehicle]`` table (with ``[vehicle.rotor]`` and ``[vehicle.aero]``) of the identified vehicle:
    the base ``vehicle``'s geometry, the mass used, the inertia (roll and pitch scaled where the motor
    fit was accepted), the rotor limits of the thrust map at commands 0 and 1, the rotor speed limit
    they give with the base's k_eta, tau_m (fitted where accepted) and the aerodynamic coefficients."""
    base = result.base
    p = vehicle.params
    fit = result.force
    f0 = float(thrust_per_rotor(fit.thrust_model, fit.coef, np.array(0.0)))
    f1 = float(thrust_per_rotor(fit.thrust_model, fit.coef, np.array(1.0)))
    inertia = np.asarray(p.inertia, float).copy()
    tau_m = base.tau_m
    if result.motor.accepted:
        g = np.array(result.motor.inertia_ratio[:2])
        S = np.diag([1 / math.sqrt(g[0]), 1 / math.sqrt(g[1]), 1.0])
        inertia = S @ inertia @ S  # I_xx / g_x, I_yy / g_y, products scaled consistently
        tau_m = result.motor.tau_m
    table: dict[str, Any] = {
        "name": f"{vehicle.name}-identified"[:80],
        "mass": float(base.mass),
        "inertia": [[float(v) for v in row] for row in inertia],
        "rotor_positions": [[float(v) for v in row] for row in np.asarray(p.rotor_positions, float)],
        "rotor_spin": [int(v) for v in p.rotor_spin],
        "com": [float(v) for v in p.com],
        "rotor_limits": [max(f0, 0.0), f1],
    }
    table["rotor"] = {
        "k_eta": float(base.k_eta),
        "k_m": float(base.c * base.k_eta),
        "tau_m": float(tau_m),
        "rotor_speed_min": math.sqrt(max(f0, 0.0) / base.k_eta),
        "rotor_speed_max": math.sqrt(max(f1, 1e-12) / base.k_eta),
    }
    table["aero"] = fit.aero_table(base)
    return table


def _toml_value(v: Any) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        return repr(v)
    if isinstance(v, str):
        import json

        return json.dumps(v)
    if isinstance(v, list):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    raise TypeError(type(v))


IDENTIFICATION_HEADER = "# [identification]"
"""The line that opens the commented, machine-read block of a vehicle file written by :func:`vehicle_toml`:
each following line ``# key = value`` (TOML) until the first line that is not a comment. Comments, so
that the file is a scenario's ``[vehicle]`` tables and nothing else (``quadfl run`` accepts it
unchanged); ``quadfl replay`` reads the thrust map from them."""


def identification_comments(entries: dict[str, Any]) -> list[str]:
    """The commented block ``quadfl replay`` reads back (:func:`quadfl.flight.replay.read_identification`):
    :data:`IDENTIFICATION_HEADER`, then one ``# key = value`` TOML line per entry."""
    return [IDENTIFICATION_HEADER, *(f"# {k} = {_toml_value(v)}" for k, v in entries.items())]


def report_lines(result: Identification) -> list[str]:
    """The identification as text lines (the command's output and the TOML file's comments)."""
    f = result.force
    out = [
        f"flights: {len(result.flights)} ({', '.join(result.flights)}); mass {result.base.mass:g} kg "
        f"from {result.base.mass_source}",
        f"model: thrust {f.thrust_model}, aerodynamics {f.aero_model}; condition number {f.condition:.3g}; "
        f"residual RMS (x, y, z) {', '.join(f'{v:.3g}' for v in f.rms_W)} N; "
        f"standard errors x sqrt({f.tau_int:.3g}) for the residuals' autocorrelation",
    ]
    for k, v in f.coef.items():
        unit = "N" if k in ("a", "b", "c") else "kg/m" if k.startswith("c_D") or k == "k_h" else "kg/rad"
        out.append(f"  {k:5s} = {v:.6g} +- {f.stderr[k]:.2g} {unit}")
    out.append(f"  hover command x_h = {result.hover_command:.4g}")
    for name, w in f.winds.items():
        se = f.wind_stderr[name]
        out.append(f"  wind {name}: ({w[0]:.3g} +- {se[0]:.2g}, {w[1]:.3g} +- {se[1]:.2g}, 0) m/s (fitted)")
    m = result.motor
    if m.accepted:
        out.append(
            f"motors: tau_m = {m.tau_m:.4g} +- {m.tau_m_se:.2g} s; I_base / I (x, y) = "
            f"{m.inertia_ratio[0]:.4g} +- {m.inertia_ratio_se[0]:.2g}, {m.inertia_ratio[1]:.4g} +- "
            f"{m.inertia_ratio_se[1]:.2g}; (c / I_zz) / base = {m.inertia_ratio[2]:.4g}; condition number "
            f"{m.condition:.3g}; R^2 {', '.join(f'{v:.3f}' for v in m.r2)}"
        )
    else:
        out.append(f"motors and inertia: refused ({m.reason})")
    if result.scores:
        out.append("held-out flights (leave one out): RMSE x, y, z [N]; R^2 x, y, z; unknowns per held-out flight")
        for s in result.scores:
            out.append(
                f"  {s.thrust_model:9s} {s.aero_model:10s} RMSE {', '.join(f'{v:.3f}' for v in s.rmse_W)}; "
                f"R^2 {', '.join(f'{v:+.3f}' for v in s.r2_W)}; {s.free_per_flight}"
            )
    for k, why in result.undetermined.items():
        out.append(f"not determined: {k}: {why}")
    return out


def vehicle_toml(result: Identification, vehicle) -> str:
    """The identified vehicle as TOML: ``[vehicle]``, ``[vehicle.rotor]``, ``[vehicle.aero]`` (what any
    scenario's ``[vehicle]`` accepts: the file is nothing else, so ``quadfl run`` takes it unchanged),
    the report as comments, and the thrust map in the motor command, the hover command and the mass's
    source as the commented block of :data:`IDENTIFICATION_HEADER` (read by ``quadfl replay``)."""
    t = vehicle_tables(result, vehicle)
    f = result.force
    block = identification_comments(
        {
            "thrust_model": f.thrust_model,
            "aero_model": f.aero_model,
            "thrust_map": [float(f.coef.get(k, 0.0)) for k in ("a", "b", "c")],
            "hover_command": float(result.hover_command),
            "mass_source": result.base.mass_source,
            "flights": list(result.flights),
        }
    )
    lines = [
        "# Identified by quadfl identify from recorded flights.",
        *(f"# {ln}" for ln in report_lines(result)),
        "#",
        "# The thrust map f = a + b x + c x^2 [N] per rotor of the normalised motor command x (read by quadfl replay):",
        *block,
        "",
    ]
    lines.append("[vehicle]")
    for k, v in t.items():
        if k not in ("rotor", "aero"):
            lines.append(f"{k} = {_toml_value(v)}")
    for sub in ("rotor", "aero"):
        lines.append("")
        lines.append(f"[vehicle.{sub}]")
        for k, v in t[sub].items():
            lines.append(f"{k} = {_toml_value(v)}")
    return "\n".join(lines) + "\n"

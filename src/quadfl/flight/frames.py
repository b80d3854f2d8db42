"""Frames of recorded flights: PX4's NED/FRD to quadfl's z-up frames, resampling, and the
consistency report that proves a flight's frames on import.

quadfl: world z up, body x forward, y left, z up along the thrust (FLU). PX4: world NED (x north,
y east, z down), body FRD (x forward, y right, z down). Both PX4 frames become quadfl's by the same
rotation F = Rx(pi) = diag(1, -1, -1): a world vector p_q = F p_NED (x north, y west, z up), a body
vector v_FLU = F v_FRD, and the attitude R_q = F R_PX4 F^T. :func:`px4_to_quadfl` is that one
conversion; its quaternion form is (w, x, y, z) -> (w, x, -y, -z).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np
from scipy.spatial.transform import Rotation, Slerp

__all__ = [
    "PX4_TO_QUADFL",
    "px4_to_quadfl",
    "canonical_quaternion",
    "euler_state",
    "interpolate",
    "slerp",
    "Check",
    "ConsistencyReport",
    "consistency_report",
    "GRAVITY",
]

GRAVITY = 9.81
"""|g| [m/s^2], quadfl's fixed gravity (0, 0, -9.81)."""

PX4_TO_QUADFL = Rotation.from_rotvec([np.pi, 0.0, 0.0])
"""F = Rx(pi): NED -> quadfl's world (x north, y west, z up) and FRD -> FLU."""


def px4_to_quadfl(vector: np.ndarray | None = None, quaternion_wxyz: np.ndarray | None = None) -> np.ndarray:
    """The one PX4 -> quadfl conversion: F v for a world (NED) or body (FRD) vector (..., 3), or the
    attitude F R F^T for a quaternion (..., 4) (w, x, y, z), body FRD -> world NED, returned as
    quadfl's q_WB (w, x, y, z), body FLU -> world z up, with w >= 0. Pass exactly one."""
    if (vector is None) == (quaternion_wxyz is None):
        raise ValueError("pass a vector or a quaternion")
    # exactly (no rounding of cos pi, sin pi): F v = (x, -y, -z); q_F q q_F^* with q_F = (0, 1, 0, 0)
    # is (w, x, -y, -z)
    if vector is not None:
        return np.asarray(vector, dtype=float) * _F_DIAG
    return canonical_quaternion(np.asarray(quaternion_wxyz, dtype=float) * _F_QUAT)


_F_DIAG = np.array([1.0, -1.0, -1.0])
_F_QUAT = np.array([1.0, 1.0, -1.0, -1.0])


def canonical_quaternion(q_wxyz: np.ndarray) -> np.ndarray:
    """Unit quaternions (..., 4) (w, x, y, z) with w >= 0 (the sign quadfl's logs use)."""
    q = np.asarray(q_wxyz, dtype=float)
    q = q / np.linalg.norm(q, axis=-1, keepdims=True)
    return np.where(q[..., :1] < 0, -q, q)


def euler_state(quaternion_wxyz: np.ndarray, body_rate: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(attitude, attitude_rate): XYZ Euler angles (n, 3) [rad] of q_WB, psi unwrapped (phi too, so a
    roll through pi stays continuous), and alpha' = J(alpha)^-1 omega_B (n, 3) [rad/s], by
    :mod:`quadfl.model.kinematics` (the one home of both formulas)."""
    from quadfl.model.kinematics import euler_from_quat, euler_rates_from_body_rates

    att = euler_from_quat(quaternion_wxyz)
    att[:, 0] = np.unwrap(att[:, 0])
    att[:, 2] = np.unwrap(att[:, 2])
    with np.errstate(divide="ignore", invalid="ignore"):
        rate = euler_rates_from_body_rates(att, body_rate)
    return att, rate


def interpolate(t_src: np.ndarray, values: np.ndarray, t: np.ndarray) -> np.ndarray:
    """Linear interpolation of ``values`` (m, ...) sampled at ``t_src`` (m,) onto ``t`` (n,) (inside
    [t_src[0], t_src[-1]]: the caller keeps ``t`` within every topic's span)."""
    v = np.asarray(values, dtype=float)
    flat = v.reshape(v.shape[0], -1)
    out = np.empty((t.shape[0], flat.shape[1]))
    for j in range(flat.shape[1]):
        out[:, j] = np.interp(t, t_src, flat[:, j])
    return out.reshape((t.shape[0],) + v.shape[1:])


def slerp(t_src: np.ndarray, q_wxyz: np.ndarray, t: np.ndarray) -> np.ndarray:
    """Quaternions (m, 4) (w, x, y, z) at ``t_src`` slerped onto ``t`` (n,) (scipy's Slerp), w >= 0."""
    rot = Rotation.from_quat(np.asarray(q_wxyz, dtype=float), scalar_first=True)
    return canonical_quaternion(Slerp(t_src, rot)(t).as_quat(scalar_first=True))


# ---------------------------------------------------------------------------------------------------
# The consistency report
# ---------------------------------------------------------------------------------------------------

WINDOW_S = 1.0
"""Length [s] of the windows over which increments are compared (shorter for a shorter flight):
long enough that a motion stands out of the sensor noise, short enough that the estimator's own
drift corrections (a few cm, a few mrad per second) stay small beside it."""

RATIO_LIMIT = 0.5
"""A check fails where rms(measured increment - integrated increment) exceeds this fraction of
rms(measured increment). A sign mistake on an axis makes the ratio about 2 (the integral is minus
the increment), a swapped or unconverted axis about 1 or more; a correct log stays near the noise.
0.5 is the midpoint between a consistent log (ratio -> 0) and the nearest mistake (ratio ~ 1)."""

RHO_LIMIT = 0.5
"""A ratio above :data:`RATIO_LIMIT` is a sign mistake where the correlation of the measured and the
integrated increments is at most -RHO_LIMIT (a flipped axis gives rho = -1 less the noise; signals
that merely disagree, about 0)."""

EXCITATION = 5.0
"""An axis is judged only where rms(measured increment) exceeds this many times the noise floor
(the increment's noise, estimated from the samples): below it the axis barely moved and the ratio
would compare noise with noise."""

TILT_ANGLE_LIMIT_DEG = 60.0
"""The specific force check fails where the median angle between the specific force and the thrust
axis R e3 exceeds this. Drag and a residual force of up to about tan(60°) = 1.7 g leave the angle
below it; a sign mistake of the vertical axis (NED not converted, FRD accelerometer read as FLU)
makes it about 180°."""


@dataclass
class Check:
    """One residual of the report: ``value`` against ``limit`` (``passed`` None: not judged, why in ``note``)."""

    name: str
    value: float
    limit: float
    unit: str
    passed: bool | None
    note: str = ""
    inconsistent: bool = False

    def line(self) -> str:
        verdict = "inconsistent" if self.inconsistent else {True: "ok", False: "FAIL", None: "not judged"}[self.passed]
        val = f"{self.value:.4g}" if np.isfinite(self.value) else "-"
        return f"  {self.name:<34} {val:>10} {self.unit:<8} (limit {self.limit:g})  {verdict}" + (
            f"  {self.note}" if self.note else ""
        )


@dataclass
class ConsistencyReport:
    """The residuals of a flight's frame checks; :attr:`ok` is False where one failed."""

    checks: list[Check] = field(default_factory=list)
    info: dict[str, Any] = field(default_factory=dict)

    @property
    def ok(self) -> bool:
        return all(c.passed is not False for c in self.checks)

    @property
    def failed(self) -> list[Check]:
        return [c for c in self.checks if c.passed is False]

    def lines(self) -> list[str]:
        out = ["frame consistency:"] + [c.line() for c in self.checks]
        for k, v in self.info.items():
            out.append(f"  {k}: {v}")
        return out

    def as_dict(self) -> dict[str, Any]:
        return {
            "ok": self.ok,
            "checks": [
                {
                    "name": c.name,
                    "value": float(c.value) if np.isfinite(c.value) else None,
                    "limit": c.limit,
                    "unit": c.unit,
                    "passed": c.passed,
                    "note": c.note,
                    "inconsistent": c.inconsistent,
                }
                for c in self.checks
            ],
            "info": self.info,
        }


def _rms(x: np.ndarray, axis=0) -> np.ndarray:
    return np.sqrt(np.mean(np.square(x), axis=axis))


def _window(t: np.ndarray) -> int:
    """Samples per comparison window: :data:`WINDOW_S`, at most a quarter of the flight, at least 2."""
    dt = float(np.median(np.diff(t)))
    w = min(WINDOW_S, 0.25 * (t[-1] - t[0]))
    return max(2, int(round(w / dt)))


def _noise_floor(x: np.ndarray) -> np.ndarray:
    """Per-column noise sigma of samples ``x`` (n, k) from their third differences (white noise of
    sigma s gives third differences of sigma s sqrt(20); a smooth signal sampled fast gives almost
    none): robust (median absolute deviation) so that a few jumps do not inflate it."""
    d3 = np.diff(x, n=3, axis=0)
    mad = np.median(np.abs(d3 - np.median(d3, axis=0)), axis=0) * 1.4826
    return mad / np.sqrt(20.0)


def _increment_check(
    name: str, measured: np.ndarray, predicted: np.ndarray, noise: np.ndarray, axes: str, unit: str, note: str = ""
) -> list[Check]:
    """Per axis: the ratio rms(measured - predicted) / rms(measured) of windowed increments and their
    correlation rho, judged where rms(measured) > EXCITATION x the increment's noise floor.

    ratio <= RATIO_LIMIT: ok. A sign mistake makes the integral minus the increment: rho <= -RHO_LIMIT
    fails. A ratio above the limit with rho > -RHO_LIMIT is a log whose own signals disagree (an
    estimator without a position fix, a reset): reported as "inconsistent", not refused, since no
    frame convention would reconcile them."""
    checks = []
    err = _rms(measured - predicted)
    sig = _rms(measured)
    for j, ax in enumerate(axes):
        ratio = float(err[j] / sig[j]) if sig[j] > 0 else float("nan")
        floor = EXCITATION * float(noise[j])
        label = f"{name} {ax}"
        if not sig[j] > floor or not np.isfinite(ratio):
            why = f"increment rms {sig[j]:.3g} {unit} below {EXCITATION:g} x noise {noise[j]:.2g}"
            checks.append(Check(label, ratio, RATIO_LIMIT, "ratio", None, why))
            continue
        m, p = measured[:, j], predicted[:, j]
        denom = float(np.std(m) * np.std(p))
        rho = float(np.mean((m - m.mean()) * (p - p.mean())) / denom) if denom > 0 else 0.0
        detail = f"residual rms {err[j]:.3g} {unit} of {sig[j]:.3g}, rho {rho:+.2f}"
        if ratio <= RATIO_LIMIT:
            checks.append(Check(label, ratio, RATIO_LIMIT, "ratio", True, detail))
        elif rho <= -RHO_LIMIT:
            checks.append(Check(label, ratio, RATIO_LIMIT, "ratio", False, detail + ": opposite signs"))
        else:
            why = detail + ": the log's own signals disagree" + (f" ({note})" if note else "")
            checks.append(Check(label, ratio, RATIO_LIMIT, "ratio", None, why, inconsistent=True))
    return checks


def _windowed(cum: np.ndarray, w: int) -> np.ndarray:
    """Increments over windows of w samples of a cumulative array (n, k)."""
    return cum[w:] - cum[:-w]


def consistency_report(log) -> ConsistencyReport:
    """Prove a :class:`~quadfl.flight.log.FlightLog`'s frames from its own data.

    1. velocity vs position: position increments over :data:`WINDOW_S` windows against the trapezoidal
       integral of the velocity, per world axis;
    2. body rates vs attitude: the attitude's increments in the body frame, rotvec(R_k^T R_k+1) summed
       over the window, against the trapezoidal integral of omega_B, per body axis; the same with
       omega read as a world-frame rate is reported beside it (which frame the data support);
    3. specific force vs thrust direction and gravity: the specific force f_W = a_W + g e3 (from the
       accelerometer where the log has one, else from the velocity's derivative) must lie near the
       thrust axis R e3 (median angle, :data:`TILT_ANGLE_LIMIT_DEG`) and its mean along R e3 must be
       positive; with an accelerometer, R f_B - g e3 is compared with the velocity's derivative.

    Thresholds: :data:`RATIO_LIMIT`, :data:`EXCITATION`, :data:`TILT_ANGLE_LIMIT_DEG` (their
    docstrings say why); noise floors are estimated from the samples themselves.
    """
    t = np.asarray(log.t, dtype=float)
    rep = ConsistencyReport()
    n = t.shape[0]
    if n < 8:
        rep.checks.append(Check("samples", float(n), 8, "rows", False, "too few samples to check the frames"))
        return rep
    dt = np.diff(t)
    w = _window(t)
    rep.info["window"] = f"{w} samples ({w * float(np.median(dt)):.3g} s)"

    # 1. velocity vs position ------------------------------------------------------------------
    p, v = log.position, log.velocity
    cum_v = np.concatenate([np.zeros((1, 3)), np.cumsum(0.5 * (v[1:] + v[:-1]) * dt[:, None], axis=0)])
    dp = _windowed(p, w)
    dv = _windowed(cum_v, w)
    # the noise of a window's position increment: two position samples (sqrt 2 sigma_p) plus the
    # velocity noise summed over w steps (sqrt(w) sigma_v dt)
    noise = np.sqrt(2 * _noise_floor(p) ** 2 + w * (_noise_floor(v) * float(np.median(dt))) ** 2)
    flight = log.metadata.get("flight", {}) if isinstance(getattr(log, "metadata", None), dict) else {}
    est = flight.get("estimator", {}) if isinstance(flight, dict) else {}
    invalid = [k for k in ("xy_valid", "z_valid", "v_xy_valid", "v_z_valid") if est.get(k, 1.0) < 1.0]
    note = f"the estimator flags {', '.join(invalid)} false" if invalid else ""
    rep.checks += _increment_check("velocity -> position", dp, dv, noise, "xyz", "m", note)

    # 2. body rates vs attitude ----------------------------------------------------------------
    rot = Rotation.from_quat(log.quaternion, scalar_first=True)
    step = (rot[:-1].inv() * rot[1:]).as_rotvec()  # body-frame increment of each step [rad]
    om = log.body_rate
    om_mid = 0.5 * (om[1:] + om[:-1]) * dt[:, None]
    cum_att = np.concatenate([np.zeros((1, 3)), np.cumsum(step, axis=0)])
    cum_om = np.concatenate([np.zeros((1, 3)), np.cumsum(om_mid, axis=0)])
    noise_att = np.sqrt(2 * _noise_floor(cum_att) ** 2 + w * (_noise_floor(om) * float(np.median(dt))) ** 2)
    da, dw = _windowed(cum_att, w), _windowed(cum_om, w)
    rep.checks += _increment_check("body rate -> attitude", da, dw, noise_att, "xyz", "rad")
    # the alternative reading: omega given in the world frame (rotated into the body here)
    om_world_as_body = rot[:-1].inv().apply(0.5 * (om[1:] + om[:-1])) * dt[:, None]
    cum_alt = np.concatenate([np.zeros((1, 3)), np.cumsum(om_world_as_body, axis=0)])
    alt = _rms(da - _windowed(cum_alt, w))
    body = _rms(da - dw)
    rep.info["body rate frame"] = (
        f"residual rms read as body rates {np.array2string(body, precision=4)} rad, "
        f"read as world rates {np.array2string(alt, precision=4)} rad"
    )

    # 3. specific force vs thrust direction and gravity ----------------------------------------
    from scipy.signal import savgol_filter

    e3 = rot.apply([0.0, 0.0, 1.0])  # thrust axis R e3 in the world (n, 3)
    win = max(5, int(round(0.1 / float(np.median(dt)))) | 1)  # ~0.1 s, odd: a derivative of the velocity
    win = min(win, n - (1 - n % 2))
    a_w = (
        savgol_filter(v, win, 2, deriv=1, delta=float(np.median(dt)), axis=0) if win >= 5 else np.gradient(v, t, axis=0)
    )
    gvec = np.array([0.0, 0.0, GRAVITY])
    if hasattr(log, "has") and log.has("specific_force"):
        f_b = log["specific_force"]
        f_w = rot.apply(f_b)
        source = "accelerometer"
    else:
        f_w = a_w + gvec
        f_b = rot.inv().apply(f_w)
        source = "velocity derivative"
    cosang = np.einsum("ij,ij->i", f_w, e3) / np.maximum(np.linalg.norm(f_w, axis=1), 1e-12)
    ang = np.degrees(np.arccos(np.clip(cosang, -1.0, 1.0)))
    med = float(np.median(ang))
    rep.checks.append(
        Check(
            "specific force vs thrust axis",
            med,
            TILT_ANGLE_LIMIT_DEG,
            "deg",
            bool(med <= TILT_ANGLE_LIMIT_DEG),
            f"median angle, from the {source}",
        )
    )
    # the tilt: the horizontal specific force against the horizontal part of the thrust axis scaled by
    # the vertical specific force (the acceleration a tilt makes); a roll or pitch sign mistake makes
    # them anti-correlated. Judged where the tilt's horizontal acceleration exceeds EXCITATION x the
    # specific force's noise.
    tilt_h = (e3[:, :2] * f_w[:, 2:3]).ravel()
    f_h = f_w[:, :2].ravel()
    f_noise = float(np.sqrt(np.mean(_noise_floor(f_w[:, :2]) ** 2)))
    if np.std(tilt_h) > EXCITATION * f_noise and np.std(f_h) > 0:
        rho = float(np.corrcoef(tilt_h, f_h)[0, 1])
        rep.checks.append(
            Check(
                "tilt vs horizontal specific force",
                rho,
                -RHO_LIMIT,
                "rho",
                bool(rho > -RHO_LIMIT),
                f"correlation; tilt acceleration rms {np.std(tilt_h):.3g} m/s^2",
            )
        )
    else:
        rep.checks.append(
            Check(
                "tilt vs horizontal specific force",
                float("nan"),
                -RHO_LIMIT,
                "rho",
                None,
                f"tilt acceleration rms {np.std(tilt_h):.3g} m/s^2 below {EXCITATION:g} x noise {f_noise:.2g}",
            )
        )
    # the thrust command against the vertical acceleration: more thrust along R e3 accelerates the
    # vehicle up (rho > 0); a vertical axis read the wrong way round makes them anti-correlated. This
    # is the check that sees a flipped world z without an accelerometer (the velocity's derivative is
    # small beside g, so the angle above cannot). Judged where std(a_z) exceeds EXCITATION x the
    # derivative's noise: a quadratic Savitzky-Golay slope over N samples has sigma_v / (dt sqrt(N(N^2-1)/12)).
    thrust = None
    for key in ("thrust_setpoint", "motor_commands", "pwm"):
        if hasattr(log, "has") and log.has(key):
            arr = np.asarray(log[key], dtype=float)
            thrust, thrust_src = (arr if arr.ndim == 1 else arr.mean(axis=1)), key
            break
    if thrust is not None:
        x = thrust * e3[:, 2]
        sig_a = float(_noise_floor(v[:, 2:3])[0]) / (float(np.median(dt)) * np.sqrt(win * (win**2 - 1) / 12.0))
        if np.std(a_w[:, 2]) > EXCITATION * sig_a and np.std(x) > 0:
            rho = float(np.corrcoef(x, a_w[:, 2])[0, 1])
            rep.checks.append(
                Check(
                    "thrust vs vertical acceleration",
                    rho,
                    -RHO_LIMIT,
                    "rho",
                    bool(rho > -RHO_LIMIT),
                    f"correlation of {thrust_src} x (R e3)_z with a_z",
                )
            )
        else:
            rep.checks.append(
                Check(
                    "thrust vs vertical acceleration",
                    float("nan"),
                    -RHO_LIMIT,
                    "rho",
                    None,
                    f"a_z rms {np.std(a_w[:, 2]):.3g} m/s^2 below {EXCITATION:g} x noise {sig_a:.2g}",
                )
            )
    along = float(np.mean(f_b[:, 2]))
    rep.info["specific force along body z"] = f"mean {along:.3f} m/s^2 (gravity {GRAVITY})"
    if source == "accelerometer":
        # gravity: R f_B - g e3 is the world acceleration, which the velocity's derivative measures too
        resid = f_w - gvec - a_w
        z = float(np.mean(resid[:, 2]))
        # the mean vertical residual: 0 with the frames right; a sign mistake of gravity or of the
        # accelerometer's z makes it about -2 g. Limit: g / 2, half-way (biases are ~0.1 m/s^2).
        rep.checks.append(
            Check(
                "gravity: (R f_B - g e3 - a_W) z",
                z,
                GRAVITY / 2,
                "m/s^2",
                bool(abs(z) <= GRAVITY / 2),
                f"rms {np.array2string(_rms(resid), precision=3)}",
            )
        )
    return rep

"""Scalar figures of merit of a run, computed from its log: the one definition of each.

Every command uses these: ``quadfl run`` (:func:`format_summary`), ``quadfl compare``
(:func:`quadfl.studies.compare.summarize_run`) and the paper's claims (:mod:`quadfl.studies.claims`).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np

from quadfl.log import ExitStatus, SimLog

__all__ = [
    "RunMetrics",
    "summarize",
    "format_summary",
    "settling_time",
    "position_settling_time",
    "saturation",
    "tilt_angle",
    "SETTLE_FRACTION",
    "SETTLE_FLOOR",
    "LOST_TRACK_LIMIT",
    "significant",
    "failure_time",
    "settling_text",
]

SETTLE_FRACTION, SETTLE_FLOOR = 0.02, 0.02
"""Settling band of the position error: |e_p| <= max(2 % of |e_p(0)|, 2 cm) [-, m]. The floor makes
the settling time of a run that starts on its reference (|e_p(0)| = 0) defined: 2 cm is well above
the steady tracking error of a settled run (sub-mm on the built-in scenarios) and below any error a
user would call tracking."""
LOST_TRACK_LIMIT = 50.0
"""[m] A run whose position error exceeds this has lost the trajectory: ``quadfl run`` and
``quadfl compare`` stop it there as failed ("lost track")."""


def tilt_angle(attitude: np.ndarray) -> np.ndarray:
    """Angle between body z and world z [rad]: arccos(cos(phi) cos(theta)), shape (...)."""
    a = np.asarray(attitude)
    return np.arccos(np.clip(np.cos(a[..., 0]) * np.cos(a[..., 1]), -1.0, 1.0))


def settling_time(
    t: np.ndarray, error_norm: np.ndarray, fraction: float = SETTLE_FRACTION, floor: float = SETTLE_FLOOR
) -> float:
    """First time after which ``error_norm`` stays within max(``fraction`` of its initial value,
    ``floor``) [s]: the time of the sample after the last one outside the band (t[0] if none is).

    Returns NaN when the error never settles within the log (or the log is empty).
    """
    if len(t) == 0:
        return float("nan")
    band = max(fraction * error_norm[0], floor)
    outside = np.nonzero(~(error_norm <= band))[0]  # NaN counts as outside
    if len(outside) == 0:
        return float(t[0])
    last = outside[-1]
    return float(t[last + 1]) if last + 1 < len(t) else float("nan")


def position_settling_time(log: SimLog) -> float:
    """The settling time [s] of a run: :func:`settling_time` of |p - p_r| with the band
    max(:data:`SETTLE_FRACTION` |e_p(0)|, :data:`SETTLE_FLOOR`). A run that did not complete has none
    (NaN) unless it never left the band (it settled only while it flew otherwise)."""
    if log.n == 0:
        return float("nan")
    settle = settling_time(log.t, np.linalg.norm(log.position_error, axis=1))
    if log.status is not ExitStatus.COMPLETED and not settle <= log.t[0]:
        return float("nan")
    return settle


def saturation(log: SimLog) -> tuple[int, float]:
    """(rows whose command was clipped to the rotor limits, time in saturation [s]).

    Row k's command is held over [t_k, t_k + dt); the last row of a log is never applied, so it is
    not counted. (0, 0.0) for a run without rotor limits (no ``saturated`` array)."""
    sat = log.arrays.get("saturated")
    if sat is None or log.n < 2:
        return 0, 0.0
    steps = int(np.count_nonzero(sat[:-1]))
    dt = float(log.metadata.get("dt", log.t[1] - log.t[0]))
    return steps, steps * dt


def failure_time(log: SimLog) -> float | None:
    """When a failed run failed [s]: the time its message names (the step whose state or command was
    refused, one step after the log's last row), or None for a completed run. Read from
    ``metadata["failure_time"]`` (what :func:`quadfl.sim.run.simulate.simulate` records), else from the
    message's ``at t = ... s``, else the log's last row."""
    if log.status is ExitStatus.COMPLETED:
        return None
    value = log.metadata.get("failure_time")
    if isinstance(value, int | float) and np.isfinite(value):
        return float(value)
    import re

    found = re.search(r"\bat t = ([-+0-9.eE]+) s\b", log.message or "")
    if found:
        try:
            return float(found.group(1))
        except ValueError:
            pass
    return float(log.t[-1]) if log.n else None


def settling_text(seconds: float) -> str:
    """A settling time in words: '1.23 s', or 'not settled' where there is none (NaN)."""
    return f"{seconds:.2f} s" if np.isfinite(seconds) else "not settled"


def significant(value: float, digits: int = 3) -> str:
    """``value`` to ``digits`` significant digits (``:g``): 0.0712 N, 10.6 N, 1.23e+03 N."""
    return f"{value:.{digits}g}"


@dataclass(frozen=True)
class RunMetrics:
    """Summary of one run. Lengths in m, angles in rad, forces in N, times in s.

    ``peak_rotor_force`` / ``min_rotor_force``: max |f| and min f of the commands;
    ``peak_applied_force`` / ``min_applied_force``: max |f| and min f the rotors produced (equal to
    the commands' without rotor limits); ``saturated_steps`` / ``saturated_time``: see
    :func:`saturation`. ``final_yaw_error``: psi - psi_r (XYZ Euler); ``final_heading_error``: the
    heading error (:attr:`quadfl.log.SimLog.heading_error`).
    """

    status: str
    final_time: float
    final_position_error: float
    rms_position_error: float
    max_position_error: float
    final_yaw_error: float
    peak_rotor_force: float
    min_rotor_force: float
    max_tilt: float
    settling_time: float
    final_heading_error: float = float("nan")
    peak_applied_force: float = float("nan")
    min_applied_force: float = float("nan")
    saturated_steps: int = 0
    saturated_time: float = 0.0
    has_limits: bool = False

    def as_dict(self) -> dict:
        return asdict(self)


def summarize(log: SimLog) -> RunMetrics:
    if log.n == 0:
        nan = float("nan")
        return RunMetrics(
            log.status.value, nan, nan, nan, nan, nan, nan, nan, nan, nan, has_limits="saturated" in log.arrays
        )
    err = np.linalg.norm(log.position_error, axis=1)
    applied = log.arrays.get("applied_forces", log.rotor_forces)
    steps, sat_time = saturation(log)
    return RunMetrics(
        status=log.status.value,
        final_time=float(log.t[-1]),
        final_position_error=float(err[-1]),
        rms_position_error=float(np.sqrt(np.mean(err**2))),
        max_position_error=float(err.max()),
        final_yaw_error=float(log.yaw_error[-1]),
        peak_rotor_force=float(np.abs(log.rotor_forces).max()),
        min_rotor_force=float(log.rotor_forces.min()),
        max_tilt=float(tilt_angle(log.attitude).max()),
        settling_time=position_settling_time(log),
        final_heading_error=float(log.heading_error[-1]),
        peak_applied_force=float(np.abs(applied).max()),
        min_applied_force=float(applied.min()),
        saturated_steps=steps,
        saturated_time=sat_time,
        has_limits="saturated" in log.arrays,
    )


def _gains_label(md: dict) -> str:
    """ ", gains CG1" where the run's controller uses gains (its metadata names them), else ""."""
    gains = md.get("gains")
    name = gains.get("name") if isinstance(gains, dict) else None
    return f", gains {name}" if name else ""


def format_summary(log: SimLog) -> str:
    """A few lines for the terminal. Forces to 3 significant digits (a 28 g vehicle's 0.0712 N)."""
    m = summarize(log)
    md = log.metadata
    s = significant
    commanded = (
        f"{s(m.min_rotor_force)} .. {s(float(np.max(log.rotor_forces)) if log.n else m.peak_rotor_force)} N "
        f"(peak |f| {s(m.peak_rotor_force)} N)"
    )
    if m.has_limits:
        applied_max = float(np.max(log.arrays["applied_forces"])) if log.n else float("nan")
        applied = (
            f"{s(m.min_applied_force)} .. {s(applied_max)} N, "
            f"saturated {m.saturated_time:.4g} s ({m.saturated_steps} of {max(log.n - 1, 0)} steps)"
        )
    elif (md.get("realism") or {}).get("rotor_limits") is not None:
        applied = "not in this log (written before quadfl logged them)"
    else:
        applied = "= commanded (no rotor limits)"
    failed_at = failure_time(log)
    # a failed run: the time its failure message names (the same text), not the log's last row before it
    when = f"{m.final_time:.3f} s" if failed_at is None else f"{failed_at:.4f} s"
    lines = [
        f"{md.get('scenario', '?')} on {md.get('engine', '?')} (dt = {md.get('dt')} s, controller "
        f"{md.get('controller', '?')}{_gains_label(md)}): {m.status} at t = {when}",
        f"  position error: final {m.final_position_error:.3e} m, RMS {m.rms_position_error:.3e} m, max {m.max_position_error:.3g} m",
        f"  yaw error: final {m.final_yaw_error:.3e} rad (psi - psi_r); heading error: final {m.final_heading_error:.3e} rad",
        f"  rotor forces commanded: {commanded}",
        f"  rotor forces applied:   {applied}",
        f"  max tilt {np.degrees(m.max_tilt):.1f} deg, settling time (2 %, 2 cm floor) "
        f"{settling_text(m.settling_time)}",
    ]
    effects = plant_effects_text(md)
    if effects:
        lines.append(f"  plant effects: {effects}")
        if log.n and "estimate_position" in log.arrays:
            e = log.arrays["estimate_position"] - log.arrays["position"]
            rms = float(np.sqrt(np.mean(np.sum(e * e, axis=1))))
            lines.append(
                f"  estimate: position error RMS {rms:.3g} m (the truth is logged as position, the estimate beside it)"
            )
    return "\n".join(lines)


def plant_effects_text(md: dict) -> str:
    """The plant's effects beyond eqs. (3)-(4) in words, from a log's metadata; "" for none."""
    vehicle = md.get("plant_vehicle") or md.get("vehicle") or {}
    realism = md.get("realism") or {}
    parts = []
    rotor = vehicle.get("rotor") if isinstance(vehicle, dict) else None
    if isinstance(rotor, dict):
        parts.append(f"rotor speeds (tau_m = {significant(float(rotor.get('tau_m', float('nan'))))} s)")
    if isinstance(vehicle, dict) and isinstance(vehicle.get("aero"), dict):
        parts.append("RotorPy's aerodynamics")
    if isinstance(realism.get("ground_effect"), dict):
        parts.append(f"ground effect (floor at {realism['ground_effect'].get('floor_height')} m)")
    if realism.get("latency"):
        parts.append(f"latency {significant(float(realism['latency']) * 1e3)} ms")
    est = realism.get("estimator")
    if isinstance(est, dict):
        parts.append(f"estimator {est.get('kind', '?')} on IMU and fix")
    return ", ".join(parts)

"""Scalar figures of merit of a run, computed from its log."""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np

from .log import SimLog

__all__ = ["RunMetrics", "summarize", "settling_time", "tilt_angle"]


def tilt_angle(attitude: np.ndarray) -> np.ndarray:
    """Angle between body z and world z [rad]: arccos(cos(phi) cos(theta)), shape (...)."""
    a = np.asarray(attitude)
    return np.arccos(np.clip(np.cos(a[..., 0]) * np.cos(a[..., 1]), -1.0, 1.0))


def settling_time(t: np.ndarray, error_norm: np.ndarray, fraction: float = 0.02, floor: float = 0.0) -> float:
    """First time after which ``error_norm`` stays within max(``fraction`` of its initial value,
    ``floor``) [s].

    Returns NaN when the error never settles within the log.
    """
    if len(t) == 0:
        return float("nan")
    band = max(fraction * error_norm[0], floor)
    outside = np.nonzero(error_norm > band)[0]
    if len(outside) == 0:
        return float(t[0])
    last = outside[-1]
    return float(t[last + 1]) if last + 1 < len(t) else float("nan")


@dataclass(frozen=True)
class RunMetrics:
    """Summary of one run. Lengths in m, angles in rad, forces in N, times in s."""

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

    def as_dict(self) -> dict:
        return asdict(self)


def summarize(log: SimLog) -> RunMetrics:
    if log.n == 0:
        nan = float("nan")
        return RunMetrics(log.status.value, nan, nan, nan, nan, nan, nan, nan, nan, nan)
    err = np.linalg.norm(log.position_error, axis=1)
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
        settling_time=settling_time(log.t, err),
    )


def format_summary(log: SimLog) -> str:
    """A few lines for the terminal."""
    m = summarize(log)
    md = log.metadata
    lines = [
        f"{md.get('scenario', '?')} on {md.get('engine', '?')} (dt = {md.get('dt')} s, gains {md.get('gains', {}).get('name')}): "
        f"{m.status} at t = {m.final_time:.3f} s",
        f"  position error: final {m.final_position_error:.3e} m, RMS {m.rms_position_error:.3e} m, max {m.max_position_error:.3f} m",
        f"  yaw error: final {m.final_yaw_error:.3e} rad",
        f"  rotor forces: peak |f| {m.peak_rotor_force:.1f} N, min f {m.min_rotor_force:.1f} N",
        f"  max tilt {np.degrees(m.max_tilt):.1f} deg, settling time (2 %) {m.settling_time:.2f} s",
    ]
    return "\n".join(lines)

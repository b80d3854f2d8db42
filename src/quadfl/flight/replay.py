"""Replay recorded flights in simulation and compare the simulation with the flight, signal by signal.

Closed loop (:func:`replay_closed_loop`): the identified vehicle flies the flight's recorded reference
from its recorded initial state, in its recorded wind, under a chosen controller. Open loop
(:func:`replay_open_loop`): the recorded motor commands, through the identified thrust map, drive
the same plant from the recorded initial state, with no feedback.

The plant is :class:`quadfl.sim.plant.AnalyticPlant` with effects: eqs. (3)-(4) under RotorPy's rotor and
air wrench (:func:`quadfl.model.rotor.body_wrench_B`) with first-order rotor speeds, one RK4 step of
the compiled engine's kernel per call (the arithmetic every analytic run with ``[vehicle.rotor]``
uses). It is driven here directly, not through :class:`quadfl.sim.run.simulator.Simulator`, because a
recorded wind varies in time (``8.5 + 2.4 sin t`` m/s) and a scenario's wind is a constant plus
gusts: the plant takes the wind of each step (held over the step) from :meth:`set_wind`.

The recorded reference is a sample of p_r(t); a controller needs p_r and four derivatives, which are
taken from a quintic interpolating spline of the samples (:class:`SampledReference`, continuous up
to the fourth derivative), never from differences of the state. The reference yaw is the recorded
``ref_yaw``, else the flight's median yaw held constant.

Frames and units are quadfl's: world z up, body FLU, SI units, angles in radians (degrees only in
the reports and figures).
"""

from __future__ import annotations

import math
import tomllib
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from quadfl.errors import QuadflError
from quadfl.flight.identify import IDENTIFICATION_HEADER, identification_comments

__all__ = [
    "ReplayError",
    "ThrustMap",
    "ReplayVehicle",
    "SampledReference",
    "Replay",
    "OpenLoop",
    "IDENTIFICATION_HEADER",
    "identification_comments",
    "read_identification",
    "load_replay_vehicle",
    "replay_closed_loop",
    "replay_open_loop",
    "recorded_reference",
    "SUMMARY_COLUMNS",
    "summary_rows",
    "wind_table",
    "markdown_table",
    "write_csv",
    "plot_replay",
    "plot_open_loop",
    "DEFAULT_DT",
    "WITHIN_M",
]

FloatArray = npt.NDArray[np.float64]

DEFAULT_DT = 0.005
"""Physics and control step of a replay [s] (the controller runs every step)."""

WITHIN_M = 0.10
"""The open-loop prediction's tolerance [m]: how long the simulated position stays this close to the flight's."""

DIVERGED_M = 1e3
"""A replayed state farther than this from the origin [m] (or not finite) ends the replay as diverged."""

MAX_TILT_RAD = math.radians(85.0)
"""A roll or pitch beyond this ends the replay (the plant's XYZ Euler angles are singular at 90 deg pitch)."""


E3 = np.array([0.0, 0.0, 1.0])


class ReplayError(QuadflError):
    """A flight or vehicle that cannot be replayed: one line saying why."""


# ---- the identified vehicle ----------------------------------------------------------------------------


@dataclass(frozen=True)
class ThrustMap:
    """The rotor thrust of a normalised motor command x in [0, 1]: f(x) = a + b x + c x^2 [N] per rotor.

    Attributes
    ----------
    model : ``"quadratic"`` or ``"square"`` (a = b = 0).
    a, b, c : coefficients [N].
    hover_command : x_h with 4 f(x_h) = m g [-].
    """

    model: str
    a: float
    b: float
    c: float
    hover_command: float = math.nan

    def forces(self, x: npt.ArrayLike) -> FloatArray:
        """f(x) [N] for commands x (any shape)."""
        x = np.asarray(x, float)
        return self.a + self.b * x + self.c * x * x


@dataclass(frozen=True)
class ReplayVehicle:
    """A vehicle to replay flights with.

    Attributes
    ----------
    vehicle : the :class:`~quadfl.model.vehicle.Vehicle` (its ``[vehicle.rotor]`` is required: the plant's
        rotors; ``[vehicle.aero]`` optional).
    thrust : the thrust map of the motor command (from the file's identification block), or None.
    source : the file it came from (for messages).
    info : the identification block's other entries (aero model, mass source, flights).
    """

    vehicle: Any
    thrust: ThrustMap | None
    source: str = ""
    info: dict[str, Any] = field(default_factory=dict)


def read_identification(text: str, source: str = "vehicle file") -> dict[str, Any] | None:
    """The commented identification block of a vehicle file's text, or None where it has none (one
    line naming the file and the line where the block is not TOML)."""
    lines = text.splitlines()
    try:
        start = next(i for i, ln in enumerate(lines) if ln.strip() == IDENTIFICATION_HEADER)
    except StopIteration:
        return None
    body = []
    for ln in lines[start + 1 :]:
        s = ln.strip()
        if not s.startswith("#"):
            break
        body.append(s[1:].strip())
    try:
        return tomllib.loads("\n".join(body))
    except tomllib.TOMLDecodeError as exc:
        raise ReplayError(f"{source}: the {IDENTIFICATION_HEADER[2:]} comment block is not TOML ({exc})") from None


def _thrust_map(info: dict[str, Any] | None, source: str) -> ThrustMap | None:
    if not info or "thrust_map" not in info:
        return None
    tm = info["thrust_map"]
    if (
        not isinstance(tm, list)
        or len(tm) != 3
        or any(isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v) for v in tm)
    ):
        raise ReplayError(f"{source}: identification thrust_map: expected [a, b, c] (3 finite numbers), got {tm!r}")
    model = str(info.get("thrust_model", "quadratic"))
    hover = info.get("hover_command", math.nan)
    hover = float(hover) if isinstance(hover, int | float) and not isinstance(hover, bool) else math.nan
    return ThrustMap(model, float(tm[0]), float(tm[1]), float(tm[2]), hover)


def load_replay_vehicle(path: str | Path, option: str = "--vehicle") -> ReplayVehicle:
    """A vehicle TOML with a ``[vehicle]`` table (as ``quadfl identify`` writes it, or any scenario's
    ``[vehicle]``), its commented thrust map read where present. One line where it has no rotor model."""
    from quadfl.model.vehicle import vehicle_from_toml

    path = Path(path)
    vehicle = vehicle_from_toml(path, option)
    if vehicle.rotor is None:
        raise ReplayError(
            f"{option} {path.name}: vehicle.rotor: missing: the replay's plant needs the rotor model "
            "(k_eta, tau_m, rotor speed limits), as quadfl identify writes it"
        )
    info = read_identification(path.read_text(), f"{option} {path.name}")
    return ReplayVehicle(vehicle, _thrust_map(info, f"{option} {path.name}"), str(path), dict(info or {}))


# ---- the recorded reference -----------------------------------------------------------------------------


class SampledReference:
    """p_r(t) and psi_r(t) from recorded samples: a least-squares quintic spline of each with knots every
    ``knot_s`` seconds (scipy's ``make_lsq_spline``, k = 5, continuous to the fourth derivative), p_r and
    four derivatives and psi_r and two, as :class:`~quadfl.trajectory.reference.Trajectory` gives them.

    A least-squares fit, not an interpolation: a recorded reference is rarely smooth to the last digit
    (the shared Neural-Fly ``p_d`` departs from a smooth curve by ~0.1 mm per sample, which an
    interpolating spline turns into snaps of 1e4 m/s^4), and a controller feeds the fourth derivative
    forward. The knots set the bandwidth kept: a quintic with knots h apart follows sin(w t) to about
    (w h)^6 / 720 of its amplitude (2e-4 at w h = 0.7). :attr:`fit_rms_m` and :attr:`fit_max_m` say
    how far the fit is from the samples.

    Attributes
    ----------
    t : (n,) the sample times [s]; positions : (n, 3) [m]; yaw : (n,) [rad]; knot_s : the knot spacing [s].
    fit_rms_m, fit_max_m : RMS and largest |p_fit - p_sample| over the samples [m].
    """

    ORDER = 5

    def __init__(self, t: FloatArray, positions: FloatArray, yaw: FloatArray, knot_s: float = 0.5):
        from scipy.interpolate import make_lsq_spline

        t = np.asarray(t, float)
        k = self.ORDER
        if len(t) < 2 * (k + 1):
            raise ReplayError(f"the recorded reference has {len(t)} samples; a quintic spline needs at least 12")
        if not knot_s > 0:
            raise ReplayError(f"reference knot spacing: expected a positive number of seconds, got {knot_s!r}")
        span = float(t[-1] - t[0])
        pieces = max(1, min(int(round(span / knot_s)), len(t) - k - 1))
        inner = t[0] + span * np.arange(1, pieces) / pieces
        knots = np.r_[[t[0]] * (k + 1), inner, [t[-1]] * (k + 1)]
        self.t, self.positions, self.yaw, self.knot_s = t, np.asarray(positions, float), np.asarray(yaw, float), knot_s
        try:
            self._p = make_lsq_spline(t, self.positions, knots, k=k, axis=0)
            self._y = make_lsq_spline(t, self.yaw, knots, k=k)
        except (ValueError, np.linalg.LinAlgError) as exc:
            raise ReplayError(
                f"the recorded reference cannot be fitted with knots {knot_s:g} s apart ({exc})"
            ) from None
        err = np.linalg.norm(self._p(t) - self.positions, axis=1)
        self.fit_rms_m = float(np.sqrt(np.mean(err**2)))
        self.fit_max_m = float(np.max(err))

    def sample(self, t: npt.ArrayLike):
        """The :class:`~quadfl.trajectory.reference.ReferenceSample` at times t: position (..., 5, 3), yaw (..., 3)."""
        from quadfl.trajectory.reference import ReferenceSample

        t = np.asarray(t, float)
        pos = np.stack([self._p(t, nu=k) for k in range(5)], axis=-2)
        yaw = np.stack([self._y(t, nu=k) for k in range(3)], axis=-1)
        return ReferenceSample(position=pos, yaw=yaw)


# ---- replays ------------------------------------------------------------------------------------------


@dataclass
class Replay:
    """A closed-loop replay beside its flight, both on the flight's samples within the replayed span.

    Attributes
    ----------
    name : the flight's label; controller : the simulated controller's label.
    wind : the wind's description (its mean speed [m/s], or "unknown (flown calm)").
    wind_speed : mean |wind| [m/s] over the flight (NaN where unknown).
    t : (n,) [s] since the flight's first sample.
    ref_W : (n, 3) the reference p_r [m] (the spline's, at t).
    real / sim : {signal: array}: ``position`` (n, 3) [m], ``attitude`` (n, 3) [rad], ``thrust`` (n,) the
        collective rotor thrust [N] (real: the thrust map of the lagged recorded commands; absent without
        a thrust map), ``residual_force`` (n, 3) [N] world frame (real: m (p'' + g e3) - R e3 T with that
        thrust; sim: the plant's rotor-drag and frame-drag force).
    status : ``completed`` or ``failed`` (diverged, tilted past 85 deg, or the controller raised: the
        arrays end where the replay did, and a note says why).
    notes : what limited the comparison (no thrust map, unknown wind, ...).
    """

    name: str
    controller: str
    wind: str
    wind_speed: float
    t: FloatArray
    ref_W: FloatArray
    real: dict[str, FloatArray]
    sim: dict[str, FloatArray]
    status: str = "completed"
    notes: list[str] = field(default_factory=list)

    def tracking_error(self, which: str) -> FloatArray:
        """|p - p_r| (n,) [m] of ``"real"`` or ``"sim"``."""
        p = self.real["position"] if which == "real" else self.sim["position"]
        return np.linalg.norm(p - self.ref_W, axis=1)

    def metrics(self) -> dict[str, float]:
        """Tracking RMS and max [m] of each, and the RMS of sim - real of each signal (attitude in degrees;
        thrust and residual force after the identification's burn-in, ``BURN_IN_S``)."""
        out: dict[str, float] = {}
        for which in ("sim", "real"):
            e = self.tracking_error(which)
            out[f"tracking_rms_{which}_m"] = float(np.sqrt(np.mean(e**2)))
            out[f"tracking_max_{which}_m"] = float(np.max(e))
        out["position_rms_diff_m"] = float(
            np.sqrt(np.mean(np.sum((self.sim["position"] - self.real["position"]) ** 2, axis=1)))
        )
        d = np.degrees(self.sim["attitude"] - self.real["attitude"])
        for i, a in enumerate(("roll", "pitch", "yaw")):
            out[f"{a}_rms_diff_deg"] = float(np.sqrt(np.mean(d[:, i] ** 2)))
        # The flight's thrust is its commands through first-order motors whose state before the first
        # command is unknown: its first BURN_IN_S are left out, as the identification leaves them out.
        from quadfl.flight.identify import BURN_IN_S

        late = self.t - self.t[0] >= min(BURN_IN_S, 0.25 * (self.t[-1] - self.t[0])) if len(self.t) else self.t > 0
        if "thrust" in self.real:
            ts, tr = self.sim["thrust"][late], self.real["thrust"][late]
            out["thrust_rms_diff_N"] = float(np.sqrt(np.mean((ts - tr) ** 2)))
            out["thrust_mean_sim_N"] = float(np.mean(ts))
            out["thrust_mean_real_N"] = float(np.mean(tr))
        if "residual_force" in self.real:
            fs, fr = self.sim["residual_force"][late], self.real["residual_force"][late]
            for i, a in enumerate("xyz"):
                out[f"residual_{a}_rms_diff_N"] = float(np.sqrt(np.mean((fs[:, i] - fr[:, i]) ** 2)))
                out[f"residual_{a}_mean_sim_N"] = float(np.mean(fs[:, i]))
                out[f"residual_{a}_mean_real_N"] = float(np.mean(fr[:, i]))
        out["duration_s"] = float(self.t[-1] - self.t[0]) if len(self.t) else 0.0
        return out


@dataclass
class OpenLoop:
    """An open-loop replay: the recorded commands through the thrust map, no feedback.

    Attributes
    ----------
    name : the flight's label; t : (n,) [s]; real, sim : (n, 3) positions [m]; error : (n,) |sim - real| [m].
    within_s : how long the prediction stays within :data:`WITHIN_M` of the flight [s] (the whole span
        when it never leaves it).
    left : whether it left the tolerance within the flight; status : ``completed`` or ``failed``.
    """

    name: str
    t: FloatArray
    real: FloatArray
    sim: FloatArray
    error: FloatArray
    within_s: float
    left: bool
    status: str = "completed"
    notes: list[str] = field(default_factory=list)


def _initial_state(log, k: int = 0):
    from quadfl.model.state import QuadState

    return QuadState(
        position=np.asarray(log.position[k], float).copy(),
        velocity=np.asarray(log.velocity[k], float).copy(),
        attitude=np.asarray(log.attitude[k], float).copy(),
        attitude_rate=np.asarray(log.attitude_rate[k], float).copy(),
    )


def _plant(rv: ReplayVehicle, dt: float):
    from quadfl.sim.plant import AnalyticPlant, PlantEffects

    v = rv.vehicle
    return AnalyticPlant(dt, v.params, effects=PlantEffects(rotor=v.rotor, aero=v.aero))


def _wind_samples(wind, t: FloatArray) -> FloatArray:
    return np.zeros((len(t), 3)) if wind is None else np.asarray(wind.sample(t), float)


def _describe_wind(wind, t: FloatArray) -> tuple[str, float]:
    if wind is None:
        return "unknown (flown calm)", math.nan
    speed = float(wind.mean_speed(t))
    return (
        f"{speed:.1f} m/s" if wind.constant is not None else f"{speed:.1f} m/s mean ({', '.join(wind.texts)})"
    ), speed


def _air_force_W(rv: ReplayVehicle, x: FloatArray, speeds: FloatArray, wind_W: FloatArray) -> FloatArray:
    """The plant's air force (everything but the rotors' k_eta w^2 thrust) in the world frame [N] (n, 3)
    at states x (n, 12), rotor speeds (n, 4), winds (n, 3): :func:`~quadfl.model.rotor.body_wrench_B`'s
    force less its thrust, turned by R."""
    from quadfl.model.kinematics import euler_jacobian, rotation_matrix
    from quadfl.model.rotor import body_wrench_B

    v = rv.vehicle
    p = v.params
    R = np.stack([rotation_matrix(a) for a in x[:, 6:9]])
    omega_B = np.stack([euler_jacobian(a) @ r for a, r in zip(x[:, 6:9], x[:, 9:12])])
    v_air = np.einsum("nji,nj->ni", R, x[:, 3:6] - wind_W)
    r_B = np.asarray(p.rotor_positions, float) - np.asarray(p.com, float)
    F_B, _ = body_wrench_B(v.rotor, v.aero, r_B, p.rotor_yaw_signs, v_air, omega_B, speeds)
    thrust = v.rotor.k_eta * (speeds**2).sum(axis=1)
    return np.einsum("nij,nj->ni", R, F_B - thrust[:, None] * E3)


def _real_signals(log, data, rv: ReplayVehicle) -> tuple[dict[str, FloatArray], list[str]]:
    """The flight's position, attitude, and (with a thrust map and motor commands) its collective thrust
    and residual force, on the flight's samples."""
    from quadfl.flight.identify import lag_commands

    real = {"position": np.asarray(log.position, float), "attitude": np.asarray(log.attitude, float)}
    notes = []
    if rv.thrust is None:
        notes.append("thrust and residual force: the vehicle file has no thrust map (write it with quadfl identify)")
    elif data.commands is None:
        notes.append("thrust and residual force: the flight has no motor commands")
    else:
        x = lag_commands(data.t, data.commands, float(rv.vehicle.rotor.tau_m))
        total = rv.thrust.forces(x).sum(axis=1)
        m, g = rv.vehicle.params.mass, rv.vehicle.params.g
        real["thrust"] = total
        real["residual_force"] = m * (data.acceleration_W + g * E3) - data.R_WB[:, :, 2] * total[:, None]
    return real, notes


def _steps(t_flight: FloatArray, dt: float) -> FloatArray:
    n = int(math.floor((t_flight[-1] - t_flight[0]) / dt + 1e-9))
    return t_flight[0] + np.arange(n + 1) * dt


def _failure(x: FloatArray) -> str:
    """Why the plant's state x (12,) ends a replay, or "" while it may go on."""
    if not np.all(np.isfinite(x)) or np.max(np.abs(x[:3])) >= DIVERGED_M:
        return "the state diverged"
    if max(abs(x[6]), abs(x[7])) > MAX_TILT_RAD:
        return f"the tilt reached {math.degrees(max(abs(x[6]), abs(x[7]))):.0f} deg (roll or pitch beyond 85 deg)"
    return ""


def _on_flight_samples(t_sim: FloatArray, y: FloatArray, t: FloatArray) -> FloatArray:
    """y (m, ...) sampled at t_sim, linearly interpolated onto t (inside t_sim's span)."""
    flat = y.reshape(len(t_sim), -1)
    out = np.stack([np.interp(t, t_sim, flat[:, j]) for j in range(flat.shape[1])], axis=1)
    return out.reshape((len(t),) + y.shape[1:])


def recorded_reference(log, knot_s: float = 0.5) -> SampledReference:
    """The flight's reference as a :class:`SampledReference` (one line where the log has none)."""
    if log.ref_position is None:
        raise ReplayError("the flight has no recorded reference (ref_position): replay it --open-loop")
    if log.ref_yaw is not None:
        yaw = np.asarray(log.ref_yaw, float)
    else:
        yaw = np.full(log.n, float(np.median(np.asarray(log.attitude, float)[:, 2])))
    return SampledReference(np.asarray(log.t, float), np.asarray(log.ref_position, float), yaw, knot_s)


def replay_closed_loop(
    log,
    data,
    rv: ReplayVehicle,
    controller: str = "se3",
    wind=None,
    dt: float = DEFAULT_DT,
    gains=None,
    name: str = "",
    knot_s: float = 0.5,
) -> Replay:
    """Fly ``log``'s recorded reference with ``rv``'s vehicle under ``controller`` (a registry name or
    FILE.py:CLASS; ``gains``: the paper's gains the built-ins derive theirs from, default CG1), from the
    flight's first state, in ``wind`` (a :class:`~quadfl.flight.flightset.Wind`, None: calm, and said so).
    ``data``: the flight as :class:`~quadfl.flight.identify.FlightData` (motor commands in the
    vehicle's rotor order, the acceleration). The controller runs every ``dt`` and its command is held
    over the step; the rotors start at the hover speeds (the controller starts at u = m g). ``knot_s``:
    the knot spacing of the reference's spline (:class:`SampledReference`)."""
    from quadfl.control import controller_label, resolve_controller
    from quadfl.control.gains import CG1
    from quadfl.model.rotor import commanded_rotor_speeds

    v = rv.vehicle
    ref = recorded_reference(log, knot_s)
    t_f = np.asarray(log.t, float)
    t_sim = _steps(t_f, dt)
    refs = ref.sample(t_sim)
    winds = _wind_samples(wind, t_sim)
    ctrl = resolve_controller(controller, v.params, gains or CG1)
    ctrl.reset()
    plant = _plant(rv, dt)
    plant.reset(_initial_state(log), commanded_rotor_speeds(v.rotor, v.params.hover_forces))
    from quadfl.trajectory.reference import ReferenceSample

    xs = np.full((len(t_sim), 12), np.nan)
    speeds = np.full((len(t_sim), 4), np.nan)
    status, why = "completed", ""
    last = len(t_sim) - 1
    for k in range(len(t_sim)):
        xs[k], speeds[k] = plant.x, plant.rotor_speeds
        why = _failure(plant.x)
        if why:
            status, last = "failed", max(k - 1, 0)
            break
        if k == len(t_sim) - 1:
            break
        state = plant.measure()
        try:
            out = ctrl.step(float(t_sim[k]), state, ReferenceSample(refs.position[k], refs.yaw[k]), dt)
        except QuadflError as exc:  # a singular law, a user's controller raising
            status, last, why = "failed", k, " ".join(str(exc).split())
            break
        forces = np.asarray(getattr(out, "rotor_forces", out), float)
        if forces.shape != (4,) or not np.all(np.isfinite(forces)):
            status, last, why = "failed", k, f"the controller gave rotor forces {forces!r}"
            break
        plant.set_wind(winds[k])
        plant.step(forces)
    t_sim, xs, speeds, winds = t_sim[: last + 1], xs[: last + 1], speeds[: last + 1], winds[: last + 1]
    keep = t_f <= t_sim[-1] + 1e-9
    t = t_f[keep]
    real, notes = _real_signals(log, data, rv)
    notes.insert(
        0,
        f"reference: quintic spline, knots {ref.knot_s:g} s apart, {ref.fit_rms_m * 1000:.2f} mm RMS "
        f"({ref.fit_max_m * 1000:.1f} mm max) from the recorded samples",
    )
    real = {k: a[keep] for k, a in real.items()}
    sim = {
        "position": _on_flight_samples(t_sim, xs[:, 0:3], t),
        "attitude": _on_flight_samples(t_sim, xs[:, 6:9], t),
    }
    if "thrust" in real:
        sim["thrust"] = _on_flight_samples(t_sim, v.rotor.k_eta * (speeds**2).sum(axis=1), t)
        sim["residual_force"] = _on_flight_samples(t_sim, _air_force_W(rv, xs, speeds, winds), t)
    wind_text, speed = _describe_wind(wind, t_f)
    if wind is None:
        notes.append("wind: not given for this flight (a flight set's wind = [...]): flown in calm air")
    if status != "completed":
        notes.append(f"the replay stopped at t = {t_sim[-1] - t_f[0]:.2f} s: {why}; compared up to there")
    return Replay(
        name=name or Path(str(log.flight.get("source", "flight"))).name,
        controller=controller_label(controller),
        wind=wind_text,
        wind_speed=speed,
        t=t - t_f[0],
        ref_W=ref.sample(t).position[:, 0],
        real=real,
        sim=sim,
        status=status,
        notes=notes,
    )


def replay_open_loop(
    log, data, rv: ReplayVehicle, wind=None, dt: float = DEFAULT_DT, name: str = "", rotor_speeds=None
) -> OpenLoop:
    """Drive the plant with the flight's recorded motor commands through ``rv``'s thrust map (each
    command held until the next sample, the plant's rotors lagging it by tau_m) from the flight's first
    state, the rotors at ``rotor_speeds`` [rad/s] (default: the speeds of its first command, a log having
    commands and no speeds); report how long the simulated position stays within :data:`WITHIN_M` of
    the flight's."""
    if rv.thrust is None:
        raise ReplayError(
            f"--open-loop: {rv.source or 'the vehicle file'} has no thrust map of the motor command "
            f"(the {IDENTIFICATION_HEADER[2:]} comments quadfl identify writes)"
        )
    if data.commands is None:
        raise ReplayError(f"--open-loop: {name or 'the flight'} has no motor commands (motor_commands or pwm)")
    from quadfl.model.rotor import commanded_rotor_speeds

    v = rv.vehicle
    t_f = np.asarray(log.t, float)
    t_sim = _steps(t_f, dt)
    forces = rv.thrust.forces(data.commands)  # (n, 4) [N]
    # the command held over each step: the last sample at or before the step's start (zero-order hold)
    held = np.clip(np.searchsorted(t_f, t_sim + 1e-9 * dt, side="right") - 1, 0, len(t_f) - 1)
    winds = _wind_samples(wind, t_sim)
    plant = _plant(rv, dt)
    speeds0 = commanded_rotor_speeds(v.rotor, forces[0]) if rotor_speeds is None else np.asarray(rotor_speeds, float)
    plant.reset(_initial_state(log), speeds0)
    xs = np.full((len(t_sim), 12), np.nan)
    status, last, why = "completed", len(t_sim) - 1, ""
    for k in range(len(t_sim)):
        xs[k] = plant.x
        why = _failure(plant.x)
        if why:
            status, last = "failed", k - 1
            break
        if k == len(t_sim) - 1:
            break
        plant.set_wind(winds[k])
        plant.step(forces[held[k]])
    t_sim, xs = t_sim[: max(last, 0) + 1], xs[: max(last, 0) + 1]
    keep = t_f <= t_sim[-1] + 1e-9
    t = t_f[keep]
    sim = _on_flight_samples(t_sim, xs[:, 0:3], t)
    real = np.asarray(log.position, float)[keep]
    err = np.linalg.norm(sim - real, axis=1)
    out = np.nonzero(err > WITHIN_M)[0]
    left = bool(out.size) or status != "completed"
    within = float(t[out[0]] - t_f[0]) if out.size else float(t[-1] - t_f[0])
    notes = [] if wind is not None else ["wind: not given for this flight: flown in calm air"]
    if why:
        notes.append(f"the replay stopped at t = {t[-1] - t_f[0]:.2f} s: {why}")
    return OpenLoop(
        name=name or Path(str(log.flight.get("source", "flight"))).name,
        t=t - t_f[0],
        real=real,
        sim=sim,
        error=err,
        within_s=within,
        left=left,
        status=status,
        notes=notes,
    )


# ---- reports -----------------------------------------------------------------------------------------

SUMMARY_COLUMNS = (
    "flight",
    "controller",
    "wind",
    "wind_speed_m_s",
    "status",
    "tracking_rms_sim_m",
    "tracking_rms_real_m",
    "tracking_max_sim_m",
    "tracking_max_real_m",
    "position_rms_diff_m",
    "roll_rms_diff_deg",
    "pitch_rms_diff_deg",
    "yaw_rms_diff_deg",
    "thrust_mean_sim_N",
    "thrust_mean_real_N",
    "thrust_rms_diff_N",
    "residual_x_mean_sim_N",
    "residual_x_mean_real_N",
    "residual_x_rms_diff_N",
    "residual_y_rms_diff_N",
    "residual_z_mean_sim_N",
    "residual_z_mean_real_N",
    "residual_z_rms_diff_N",
)
"""The columns of the per-flight summary (``summary.csv``); a signal a flight lacks is empty."""


def summary_rows(replays: Sequence[Replay]) -> list[dict[str, Any]]:
    """One row per replay: :data:`SUMMARY_COLUMNS`."""
    rows = []
    for r in replays:
        m = r.metrics()
        row: dict[str, Any] = {
            "flight": r.name,
            "controller": r.controller,
            "wind": r.wind,
            "wind_speed_m_s": r.wind_speed,
            "status": r.status,
        }
        row.update({k: m.get(k, math.nan) for k in SUMMARY_COLUMNS if k not in row})
        rows.append(row)
    return rows


def wind_table(replays: Sequence[Replay]) -> list[dict[str, Any]]:
    """Tracking RMS per wind speed (rounded to 0.1 m/s) and controller: the mean over the flights at
    that speed of the simulated and of the real RMS [m], with the flights' count."""
    groups: dict[tuple[float, str], list[Replay]] = {}
    for r in replays:
        key = (round(r.wind_speed, 1) if math.isfinite(r.wind_speed) else math.nan, r.controller)
        groups.setdefault(key, []).append(r)
    rows = []
    for (speed, ctrl), rs in sorted(groups.items(), key=lambda kv: (math.isnan(kv[0][0]), kv[0][0], kv[0][1])):
        ms = [r.metrics() for r in rs]
        rows.append(
            {
                "wind_speed_m_s": speed,
                "controller": ctrl,
                "flights": len(rs),
                "tracking_rms_sim_m": float(np.mean([m["tracking_rms_sim_m"] for m in ms])),
                "tracking_rms_real_m": float(np.mean([m["tracking_rms_real_m"] for m in ms])),
                "names": " ".join(r.name for r in rs),
            }
        )
    return rows


def _fmt(v: Any) -> str:
    if isinstance(v, float):
        return "" if math.isnan(v) else f"{v:.4g}"
    return str(v)


def markdown_table(rows: Sequence[dict[str, Any]], columns: Sequence[str] | None = None) -> str:
    """A markdown table of ``rows`` (dicts) over ``columns`` (default: the first row's keys)."""
    if not rows:
        return ""
    cols = list(columns or rows[0].keys())
    out = ["| " + " | ".join(cols) + " |", "|" + "---|" * len(cols)]
    for r in rows:
        out.append("| " + " | ".join(_fmt(r.get(c, "")) for c in cols) + " |")
    return "\n".join(out) + "\n"


def write_csv(path: str | Path, rows: Sequence[dict[str, Any]], columns: Sequence[str] | None = None) -> None:
    """``rows`` as CSV (numbers in full precision, NaN as empty)."""
    import csv

    cols = list(columns or (rows[0].keys() if rows else []))
    with open(path, "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(cols)
        for r in rows:
            w.writerow(["" if isinstance(r.get(c), float) and math.isnan(r[c]) else r.get(c, "") for c in cols])


def _safe(name: str) -> str:
    return "".join(c if c.isalnum() or c in "-_." else "_" for c in name)[:80] or "flight"


def plot_replay(r: Replay, out_dir: str | Path) -> list[Path]:
    """The overlay figures of a replay in ``out_dir`` (matplotlib, Agg): tracking error, position,
    attitude, thrust and residual force, simulated against recorded; returns the files written."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out_dir = Path(out_dir)
    stem = f"{_safe(r.name)}_{_safe(r.controller)}"
    files = []
    label_sim, label_real = f"sim ({r.controller})", "flight"

    def save(fig, what: str) -> None:
        fig.suptitle(f"{r.name}: {what}, wind {r.wind}", fontsize=10)
        fig.tight_layout()
        path = out_dir / f"{stem}_{what.replace(' ', '_')}.png"
        fig.savefig(path, dpi=90)
        plt.close(fig)
        files.append(path)

    fig, ax = plt.subplots(figsize=(8, 3))
    ax.plot(r.t, r.tracking_error("real"), label=label_real, lw=1)
    ax.plot(r.t, r.tracking_error("sim"), label=label_sim, lw=1)
    ax.set_xlabel("t [s]")
    ax.set_ylabel("|p - p_r| [m]")
    ax.legend(fontsize=8)
    save(fig, "tracking error")
    for signal, unit, names, scale in (
        ("position", "m", ("x", "y", "z"), 1.0),
        ("attitude", "deg", ("roll", "pitch", "yaw"), 180.0 / math.pi),
        ("residual_force", "N", ("x", "y", "z"), 1.0),
    ):
        if signal not in r.real:
            continue
        fig, axes = plt.subplots(3, 1, figsize=(8, 6), sharex=True)
        for i, ax in enumerate(axes):
            if signal == "position":
                ax.plot(r.t, r.ref_W[:, i], "k:", lw=0.8, label="reference")
            ax.plot(r.t, scale * r.real[signal][:, i], lw=0.8, label=label_real)
            ax.plot(r.t, scale * r.sim[signal][:, i], lw=0.8, label=label_sim)
            ax.set_ylabel(f"{names[i]} [{unit}]")
        axes[0].legend(fontsize=8, ncol=3)
        axes[-1].set_xlabel("t [s]")
        save(fig, signal.replace("_", " "))
    if "thrust" in r.real:
        fig, ax = plt.subplots(figsize=(8, 3))
        ax.plot(r.t, r.real["thrust"], lw=0.8, label=label_real + " (thrust map of the commands)")
        ax.plot(r.t, r.sim["thrust"], lw=0.8, label=label_sim)
        ax.set_xlabel("t [s]")
        ax.set_ylabel("collective thrust [N]")
        ax.legend(fontsize=8)
        save(fig, "thrust")
    return files


def plot_open_loop(o: OpenLoop, out_dir: str | Path) -> Path:
    """The open-loop figure: position against the flight's and the error against :data:`WITHIN_M`."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(4, 1, figsize=(8, 7), sharex=True)
    for i, ax in enumerate(axes[:3]):
        ax.plot(o.t, o.real[:, i], lw=0.8, label="flight")
        ax.plot(o.t, o.sim[:, i], lw=0.8, label="open loop")
        ax.set_ylabel(f"{'xyz'[i]} [m]")
    axes[0].legend(fontsize=8)
    axes[3].semilogy(o.t, np.maximum(o.error, 1e-6), lw=0.8)
    axes[3].axhline(WITHIN_M, color="k", ls=":", lw=0.8)
    axes[3].axvline(o.within_s, color="r", ls=":", lw=0.8)
    axes[3].set_ylabel("|error| [m]")
    axes[3].set_xlabel("t [s]")
    fig.suptitle(f"{o.name}: open loop, within {WITHIN_M * 100:.0f} cm for {o.within_s:.2f} s", fontsize=10)
    fig.tight_layout()
    path = Path(out_dir) / f"{_safe(o.name)}_open_loop.png"
    fig.savefig(path, dpi=90)
    plt.close(fig)
    return path

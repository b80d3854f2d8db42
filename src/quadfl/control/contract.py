"""The observation and action contract between a learned policy and the vehicle it flies.

A policy trained in one tool and flown in another fails silently when the two disagree on a
convention: quaternion order, world or body velocities, action scaling. This module states the
conventions once, as pure functions on arrays (:func:`observe`, :func:`action_to_rotor_forces`) and
a :class:`PolicyContract` that travels with the policy as a small TOML file; an environment or a
policy controller compares its own contract with the policy's (:meth:`PolicyContract.check`) and
refuses a mismatch with one line naming the field.

Observation ``quadfl-tracking`` version 1 (float32, the world frame W is z up, the body frame B is
the vehicle's; all in SI units, unscaled):

==================  =====  ===========================================================================
slice               size   meaning
==================  =====  ===========================================================================
``position_error``  3      e_p = p_W - p_r [m], world frame
``velocity_error``  3      e_v = p_W' - p_r' [m/s], world frame
``attitude``        9 | 4  ``rotation``: R_WB (body -> world) row-major, R[0,0], R[0,1], ..., R[2,2]
                           (the columns of R are the body axes in W); ``quaternion``: the unit
                           quaternion (w, x, y, z) of R_WB, w first, sign chosen so that w >= 0
``body_rate``       3      omega_B [rad/s], the angular velocity in the body frame (a gyro's reading)
``previous_action`` 4      the action of the last step, clipped to [-1, 1] (zeros after a reset)
==================  =====  ===========================================================================

22 numbers with the rotation matrix, 17 with the quaternion. The reference heading psi_r is not
observed: a policy of this layout holds the heading it was trained on (psi = 0 for the built-in
environments' hover).

Actions are four numbers a in [-1, 1] (clipped to it), mapped to rotor forces f (4,) [N] through
the *nominal* vehicle (the contract's, the controller's model), never the plant's draw:

* ``thrusts``: f_i = f_hover,i (1 + s_f a_i), f_hover = B^-1 (m g, 0, 0, 0) the vehicle's hover split,
  s_f = ``thrust_scale`` (default 1: a in [-1, 1] spans 0 .. 2 f_hover,i).
* ``ctbr``: collective thrust and body rates. u = m g (1 + s_f a_0); the body-rate command is
  omega_cmd = ``rate_max`` * a_{1:4} [rad/s]; the rate loop, evaluated once per control step and
  held with the forces, is the feedback-linearised proportional law

      tau_B = J (K_omega * (omega_cmd - omega_B)) + omega_B x (J omega_B),   K_omega = ``rate_gain`` [1/s]

  with J the nominal inertia about the COM (body frame): it makes omega_B' = K_omega (omega_cmd -
  omega_B) on the nominal model. Held over a control period dt_c it converges without overshoot for
  K_omega dt_c < 1 (the defaults: 20 and 10 1/s, 0.2 and 0.1 at 100 Hz). Each component of tau_B is
  then limited to +-tau_auth,r (the hover authority, below), so that a rate the vehicle cannot
  reach soon asks for the most torque it has rather than for forces far outside its rotors'
  range; f = B^-1 (u, tau_B).
* ``wrench``: u = m g (1 + s_f a_0) and tau_B,r = s_tau a_{r+1} tau_auth,r [N m], where tau_auth,r =
  sum_i |B[r+1, i]| f_hover,i is the largest torque about axis r the rotors give at hover thrust (at
  a = +-1 and s_tau = ``torque_scale`` = 1 one rotor pair of a '+' vehicle sits at 0 and 2 f_hover);
  f = B^-1 (u, tau_B).

In every mode the forces are then clipped to the rotor bounds: the vehicle's rotor limits where it
has them, else [0, inf) (no rotor pushes down). Why hover-centred rather than the min-max map
f = lo + (a + 1)(hi - lo)/2 that RotorPy uses: a = 0 is hover on every vehicle, whatever its
thrust-to-weight ratio, so a freshly initialised policy (outputs near 0) starts near equilibrium,
the map exists on vehicles without rotor limits (the paper's), and the same policy output means the
same acceleration (in units of g) on a heavier or lighter vehicle.
"""

from __future__ import annotations

import math
import tomllib
from collections.abc import Mapping
from dataclasses import asdict, dataclass, field, fields, replace
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from quadfl.errors import QuadflError
from quadfl.model.params import QuadParams

__all__ = [
    "LAYOUT",
    "LAYOUT_VERSION",
    "ATTITUDES",
    "ACTIONS",
    "ACTION_SIZE",
    "ContractError",
    "Scaling",
    "PolicyContract",
    "observation_size",
    "observation_slices",
    "observe",
    "ActionMap",
    "action_to_rotor_forces",
    "rotor_bounds",
]

LAYOUT = "quadfl-tracking"
"""The observation layout's name (the table in this module's docstring)."""

LAYOUT_VERSION = 1
"""The layout's version: bumped whenever a slice's meaning, order or frame changes."""

ATTITUDES = ("rotation", "quaternion")
"""Attitude encodings: R_WB row-major (9) or the unit quaternion w, x, y, z of R_WB (4)."""

ACTIONS = ("thrusts", "ctbr", "wrench")
"""Action modes (module docstring): normalised rotor forces, collective thrust and body rates, thrust and torque."""

ACTION_SIZE = 4
"""Numbers in one action (every mode)."""

_ATTITUDE_SIZE = {"rotation": 9, "quaternion": 4}


class ContractError(QuadflError):
    """A contract file or value is invalid, or a policy's contract does not match its environment's."""


# ---- scaling ---------------------------------------------------------------------------------------


@dataclass(frozen=True)
class Scaling:
    """The constants of the map from actions in [-1, 1] to rotor forces (module docstring).

    Attributes
    ----------
    thrust_scale : s_f, the thrust (``thrusts``: each rotor's) change at |a| = 1 as a fraction of hover [-].
    rate_max : omega_cmd at |a| = 1 (roll, pitch, yaw) about the body axes [rad/s] (``ctbr``).
    rate_gain : K_omega of the rate loop (roll, pitch, yaw) [1/s] (``ctbr``).
    torque_scale : s_tau, the torque at |a| = 1 as a fraction of the hover authority tau_auth [-] (``wrench``).
    """

    thrust_scale: float = 1.0
    rate_max: tuple[float, float, float] = (6.0, 6.0, 3.0)
    rate_gain: tuple[float, float, float] = (20.0, 20.0, 10.0)
    torque_scale: float = 1.0

    def __post_init__(self) -> None:
        for name in ("thrust_scale", "torque_scale"):
            v = getattr(self, name)
            if not _positive(v):
                raise ContractError(f"scaling.{name}: must be a positive finite number, got {v!r}")
        for name in ("rate_max", "rate_gain"):
            v = getattr(self, name)
            try:
                t = tuple(float(x) for x in v)
            except (TypeError, ValueError):
                raise ContractError(f"scaling.{name}: expected 3 numbers (roll, pitch, yaw), got {v!r}") from None
            if len(t) != 3 or not all(_positive(x) for x in t):
                raise ContractError(f"scaling.{name}: expected 3 positive finite numbers (roll, pitch, yaw), got {v!r}")
            object.__setattr__(self, name, t)
        object.__setattr__(self, "thrust_scale", float(self.thrust_scale))
        object.__setattr__(self, "torque_scale", float(self.torque_scale))


def _positive(v: Any) -> bool:
    if isinstance(v, bool | str):
        return False
    try:
        return math.isfinite(float(v)) and float(v) > 0
    except (TypeError, ValueError):
        return False


# ---- the contract ----------------------------------------------------------------------------------


@dataclass(frozen=True)
class PolicyContract:
    """What a policy reads and writes, declared beside it (``policy.contract.toml``) or by an environment.

    Attributes
    ----------
    action : the action mode, one of :data:`ACTIONS`.
    attitude : the attitude encoding of the observation, one of :data:`ATTITUDES`.
    control_rate : how often the policy acts [Hz] (its action held in between).
    vehicle : the nominal vehicle's name (its :attr:`QuadParams.name`) the scaling refers to.
    scaling : the action scaling constants (:class:`Scaling`).
    observation : the observation layout's name (:data:`LAYOUT`).
    observation_version : its version (:data:`LAYOUT_VERSION`).
    """

    action: str = "thrusts"
    attitude: str = "rotation"
    control_rate: float = 100.0
    vehicle: str = "paper"
    scaling: Scaling = field(default_factory=Scaling)
    observation: str = LAYOUT
    observation_version: int = LAYOUT_VERSION

    def __post_init__(self) -> None:
        if self.action not in ACTIONS:
            raise ContractError(f"action: unknown action mode {self.action!r} (one of {', '.join(ACTIONS)})")
        if self.attitude not in ATTITUDES:
            raise ContractError(
                f"attitude: unknown attitude encoding {self.attitude!r} (one of {', '.join(ATTITUDES)})"
            )
        if not _positive(self.control_rate):
            raise ContractError(f"control_rate: must be a positive finite rate [Hz], got {self.control_rate!r}")
        object.__setattr__(self, "control_rate", float(self.control_rate))
        if not isinstance(self.vehicle, str) or not self.vehicle:
            raise ContractError(f"vehicle: expected the vehicle's name, got {self.vehicle!r}")
        if not isinstance(self.observation, str):
            raise ContractError(f"observation: expected a layout name, got {self.observation!r}")
        if isinstance(self.observation_version, bool) or not isinstance(self.observation_version, int):
            raise ContractError(f"observation_version: expected an integer, got {self.observation_version!r}")
        if not isinstance(self.scaling, Scaling):
            raise ContractError(f"scaling: expected a Scaling, got {type(self.scaling).__name__}")

    # -- sizes ---------------------------------------------------------------------------------------

    @property
    def observation_size(self) -> int:
        """Numbers in one observation (22 with ``rotation``, 17 with ``quaternion``)."""
        return observation_size(self.attitude)

    @property
    def slices(self) -> dict[str, slice]:
        """The observation's named slices (:func:`observation_slices`)."""
        return observation_slices(self.attitude)

    # -- comparison ----------------------------------------------------------------------------------

    def mismatch(self, other: PolicyContract) -> str | None:
        """The first field (in the order: layout, version, attitude, action, scaling, control rate,
        vehicle) where ``other`` differs from this contract, worded as one line, or None."""
        pairs: list[tuple[str, Any, Any]] = [
            ("observation", self.observation, other.observation),
            ("observation_version", self.observation_version, other.observation_version),
            ("attitude", self.attitude, other.attitude),
            ("action", self.action, other.action),
        ]
        for f in fields(Scaling):
            pairs.append((f"scaling.{f.name}", getattr(self.scaling, f.name), getattr(other.scaling, f.name)))
        pairs += [("control_rate", self.control_rate, other.control_rate), ("vehicle", self.vehicle, other.vehicle)]
        for name, mine, theirs in pairs:
            if not _same(mine, theirs):
                return f"{name}: the policy's is {_show(mine)}, the environment's is {_show(theirs)}"
        return None

    def check(self, environment: PolicyContract, where: str = "") -> None:
        """Refuse to fly this (a policy's) contract in ``environment``'s: :class:`ContractError`, one
        line naming the first field that differs (``where``, e.g. the contract file, prefixes it)."""
        why = self.mismatch(environment)
        if why is not None:
            raise ContractError(f"{where + ': ' if where else ''}policy contract mismatch: {why}")

    # -- files ---------------------------------------------------------------------------------------

    def to_dict(self) -> dict[str, Any]:
        """The TOML table's content (``[contract]`` and ``[contract.scaling]``)."""
        d = asdict(self)
        d["scaling"] = {k: list(v) if isinstance(v, tuple) else v for k, v in d["scaling"].items()}
        return d

    @classmethod
    def from_dict(cls, d: Mapping[str, Any], where: str = "contract") -> PolicyContract:
        """A contract from a ``[contract]`` table; an unknown key is refused, naming it."""
        if not isinstance(d, Mapping):
            raise ContractError(f"{where}: expected a table, got {type(d).__name__}")
        known = {f.name for f in fields(cls)}
        for key in d:
            if key not in known:
                raise ContractError(f"{where}.{key}: unknown key (known: {', '.join(sorted(known))})")
        args = dict(d)
        sc = args.pop("scaling", {})
        if not isinstance(sc, Mapping):
            raise ContractError(f"{where}.scaling: expected a table, got {type(sc).__name__}")
        sknown = {f.name for f in fields(Scaling)}
        for key in sc:
            if key not in sknown:
                raise ContractError(f"{where}.scaling.{key}: unknown key (known: {', '.join(sorted(sknown))})")
        try:
            return cls(scaling=Scaling(**sc), **args)
        except ContractError as e:
            raise ContractError(f"{where}.{e}") from None

    def write(self, path: str | Path) -> Path:
        """Write the contract as TOML (``[contract]``, ``[contract.scaling]``); returns the path."""
        d = self.to_dict()
        sc = d.pop("scaling")
        lines = [
            "# quadfl policy contract: the observation layout and action scaling this policy expects",
            "[contract]",
        ]
        lines += [f"{k} = {_toml(v)}" for k, v in d.items()]
        lines += ["", "[contract.scaling]"]
        lines += [f"{k} = {_toml(v)}" for k, v in sc.items()]
        p = Path(path)
        p.write_text("\n".join(lines) + "\n")
        return p

    @classmethod
    def read(cls, path: str | Path) -> PolicyContract:
        """Read a contract file written by :meth:`write` (or by hand); one-line errors name the file."""
        p = Path(path)
        try:
            data = tomllib.loads(p.read_text())
        except OSError as e:
            raise ContractError(f"{p}: cannot read the contract ({e.strerror or e})") from None
        except tomllib.TOMLDecodeError as e:
            raise ContractError(f"{p}: not valid TOML ({e})") from None
        if "contract" not in data:
            raise ContractError(f"{p}: no [contract] table")
        try:
            return cls.from_dict(data["contract"])
        except ContractError as e:
            raise ContractError(f"{p}: {e}") from None

    def with_changes(self, **changes: Any) -> PolicyContract:
        """A copy with fields replaced (``scaling`` may be a dict of :class:`Scaling` fields)."""
        sc = changes.get("scaling")
        if isinstance(sc, Mapping):
            changes["scaling"] = replace(self.scaling, **sc)
        return replace(self, **changes)


def _same(a: Any, b: Any) -> bool:
    if isinstance(a, str) or isinstance(b, str):
        return a == b
    if isinstance(a, tuple):
        return isinstance(b, tuple) and len(a) == len(b) and all(_same(x, y) for x, y in zip(a, b))
    # numbers: equal to 1e-9 relative (a rate written as 100 or 100.0, a constant round-tripped through TOML)
    return math.isclose(float(a), float(b), rel_tol=1e-9, abs_tol=0.0)


def _show(v: Any) -> str:
    if isinstance(v, tuple):
        return "(" + ", ".join(f"{x:g}" for x in v) + ")"
    if isinstance(v, float):
        return f"{v:g}"
    return repr(v)


def _toml(v: Any) -> str:
    if isinstance(v, str):
        return '"' + v.replace("\\", "\\\\").replace('"', '\\"') + '"'
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, list | tuple):
        return "[" + ", ".join(_toml(x) for x in v) + "]"
    if isinstance(v, float):
        return repr(v)
    return str(v)


# ---- observations ----------------------------------------------------------------------------------


def observation_size(attitude: str = "rotation") -> int:
    """Numbers in one observation of layout :data:`LAYOUT` with this attitude encoding."""
    if attitude not in _ATTITUDE_SIZE:
        raise ContractError(f"attitude: unknown attitude encoding {attitude!r} (one of {', '.join(ATTITUDES)})")
    return 3 + 3 + _ATTITUDE_SIZE[attitude] + 3 + ACTION_SIZE


def observation_slices(attitude: str = "rotation") -> dict[str, slice]:
    """name -> slice of the observation vector, in layout order (module docstring's table)."""
    n_att = observation_size(attitude) - 13
    cuts = [("position_error", 3), ("velocity_error", 3), ("attitude", n_att), ("body_rate", 3), ("previous_action", 4)]
    out, i = {}, 0
    for name, n in cuts:
        out[name] = slice(i, i + n)
        i += n
    return out


def observe(
    position_W: npt.ArrayLike,
    velocity_W: npt.ArrayLike,
    attitude: npt.ArrayLike,
    body_rate_B: npt.ArrayLike,
    ref_position_W: npt.ArrayLike,
    ref_velocity_W: npt.ArrayLike,
    previous_action: npt.ArrayLike,
    *,
    encoding: str = "rotation",
    out: np.ndarray | None = None,
) -> np.ndarray:
    """The observation of layout :data:`LAYOUT` (float32), for one vehicle or N (a leading axis).

    Parameters
    ----------
    position_W, velocity_W : p [m], p' [m/s] (..., 3), world frame.
    attitude : R_WB (..., 3, 3) body -> world with ``encoding="rotation"``; the quaternion
        (..., 4) w, x, y, z of R_WB with ``encoding="quaternion"`` (made w >= 0 here).
    body_rate_B : omega_B (..., 3) [rad/s], body frame.
    ref_position_W, ref_velocity_W : p_r [m], p_r' [m/s] (..., 3), world frame.
    previous_action : (..., 4), clipped to [-1, 1] here.
    out : an optional float32 array (..., size) to write into.

    Returns
    -------
    np.ndarray
        (..., 22) with ``rotation``, (..., 17) with ``quaternion``, float32.
    """
    p = np.asarray(position_W, dtype=float)
    lead = p.shape[:-1]
    size = observation_size(encoding)
    if out is None:
        out = np.empty((*lead, size), dtype=np.float32)
    s = _SLICES[encoding]
    out[..., s["position_error"]] = p - np.asarray(ref_position_W, dtype=float)
    out[..., s["velocity_error"]] = np.asarray(velocity_W, dtype=float) - np.asarray(ref_velocity_W, dtype=float)
    att = np.asarray(attitude, dtype=float)
    if encoding == "rotation":
        if att.shape[-2:] != (3, 3):
            raise ContractError(f"attitude: a rotation matrix (..., 3, 3) is expected, got shape {att.shape}")
        out[..., s["attitude"]] = att.reshape(*att.shape[:-2], 9)
    else:
        if att.shape[-1:] != (4,):
            raise ContractError(f"attitude: a quaternion (..., 4) w, x, y, z is expected, got shape {att.shape}")
        sign = np.where(att[..., :1] < 0.0, -1.0, 1.0)  # q and -q are one rotation: the one with w >= 0
        out[..., s["attitude"]] = att * sign
    out[..., s["body_rate"]] = np.asarray(body_rate_B, dtype=float)
    out[..., s["previous_action"]] = np.clip(np.asarray(previous_action, dtype=float), -1.0, 1.0)
    return out


_SLICES = {a: observation_slices(a) for a in ATTITUDES}


# ---- actions ---------------------------------------------------------------------------------------


def rotor_bounds(limits: npt.ArrayLike | None) -> tuple[np.ndarray, np.ndarray]:
    """(lo (4,), hi (4,)) [N] of the forces an action may command: the rotor limits ((2,) for every
    rotor, (4, 2) per rotor) where given, else [0, inf)."""
    if limits is None:
        return np.zeros(4), np.full(4, np.inf)
    lim = np.asarray(limits, dtype=float)
    if lim.shape == (2,):
        return np.full(4, lim[0]), np.full(4, lim[1])
    if lim.shape == (4, 2):
        return lim[:, 0].copy(), lim[:, 1].copy()
    raise ContractError(f"rotor_limits: expected (lo, hi) or 4 x (lo, hi), got shape {lim.shape}")


@dataclass(frozen=True)
class ActionMap:
    """The constants of one action mode on one nominal vehicle, precomputed (:func:`action_to_rotor_forces`).

    Attributes
    ----------
    mode : one of :data:`ACTIONS`.
    hover_forces : f_hover (4,) [N], B^-1 (m g, 0, 0, 0).
    hover_thrust : m g [N].
    mixer : B (4, 4): f -> (u, tau_B) (eq. 1).
    mixer_inverse : B^-1 (4, 4): (u, tau_B) -> f.
    inertia : J (3, 3) [kg m^2] about the COM, body frame.
    torque_authority : tau_auth (3,) [N m] (``wrench``).
    lo, hi : the rotor bounds (4,) [N] (:func:`rotor_bounds`).
    scaling : the :class:`Scaling`.
    """

    mode: str
    hover_forces: np.ndarray
    hover_thrust: float
    mixer: np.ndarray
    mixer_inverse: np.ndarray
    inertia: np.ndarray
    torque_authority: np.ndarray
    lo: np.ndarray
    hi: np.ndarray
    scaling: Scaling

    @classmethod
    def build(
        cls, mode: str, params: QuadParams, scaling: Scaling | None = None, limits: npt.ArrayLike | None = None
    ) -> ActionMap:
        """The map of ``mode`` on the nominal vehicle ``params`` with ``limits`` (default the vehicle's own)."""
        if mode not in ACTIONS:
            raise ContractError(f"action: unknown action mode {mode!r} (one of {', '.join(ACTIONS)})")
        fh = np.asarray(params.hover_forces, dtype=float)
        B = np.asarray(params.mixer, dtype=float)
        lo, hi = rotor_bounds(params.rotor_limits if limits is None else limits)
        return cls(
            mode=mode,
            hover_forces=fh,
            hover_thrust=float(params.hover_thrust),
            mixer=B,
            mixer_inverse=np.asarray(params.mixer_inverse, dtype=float),
            inertia=np.asarray(params.inertia, dtype=float),
            torque_authority=np.abs(B[1:4]) @ fh,
            lo=lo,
            hi=hi,
            scaling=scaling or Scaling(),
        )

    def wrench(self, action: npt.ArrayLike, body_rate_B: npt.ArrayLike | None = None) -> np.ndarray:
        """(u [N], tau_B [N m]) (..., 4) the action asks for (``thrusts``: B f of its forces, before clipping).

        Written element by element (no matrix products, whose summation order may depend on the
        number of rows), so that row i of N actions equals that action alone, bit for bit."""
        a = _action(action)
        sc = self.scaling
        out = np.empty(a.shape)
        if self.mode == "thrusts":
            return _rows(self.mixer, self.hover_forces * (1.0 + sc.thrust_scale * a))
        out[..., 0] = self.hover_thrust * (1.0 + sc.thrust_scale * a[..., 0])
        if self.mode == "wrench":
            out[..., 1:4] = sc.torque_scale * a[..., 1:4] * self.torque_authority
            return out
        if body_rate_B is None:
            raise ContractError("action: the ctbr rate loop needs the body rate omega_B")
        w = np.asarray(body_rate_B, dtype=float)
        w_cmd = a[..., 1:4] * np.asarray(sc.rate_max)
        acc = np.asarray(sc.rate_gain) * (w_cmd - w)  # omega_B' the loop asks for [rad/s^2]
        J = self.inertia
        Jw = _rows(J, w)
        Jacc = _rows(J, acc)
        out[..., 1] = Jacc[..., 0] + (w[..., 1] * Jw[..., 2] - w[..., 2] * Jw[..., 1])
        out[..., 2] = Jacc[..., 1] + (w[..., 2] * Jw[..., 0] - w[..., 0] * Jw[..., 2])
        out[..., 3] = Jacc[..., 2] + (w[..., 0] * Jw[..., 1] - w[..., 1] * Jw[..., 0])
        out[..., 1:4] = np.clip(out[..., 1:4], -self.torque_authority, self.torque_authority)
        return out

    def forces(self, action: npt.ArrayLike, body_rate_B: npt.ArrayLike | None = None) -> tuple[np.ndarray, np.ndarray]:
        """(rotor forces f (..., 4) [N] within the rotor bounds, saturated (...) bool: where they were
        clipped, or the rate loop's torque limited)."""
        a = _action(action)
        limited = None
        if self.mode == "thrusts":
            f = self.hover_forces * (1.0 + self.scaling.thrust_scale * a)
        else:
            wr = self.wrench(a, body_rate_B)
            f = _rows(self.mixer_inverse, wr)
            if self.mode == "ctbr":
                limited = np.any(np.abs(wr[..., 1:4]) >= self.torque_authority, axis=-1)
        clipped = np.clip(f, self.lo, self.hi)
        with np.errstate(invalid="ignore"):
            saturated = np.any(clipped != f, axis=-1)
        if limited is not None:
            saturated = saturated | limited
        return clipped, saturated


def _action(action: npt.ArrayLike) -> np.ndarray:
    a = np.asarray(action, dtype=float)
    if a.shape[-1:] != (ACTION_SIZE,):
        raise ContractError(f"action: expected (..., 4) numbers in [-1, 1], got shape {a.shape}")
    return np.clip(a, -1.0, 1.0)


def _rows(M: np.ndarray, x: np.ndarray) -> np.ndarray:
    """M x for each row x (..., k) of a matrix M (m, k), summed left to right, element by element."""
    out = np.empty((*x.shape[:-1], M.shape[0]))
    for r in range(M.shape[0]):
        acc = M[r, 0] * x[..., 0]
        for c in range(1, M.shape[1]):
            acc = acc + M[r, c] * x[..., c]
        out[..., r] = acc
    return out


def action_to_rotor_forces(
    action: npt.ArrayLike,
    mode: str,
    params: QuadParams,
    *,
    body_rate_B: npt.ArrayLike | None = None,
    scaling: Scaling | None = None,
    limits: npt.ArrayLike | None = None,
) -> np.ndarray:
    """Rotor forces f (..., 4) [N] of actions (..., 4) in [-1, 1] (clipped to it) in action mode
    ``mode`` on the nominal vehicle ``params`` (module docstring), clipped to the rotor bounds
    (``limits``, default the vehicle's own; :func:`rotor_bounds`). ``ctbr`` needs the body rate
    omega_B (..., 3) [rad/s] its rate loop reads. For many calls build an :class:`ActionMap` once."""
    return ActionMap.build(mode, params, scaling, limits).forces(action, body_rate_B)[0]

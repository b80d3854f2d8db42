"""The vehicle's parameters: Table 1 of the paper, eq. (1), and their generalisation to any quadrotor.

:class:`QuadParams` is the one home of the numbers a controller and the analytic plant use: mass,
the inertia tensor about the centre of mass (COM) in the body frame, g, and the allocation matrix B
of eq. (1) generalised, (u, tau_x, tau_y, tau_z) = B f, with tau about the COM. Its defaults are
Table 1 on the paper's '+' layout, for which B is the matrix printed in eq. (1), written out
literally so that the paper's vehicle stays bit-identical.

``models/quadrotor.xml`` repeats the paper's numbers (MJCF cannot import Python);
``tests/test_model.py`` compiles it and asserts mass, inertia, rotor sites and actuator gear against
this dataclass. Other vehicles' MuJoCo models are generated from these parameters, or the
parameters are read from a user's MJCF (:mod:`quadfl.model.vehicle`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, fields
from typing import Any

import numpy as np
import numpy.typing as npt

from quadfl.errors import VehicleError

__all__ = [
    "QuadParams",
    "PAPER_PARAMS",
    "FRAMES",
    "PLUS_DIRECTIONS",
    "X_DIRECTIONS",
    "PAPER_SPIN",
    "allocation_from_rotors",
    "MIN_VALUE",
    "MAX_MAGNITUDE",
    "MAX_CONDITION",
    "MAX_COM_OFFSET",
    "MAX_SPIN_UP",
]

FRAMES = ("plus", "x", "custom")
"""Rotor layouts: ``plus`` (eq. 1), ``x`` (the '+' layout turned by -45 deg about z), ``custom``
(explicit ``rotor_positions_B``); an explicit ``allocation_B`` (e.g. read from an MJCF) overrides all."""

PLUS_DIRECTIONS = np.array([[1.0, 0.0, 0.0], [0.0, -1.0, 0.0], [-1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])
"""Unit vectors from the body origin to rotors 1..4, '+' layout of eq. (1): +x, -y, -x, +y."""

_S = math.sqrt(0.5)
X_DIRECTIONS = np.array([[_S, -_S, 0.0], [-_S, -_S, 0.0], [-_S, _S, 0.0], [_S, _S, 0.0]])
"""'x' layout: the '+' layout turned by -45 deg about body z, so rotor 1 is front-right (+x, -y),
2 back-right, 3 back-left, 4 front-left; the spins stay those of eq. (1) (diagonal pairs alike)."""

PAPER_SPIN = (-1.0, 1.0, -1.0, 1.0)
"""Sign of each rotor's reaction torque about body z in eq. (1): -c f for rotors 1, 3, +c f for 2, 4."""

_INERTIA_FIELDS = ("Ixx", "Iyy", "Izz", "Ixy", "Ixz", "Iyz")

MIN_VALUE = 1e-15
"""MuJoCo's ``mjMINVAL`` [SI units]: MuJoCo refuses a moving body whose mass or principal moment of
inertia is at or below it, so a vehicle's mass, principal moments and g must exceed it."""

MAX_MAGNITUDE = 1e7
"""Largest magnitude of a vehicle's number (mass [kg], inertia [kg m^2], lengths [m], c [m], g
[m/s^2], B's entries) and of a hover actuator command [N or N m]: 1e-3 of MuJoCo's ``mjMAXVAL``
(1e10), the value of a control, acceleration or position at which MuJoCo declares a simulation
diverged (and zeroes the controls). The three decades leave room for manoeuvres about hover, and
products of such numbers (m g, I omega^2, B^-1 w) stay far inside float64."""

MAX_CONDITION = 1e8
"""Largest condition number of the allocation B: beyond it B^-1 amplifies rounding in the commanded
wrench by more than 1e8 (the bound the MJCF importer uses)."""


MAX_COM_OFFSET = 1e6
"""Largest m |c|^2 / I_min of a COM c off the body origin: MuJoCo integrates the free body about its
origin, whose rotational inertia is I + m (|c|^2 1 - c c^T); beyond this ratio its mass matrix loses
more than six of float64's sixteen digits (at 1e16 MuJoCo declares it singular). A real vehicle's
COM sits within its own size of the origin: the ratio is about 1."""


MAX_SPIN_UP = 1e6
"""Largest angular acceleration [rad/s^2] that one actuator's hover command alone gives the body,
|I^-1 tau_i|: about 0.8 for the paper's vehicle, 200 for a Crazyflie, 1e3 for a 1 g rotorcraft. Far
beyond, the body's attitude is lost in float64 rounding of the nearly cancelling rotor moments
(rounding eps x this rate), and no rigid rotorcraft has such a small inertia for its mass and arms."""


def _finite_real(value: Any) -> bool:
    """A finite real scalar (Python or numpy number, 0-d array); not a bool or a string."""
    if isinstance(value, (bool, np.bool_, str, bytes)):
        return False
    try:
        return np.ndim(value) == 0 and math.isfinite(float(value))
    except (TypeError, ValueError, OverflowError):  # ragged sequences, objects
        return False


def _show(value: Any) -> str:
    """A value for an error line: numpy scalars as plain floats (1e+308, not np.float64(1e+308)), long
    values cut to 80 characters."""
    try:
        text = repr(float(value)) if np.ndim(value) == 0 and not isinstance(value, (str, bytes, bool)) else repr(value)
    except (TypeError, ValueError, OverflowError):
        text = repr(value)
    text = " ".join(text.split())
    return text if len(text) <= 80 else text[:79] + "\u2026"


def _array(value: Any, shape: tuple[int, ...]) -> np.ndarray | None:
    """``value`` as a float array of ``shape``, or None when it is not one (ragged, strings, wrong shape)."""
    try:
        arr = np.asarray(value, dtype=float)
    except (TypeError, ValueError, OverflowError):
        return None
    return arr if arr.shape == shape else None


def allocation_from_rotors(positions_B: np.ndarray, spin: np.ndarray, c: float, com_B: np.ndarray) -> np.ndarray:
    """B (4, 4) for rotors with thrust along body +z: column i = (1, (r_i - com) x k, spin_i c).

    positions_B (4, 3) [m] and com_B (3,) [m] are in the body frame from the body origin; the
    moment arm of rotor i about the COM is r_i - com, and (r x k) = (r_y, -r_x, 0).
    """
    r = np.asarray(positions_B, float) - np.asarray(com_B, float)
    return np.array([np.ones(4), r[:, 1], -r[:, 0], c * np.asarray(spin, float)])


@dataclass(frozen=True)
class QuadParams:
    """Physical parameters of a quadrotor; the defaults are Table 1 on the '+' layout of eq. (1).

    Attributes
    ----------
    mass : float
        m, total mass [kg].
    Ixx, Iyy, Izz, Ixy, Ixz, Iyz : float
        Inertia tensor about the COM in the body frame [kg m^2] (products default to 0; the tensor
        is I = [[Ixx, Ixy, Ixz], [Ixy, Iyy, Iyz], [Ixz, Iyz, Izz]], positive definite).
    g : float
        Gravity acceleration [m/s^2]; gravity acts along world -z.
    c : float
        Rotor force-to-reaction-torque factor, tau_i = c f_i [m].
    arm_length : float
        l, distance from the body origin to each rotor [m] (``plus`` and ``x`` layouts).
    frame : str
        Rotor layout, one of :data:`FRAMES`.
    rotor_positions_B : tuple | None
        ((x, y, z) x 4) rotor positions in the body frame from the body origin [m] (``custom``).
    rotor_spin : tuple
        Sign of each rotor's reaction torque about body z (:data:`PAPER_SPIN` by default).
    com_B : tuple
        The COM in the body frame from the body origin [m] (0 for generated models, where the body
        origin is the COM; an MJCF's body may have its COM elsewhere).
    allocation_B : tuple | None
        An explicit B (4 x 4) mapping actuator commands to (u [N], tau_B about the COM [N m]); it
        overrides the rotor geometry (read from an MJCF, or a thrust-plus-moments vehicle).
    rotor_limits : tuple | None
        ((lo, hi) x 4) limits of each actuator command [N] (None: unlimited).
    name : str
        Label of the vehicle (metadata only).
    """

    mass: float = 2.0
    Ixx: float = 1.2416
    Iyy: float = 1.2416
    Izz: float = 2.4832
    g: float = 9.81
    c: float = 0.01
    arm_length: float = 0.20
    Ixy: float = 0.0
    Ixz: float = 0.0
    Iyz: float = 0.0
    frame: str = "plus"
    rotor_positions_B: tuple | None = None
    rotor_spin: tuple = PAPER_SPIN
    com_B: tuple = (0.0, 0.0, 0.0)
    allocation_B: tuple | None = None
    rotor_limits: tuple | None = None
    name: str = field(default="paper", compare=False)
    _mixer: np.ndarray = field(init=False, repr=False, compare=False)
    _mixer_inv: np.ndarray = field(init=False, repr=False, compare=False)
    _inertia: np.ndarray = field(init=False, repr=False, compare=False)
    _inertia_inv: np.ndarray = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        def bad(key: str, detail: str) -> VehicleError:
            return VehicleError(f"{key}: {detail}", key)

        for name in ("mass", "g", "c", "arm_length"):
            value = getattr(self, name)
            if not _finite_real(value):
                raise bad(name, f"must be a finite number, got {_show(value)}")
            if not value > 0:
                raise bad(name, f"must be positive, got {_show(value)}")
            if value > MAX_MAGNITUDE:
                raise bad(
                    name,
                    f"{_show(value)} is beyond the {MAX_MAGNITUDE:g} a vehicle's numbers may reach "
                    "(1e-3 of MuJoCo's mjMAXVAL, where it declares a simulation diverged)",
                )
        for name in ("mass", "g"):
            if getattr(self, name) <= MIN_VALUE:
                raise bad(name, f"{_show(getattr(self, name))} is at or below MuJoCo's mjMINVAL ({MIN_VALUE:g})")
        for name in _INERTIA_FIELDS:
            value = getattr(self, name)
            if not _finite_real(value):
                raise bad(name, f"must be a finite number, got {_show(value)}")
            if abs(value) > MAX_MAGNITUDE:
                raise bad(
                    name,
                    f"{_show(value)} kg m^2 is beyond the {MAX_MAGNITUDE:g} a vehicle's numbers may reach "
                    "(1e-3 of MuJoCo's mjMAXVAL)",
                )
        if not isinstance(self.frame, str) or self.frame not in FRAMES:
            raise bad("frame", f"must be one of {', '.join(FRAMES)}, got {_show(self.frame)}")
        inertia = np.array(
            [[self.Ixx, self.Ixy, self.Ixz], [self.Ixy, self.Iyy, self.Iyz], [self.Ixz, self.Iyz, self.Izz]],
            dtype=float,
        )
        eig = np.linalg.eigvalsh(inertia)
        if not eig[0] > 0:
            raise bad("inertia", f"the tensor is not positive definite (eigenvalues {eig.tolist()})")
        if eig[0] <= MIN_VALUE:
            raise bad(
                "inertia", f"principal moment {float(eig[0])!r} kg m^2 is at or below MuJoCo's mjMINVAL ({MIN_VALUE:g})"
            )
        if eig[0] + eig[1] < eig[2] * (1 - 1e-9):
            raise bad("inertia", f"principal moments {eig.tolist()} violate I1 + I2 >= I3 (not a rigid body)")
        inertia_inv = np.linalg.inv(inertia)
        inertia.setflags(write=False)
        inertia_inv.setflags(write=False)
        object.__setattr__(self, "_inertia", inertia)
        object.__setattr__(self, "_inertia_inv", inertia_inv)
        spin = _array(self.rotor_spin, (4,))
        if spin is None or not np.all(np.abs(spin) == 1):
            raise bad("rotor_spin", f"must be four values of +-1, got {_show(self.rotor_spin)}")
        for name, shape, unit in (
            ("rotor_positions_B", (4, 3), "m"),
            ("com_B", (3,), "m"),
            ("allocation_B", (4, 4), ""),
        ):
            value = getattr(self, name)
            if value is None and name != "com_B":
                continue
            arr = _array(value, shape)
            if arr is None or not np.all(np.isfinite(arr)):
                raise bad(name, f"must be {' x '.join(map(str, shape))} finite numbers, got {_show(value)}")
            if np.abs(arr).max(initial=0.0) > MAX_MAGNITUDE:
                raise bad(
                    name,
                    f"{_show(np.abs(arr).max())} {unit} is beyond the {MAX_MAGNITUDE:g} a vehicle's numbers may "
                    "reach (1e-3 of MuJoCo's mjMAXVAL)",
                )
        offset = self.mass * float(np.dot(self.com_B, self.com_B)) / eig[0]
        if offset > MAX_COM_OFFSET:
            raise bad(
                "com_B",
                f"the COM {_show(float(np.linalg.norm(self.com_B)))} m from the body origin gives "
                f"m |c|^2 / I_min = {offset:.3g} > {MAX_COM_OFFSET:g}: MuJoCo's mass matrix about the body "
                "origin would be singular to working precision",
            )
        if self.frame == "custom" and self.rotor_positions_B is None and self.allocation_B is None:
            raise bad("frame", "'custom' needs rotor_positions_B (or allocation_B)")
        if self.rotor_limits is not None:
            lim = _array(self.rotor_limits, (4, 2))
            if lim is None or np.any(np.isnan(lim)) or not np.all(lim[:, 0] < lim[:, 1]):
                raise bad("rotor_limits", f"must be 4 rows of (lo, hi) with lo < hi, got {_show(self.rotor_limits)}")
        l, c = self.arm_length, self.c
        if self.allocation_B is not None:
            mixer = np.array(self.allocation_B, dtype=float)
        elif self.is_paper_layout:
            # Eq. (1) as printed: [u, tau_x, tau_y, tau_z] = M [f1, f2, f3, f4].
            mixer = np.array(
                [
                    [1.0, 1.0, 1.0, 1.0],
                    [0.0, -l, 0.0, l],
                    [-l, 0.0, l, 0.0],
                    [-c, c, -c, c],
                ]
            )
        else:
            mixer = allocation_from_rotors(self.rotor_positions, spin, c, np.asarray(self.com_B, float))
        mixer.setflags(write=False)
        if np.linalg.matrix_rank(mixer) < 4:
            raise bad("allocation", "B is singular")
        s = np.linalg.svd(mixer, compute_uv=False)
        if s[0] / s[-1] > MAX_CONDITION:
            raise bad(
                "allocation",
                f"B is singular to working precision (condition number {s[0] / s[-1]:.3g} > {MAX_CONDITION:g})",
            )
        inv = np.linalg.inv(mixer)
        inv.setflags(write=False)
        object.__setattr__(self, "_mixer", mixer)
        object.__setattr__(self, "_mixer_inv", inv)
        hover = np.abs(self.hover_forces).max()
        if not hover <= MAX_MAGNITUDE:
            raise bad(
                "mass",
                f"hovering m g = {self.hover_thrust:.4g} N needs actuator commands up to {hover:.4g}, "
                f"beyond the {MAX_MAGNITUDE:g} a command may reach (1e-3 of MuJoCo's mjMAXVAL, at "
                "which MuJoCo zeroes the controls)",
            )
        spin_up = float(np.abs(inertia_inv @ (mixer[1:] * self.hover_forces)).max())
        if spin_up > MAX_SPIN_UP:
            raise bad(
                "inertia",
                f"one actuator's hover command alone would turn the body at {spin_up:.3g} rad/s^2 "
                f"(I^-1 tau_i), beyond {MAX_SPIN_UP:g}: the inertia is too small for the vehicle's "
                "mass and arms",
            )

    @property
    def is_paper_layout(self) -> bool:
        """The '+' layout of eq. (1) with its spins, COM at the body origin and no explicit B."""
        return (
            self.allocation_B is None
            and self.frame == "plus"
            and self.rotor_positions_B is None
            and tuple(self.rotor_spin) == PAPER_SPIN
            and not any(self.com_B)
        )

    @property
    def inertia(self) -> np.ndarray:
        """Inertia tensor I about the COM [kg m^2], body frame, shape (3, 3) (read-only)."""
        return self._inertia

    @property
    def inertia_inverse(self) -> np.ndarray:
        """I^-1 [1/(kg m^2)], shape (3, 3) (read-only)."""
        return self._inertia_inv

    @property
    def inertia_is_diagonal(self) -> bool:
        """Whether the products of inertia are zero (then eqs. (3), (7) use the paper's components)."""
        return self.Ixy == 0.0 and self.Ixz == 0.0 and self.Iyz == 0.0

    @property
    def inertia_diag(self) -> np.ndarray:
        """(Ixx, Iyy, Izz) [kg m^2], shape (3,)."""
        return np.array([self.Ixx, self.Iyy, self.Izz])

    @property
    def com(self) -> np.ndarray:
        """COM in the body frame from the body origin [m], shape (3,)."""
        return np.asarray(self.com_B, float)

    @property
    def hover_thrust(self) -> float:
        """Total thrust that balances gravity, u = m g [N]."""
        return self.mass * self.g

    @property
    def hover_forces(self) -> np.ndarray:
        """Actuator commands at hover, B^-1 (m g, 0, 0, 0), shape (4,); m g / 4 each on the '+' layout."""
        if self.is_paper_layout:
            return np.full(4, self.hover_thrust / 4.0)
        return self._mixer_inv[:, 0] * self.hover_thrust

    @property
    def rotor_positions(self) -> np.ndarray:
        """Rotor positions in the body frame from the body origin [m], shape (4, 3)."""
        if self.rotor_positions_B is not None:
            return np.array(self.rotor_positions_B, dtype=float)
        directions = X_DIRECTIONS if self.frame == "x" else PLUS_DIRECTIONS
        return self.arm_length * directions

    @property
    def rotor_yaw_signs(self) -> np.ndarray:
        """Sign of each rotor's reaction torque about body z (eq. 1: -1 for rotors 1 and 3, +1 for 2 and 4)."""
        return np.asarray(self.rotor_spin, float)

    @property
    def limits(self) -> np.ndarray | None:
        """Actuator limits (4, 2) [lo, hi] or None."""
        return None if self.rotor_limits is None else np.asarray(self.rotor_limits, float)

    @property
    def mixer(self) -> np.ndarray:
        """B (4, 4): actuator commands [N] -> (u [N], tau_x, tau_y, tau_z [N m]) about the COM; eq. (1) on '+'."""
        return self._mixer

    allocation = mixer

    @property
    def mixer_inverse(self) -> np.ndarray:
        """B^-1 (4, 4): (u, tau) -> actuator commands."""
        return self._mixer_inv

    def wrench(self, rotor_forces: np.ndarray) -> np.ndarray:
        """Eq. (1): rotor forces (..., 4) [N] -> (u, tau_x, tau_y, tau_z) (..., 4), body frame."""
        return np.asarray(rotor_forces) @ self._mixer.T

    def rotor_forces(self, thrust: npt.ArrayLike, torque_body: npt.ArrayLike) -> np.ndarray:
        """Inverse of eq. (1): thrust u (...) [N] and body torque (..., 3) [N m] -> forces (..., 4) [N]."""
        wrench = np.concatenate([np.asarray(thrust)[..., None], np.asarray(torque_body)], axis=-1)
        return wrench @ self._mixer_inv.T

    def as_dict(self) -> dict:
        """JSON-ready fields (log metadata); ``QuadParams(**d)`` rebuilds the same parameters."""
        out = {k: getattr(self, k) for k in ("mass", "Ixx", "Iyy", "Izz", "g", "c", "arm_length")}
        if not self.inertia_is_diagonal:
            out.update({k: getattr(self, k) for k in ("Ixy", "Ixz", "Iyz")})
        if not self.is_paper_layout:
            out.update(frame=self.frame, rotor_spin=list(self.rotor_spin), com_B=list(self.com_B))
            if self.rotor_positions_B is not None:
                out["rotor_positions_B"] = np.asarray(self.rotor_positions_B, float).tolist()
            if self.allocation_B is not None:
                out["allocation_B"] = np.asarray(self.allocation_B, float).tolist()
        if self.rotor_limits is not None:
            out["rotor_limits"] = np.asarray(self.rotor_limits, float).tolist()
        if self.name != "paper":
            out["name"] = self.name
        return out

    @classmethod
    def from_dict(cls, d: dict) -> QuadParams:
        """Inverse of :meth:`as_dict` (lists become tuples)."""
        if not isinstance(d, dict):
            raise VehicleError(f"params: expected a table, got {type(d).__name__}", "params")
        kw = dict(d)
        known = {f.name for f in fields(cls) if f.init}
        unknown = sorted(set(map(str, kw)) - known)
        if unknown:
            raise VehicleError(f"{unknown[0]}: not a vehicle parameter", unknown[0])
        for key in ("rotor_positions_B", "allocation_B", "rotor_limits", "rotor_spin", "com_B"):
            if kw.get(key) is None:
                continue
            try:
                if key in ("rotor_spin", "com_B"):
                    kw[key] = tuple(float(x) for x in kw[key])
                else:
                    kw[key] = tuple(tuple(float(x) for x in row) for row in kw[key])
            except (TypeError, ValueError, OverflowError):
                raise VehicleError(f"{key}: expected numbers, got {_show(kw[key])}", key) from None
        return cls(**kw)


PAPER_PARAMS = QuadParams()
"""Table 1 of the paper."""

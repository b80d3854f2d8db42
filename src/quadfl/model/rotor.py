"""Rotor speeds and rotor aerodynamics as RotorPy models them: pure, batched formulas.

The equations are those of RotorPy's ``Multirotor`` (J. Folk, C. Paulos and V. Kumar, "RotorPy: A
Python-based Multirotor Simulator with Aerodynamics for Education and Research", 2023;
``rotorpy/vehicles/multirotor.py``, rotorpy 3.0.0): ``Multirotor.compute_body_wrench`` for the forces
and moments, ``Multirotor._s_dot_fn`` for the motor dynamics and ``Multirotor.get_cmd_motor_speeds``
(``cmd_motor_thrusts``) with the clip of ``Multirotor.step`` for the command map. Key names follow
RotorPy's ``quad_params``, so that a RotorPy parameter file carries over.

Frames and conventions: B is the body frame (x forward, z along the rotor axes, up at hover); every
force and moment here is expressed in B, moments are about the centre of mass (COM), and rotor
positions are from the COM. The air velocity ``v_air_B`` is the COM's velocity relative to the air
(wind), in B: RotorPy's ``body_airspeed_vector = R^T (v_W - wind_W)``. Body rates ``omega_B`` are
the body's angular velocity in B [rad/s]; rotor speeds ``rotor_speeds`` are the rotors' spin rates
omega_i >= 0 [rad/s] (their sign of rotation is in ``yaw_signs``).

Every function is vectorised over leading batch axes: vectors are ``(..., 3)``, per-rotor scalars
``(..., n)`` and per-rotor vectors ``(..., n, 3)`` with n rotors (4 for a quadrotor), broadcast
with numpy's rules. :class:`GroundEffect` adds the Cheeseman-Bennett thrust gain near a floor, which
RotorPy does not model.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields

import numpy as np
import numpy.typing as npt

from quadfl.errors import VehicleError
from quadfl.model.params import MAX_MAGNITUDE, MIN_VALUE, QuadParams, _finite_real, _show

__all__ = [
    "check_constant",
    "RotorModel",
    "AeroModel",
    "rotor_thrusts",
    "reaction_torques",
    "motor_speed_derivative",
    "commanded_rotor_speeds",
    "hub_airspeeds_B",
    "parasitic_drag_B",
    "rotor_drag_B",
    "flapping_moments_B",
    "translational_lift",
    "body_wrench_B",
    "GroundEffect",
    "ground_effect_gain",
    "HUMMINGBIRD_ROTOR",
    "HUMMINGBIRD_AERO",
    "HUMMINGBIRD_PARAMS",
]

FloatArray = npt.NDArray[np.float64]

E3 = np.array([0.0, 0.0, 1.0])  # body z, the rotor axis


def check_constant(name: str, value: object) -> float:
    """The one check of a plant-effect constant (``[vehicle.rotor]``, ``[vehicle.aero]``,
    ``[plant.rotor]``, ``[plant.aero]``, the ground effect's and a sweep's ``plant.rotor.*`` /
    ``plant.aero.*`` draws): a finite real number (not a bool, a string or an integer beyond float64)
    of magnitude at most :data:`~quadfl.model.params.MAX_MAGNITUDE`, and either 0 or at least
    :data:`~quadfl.model.params.MIN_VALUE` in magnitude (a subnormal such as 1e-320 is refused: a rotor
    coefficient that small makes no force in float64, and a quotient by it overflows). Returns it
    as a float; raises a one-line :class:`VehicleError` naming ``name``."""
    if not _finite_real(value):  # QuadParams' own test (a 10**400 int, a string, a bool: refused)
        raise VehicleError(f"{name}: must be a finite number, got {_show(value)}", name)
    x = float(value)  # type: ignore[arg-type]  # _finite_real: a real scalar
    if abs(x) > MAX_MAGNITUDE:
        raise VehicleError(
            f"{name}: {_show(x)} is beyond the {MAX_MAGNITUDE:g} a vehicle's numbers may reach "
            "(1e-3 of MuJoCo's mjMAXVAL, where it declares a simulation diverged)",
            name,
        )
    if x != 0 and abs(x) < MIN_VALUE:
        raise VehicleError(
            f"{name}: {_show(x)} is below MuJoCo's mjMINVAL ({MIN_VALUE:g}), too small to act in float64",
            name,
        )
    return x + 0.0


def _check_numbers(obj: object, nonnegative: tuple[str, ...], positive: tuple[str, ...]) -> None:
    """Raise a one-line :class:`VehicleError` naming the first key that is not a finite number of its
    sign within the bounds of :func:`check_constant`."""
    for name in nonnegative + positive:
        value = check_constant(name, getattr(obj, name))
        if name in positive and not value > 0:
            raise VehicleError(f"{name}: must be positive, got {_show(value)}", name)
        if name in nonnegative and value < 0:
            raise VehicleError(f"{name}: must be >= 0, got {_show(value)}", name)


@dataclass(frozen=True)
class RotorModel:
    """Rotor speed model: thrust and reaction torque quadratic in the rotor speed, first-order motors.

    The sign of each rotor's reaction torque is the vehicle's (``QuadParams.rotor_yaw_signs``,
    RotorPy's ``rotor_directions``); it is not repeated here. The vehicle's allocation factor is
    c = k_m / k_eta (:attr:`yaw_factor`).

    Attributes
    ----------
    k_eta : float
        Thrust coefficient, f_i = k_eta omega_i^2 [N s^2/rad^2].
    k_m : float
        Reaction (yaw) torque coefficient, tau_i = +-k_m omega_i^2 [N m s^2/rad^2].
    tau_m : float
        Motor time constant, omega' = (omega_cmd - omega) / tau_m [s].
    rotor_speed_min, rotor_speed_max : float
        Limits of the commanded rotor speed, 0 <= min < max [rad/s].
    """

    k_eta: float
    k_m: float
    tau_m: float
    rotor_speed_min: float
    rotor_speed_max: float

    def __post_init__(self) -> None:
        _check_numbers(self, ("k_m", "rotor_speed_min"), ("k_eta", "tau_m", "rotor_speed_max"))
        if not self.rotor_speed_max > self.rotor_speed_min:
            raise VehicleError(
                f"rotor_speed_max: must exceed rotor_speed_min ({self.rotor_speed_min!r}), "
                f"got {self.rotor_speed_max!r}",
                "rotor_speed_max",
            )
        # The derived numbers, from bounded constants: finite, and a rotor that can make a force.
        c, f_max = self.k_m / self.k_eta, self.k_eta * self.rotor_speed_max**2
        if not (math.isfinite(c) and math.isfinite(f_max)):  # (cannot happen within the bounds above)
            raise VehicleError(
                f"k_eta: k_m / k_eta = {c!r} m or k_eta omega_max^2 = {f_max!r} N is not finite", "k_eta"
            )
        if not f_max > MIN_VALUE:
            raise VehicleError(
                f"k_eta: the rotors make at most k_eta omega_max^2 = {f_max:.3g} N, not above MuJoCo's "
                f"mjMINVAL ({MIN_VALUE:g}): no force to fly with (k_eta = {self.k_eta!r}, "
                f"rotor_speed_max = {self.rotor_speed_max!r})",
                "k_eta",
            )

    @property
    def yaw_factor(self) -> float:
        """c = k_m / k_eta, the reaction torque per unit thrust [m] (``QuadParams.c``)."""
        return self.k_m / self.k_eta

    @property
    def thrust_limits(self) -> tuple[float, float]:
        """(k_eta omega_min^2, k_eta omega_max^2), the range of one rotor's thrust [N]."""
        return self.k_eta * self.rotor_speed_min**2, self.k_eta * self.rotor_speed_max**2


@dataclass(frozen=True)
class AeroModel:
    """RotorPy's aerodynamic coefficients (``quad_params`` keys); a zero switches its term off.

    Attributes
    ----------
    c_Dx, c_Dy, c_Dz : float
        Parasitic (frame) drag coefficients along body x, y, z, D = -|v_a| C_D v_a with
        C_D = diag(c_Dx, c_Dy, c_Dz) [N/(m/s)^2 = kg/m].
    k_d : float
        Rotor drag (H-force) coefficient in the rotor plane [N/(rad/s m/s) = kg/rad].
    k_z : float
        Induced inflow coefficient along the rotor axis [N/(rad/s m/s) = kg/rad];
        K_d = diag(k_d, k_d, k_z).
    k_flap : float
        Flapping moment coefficient [N m/(rad/s m/s) = kg m/rad].
    k_h : float
        Translational lift coefficient [N/(m/s)^2 = kg/m].
    """

    c_Dx: float = 0.0
    c_Dy: float = 0.0
    c_Dz: float = 0.0
    k_d: float = 0.0
    k_z: float = 0.0
    k_flap: float = 0.0
    k_h: float = 0.0

    def __post_init__(self) -> None:
        _check_numbers(self, tuple(f.name for f in fields(self)), ())

    @property
    def drag_matrix(self) -> FloatArray:
        """C_D = diag(c_Dx, c_Dy, c_Dz) (3, 3) [kg/m] (RotorPy's ``drag_matrix``)."""
        return np.diag([self.c_Dx, self.c_Dy, self.c_Dz])

    @property
    def rotor_drag_matrix(self) -> FloatArray:
        """K_d = diag(k_d, k_d, k_z) (3, 3) [kg/rad] (RotorPy's ``rotor_drag_matrix``)."""
        return np.diag([self.k_d, self.k_d, self.k_z])


def rotor_thrusts(rotor: RotorModel, rotor_speeds: npt.ArrayLike) -> FloatArray:
    """Thrust of each rotor along body +z, f_i = k_eta omega_i^2.

    RotorPy ``Multirotor.compute_body_wrench``: ``T = [0, 0, k_eta] omega^2``.

    Parameters
    ----------
    rotor : RotorModel
        The rotor constants.
    rotor_speeds : array_like, (..., n)
        omega_i [rad/s].

    Returns
    -------
    ndarray, (..., n)
        f_i [N].
    """
    omega = np.asarray(rotor_speeds, dtype=float)
    return rotor.k_eta * omega**2


def reaction_torques(rotor: RotorModel, rotor_speeds: npt.ArrayLike, yaw_signs: npt.ArrayLike) -> FloatArray:
    """Reaction torque of each rotor about body +z, tau_i = s_i k_m omega_i^2.

    RotorPy ``Multirotor.compute_body_wrench``: ``M_yaw = rotor_dir [0, 0, k_m] omega^2``.

    Parameters
    ----------
    rotor : RotorModel
        The rotor constants.
    rotor_speeds : array_like, (..., n)
        omega_i [rad/s].
    yaw_signs : array_like, (n,) or (..., n)
        s_i = +-1, the sign of each rotor's reaction torque (``QuadParams.rotor_yaw_signs``,
        RotorPy's ``rotor_directions``).

    Returns
    -------
    ndarray, (..., n)
        tau_i about body z [N m].
    """
    omega = np.asarray(rotor_speeds, dtype=float)
    return np.asarray(yaw_signs, dtype=float) * (rotor.k_m * omega**2)


def motor_speed_derivative(
    rotor: RotorModel, rotor_speeds: npt.ArrayLike, commanded_speeds: npt.ArrayLike
) -> FloatArray:
    """First-order motor dynamics, omega' = (omega_cmd - omega) / tau_m.

    RotorPy ``Multirotor._s_dot_fn``: ``rotor_accel = (1/tau_m) (cmd_rotor_speeds - rotor_speeds)``.

    Parameters
    ----------
    rotor : RotorModel
        The rotor constants.
    rotor_speeds : array_like, (..., n)
        omega_i [rad/s].
    commanded_speeds : array_like, (..., n)
        omega_cmd,i, already within the speed limits (:func:`commanded_rotor_speeds`) [rad/s].

    Returns
    -------
    ndarray, (..., n)
        omega_i' [rad/s^2].
    """
    omega = np.asarray(rotor_speeds, dtype=float)
    return (1.0 / rotor.tau_m) * (np.asarray(commanded_speeds, dtype=float) - omega)


def commanded_rotor_speeds(rotor: RotorModel, forces: npt.ArrayLike) -> FloatArray:
    """The rotor speed command for commanded rotor forces, omega_cmd = sqrt(clip(f, f_min, f_max) / k_eta).

    f is clipped to [k_eta omega_min^2, k_eta omega_max^2] first, so omega_cmd lies in
    [omega_min, omega_max]. As omega_min >= 0 and the square root is monotone, this equals RotorPy's
    ``cmd_motor_thrusts`` map ``sign(f/k_eta) sqrt(|f/k_eta|)`` (``Multirotor.get_cmd_motor_speeds``)
    followed by the ``np.clip`` to the speed limits in ``Multirotor.step``.

    Parameters
    ----------
    rotor : RotorModel
        The rotor constants.
    forces : array_like, (..., n)
        Commanded thrust of each rotor along body +z [N]; may be negative or beyond the limits.

    Returns
    -------
    ndarray, (..., n)
        omega_cmd,i [rad/s].
    """
    f_min, f_max = rotor.thrust_limits
    f = np.clip(np.asarray(forces, dtype=float), f_min, f_max)
    return np.sqrt(f / rotor.k_eta)


def hub_airspeeds_B(v_air_B: npt.ArrayLike, omega_B: npt.ArrayLike, rotor_positions_B: npt.ArrayLike) -> FloatArray:
    """Air velocity at each rotor hub, v_a,i = v_a + omega x r_i, in the body frame.

    RotorPy ``Multirotor.compute_body_wrench``: ``local_airspeeds = body_airspeed_vector + hat(w) r^T``.

    Parameters
    ----------
    v_air_B : array_like, (..., 3)
        The COM's velocity relative to the air, in B [m/s].
    omega_B : array_like, (..., 3)
        Body angular velocity in B [rad/s].
    rotor_positions_B : array_like, (n, 3) or (..., n, 3)
        r_i, each hub's position from the COM in B [m].

    Returns
    -------
    ndarray, (..., n, 3)
        v_a,i in B [m/s].
    """
    v = np.asarray(v_air_B, dtype=float)[..., None, :]
    w = np.asarray(omega_B, dtype=float)[..., None, :]
    return v + np.cross(w, np.asarray(rotor_positions_B, dtype=float))


def parasitic_drag_B(aero: AeroModel, v_air_B: npt.ArrayLike) -> FloatArray:
    """Parasitic (frame) drag at the COM, D = -|v_a| C_D v_a, in the body frame.

    RotorPy ``Multirotor.compute_body_wrench``: ``D = -norm(body_airspeed_vector) drag_matrix
    body_airspeed_vector``.

    Parameters
    ----------
    aero : AeroModel
        The aerodynamic coefficients (c_Dx, c_Dy, c_Dz).
    v_air_B : array_like, (..., 3)
        The COM's velocity relative to the air, in B [m/s].

    Returns
    -------
    ndarray, (..., 3)
        D in B [N].
    """
    v = np.asarray(v_air_B, dtype=float)
    c_D = np.array([aero.c_Dx, aero.c_Dy, aero.c_Dz])
    speed = np.sqrt(v[..., 0] ** 2 + v[..., 1] ** 2 + v[..., 2] ** 2)[..., None]
    return -speed * (c_D * v)


def rotor_drag_B(aero: AeroModel, rotor_speeds: npt.ArrayLike, hub_airspeeds: npt.ArrayLike) -> FloatArray:
    """Rotor drag (H-force) and induced inflow at each hub, H_i = -omega_i K_d v_a,i, in the body frame.

    K_d = diag(k_d, k_d, k_z). RotorPy ``Multirotor.compute_body_wrench``:
    ``H = -rotor_speeds (rotor_drag_matrix local_airspeeds)``.

    Parameters
    ----------
    aero : AeroModel
        The aerodynamic coefficients (k_d, k_z).
    rotor_speeds : array_like, (..., n)
        omega_i [rad/s].
    hub_airspeeds : array_like, (..., n, 3)
        v_a,i in B (:func:`hub_airspeeds_B`) [m/s].

    Returns
    -------
    ndarray, (..., n, 3)
        H_i in B, acting at hub i [N].
    """
    omega = np.asarray(rotor_speeds, dtype=float)[..., None]
    k = np.array([aero.k_d, aero.k_d, aero.k_z])
    return -omega * (k * np.asarray(hub_airspeeds, dtype=float))


def flapping_moments_B(aero: AeroModel, rotor_speeds: npt.ArrayLike, hub_airspeeds: npt.ArrayLike) -> FloatArray:
    """Blade flapping moment of each rotor, M_flap,i = -k_flap omega_i (v_a,i x e3), in the body frame.

    RotorPy ``Multirotor.compute_body_wrench``: ``M_flap = -k_flap rotor_speeds (hat(local_airspeeds) e3)``.

    Parameters
    ----------
    aero : AeroModel
        The aerodynamic coefficients (k_flap).
    rotor_speeds : array_like, (..., n)
        omega_i [rad/s].
    hub_airspeeds : array_like, (..., n, 3)
        v_a,i in B (:func:`hub_airspeeds_B`) [m/s].

    Returns
    -------
    ndarray, (..., n, 3)
        M_flap,i in B [N m] (a pure moment).
    """
    omega = np.asarray(rotor_speeds, dtype=float)[..., None]
    return -aero.k_flap * omega * np.cross(np.asarray(hub_airspeeds, dtype=float), E3)


def translational_lift(aero: AeroModel, hub_airspeeds: npt.ArrayLike) -> FloatArray:
    """Translational lift of each rotor along body +z, L_i = k_h (v_a,i,x^2 + v_a,i,y^2).

    RotorPy ``Multirotor.compute_body_wrench``: ``T += [0, 0, k_h] (local_airspeeds[0]^2 +
    local_airspeeds[1]^2)``.

    Parameters
    ----------
    aero : AeroModel
        The aerodynamic coefficients (k_h).
    hub_airspeeds : array_like, (..., n, 3)
        v_a,i in B (:func:`hub_airspeeds_B`) [m/s].

    Returns
    -------
    ndarray, (..., n)
        L_i [N], acting at hub i along body z.
    """
    v = np.asarray(hub_airspeeds, dtype=float)
    return aero.k_h * (v[..., 0] ** 2 + v[..., 1] ** 2)


def body_wrench_B(
    rotor: RotorModel,
    aero: AeroModel | None,
    rotor_positions_B: npt.ArrayLike,
    yaw_signs: npt.ArrayLike,
    v_air_B: npt.ArrayLike,
    omega_B: npt.ArrayLike,
    rotor_speeds: npt.ArrayLike,
    thrust_gain: npt.ArrayLike | None = None,
) -> tuple[FloatArray, FloatArray]:
    """Total rotor and aerodynamic force and moment about the COM, in the body frame (gravity excluded).

    RotorPy ``Multirotor.compute_body_wrench``, with ``T_i = (f_i + L_i) e3``:

    - F = sum_i (T_i + H_i) + D
    - M = sum_i r_i x (T_i + H_i) + sum_i (s_i k_m omega_i^2 e3 + M_flap,i)

    ``aero=None`` is RotorPy's ``aero=False`` (thrust and reaction torques only).

    Parameters
    ----------
    rotor : RotorModel
        The rotor constants.
    aero : AeroModel or None
        The aerodynamic coefficients; None switches every aerodynamic term off.
    rotor_positions_B : array_like, (n, 3) or (..., n, 3)
        r_i, each hub's position from the COM in B [m].
    yaw_signs : array_like, (n,) or (..., n)
        s_i = +-1, each rotor's reaction torque sign.
    v_air_B : array_like, (..., 3)
        The COM's velocity relative to the air, in B [m/s].
    omega_B : array_like, (..., 3)
        Body angular velocity in B [rad/s].
    rotor_speeds : array_like, (..., n)
        omega_i [rad/s].
    thrust_gain : array_like, (..., n), optional
        A factor on each rotor's thrust f_i + L_i: the ground effect (:func:`ground_effect_gain`);
        None is 1 (RotorPy has no ground effect).

    Returns
    -------
    force_B : ndarray, (..., 3)
        F in B [N].
    moment_B : ndarray, (..., 3)
        M about the COM in B [N m].
    """
    r = np.asarray(rotor_positions_B, dtype=float)
    omega = np.asarray(rotor_speeds, dtype=float)
    thrust = rotor_thrusts(rotor, omega)
    yaw = reaction_torques(rotor, omega, yaw_signs)
    v = np.asarray(v_air_B, dtype=float)
    batch = np.broadcast_shapes(v.shape[:-1], np.shape(omega_B)[:-1], omega.shape[:-1], r.shape[:-2])
    n = r.shape[-2]
    if aero is not None:
        hub = hub_airspeeds_B(v, omega_B, r)
        thrust = thrust + translational_lift(aero, hub)
        hub_force = rotor_drag_B(aero, omega, hub)
        flap = flapping_moments_B(aero, omega, hub)
        drag = parasitic_drag_B(aero, v)
    else:
        hub_force = np.zeros((*batch, n, 3))
        flap = np.zeros((*batch, n, 3))
        drag = np.zeros((*batch, 3))
    if thrust_gain is not None:
        thrust = thrust * np.asarray(thrust_gain, dtype=float)
    hub_force = hub_force + thrust[..., None] * E3
    pure = flap + yaw[..., None] * E3
    force_B = hub_force.sum(axis=-2) + drag
    moment_B = np.cross(r, hub_force).sum(axis=-2) + pure.sum(axis=-2)
    return force_B, moment_B


@dataclass(frozen=True)
class GroundEffect:
    """Thrust gain of a rotor near the floor (I. C. Cheeseman and W. E. Bennett, "The effect of the
    ground on a helicopter rotor in forward flight", ARC R&M 3021, 1955), hover form:

        T_IGE / T_OGE = 1 / (1 - (R / (4 z))^2),

    with R the rotor radius and z the hub's height above the floor. The formula is derived for
    z / R >= 0.5 (it diverges at z = R / 4); below that the gain is held at its value at
    z = ``min_height_ratio`` R (4/3 at the default 0.5), the validity cap.

    Attributes
    ----------
    rotor_radius : float
        R [m].
    floor_height : float
        The floor's world z [m] (the scenario's ``[realism.ground_effect] floor_height``).
    min_height_ratio : float
        z / R below which the gain is held (> 0.25, where the formula diverges).
    """

    rotor_radius: float
    floor_height: float = 0.0
    min_height_ratio: float = 0.5

    def __post_init__(self) -> None:
        _check_numbers(self, (), ("rotor_radius", "min_height_ratio"))
        if not _finite_real(self.floor_height) or abs(float(self.floor_height)) > MAX_MAGNITUDE:
            raise VehicleError(
                f"floor_height: must be a finite number within +-{MAX_MAGNITUDE:g} m, got {_show(self.floor_height)}",
                "floor_height",
            )
        if not self.min_height_ratio > 0.25:
            raise VehicleError(
                f"min_height_ratio: must exceed 0.25 (the gain diverges at z = R/4), got {_show(self.min_height_ratio)}",
                "min_height_ratio",
            )

    @property
    def max_gain(self) -> float:
        """The capped gain, 1 / (1 - (1 / (4 min_height_ratio))^2) [-]."""
        q = 1.0 / (4.0 * self.min_height_ratio)
        return 1.0 / (1.0 - q * q)


def ground_effect_gain(ground: GroundEffect, hub_heights_W: npt.ArrayLike) -> FloatArray:
    """T_IGE / T_OGE of each rotor, 1 / (1 - (R / (4 z))^2) with z = max(h - floor, min_height_ratio R).

    Parameters
    ----------
    ground : GroundEffect
        Rotor radius, floor height and cap.
    hub_heights_W : array_like, (..., n)
        Each hub's world z [m].

    Returns
    -------
    ndarray, (..., n)
        The thrust gain [-], in [1, max_gain].
    """
    z = np.asarray(hub_heights_W, dtype=float) - ground.floor_height
    z = np.maximum(z, ground.min_height_ratio * ground.rotor_radius)
    q = ground.rotor_radius / (4.0 * z)
    return 1.0 / (1.0 - q * q)


# The AscTec Hummingbird as RotorPy parameterises it: rotorpy/vehicles/hummingbird_params.py
# (rotorpy 3.0.0), which cites https://digitalrepository.unm.edu/cgi/viewcontent.cgi?article=1189&context=ece_etds
# and https://ieeexplore.ieee.org/stamp/stamp.jsp?arnumber=7991501 and notes that k_d and k_z are an
# order of magnitude below the 1e-3 first tried.
HUMMINGBIRD_ROTOR = RotorModel(
    k_eta=5.57e-06,  # hummingbird_params.py 'k_eta' [N/(rad/s)^2]
    k_m=1.36e-07,  # 'k_m' [N m/(rad/s)^2]
    tau_m=0.005,  # 'tau_m' [s]
    rotor_speed_min=0.0,  # 'rotor_speed_min' [rad/s]
    rotor_speed_max=1500.0,  # 'rotor_speed_max' [rad/s]
)
HUMMINGBIRD_AERO = AeroModel(
    c_Dx=0.5e-2,  # 'c_Dx' [kg/m]
    c_Dy=0.5e-2,  # 'c_Dy' [kg/m]
    c_Dz=1e-2,  # 'c_Dz' [kg/m]
    k_d=1.19e-04,  # 'k_d' [kg/rad]
    k_z=2.32e-04,  # 'k_z' [kg/rad]
    k_flap=0.0,  # 'k_flap' [kg m/rad]: off in RotorPy's hummingbird
    k_h=3.39e-3,  # 'k_h' [kg/m]
)
_HB_ARM = 0.17  # hummingbird_params.py 'd', the arm length [m]
_HB_DIAG = 0.70710678118  # RotorPy's literal for 1/sqrt(2) in 'rotor_pos' (kept, so the geometry is its own)
HUMMINGBIRD_PARAMS = QuadParams(
    mass=0.500,  # 'mass' [kg]
    Ixx=3.65e-3,  # 'Ixx' [kg m^2]
    Iyy=3.68e-3,  # 'Iyy' [kg m^2]
    Izz=7.03e-3,  # 'Izz' [kg m^2]; products of inertia 0 ('Ixy', 'Iyz', 'Ixz')
    g=9.81,  # Multirotor.g [m/s^2]
    c=HUMMINGBIRD_ROTOR.yaw_factor,  # k_m / k_eta (RotorPy's allocation factor k) [m]
    arm_length=_HB_ARM,
    frame="custom",
    # 'rotor_pos' r1..r4 from the COM [m]: an X frame, front-left, front-right, back-right, back-left.
    rotor_positions_B=(
        (_HB_ARM * _HB_DIAG, _HB_ARM * _HB_DIAG, 0.0),
        (_HB_ARM * _HB_DIAG, -_HB_ARM * _HB_DIAG, 0.0),
        (-_HB_ARM * _HB_DIAG, -_HB_ARM * _HB_DIAG, 0.0),
        (-_HB_ARM * _HB_DIAG, _HB_ARM * _HB_DIAG, 0.0),
    ),
    rotor_spin=(1, -1, 1, -1),  # 'rotor_directions', the sign of each reaction torque about body z
    name="hummingbird",
)

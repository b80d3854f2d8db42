"""Table 1 of the paper and the rotor mixer of eq. (1): the one home of the vehicle's parameters.

``models/quadrotor.xml`` repeats these numbers (MJCF cannot import Python); ``tests/test_model.py``
compiles the XML and asserts that mass, inertia, rotor sites and actuator gear equal this dataclass.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np


@dataclass(frozen=True)
class QuadParams:
    """Physical parameters of the quadrotor (Table 1).

    Attributes
    ----------
    mass : float
        m, total mass [kg].
    Ixx, Iyy, Izz : float
        Principal moments of inertia about the body axes at the centre of mass [kg m^2].
    g : float
        Gravity acceleration [m/s^2]; gravity acts along world -z.
    c : float
        Rotor force-to-reaction-torque factor, tau_i = c f_i [m].
    arm_length : float
        l, distance from the centre of mass to each rotor [m].
    """

    mass: float = 2.0
    Ixx: float = 1.2416
    Iyy: float = 1.2416
    Izz: float = 2.4832
    g: float = 9.81
    c: float = 0.01
    arm_length: float = 0.20
    _mixer: np.ndarray = field(init=False, repr=False, compare=False)
    _mixer_inv: np.ndarray = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        for name in ("mass", "Ixx", "Iyy", "Izz", "g", "c", "arm_length"):
            value = getattr(self, name)
            if not np.isfinite(value) or value <= 0:
                raise ValueError(f"QuadParams.{name} must be positive and finite, got {value!r}")
        l, c = self.arm_length, self.c
        # Eq. (1): [u, tau_x, tau_y, tau_z] = M [f1, f2, f3, f4].
        mixer = np.array(
            [
                [1.0, 1.0, 1.0, 1.0],
                [0.0, -l, 0.0, l],
                [-l, 0.0, l, 0.0],
                [-c, c, -c, c],
            ]
        )
        mixer.setflags(write=False)
        inv = np.linalg.inv(mixer)
        inv.setflags(write=False)
        object.__setattr__(self, "_mixer", mixer)
        object.__setattr__(self, "_mixer_inv", inv)

    @property
    def inertia(self) -> np.ndarray:
        """Diagonal inertia matrix I = diag(Ixx, Iyy, Izz) [kg m^2], body frame, shape (3, 3)."""
        return np.diag([self.Ixx, self.Iyy, self.Izz])

    @property
    def inertia_diag(self) -> np.ndarray:
        """(Ixx, Iyy, Izz) [kg m^2], shape (3,)."""
        return np.array([self.Ixx, self.Iyy, self.Izz])

    @property
    def hover_thrust(self) -> float:
        """Total thrust that balances gravity, u = m g [N]."""
        return self.mass * self.g

    @property
    def rotor_positions(self) -> np.ndarray:
        """Rotor positions in the body frame [m], shape (4, 3): 1 at +x, 2 at -y, 3 at -x, 4 at +y."""
        l = self.arm_length
        return np.array([[l, 0, 0], [0, -l, 0], [-l, 0, 0], [0, l, 0]], dtype=float)

    @property
    def rotor_yaw_signs(self) -> np.ndarray:
        """Sign of each rotor's reaction torque about body z: -1 for rotors 1 and 3, +1 for 2 and 4."""
        return np.array([-1.0, 1.0, -1.0, 1.0])

    @property
    def mixer(self) -> np.ndarray:
        """Eq. (1) matrix M (4, 4): rotor forces [N] -> (u [N], tau_x, tau_y, tau_z [N m])."""
        return self._mixer

    @property
    def mixer_inverse(self) -> np.ndarray:
        """M^-1 (4, 4): (u, tau) -> rotor forces."""
        return self._mixer_inv

    def wrench(self, rotor_forces: np.ndarray) -> np.ndarray:
        """Eq. (1): rotor forces (..., 4) [N] -> (u, tau_x, tau_y, tau_z) (..., 4), body frame."""
        return np.asarray(rotor_forces) @ self._mixer.T

    def rotor_forces(self, thrust: np.ndarray, torque_body: np.ndarray) -> np.ndarray:
        """Inverse of eq. (1): thrust u (...) [N] and body torque (..., 3) [N m] -> forces (..., 4) [N]."""
        wrench = np.concatenate([np.asarray(thrust)[..., None], np.asarray(torque_body)], axis=-1)
        return wrench @ self._mixer_inv.T


PAPER_PARAMS = QuadParams()
"""Table 1 of the paper."""

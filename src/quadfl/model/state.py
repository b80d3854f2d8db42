"""Typed containers for the vehicle state."""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

__all__ = ["QuadState"]


@dataclass(frozen=True)
class QuadState:
    """Measured rigid-body state in the paper's coordinates; each field has shape (..., 3).

    Attributes
    ----------
    position : p_W, centre of mass in the world frame [m].
    velocity : p_W', world-frame velocity [m/s].
    attitude : alpha = (phi, theta, psi), XYZ Euler angles [rad], yaw continuous in time.
    attitude_rate : alpha' [rad/s] (not the body angular velocity: omega_B = J(alpha) alpha').
    rotation : R_WB (..., 3, 3), body -> world (the columns are the body axes in the world frame).
    quaternion : (..., 4) unit quaternion (w, x, y, z) of R_WB, body -> world (MuJoCo's convention).
    body_rate : omega_B (..., 3) [rad/s], the angular velocity in the body frame (a gyro's reading).

    The last three are not constructor arguments: they follow from the Euler angles and rates on
    first use, unless :meth:`measured` gave them (the MuJoCo plant passes the free joint's
    quaternion and omega_B, exact where the Euler angles are singular, cos theta = 0).
    """

    position: np.ndarray
    velocity: np.ndarray
    attitude: np.ndarray
    attitude_rate: np.ndarray
    rotation: np.ndarray = field(init=False, repr=False, compare=False)
    quaternion: np.ndarray = field(init=False, repr=False, compare=False)
    body_rate: np.ndarray = field(init=False, repr=False, compare=False)

    def __getattr__(self, name: str) -> np.ndarray:
        # rotation, quaternion, body_rate: computed from the Euler angles on first use, unless given
        # by :meth:`measured`. (Only called when normal lookup fails.)
        if name not in ("rotation", "quaternion", "body_rate"):
            raise AttributeError(name)
        a = np.asarray(self.attitude, dtype=float)
        ad = np.asarray(self.attitude_rate, dtype=float)
        if a.shape == (3,) and ad.shape == (3,):
            R, q, w = _attitude_scalar(*a.tolist(), *ad.tolist())
        else:
            # The same formulas element by element (numpy's sin/cos are libm's, bit for bit), so row i
            # of a batch equals the single state's fields exactly.
            a, ad = np.broadcast_arrays(a, ad)
            R, q, w = _attitude_arrays(*np.moveaxis(a, -1, 0), *np.moveaxis(ad, -1, 0))
        for key, value in (("rotation", R), ("quaternion", q), ("body_rate", w)):
            if key not in self.__dict__:
                object.__setattr__(self, key, value)
        return self.__dict__[name]

    @classmethod
    def measured(
        cls,
        position: np.ndarray,
        velocity: np.ndarray,
        attitude: np.ndarray,
        attitude_rate: np.ndarray,
        *,
        rotation: np.ndarray | None = None,
        quaternion: np.ndarray | None = None,
        body_rate: np.ndarray | None = None,
    ) -> QuadState:
        """A state with the sensor-side fields given (the others are derived on first use)."""
        state = cls(position, velocity, attitude, attitude_rate)
        for key, value in (("rotation", rotation), ("quaternion", quaternion), ("body_rate", body_rate)):
            if value is not None:
                object.__setattr__(state, key, value)
        return state

    def as_vector(self) -> np.ndarray:
        """x = (p, p', alpha, alpha'), shape (..., 12)."""
        return np.concatenate([self.position, self.velocity, self.attitude, self.attitude_rate], axis=-1)

    @classmethod
    def from_vector(cls, x: np.ndarray) -> QuadState:
        x = np.asarray(x, dtype=float)
        return cls(x[..., 0:3], x[..., 3:6], x[..., 6:9], x[..., 9:12])


def _attitude_scalar(
    phi: float, theta: float, psi: float, dphi: float, dtheta: float, dpsi: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """R_WB = Rx(phi) Ry(theta) Rz(psi), its quaternion (w >= 0) and omega_B = J(alpha) alpha' of one
    vehicle, on floats (kinematics.rotation_matrix, quat_from_euler and eq. (2), written out)."""
    sf, cf, st, ct, sp, cp = (
        math.sin(phi),
        math.cos(phi),
        math.sin(theta),
        math.cos(theta),
        math.sin(psi),
        math.cos(psi),
    )
    R = np.array(
        [
            [cp * ct, -sp * ct, st],
            [sp * cf + cp * st * sf, cp * cf - sp * st * sf, -ct * sf],
            [sp * sf - cp * st * cf, sf * cp + sp * st * cf, ct * cf],
        ]
    )
    w = np.array([cp * ct * dphi + sp * dtheta, -ct * sp * dphi + cp * dtheta, st * dphi + dpsi])
    hcf, hsf, hct, hst = math.cos(0.5 * phi), math.sin(0.5 * phi), math.cos(0.5 * theta), math.sin(0.5 * theta)
    hcp, hsp = math.cos(0.5 * psi), math.sin(0.5 * psi)
    q = np.array(
        [
            hcf * hct * hcp - hsf * hst * hsp,
            hsf * hct * hcp + hcf * hst * hsp,
            hcf * hst * hcp - hsf * hct * hsp,
            hcf * hct * hsp + hsf * hst * hcp,
        ]
    )
    return R, (-q if q[0] < 0 else q), w


def _attitude_arrays(
    phi: np.ndarray, theta: np.ndarray, psi: np.ndarray, dphi: np.ndarray, dtheta: np.ndarray, dpsi: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """:func:`_attitude_scalar` on arrays of shape (...): R (..., 3, 3), q (..., 4), omega_B (..., 3)."""
    sf, cf, st, ct, sp, cp = np.sin(phi), np.cos(phi), np.sin(theta), np.cos(theta), np.sin(psi), np.cos(psi)
    R = np.stack(
        [
            np.stack([cp * ct, -sp * ct, st], -1),
            np.stack([sp * cf + cp * st * sf, cp * cf - sp * st * sf, -ct * sf], -1),
            np.stack([sp * sf - cp * st * cf, sf * cp + sp * st * cf, ct * cf], -1),
        ],
        -2,
    )
    w = np.stack([cp * ct * dphi + sp * dtheta, -ct * sp * dphi + cp * dtheta, st * dphi + dpsi], -1)
    hcf, hsf, hct, hst = np.cos(0.5 * phi), np.sin(0.5 * phi), np.cos(0.5 * theta), np.sin(0.5 * theta)
    hcp, hsp = np.cos(0.5 * psi), np.sin(0.5 * psi)
    q = np.stack(
        [
            hcf * hct * hcp - hsf * hst * hsp,
            hsf * hct * hcp + hcf * hst * hsp,
            hcf * hst * hcp - hsf * hct * hsp,
            hcf * hct * hsp + hsf * hst * hcp,
        ],
        -1,
    )
    return R, np.where(q[..., :1] < 0, -q, q), w

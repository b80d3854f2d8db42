"""Typed containers for the vehicle state."""

from __future__ import annotations

from dataclasses import dataclass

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
    """

    position: np.ndarray
    velocity: np.ndarray
    attitude: np.ndarray
    attitude_rate: np.ndarray

    def as_vector(self) -> np.ndarray:
        """x = (p, p', alpha, alpha'), shape (..., 12)."""
        return np.concatenate([self.position, self.velocity, self.attitude, self.attitude_rate], axis=-1)

    @classmethod
    def from_vector(cls, x: np.ndarray) -> "QuadState":
        x = np.asarray(x, dtype=float)
        return cls(x[..., 0:3], x[..., 3:6], x[..., 6:9], x[..., 9:12])

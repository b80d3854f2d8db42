"""The paper's design with the small-angle thrust model (the approximation the paper says it avoids).

R k ~ (theta, -phi, 1) and H ~ H(0) around hover, as in Lee et al. (2009); the same dynamic
extension, eq. (7) and gains. It is the paper's law with ``thrust_model="small-angle"``
(:func:`quadfl.control.paper.feedback_linearization_law`), not a copy of it.

This wrapper is deliberately not a :class:`~quadfl.control.paper.FeedbackLinearizationController`
subclass: the runner's continuous analytic mode integrates the exact law for those, so this one
always runs sampled and held (as on MuJoCo).
"""

from __future__ import annotations

from quadfl.control.gains import Gains
from quadfl.control.paper import ControlOutput, FeedbackLinearizationController
from quadfl.model.params import QuadParams
from quadfl.model.state import QuadState
from quadfl.trajectory.reference import ReferenceSample

__all__ = ["SmallAngleFeedbackLinearization"]


class SmallAngleFeedbackLinearization:
    """Small-angle feedback linearization (one vehicle or a batch, like the paper's controller)."""

    name = "small-angle"

    def __init__(self, params: QuadParams, gains: Gains, batch_shape: tuple[int, ...] = ()):
        self._inner = FeedbackLinearizationController(gains, params, batch_shape, thrust_model="small-angle")
        self.params, self.gains = params, gains

    def reset(self) -> None:
        self._inner.reset()

    def step(self, t: float, state: QuadState, ref: ReferenceSample, dt: float) -> ControlOutput:
        return self._inner.step(t, state, ref, dt)

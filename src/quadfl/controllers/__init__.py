"""Controllers to compare: the paper's law and three baselines, plus users' own classes.

Each entry of :data:`REGISTRY` is a factory ``(params, gains) -> Controller``:

* ``paper``: the paper's feedback linearization (:class:`quadfl.controller.FeedbackLinearizationController`);
* ``small-angle``: the same design with R k ~ (theta, -phi, 1), H ~ H(0) (:mod:`.small_angle`);
* ``se3``: Lee, Leok & McClamroch (2010) geometric control (:mod:`.se3`);
* ``pid``: cascaded PID (:mod:`.pid`).

:func:`resolve_controller` accepts a registry name or ``FILE.py:CLASS`` (see :mod:`.loader`).
"""

from __future__ import annotations

from typing import Callable

from ..control_api import Controller
from ..controller import FeedbackLinearizationController
from ..gains import Gains
from ..params import QuadParams
from .loader import CheckedController, ControllerError, instantiate, load_controller_class
from .pid import CascadedPID
from .se3 import GeometricController
from .small_angle import SmallAngleFeedbackLinearization

__all__ = [
    "REGISTRY",
    "DEFAULT_CONTROLLERS",
    "make_controller",
    "resolve_controller",
    "controller_label",
    "ControllerError",
    "CheckedController",
    "GeometricController",
    "CascadedPID",
    "SmallAngleFeedbackLinearization",
]


def _paper(params: QuadParams, gains: Gains) -> Controller:
    ctrl = FeedbackLinearizationController(gains, params)
    return ctrl


REGISTRY: dict[str, Callable[[QuadParams, Gains], Controller]] = {
    "paper": _paper,
    "small-angle": lambda params, gains: SmallAngleFeedbackLinearization(params, gains),
    "se3": lambda params, gains: GeometricController(params, gains),
    "pid": lambda params, gains: CascadedPID(params, gains),
}

DEFAULT_CONTROLLERS = tuple(REGISTRY)


def make_controller(name: str, params: QuadParams, gains: Gains) -> Controller:
    """A built-in controller by registry name."""
    if name not in REGISTRY:
        raise ControllerError(f"unknown controller {name!r}; choose one of {', '.join(REGISTRY)} or FILE.py:CLASS")
    return REGISTRY[name](params, gains)


def controller_label(spec: str) -> str:
    """Short label of a controller spec: the registry name, or the class name of FILE.py:CLASS."""
    return spec if spec in REGISTRY else spec.rpartition(":")[2] or spec


def resolve_controller(spec: str, params: QuadParams, gains: Gains, option: str = "--controller") -> Controller:
    """A registry name (``paper``, ``small-angle``, ``se3``, ``pid``) or ``FILE.py:CLASS``."""
    if spec in REGISTRY:
        return make_controller(spec, params, gains)
    if ":" not in spec:
        raise ControllerError(f"{option}: unknown controller {spec!r}; choose one of {', '.join(REGISTRY)} or FILE.py:CLASS")
    cls = load_controller_class(spec, option)
    return CheckedController(instantiate(cls, params, gains, f"{option} {spec}"), label=cls.__name__)

"""Controllers to compare: the paper's law and three baselines, plus users' own classes.

Each entry of :data:`REGISTRY` is a factory ``(params, gains) -> Controller``:

* ``paper``: the paper's feedback linearization (:class:`quadfl.control.paper.FeedbackLinearizationController`);
* ``small-angle``: the same design with R k ~ (theta, -phi, 1), H ~ H(0) (:mod:`.small_angle`);
* ``se3``: Lee, Leok & McClamroch (2010) geometric control (:mod:`.se3`);
* ``pid``: cascaded PID (:mod:`.pid`).

:func:`resolve_controller` accepts a registry name or ``FILE.py:CLASS`` (see :mod:`.loader`) and keyword
options for the constructor; :func:`scenario_controller` builds the one a scenario names (``[controller]``,
or the command line's ``--controller`` and ``--controller-option``).

The package also holds the controller interface (:mod:`.api`), the gains of Table 2 (:mod:`.gains`) and
the flatness of the paper's model behind ``quadfl check`` (:mod:`.flatness`). It imports
:mod:`quadfl.trajectory`, :mod:`quadfl.model` and the base modules only.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from typing import Any

from quadfl.control.api import Controller
from quadfl.control.gains import Gains
from quadfl.control.loader import CheckedController, ControllerError, instantiate, load_controller_class
from quadfl.control.paper import FeedbackLinearizationController
from quadfl.control.pid import CascadedPID
from quadfl.control.policy import is_policy_spec
from quadfl.control.se3 import GeometricController
from quadfl.control.small_angle import SmallAngleFeedbackLinearization
from quadfl.model.params import QuadParams

__all__ = [
    "REGISTRY",
    "DEFAULT_CONTROLLERS",
    "make_controller",
    "resolve_controller",
    "scenario_controller",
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


_BUILTIN_CLASSES: dict[str, type] = {
    "paper": FeedbackLinearizationController,
    "small-angle": SmallAngleFeedbackLinearization,
    "se3": GeometricController,
    "pid": CascadedPID,
}
_NOT_OPTIONS = ("batch_shape",)  # constructor arguments that are the runner's, not a user's


def make_controller(
    name: str,
    params: QuadParams,
    gains: Gains,
    options: Mapping[str, Any] | None = None,
    *,
    sources: Mapping[str, str] | None = None,
) -> Controller:
    """A built-in controller by registry name; ``options`` are keyword arguments of its class's
    constructor (e.g. ``pid``'s ``integral_limit``, ``paper``'s ``thrust_model``)."""
    if name not in REGISTRY:
        raise ControllerError(f"unknown controller {name!r}; choose one of {', '.join(REGISTRY)} or FILE.py:CLASS")
    if not options:
        return REGISTRY[name](params, gains)
    sources = dict(sources or {})
    for key in options:
        if key in _NOT_OPTIONS:
            raise ControllerError(f"{sources.get(key, 'option ' + key)}: {key} is set by the runner, not an option")
    return instantiate(_BUILTIN_CLASSES[name], params, gains, f"controller {name}", options, sources=sources)


def controller_label(spec: str) -> str:
    """Short label of a controller spec: the registry name, the class name of FILE.py:CLASS, or
    ``KIND:FILE`` (the file's name) of a policy."""
    if is_policy_spec(spec):
        kind, _, path = spec.partition(":")
        return f"{kind}:{path.replace(chr(92), '/').rpartition('/')[2]}"
    return spec if spec in REGISTRY else spec.rpartition(":")[2] or spec


def resolve_controller(
    spec: str,
    params: QuadParams,
    gains: Gains,
    option: str = "--controller",
    options: Mapping[str, Any] | None = None,
    *,
    gains_given: bool = True,
    sources: Mapping[str, str] | None = None,
) -> Controller:
    """A registry name (``paper``, ``small-angle``, ``se3``, ``pid``) or ``FILE.py:CLASS``, built with
    keyword arguments ``options`` (``sources`` names, per option, the key or flag that gave it).

    ``gains_given=False`` (a scenario without ``gains``): a built-in, or a class whose constructor requires
    ``gains``, is refused with one line; a class that takes none (or has a default) is built without."""
    if spec in REGISTRY:
        if not gains_given:
            raise ControllerError(
                f"gains: missing key in the scenario; controller {spec!r} uses it: give gains = "
                '"CG1", "CG2" or a [gains] table'
            )
        return make_controller(spec, params, gains, options, sources=sources)
    if is_policy_spec(spec):  # policy:FILE.zip, onnx:FILE.onnx, torchscript:FILE.pt (quadfl.control.policy)
        from quadfl.control.policy import load_policy

        return load_policy(spec, params, gains, options, option=option)
    if ":" not in spec:
        raise ControllerError(
            f"{option}: unknown controller {spec!r}; choose one of {', '.join(REGISTRY)} or FILE.py:CLASS"
        )
    cls = load_controller_class(spec, option)
    return CheckedController(
        instantiate(cls, params, gains, f"{option} {spec}", options, gains_given=gains_given, sources=sources),
        label=cls.__name__,
    )


def scenario_controller(
    scenario, spec: str | None = None, cli_options: Mapping[str, Any] | None = None, option: str = "--controller"
) -> Controller | None:
    """The controller that flies ``scenario``, or None for the paper's law with the scenario's gains (the
    runners build it themselves).

    ``spec`` (the command line's ``--controller``) replaces the scenario's ``[controller] name``; the
    scenario's ``[controller] options`` apply only to the scenario's own controller, and
    ``cli_options`` (``--controller-option``) update them. Controllers are built for the scenario's
    ``[vehicle]``.
    """
    own = scenario.controller
    name = spec or own
    options: dict[str, Any] = {}
    sources: dict[str, str] = {}
    if name == own or spec is None:
        options.update(scenario.controller_options)
        sources.update({k: f"controller.options.{k}" for k in scenario.controller_options})
    for k, v in (cli_options or {}).items():
        options[k] = v
        sources[k] = f"--controller-option {k}"
    if name is None:
        if not options:
            if not scenario.gains_given:  # parse_scenario refuses this; a Scenario built in code may not
                raise ControllerError(
                    "gains: missing key in the scenario; the paper's law (the default controller) uses it"
                )
            return None
        name = "paper"
    return resolve_controller(
        name,
        scenario.vehicle.params,
        scenario.gains,
        option=option if spec else "controller.name",
        options=options,
        gains_given=scenario.gains_given,
        sources=sources,
    )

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

import sys
from collections.abc import Callable, Mapping
from typing import TYPE_CHECKING, Any

from quadfl._lazy import lazy_exports as _lazy_exports

if TYPE_CHECKING:
    from quadfl.control.api import Controller
    from quadfl.control.gains import Gains
    from quadfl.control.loader import CheckedController, ControllerError
    from quadfl.control.pid import CascadedPID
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
    "check_flown",
    "ControllerError",
    "CheckedController",
    "GeometricController",
    "CascadedPID",
    "SmallAngleFeedbackLinearization",
]

_HOMES = {
    "Controller": "quadfl.control.api",
    "Gains": "quadfl.control.gains",
    "QuadParams": "quadfl.model.params",
    "CheckedController": "quadfl.control.loader",
    "ControllerError": "quadfl.control.loader",
    "instantiate": "quadfl.control.loader",
    "load_controller_class": "quadfl.control.loader",
    "FeedbackLinearizationController": "quadfl.control.paper",
    "CascadedPID": "quadfl.control.pid",
    "GeometricController": "quadfl.control.se3",
    "SmallAngleFeedbackLinearization": "quadfl.control.small_angle",
    "is_policy_spec": "quadfl.control.policy",
}
"""The classes and helpers this package re-exports, each imported from its home module on first use
(PEP 562): a run of the paper's law loads neither the baselines, nor the loader of users' classes, nor
the learned policies (and their ONNX or PyTorch readers)."""


__getattr__, __dir__ = _lazy_exports(__name__, globals(), _HOMES)  # each public name from its home on first use


def _paper(params: QuadParams, gains: Gains) -> Controller:
    from quadfl.control.paper import FeedbackLinearizationController

    return FeedbackLinearizationController(gains, params)


def _small_angle(params: QuadParams, gains: Gains) -> Controller:
    from quadfl.control.small_angle import SmallAngleFeedbackLinearization

    return SmallAngleFeedbackLinearization(params, gains)


def _se3(params: QuadParams, gains: Gains) -> Controller:
    from quadfl.control.se3 import GeometricController

    return GeometricController(params, gains)


def _pid(params: QuadParams, gains: Gains) -> Controller:
    from quadfl.control.pid import CascadedPID

    return CascadedPID(params, gains)


REGISTRY: dict[str, Callable[[QuadParams, Gains], Controller]] = {
    "paper": _paper,
    "small-angle": _small_angle,
    "se3": _se3,
    "pid": _pid,
}

DEFAULT_CONTROLLERS = tuple(REGISTRY)


def _builtin_class(name: str) -> type:
    """The class of the built-in controller ``name`` (a :data:`REGISTRY` key), imported now."""
    import importlib

    module, cls = {
        "paper": ("quadfl.control.paper", "FeedbackLinearizationController"),
        "small-angle": ("quadfl.control.small_angle", "SmallAngleFeedbackLinearization"),
        "se3": ("quadfl.control.se3", "GeometricController"),
        "pid": ("quadfl.control.pid", "CascadedPID"),
    }[name]
    return getattr(importlib.import_module(module), cls)


_NOT_OPTIONS = ("batch_shape",)  # constructor arguments that are the runner's, not a user's


def check_flown(controller, scenario) -> None:
    """Refuse (one line naming the field) a learned policy whose contract is not the scenario's
    (:func:`quadfl.control.policy.check_flown`). A policy controller exists only once its module is
    imported: while it is not, there is nothing to check and nothing is imported."""
    policy = sys.modules.get("quadfl.control.policy")
    if policy is not None:
        policy.check_flown(controller, scenario)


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
    from quadfl.control.loader import ControllerError, instantiate

    if name not in REGISTRY:
        raise ControllerError(f"unknown controller {name!r}; choose one of {', '.join(REGISTRY)} or FILE.py:CLASS")
    if not options:
        return REGISTRY[name](params, gains)
    sources = dict(sources or {})
    for key in options:
        if key in _NOT_OPTIONS:
            raise ControllerError(f"{sources.get(key, 'option ' + key)}: {key} is set by the runner, not an option")
    return instantiate(_builtin_class(name), params, gains, f"controller {name}", options, sources=sources)


def controller_label(spec: str) -> str:
    """Short label of a controller spec: the registry name, the class name of FILE.py:CLASS, or
    ``KIND:FILE`` (the file's name) of a policy."""
    if spec in REGISTRY:
        return spec
    from quadfl.control.policy import is_policy_spec

    if is_policy_spec(spec):
        kind, _, path = spec.partition(":")
        return f"{kind}:{path.replace(chr(92), '/').rpartition('/')[2]}"
    return spec.rpartition(":")[2] or spec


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
    from quadfl.control.loader import CheckedController, ControllerError, instantiate, load_controller_class

    if spec in REGISTRY:
        if not gains_given:
            raise ControllerError(
                f"gains: missing key in the scenario; controller {spec!r} uses it: give gains = "
                '"CG1", "CG2" or a [gains] table'
            )
        return make_controller(spec, params, gains, options, sources=sources)
    from quadfl.control.policy import is_policy_spec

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
                from quadfl.control.loader import ControllerError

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

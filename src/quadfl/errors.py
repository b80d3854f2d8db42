"""Exception types. Every error a user can cause derives from :class:`QuadflError`;
the CLI prints its message as one line and exits non-zero, without a traceback."""

from __future__ import annotations

from collections.abc import Iterable


class QuadflError(Exception):
    """Base class of all errors quadfl reports to a user."""


class ScenarioError(QuadflError):
    """A scenario file or option is invalid. The message names the offending key."""


class VehicleError(ScenarioError, ValueError):
    """A vehicle's numbers are invalid (:class:`~quadfl.model.params.QuadParams` validation, an imported
    MJCF). ``key`` is the offending parameter (``"mass"``, ``"inertia"``, ...), which the message
    starts with; also a ValueError, which callers of QuadParams caught before."""

    def __init__(self, message: str, key: str = ""):
        super().__init__(message)
        self.key = key


class ReferenceError_(QuadflError):
    """A reference expression does not parse or is not smooth. The message names the axis."""


class SingularityError(QuadflError):
    """The control law met a singularity (u -> 0 or cos(theta) -> 0).

    The message contains the word "singular", the time and the state.
    """

    def __init__(self, message: str, t: float | None = None):
        super().__init__(message)
        self.t = t


class DivergenceError(QuadflError):
    """The simulated state became non-finite."""

    def __init__(self, message: str, t: float | None = None):
        super().__init__(message)
        self.t = t


class LogError(QuadflError):
    """A file is not a quadfl log, or a log cannot be written."""


def did_you_mean(name: str, choices: Iterable[str], what: str = "") -> str:
    """A short hint for an unknown ``name``: the nearest valid names (difflib), else all of them.

    Returns e.g. ``"did you mean 'plant.mass'?"`` or ``"valid: a, b, c"``; ``what`` prefixes the
    list ("valid keys: ...").
    """
    import difflib

    choices = sorted(str(c) for c in choices)
    close = difflib.get_close_matches(str(name), choices, n=3, cutoff=0.6)
    if close:
        return "did you mean " + " or ".join(repr(c) for c in close) + "?"
    listed = ", ".join(choices)
    if len(listed) > 400:  # a long list (batch parameters): by family, so the line stays short
        families: dict[str, int] = {}
        for c in choices:
            head = c.split(".", 1)[0] + (".*" if "." in c else "")
            families[head] = families.get(head, 0) + 1
        listed = ", ".join(f"{h} ({n})" if n > 1 else h for h, n in families.items())
    return f"valid{(' ' + what) if what else ''}: {listed}"

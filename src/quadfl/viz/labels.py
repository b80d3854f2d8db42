"""Labels of runs from their logs' metadata: what tells several runs apart (one home for plots and videos).

Metadata is read defensively (a hand-made or hostile log may hold anything): every lookup goes
through :func:`_get` or checks for a mapping, and unknown shapes fall back to their ``repr``.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import numpy as np

from quadfl.log import SimLog

__all__ = ["PAPER_LAW", "run_label", "run_labels"]

PRIMARY = ("controller", "gains", "vehicle", "plant")
"""What labels name first; scenario, engine, step, limits and realism only where none of these differs."""
MAX_LABEL = 60
"""Characters of one metadata value in a label."""

PAPER_LAW = "feedback-linearization"


def _gains_name(md: Mapping) -> str | None:
    gains = md.get("gains")
    name = gains.get("name") if isinstance(gains, Mapping) else None
    return str(name) if name else None


def _vehicle_name(md: Mapping, key: str = "vehicle") -> str | None:
    v = md.get(key)
    return str(v.get("name")) if isinstance(v, Mapping) and v.get("name") else None


def _short(text: object, limit: int = MAX_LABEL) -> str:
    """``text`` on one line, at most ``limit`` characters (metadata strings may be anything)."""
    s = " ".join(str(text).split())
    return s if len(s) <= limit else s[: limit - 1] + "\u2026"


def run_label(md: Mapping) -> str:
    """A run's legend label from its metadata: the controller (unless the paper's law), its gains
    (where the metadata names them), the vehicle (unless the paper's) and a mismatched plant:
    'CG1' (the paper's runs, as the paper labels them), 'CG1, crazyflie', 'se3 CG1, iris'."""
    if not isinstance(md, Mapping):
        return ""
    ctrl = md.get("controller")
    head = " ".join(x for x in ((str(ctrl) if ctrl and ctrl != PAPER_LAW else None), _gains_name(md)) if x)
    parts = [head] if head else []
    vehicle = _vehicle_name(md)
    if vehicle and vehicle != "paper":
        parts.append(vehicle)
    plant = _vehicle_name(md, "plant_vehicle")
    if plant and plant != vehicle:
        parts.append(f"plant {plant}")
    return _short(", ".join(parts) or (str(ctrl) if ctrl else ""), 3 * MAX_LABEL)


def run_labels(logs: Sequence[SimLog]) -> list[str]:
    """Labels that tell ``logs`` apart by what differs between them: controller, gains, vehicle (its
    name, else its mass) and plant (:data:`PRIMARY`) where any of them differs, else scenario, engine,
    step, rotor limits and realism; e.g.
    ['paper', 'se3'] for two controllers on one scenario, ['crazyflie', 'iris'] for one controller on
    two vehicles, ['CG1', 'CG2'] for the paper's Sim 2, ['paper, CG1', 'se3, CG2']. Where the metadata
    do not differ, each log's :func:`run_label` numbered ('CG1 #1', 'CG1 #2'); '#i' is appended
    wherever labels would still repeat. One log: :func:`run_label`."""
    mds = [log.metadata if isinstance(log, SimLog) else log for log in logs]
    mds = [md if isinstance(md, Mapping) else {} for md in mds]
    if len(mds) == 1:
        return [run_label(mds[0]) or "run"]

    def vehicle(md, key="vehicle"):
        v = md.get(key)
        if not isinstance(v, Mapping):
            return None
        return (str(v.get("name")), repr(v.get("params")), v.get("sha256"))

    def vehicle_text(values, i, key):
        name, params, _ = values[i]
        same_name = sum(1 for v in values if v is not None and v[0] == name) > 1
        if same_name:  # two vehicles of one name (two custom tables): their mass tells them apart
            mass = _get(mds[i], key, "params", "mass")
            return f"{name} {mass:.4g} kg" if isinstance(mass, (int, float)) else name
        return name

    fields = [
        ("scenario", lambda md: md.get("scenario"), lambda v, i: str(v[i])),
        ("controller", lambda md: md.get("controller"), lambda v, i: str(v[i])),
        ("gains", _gains_name, lambda v, i: str(v[i]) if v[i] else "no gains"),
        ("vehicle", vehicle, lambda v, i: vehicle_text(v, i, "vehicle") if v[i] else "paper"),
        (
            "plant",
            lambda md: vehicle(md, "plant_vehicle"),
            lambda v, i: f"plant {vehicle_text(v, i, 'plant_vehicle')}" if v[i] else "no plant mismatch",
        ),
        ("engine", lambda md: md.get("engine"), lambda v, i: str(v[i])),
        (
            "dt",
            lambda md: md.get("dt"),
            lambda v, i: f"dt {v[i]:g} s" if isinstance(v[i], (int, float)) else f"dt {v[i]}",
        ),
        ("limits", lambda md: repr(_get(md, "realism", "rotor_limits")), lambda v, i: _limits_label(mds[i])),
        ("realism", _realism_items, lambda v, i: _realism_label(v, i)),
    ]
    texts: dict[str, list[str]] = {}  # key -> each run's text, for the keys in which runs differ
    for key, get, text in fields:
        values = [get(md) for md in mds]
        if key == "limits" and {"vehicle", "plant"} & texts.keys():
            continue  # the vehicles' own limits differ with them
        if len({repr(v) for v in values}) > 1:
            texts[key] = [text(values, i) for i in range(len(mds))]
    # What a reader compares first: controller, gains, vehicle, plant; the rest only if none differs.
    keys = [k for k in texts if k in PRIMARY] or list(texts)
    parts = [[texts[k][i] for k in keys] for i in range(len(mds))]
    labels = [", ".join(p) or run_label(md) or "run" for p, md in zip(parts, mds)]
    counts: dict[str, int] = {}
    for label in labels:
        counts[label] = counts.get(label, 0) + 1
    labels = [_short(label, 3 * MAX_LABEL) for label in labels]
    return [f"{label} #{i + 1}" if counts[label] > 1 else label for i, label in enumerate(labels)]


def _get(md, *keys):
    """``md[k1][k2]...`` where each level is a mapping, else None (a hand-made or hostile log)."""
    for key in keys:
        if not isinstance(md, Mapping):
            return None
        md = md.get(key)
    return md


def _limits_label(md: Mapping) -> str:
    lim = _get(md, "realism", "rotor_limits")
    if lim is None:
        return "no rotor limits"
    try:
        arr = np.broadcast_to(np.asarray(lim, float), (4, 2))
    except (TypeError, ValueError):
        return f"rotor limits {lim!r}"
    return f"rotor limits [{arr[0, 0]:.3g}, {arr[0, 1]:.3g}] N" if np.all(arr == arr[0]) else "own rotor limits"


def _realism_items(md: Mapping) -> tuple:
    """The realism toggles of a run but its rotor limits (labelled on their own)."""
    from quadfl.scenario.realism import Realism

    r = dict(Realism().as_dict())  # a log without realism metadata ran with the defaults
    if isinstance(md.get("realism"), Mapping):
        r.update(md["realism"])
    return tuple(sorted((k, repr(v)) for k, v in r.items() if k != "rotor_limits"))


def _realism_label(values: list, i: int) -> str:
    """The realism toggles in which run ``i`` differs from the others: 'rotor_lag 0.02, drag 0.1'."""
    mine = dict(values[i])
    keys = sorted({k for v in values for k, _ in v if any(dict(w).get(k) != mine.get(k) for w in values)})
    return ", ".join(f"{k} {mine.get(k)}" for k in keys) or "realism"

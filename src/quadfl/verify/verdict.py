"""The verdict of a campaign: ``verdict.json``, ``verdict.md``, ``verdict.html``, JUnit XML and the
counterexamples, from a :class:`quadfl.verify.search.CampaignResult`.

One *finding* per requirement x scenario x controller: PASS when the worst robustness found is finite
and >= 0 (the search's rule, :func:`quadfl.verify.monitor.passes`: 0 is a pass; a failed simulation
is −inf, a formula undefined on a sample NaN, and neither passes). The robustness is in the SI units
of the predicate that decides it (:func:`predicate_unit`): the one unit of the signals it reads
(:data:`quadfl.verify.signals.SIGNALS`), when its terms only add, subtract and scale signals of that
unit by constants; otherwise no unit is claimed (``null`` in the JSON). The verdict's text shows it
in the unit the formula wrote its constants in (:func:`display_unit`: ``e_p <= 5 cm`` in cm,
``tilt <= 60 deg`` in deg), to 4 significant digits, beside the predicate as the formula wrote it;
``verdict.json`` keeps the exact SI value (``robustness``) and the shown one (``display``).

A failed finding's worst case is written as a standalone scenario file,
``counterexample-<requirement>-<scenario>-<controller>.toml`` (:func:`counterexample_name`; its
``name`` is the same text), the scenario's own TOML data with the worst parameters folded in
(``initial.*`` into ``[initial]``, ``realism.*`` into ``[realism]``, ``plant.*`` into ``[plant]``),
the campaign's ``duration``/``dt``, its controller and its ``[[requirement]]`` tables. Paths in it
(a ``FILE.py:CLASS`` controller, an MJCF file) are absolute, so ``quadfl run`` on it reproduces the
run from any folder. Floats are written with ``repr``, so they read back as the same doubles, and the
file is parsed back before it is kept to check that it makes exactly the batch's simulation;
``quadfl run`` on it prints the same robustness bit for bit.

A recorded flight's finding (:mod:`quadfl.verify.recorded`: method ``recorded``, controller
``recorded``, the flight's label in the scenario column) has no counterexample file, since nothing
can rerun a recorded flight: its row points at the flight's file instead, and ``verdict.json`` holds
the file and its SHA-256 (``flight``). Where a campaign has both simulations and flights,
``verdict.md`` and ``verdict.html`` add a side-by-side table: one row per requirement, one column per
scenario x controller and per flight.

Functions
---------
write_verdict(result, out_dir) -> list[Path]
write_junit(result, path) -> Path
verdict_data(result) -> dict (the content of verdict.json)
evaluate_log(requirements, log) -> list[(Requirement, robustness, Witness)]
predicate_unit(predicate) -> str | None
dumps_toml(data) -> str
"""

from __future__ import annotations

import json
import math
import re
from collections.abc import Iterable, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from quadfl.errors import ScenarioError
from quadfl.verify.monitor import Witness, check_windows, explain, passes, robustness, robustness_trace
from quadfl.verify.signals import SIGNALS, log_signals
from quadfl.verify.stl import (
    UNITS,
    Abs,
    BinOp,
    Compare,
    Const,
    Neg,
    Requirement,
    Signal,
    Term,
    parse_requirement,
    signals_of,
    to_text,
)

__all__ = [
    "write_verdict",
    "write_junit",
    "verdict_data",
    "evaluate_log",
    "predicate_unit",
    "display_unit",
    "format_robustness",
    "robustness_text",
    "predicate_text",
    "simulations_text",
    "requirement_line",
    "counterexample_name",
    "check_requirements",
    "counterexample_data",
    "dumps_toml",
    "all_passed",
    "side_by_side",
]


# --- units and one run's requirements -----------------------------------------------------------
def _term_units(x: Term) -> set[str] | None:
    """The units of the signals term ``x`` reads, or None when they do not combine to one unit
    (a product or quotient of signals)."""
    if isinstance(x, Const):
        return set()
    if isinstance(x, Signal):
        return {SIGNALS[x.name].unit}
    if isinstance(x, Neg | Abs):
        return _term_units(x.arg)
    assert isinstance(x, BinOp)
    left, right = _term_units(x.left), _term_units(x.right)
    if left is None or right is None:
        return None
    if x.op in ("*", "/") and left and right:
        return None  # signal times signal: a unit of its own
    if x.op == "/" and right:
        return None  # constant / signal
    return left | right


def predicate_unit(predicate: Compare | None) -> str | None:
    """The unit of a predicate's robustness (right − left or left − right): the one unit of the
    signals it reads when its terms add, subtract, negate, abs and scale them by constants; None when
    it reads none, several units, or multiplies signals together (no unit claimed)."""
    if predicate is None:
        return None
    left, right = _term_units(predicate.left), _term_units(predicate.right)
    if left is None or right is None:
        return None
    units = left | right
    return next(iter(units)) if len(units) == 1 else None


def _const_units(x: Term) -> set[str]:
    """The units the constants of ``x`` were written in (``"cm"``), bare numbers left out."""
    if isinstance(x, Const):
        return {x.unit} if x.unit else set()
    if isinstance(x, Signal):
        return set()
    if isinstance(x, Neg | Abs):
        return _const_units(x.arg)
    return _const_units(x.left) | _const_units(x.right)


def display_unit(predicate: Compare | None) -> tuple[str | None, float]:
    """(unit, factor to SI) to show a predicate's robustness in: the one unit its constants were
    written in when it converts to the predicate's SI unit (``e_p <= 5 cm``: ("cm", 0.01)); else the SI
    unit (:func:`predicate_unit`; ``u >= 5``: ("N", 1.0)); (None, 1.0) when no unit is claimed."""
    si = predicate_unit(predicate)
    if predicate is None or si is None or si == "-":
        return None, 1.0
    written = {u for u in _const_units(predicate.left) | _const_units(predicate.right) if UNITS[u][1] == si}
    if len(written) == 1:
        unit = next(iter(written))
        return unit, UNITS[unit][0]
    return si, 1.0


def format_robustness(value: float, unit: str | None) -> str:
    """``+0.01230 m`` / ``-1.085 m``: the sign always shown, 4 significant digits, the unit if known;
    ``nan (undefined)`` for a NaN, ``+inf (no sample decided it)`` for +inf (not a pass)."""
    if not math.isfinite(value):
        text = "nan (undefined)" if math.isnan(value) else ("+inf (no sample decided it)" if value > 0 else "-inf")
    else:
        text = f"{value:+#.4g}".replace("e+0", "e+").replace("e-0", "e-")  # 4 digits shown: +1.000, +0.2000
        text = text[:-1] if text.endswith(".") else text
    return text if not unit or unit == "-" else f"{text} {unit}"


def robustness_text(value: float, predicate: Compare | None) -> str:
    """A robustness [SI] in the unit its deciding predicate's formula used, to 4 significant digits
    (``+1.591 cm``, ``+3.66 deg``, ``-2.167 m``)."""
    unit, factor = display_unit(predicate)
    return format_robustness(float(value) / factor if math.isfinite(value) else float(value), unit)


def predicate_text(predicate: Compare | None) -> str:
    """The predicate as the formula wrote it (``abs(e_z) <= 1 cm``), else written out in SI."""
    if predicate is None:
        return ""
    return predicate.source or to_text(predicate)


def _plural(n: int, word: str) -> str:
    return f"{n} {word}{'' if n == 1 else 's'}"


def simulations_text(finding) -> str:
    """What the simulation count of a finding is: ``1 simulation`` (nominal), ``60 simulations judged``,
    and, for a failure, at which simulation it was first violated and its worst found (1-based, in the
    order spent; every simulation of the scenario x controller is judged against every requirement)."""
    if getattr(finding, "flight", None) is not None:
        return "1 flight"
    n = int(finding.simulations)
    if n == 1:
        return _plural(1, "simulation")
    text = f"{n} simulations judged"
    own = getattr(finding, "search_simulations", None)
    if own is not None:
        text += f", {own} by its own search"
    first = finding.first_violation
    worst = getattr(finding, "worst_simulation", None)
    if not finding.passed and first is not None:
        text += f"; first violated at #{first}"
        if worst is not None and worst != first:
            text += f", worst at #{worst}"
    elif worst is not None:
        text += f"; worst at #{worst}"
    return text


def check_requirements(requirements: Iterable[Requirement], dt: float) -> None:
    """Refuse, before any run, a requirement whose windows hold no sample at the step ``dt`` [s]
    (:func:`quadfl.verify.monitor.check_windows`): one line naming it and the window."""
    for req in requirements:
        check_windows(req.tree, dt, req.name)


def _log_dt(log) -> float:
    t = log.arrays["t"]
    return float(log.metadata.get("dt", t[1] - t[0] if len(t) > 1 else 1.0))


def evaluate_log(
    requirements: Iterable[Requirement | tuple[str, str]], log
) -> list[tuple[Requirement, float, Witness]]:
    """Each requirement's robustness ρ(φ, 0) and :class:`Witness` on one run's log (``quadfl run``).

    ``requirements``: parsed :class:`Requirement` objects or raw ``(name, formula)`` pairs (a
    scenario's ``[[requirement]]`` tables), parsed here (one-line error for a bad one).
    """
    out = []
    dt = _log_dt(log)
    for req in requirements:
        r = req if isinstance(req, Requirement) else parse_requirement(*req)
        sig = log_signals(log, signals_of(r.tree))
        rho = float(robustness(r.tree, sig, dt)[0])
        out.append((r, rho, explain(r.tree, sig, dt)))
    return out


def requirement_line(req: Requirement, rho: float, witness: Witness) -> str:
    """One line of ``quadfl run``: the requirement, PASS/FAIL, its robustness exactly (``repr``, SI) and
    unit, the same in the formula's unit (4 significant digits), and where it is decided, on the
    predicate as written."""
    unit = predicate_unit(witness.predicate)
    verdict = "PASS" if passes(rho) else "FAIL"  # as the search judges: 0 passes; NaN and inf do not
    shown, _ = display_unit(witness.predicate)
    also = f" ({robustness_text(rho, witness.predicate)})" if shown and shown != unit and math.isfinite(rho) else ""
    undefined = " (undefined: a term of the formula is not finite)" if math.isnan(rho) else ""
    where = (
        f" at t = {witness.time:.6g} s on {predicate_text(witness.predicate)}" if witness.predicate is not None else ""
    )
    return f"  requirement {req.name}: {verdict} robustness {rho!r}{' ' + unit if unit else ''}{also}{undefined}{where}"


# --- the verdict data ---------------------------------------------------------------------------
def _json_float(x: float | None) -> float | str | None:
    """A float for JSON: finite as is (``repr``-exact), ``"inf"``/``"-inf"``/``"nan"`` otherwise."""
    if x is None:
        return None
    x = float(x)
    if math.isfinite(x):
        return x
    return "nan" if math.isnan(x) else ("inf" if x > 0 else "-inf")


def _requirement(result, name: str) -> Requirement | None:
    for r in result.campaign.requirements:
        if r.name == name:
            return r
    return None


def all_passed(result) -> bool:
    """Whether every finding passed (and at least one was made)."""
    return bool(result.findings) and all(f.passed for f in result.findings)


def _safe(text: str) -> str:
    return re.sub(r"[^A-Za-z0-9_.-]+", "_", str(text)).strip("._") or "x"


def _scenario_stem(label: str) -> str:
    name = Path(label).name
    return _safe(name[:-5] if name.endswith(".toml") else name)


def controller_label(ref: str) -> str:
    """A controller's short name: a registry name as is, ``/path/my_law.py:MyLaw`` as ``my_law.MyLaw``."""
    path, sep, cls = str(ref).rpartition(":")
    kind, _, file = str(ref).partition(":")
    if kind in ("policy", "onnx", "torchscript") and file:  # a learned policy: KIND:FILE (its name)
        return f"{kind}:{Path(file).name}"
    if sep and path.endswith(".py"):
        return f"{Path(path).stem}.{cls}"
    return str(ref)


def counterexample_name(result, finding, taken: set[str] | None = None) -> str:
    """``counterexample-<requirement>-<scenario>-<controller>.toml``: the requirement's name, the
    scenario's name in the campaign (a built-in's name, a file's stem) and the controller's
    (:func:`controller_label`), each cut to characters safe in a file name (others become ``_``) and
    to 60 of them. ``taken``: the names already written; a name that would repeat one (``a/b`` and
    ``a_b`` both give ``a_b``) gets ``-2``, ``-3``, ... before ``.toml``."""
    parts = (finding.requirement, _scenario_stem(finding.scenario), controller_label(finding.controller))
    stem = "counterexample-" + "-".join(_safe(p)[:60] for p in parts)
    name, k = stem + ".toml", 1
    while taken is not None and name.lower() in taken:  # case-insensitive file systems too
        k += 1
        name = f"{stem}-{k}.toml"
    if taken is not None:
        taken.add(name.lower())
    return name


def _finding_data(result, f, counterexample: str | None, note: str | None) -> dict[str, Any]:
    w = f.witness
    pred = w.predicate if w is not None else None
    unit = predicate_unit(pred)
    shown, factor = display_unit(pred)
    req = _requirement(result, f.requirement)
    violated = not f.passed
    value = float(f.robustness)
    data: dict[str, Any] = {
        "requirement": f.requirement,
        "formula": req.formula if req is not None else None,
        "scenario": f.scenario,
        "controller": f.controller,
        "verdict": "PASS" if f.passed else "FAIL",
        "robustness": _json_float(f.robustness),
        "robustness_text": robustness_text(value, pred),
        "unit": unit,
        "display": {
            "unit": shown,
            "value": _json_float(value / factor if math.isfinite(value) else value),
            "text": robustness_text(value, pred),
        },
        "unit_source": (
            f"the signals {', '.join(w.signals)} of the deciding predicate (quadfl.verify.signals)"
            if unit is not None and w is not None
            else "none claimed: the deciding predicate reads no signal, several units, or a product of signals"
        ),
        "witness": None
        if w is None or w.predicate is None
        else {
            "violated": violated,
            "time": _json_float(w.time),
            "index": int(w.index),
            "predicate": w.text,
            "predicate_as_written": predicate_text(w.predicate),
            "predicate_robustness": _json_float(w.predicate_value),
            "signals": list(w.signals),
        },
        "simulations": int(f.simulations),
        "simulations_text": simulations_text(f),
        "worst_simulation": getattr(f, "worst_simulation", None),
        "search_simulations": getattr(f, "search_simulations", None),
        "first_violation": None if f.first_violation is None else int(f.first_violation),
        "method": f.method,
        "seed": int(f.seed),
        "probability": None
        if f.probability is None
        else {
            "violation_rate": _json_float(f.probability[0]),
            "ci95": [_json_float(f.probability[1]), _json_float(f.probability[2])],
            "interval": "Clopper-Pearson",
        },
        "worst_parameters": {k: _json_float(v) for k, v in (f.worst_parameters or {}).items()},
        "counterexample": counterexample,
        "worst_status": getattr(f, "worst_status", "completed"),
        "worst_message": getattr(f, "worst_message", ""),
    }
    if note:
        data["counterexample_note"] = note
    flight = getattr(f, "flight", None)
    if flight is not None:
        data["flight"] = _json_safe(flight)
        data["counterexample_note"] = (
            f"a recorded flight: no counterexample file (nothing to rerun); the flight is {flight.get('source')}"
        )
    return data


def _json_safe(value: Any) -> Any:
    """Plain data for JSON: floats as :func:`_json_float`, tuples as lists, other leaves as text."""
    if isinstance(value, dict):
        return {str(k): _json_safe(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_json_safe(v) for v in value]
    if isinstance(value, bool) or value is None or isinstance(value, str):
        return value
    if isinstance(value, int | np.integer):
        return int(value)
    if isinstance(value, float | np.floating):
        return _json_float(float(value))
    return str(value)


def _flight_count(findings) -> int:
    return len({f.scenario for f in findings if getattr(f, "flight", None) is not None})


def verdict_data(result, counterexamples: dict[int, tuple[str | None, str | None]] | None = None) -> dict[str, Any]:
    """The content of ``verdict.json``: the campaign, the quadfl version, the wall time, whether it was
    interrupted, and one entry per finding (see the module docstring)."""
    from quadfl import __version__

    c = result.campaign
    counterexamples = counterexamples or {}
    findings = [_finding_data(result, f, *counterexamples.get(i, (None, None))) for i, f in enumerate(result.findings)]
    spec = c.search
    return {
        "campaign": c.name,
        "source": c.source,
        "quadfl_version": __version__,
        "wall_time_s": float(result.wall_time),
        "interrupted": bool(result.interrupted),
        "search": {
            "method": spec.method,
            "budget": int(spec.budget),
            "seed": int(spec.seed),
            "worst_case": bool(spec.worst_case),
        },
        "requirements": [{"name": r.name, "formula": r.formula} for r in c.requirements],
        "passed": all_passed(result),
        "counts": {
            "findings": len(findings),
            "pass": sum(1 for f in result.findings if f.passed),
            "fail": sum(1 for f in result.findings if not f.passed),
            "simulations": int(sum(int(f.simulations) for f in _per_case(result.findings))),
            "flights": _flight_count(result.findings),
        },
        "findings": findings,
        **({"flights_note": c.flights_note} if getattr(c, "flights_note", "") else {}),
    }


def _per_case(findings) -> list:
    """One finding per scenario x controller (the simulations are shared by its requirements)."""
    seen: dict[tuple[str, str], Any] = {}
    for f in findings:
        seen.setdefault((f.scenario, f.controller), f)
    return list(seen.values())


RECORDED_TEXT = "recorded flight"
"""How JUnit and the tables say a row judges a recorded flight, not a simulation."""


# --- JUnit --------------------------------------------------------------------------------------
def write_junit(result, path: str | Path) -> Path:
    """JUnit XML: one ``<testcase>`` per requirement x scenario x controller (classname
    ``quadfl.<campaign>.<scenario>.<controller>``, name the requirement), a ``<failure>`` with the
    robustness and the witness for each FAIL; an interrupted campaign says so in ``<system-err>``."""
    import xml.etree.ElementTree as ET

    c = result.campaign
    fails = sum(1 for f in result.findings if not f.passed)
    suite = ET.Element(
        "testsuite",
        name=f"quadfl verify {c.name}",
        tests=str(len(result.findings)),
        failures=str(fails),
        errors="0",
        skipped="0",
        time=f"{float(result.wall_time):.3f}",
    )
    per = float(result.wall_time) / max(1, len(result.findings))
    for f in result.findings:
        pred = f.witness.predicate if f.witness is not None else None
        case = ET.SubElement(
            suite,
            "testcase",
            classname=f"quadfl.{_safe(c.name)}.{_scenario_stem(f.scenario)}.{_safe(controller_label(f.controller))}",
            name=f.requirement,
            time=f"{per:.3f}",
        )
        flight = getattr(f, "flight", None)
        text = f"robustness {robustness_text(float(f.robustness), pred)} ({f.method}, {simulations_text(f)}, seed {f.seed})"
        if flight is not None:
            text = (
                f"robustness {robustness_text(float(f.robustness), pred)} ({RECORDED_TEXT}, "
                f"{flight.get('source')}, sha256 {flight.get('sha256')})"
            )
        if not f.passed:
            w = f.witness
            where = (
                f" at t = {w.time:.6g} s on {predicate_text(w.predicate)}"
                if w is not None and w.predicate is not None
                else ""
            )
            failure = ET.SubElement(case, "failure", message=f"{f.requirement} violated: {text}{where}", type="FAIL")
            if flight is not None:
                failure.text = json.dumps({"flight": flight.get("source"), "sha256": flight.get("sha256")})
            else:
                failure.text = json.dumps({k: _json_float(v) for k, v in (f.worst_parameters or {}).items()})
        else:
            ET.SubElement(case, "system-out").text = text
    if result.interrupted:
        ET.SubElement(suite, "system-err").text = "interrupted: the search stopped early (Ctrl-C)"
    root = ET.Element("testsuites", name="quadfl verify", tests=str(len(result.findings)), failures=str(fails))
    root.append(suite)
    ET.indent(root)
    path = Path(path)
    ET.ElementTree(root).write(path, encoding="utf-8", xml_declaration=True)
    return path


# --- TOML writing -------------------------------------------------------------------------------
_BARE = re.compile(r"[A-Za-z0-9_-]+")


def _key(k: str) -> str:
    return k if _BARE.fullmatch(k) else json.dumps(k, ensure_ascii=False)


def _value(v: Any) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int | np.integer):
        return str(int(v))
    if isinstance(v, float | np.floating):
        x = float(v)
        if math.isnan(x):
            return "nan"
        if math.isinf(x):
            return "inf" if x > 0 else "-inf"
        return repr(x)  # the shortest text that reads back as the same double
    if isinstance(v, str):
        return json.dumps(v, ensure_ascii=False)  # a TOML basic string (\\uXXXX escapes are TOML's too)
    if isinstance(v, list | tuple | np.ndarray):
        return "[" + ", ".join(_value(x) for x in v) + "]"
    if isinstance(v, dict):
        return "{" + ", ".join(f"{_key(k)} = {_value(x)}" for k, x in v.items()) + "}"
    raise TypeError(f"cannot write {type(v).__name__} as TOML")


def _is_table_array(v: Any) -> bool:
    return isinstance(v, list) and bool(v) and all(isinstance(x, dict) for x in v)


def _table(lines: list[str], data: dict, prefix: str) -> None:
    plain = {k: v for k, v in data.items() if not isinstance(v, dict) and not _is_table_array(v)}
    for k, v in plain.items():
        lines.append(f"{_key(k)} = {_value(v)}")
    for k, v in data.items():
        name = f"{prefix}{_key(k)}"
        if isinstance(v, dict):
            lines.extend(["", f"[{name}]"])
            _table(lines, v, f"{name}.")
        elif _is_table_array(v):
            for item in v:
                lines.extend(["", f"[[{name}]]"])
                _table(lines, item, f"{name}.")


def dumps_toml(data: dict, header: str = "") -> str:
    """``data`` (str, bool, int, float, lists, tables) as TOML text: floats written with ``repr``, so
    that :mod:`tomllib` reads back the same doubles; ``header`` lines become ``#`` comments."""
    lines = [f"# {line}" if line else "#" for line in header.splitlines()]
    _table(lines, data, "")
    return "\n".join(lines).lstrip("\n") + "\n"


# --- counterexamples ----------------------------------------------------------------------------
def _scenario_source(campaign, label: str) -> tuple[dict, Path | None]:
    """The TOML data of a campaign's scenario ``label`` and the folder its paths are relative to: the
    file of ``scenarios`` whose stem is ``label`` (the campaign's labels, :mod:`quadfl.verify.campaign`),
    else the built-in scenario ``label``."""
    from importlib import resources

    from quadfl.scenario.format import builtin_names
    from quadfl.tomlfile import loads_toml, read_toml

    base = Path(getattr(campaign, "base_dir", ".") or ".")
    refs = (getattr(campaign, "data", None) or {}).get("scenarios", [])
    for ref in [refs] if isinstance(refs, str) else refs if isinstance(refs, list) else []:
        if isinstance(ref, str) and ref.endswith(".toml"):
            path = base / ref
            if path.is_file() and (Path(ref).stem == label or ref == label):
                return read_toml(path), path.resolve().parent
    path = Path(label) if Path(label).is_absolute() else base / label
    if label.endswith(".toml") and path.is_file():
        return read_toml(path), path.resolve().parent
    if label in builtin_names():
        text = (resources.files("quadfl.builtin_scenarios") / f"{label}.toml").read_text()
        return loads_toml(text, f"built-in scenario {label!r}"), None
    raise ScenarioError(f"scenario {label!r}: neither a file of the campaign nor a built-in scenario")


def _absolute_paths(data: dict, base: Path | None) -> None:
    """Make the vehicle's and plant's relative ``mjcf`` paths absolute (the file moves to the verdict folder)."""
    if base is None:
        return
    for key in ("vehicle", "plant"):
        table = data.get(key)
        if isinstance(table, dict) and isinstance(table.get("mjcf"), str) and not Path(table["mjcf"]).is_absolute():
            table["mjcf"] = (base / table["mjcf"]).as_posix()


def _limits_array(limits) -> np.ndarray:
    """Rotor limits as (4, 2), an unbounded side (±inf, a batch's "no limit") as ±the largest double: a
    scenario file takes finite limits only, and clipping a finite force to ±1.8e308 is clipping it to
    ±inf (no force is beyond), so the simulation is the same bit for bit."""
    big = np.finfo(float).max
    return np.clip(np.broadcast_to(np.asarray(limits, dtype=float), (4, 2)), -big, big)


def _inertia_table(p) -> list:
    if p.Ixy == 0.0 and p.Ixz == 0.0 and p.Iyz == 0.0:
        return [p.Ixx, p.Iyy, p.Izz]
    return [[p.Ixx, p.Ixy, p.Ixz], [p.Ixy, p.Iyy, p.Iyz], [p.Ixz, p.Iyz, p.Izz]]


def counterexample_data(result, finding, scenario, name: str | None = None) -> tuple[dict, Path | None]:
    """The standalone scenario data of ``finding``'s worst case and the folder its paths are relative to.

    The scenario's own TOML data, with the campaign's horizon and step, the worst parameters folded in
    (exactly the values :func:`quadfl.sim.run.batch.overrides.case` gives that simulation), the controller
    and the campaign's requirements; its ``name`` is ``name`` (default: the file name of
    :func:`counterexample_name` without ``.toml``).
    """
    from quadfl.sim.run.batch.overrides import case

    campaign = result.campaign
    data, base = _scenario_source(campaign, finding.scenario)
    _absolute_paths(data, base)
    overrides = {k: np.array([float(v)]) for k, v in (finding.worst_parameters or {}).items()}
    sc, pp = case(scenario, overrides, 0)
    data["duration"] = float(scenario.duration)
    data["dt"] = float(scenario.dt)
    data["engine"] = "mujoco"  # a batch runs MuJoCo whatever the scenario's engine
    names = set(overrides)
    if any(n.startswith("initial.") for n in names):
        init = {
            k: v for k, v in data.get("initial", {}).items() if k not in ("attitude_deg", "quaternion", "body_rate")
        }
        for f in ("position", "velocity", "attitude", "attitude_rate"):
            init[f] = [float(x) for x in getattr(sc.initial, f)]
        data["initial"] = init
    if any(n.startswith("realism.") for n in names):
        r = dict(data.get("realism", {}))
        rs = sc.realism
        if {"realism.rotor_limits.min", "realism.rotor_limits.max"} & names:
            lim = _limits_array(rs.rotor_limits)
            if not (lim == lim[0]).all():
                raise ScenarioError("per-rotor limits that differ cannot be written in [realism] rotor_limits")
            r["rotor_limits"] = [float(lim[0, 0]), float(lim[0, 1])]
        if "realism.rotor_lag" in names:
            r["rotor_lag"] = float(rs.rotor_lag)
        if any(n.startswith("realism.noise.") for n in names):
            noise = dict(r.get("noise", {}))
            for j, k in enumerate(("position", "velocity", "attitude", "attitude_rate")):
                noise[k] = float(rs.noise_std[j])
            r["noise"] = noise
        if any(n.startswith("realism.wind.") for n in names):
            wind = dict(r.get("wind", {}))
            wind.update(
                velocity=[float(x) for x in rs.wind_velocity],
                gust_std=float(rs.gust_std),
                gust_time=float(rs.gust_time),
                drag=float(rs.drag),
            )
            r["wind"] = wind
        if "realism.seed" in names:
            r["seed"] = int(rs.seed)
        if "realism.latency" in names:
            r.pop("latency_periods", None)
            r["latency"] = float(rs.latency)
        if "realism.ground_effect.floor_height" in names:
            r["ground_effect"] = {
                **dict(r.get("ground_effect", {})),
                "floor_height": float(rs.ground_effect.floor_height),
            }
        data["realism"] = r
    if any(n.startswith(("plant.rotor.", "plant.aero.")) for n in names):
        from quadfl.model.vehicle import AERO_KEYS, ROTOR_KEYS

        plant = dict(data.get("plant", {}))
        pv = sc.plant_vehicle
        plant["rotor"] = {k: float(getattr(pv.rotor, k)) for k in ROTOR_KEYS}
        if pv.aero is not None:
            plant["aero"] = {k: float(getattr(pv.aero, k)) for k in AERO_KEYS}
        data["plant"] = plant
    if pp is not None:
        plant = dict(data.get("plant", {}))
        plant["mass"] = float(pp.mass)
        plant["inertia"] = _inertia_table(pp)
        if "plant.c" in names:
            plant["c"] = float(pp.c)
        if "plant.arm_length" in names:
            plant["arm_length"] = float(pp.arm_length)
        data["plant"] = plant
    controller = finding.controller
    options = dict(getattr(campaign, "controller_options", {}).get(controller, {}))
    if controller != "paper" or options or "controller" in data:
        data["controller"] = {"name": controller, **({"options": options} if options else {})}
    data.pop("requirement", None)
    data["requirement"] = [{"name": r.name, "formula": r.formula} for r in campaign.requirements]
    data["name"] = name if name is not None else counterexample_name(result, finding)[: -len(".toml")]
    data["description"] = (
        f"Worst case of requirement {finding.requirement!r} found by quadfl verify ({finding.method}, seed "
        f"{finding.seed}, campaign {campaign.name!r}): robustness {finding.robustness!r}"
    )
    return data, base


def _check_counterexample(data: dict, base: Path | None, scenario, finding) -> str | None:
    """Parse the counterexample back; a note when it does not make the batch's simulation exactly."""
    from dataclasses import replace

    from quadfl.scenario.format import parse_scenario
    from quadfl.sim.run.batch.overrides import case
    from quadfl.tomlfile import loads_toml

    text = dumps_toml(data)
    back = parse_scenario(loads_toml(text, "counterexample"), "counterexample", base)
    overrides = {k: np.array([float(v)]) for k, v in (finding.worst_parameters or {}).items()}
    sc, pp = case(scenario, overrides, 0)
    problems = []
    for f in ("position", "velocity", "attitude", "attitude_rate"):
        if not np.array_equal(getattr(back.initial, f), getattr(sc.initial, f)):
            problems.append(f"initial.{f}")
    a, b = back.realism, sc.realism
    if replace(a, rotor_limits=None) != replace(b, rotor_limits=None) or (a.rotor_limits is None) != (
        b.rotor_limits is None
    ):
        problems.append("realism")
    elif a.rotor_limits is not None and not np.array_equal(
        _limits_array(a.rotor_limits), _limits_array(b.rotor_limits)
    ):
        problems.append("realism.rotor_limits")
    if (back.duration, back.dt, back.engine) != (sc.duration, sc.dt, "mujoco"):
        problems.append("duration/dt/engine")
    want = pp if pp is not None else sc.plant_vehicle.params
    if replace(back.plant_vehicle.params, name="") != replace(want, name=""):
        problems.append("plant")
    if (back.plant_vehicle.rotor, back.plant_vehicle.aero) != (sc.plant_vehicle.rotor, sc.plant_vehicle.aero):
        problems.append("plant.rotor / plant.aero")
    if not problems:
        return None
    return (
        f"the written file differs from the batch's simulation in {', '.join(problems)}: it may not reproduce exactly"
    )


def reproduce(path: str | Path, requirement: Requirement) -> tuple[float, str]:
    """Run a counterexample file as ``quadfl run`` does (its own controller, the lost-track limit) and
    return ``requirement``'s robustness on it and the run's status."""
    from quadfl.control import scenario_controller
    from quadfl.scenario.format import load_scenario
    from quadfl.sim.metrics import LOST_TRACK_LIMIT
    from quadfl.sim.run.simulate import simulate

    sc = load_scenario(path)
    log = simulate(sc, controller=scenario_controller(sc, None, {}), max_position_error=LOST_TRACK_LIMIT)
    rho = evaluate_log([requirement], log)[0][1] if log.n else math.nan
    return rho, str(log.status.value if hasattr(log.status, "value") else log.status)


def _reproduced(value: float, status: str, finding) -> bool:
    """Whether a rerun matches the batch: the same robustness bit for bit, or a failed run for a failed one."""
    if getattr(finding, "worst_status", "completed") != "completed":
        return status != "completed"
    if math.isnan(value) and math.isnan(finding.robustness):  # undefined in both: the same value
        return True
    return np.float64(value).tobytes() == np.float64(finding.robustness).tobytes()


def _write_counterexamples(
    result, out: Path, check: bool = True
) -> tuple[dict[int, tuple[str | None, str | None]], list[Path]]:
    scenarios = dict(result.campaign.scenarios)
    info: dict[int, tuple[str | None, str | None]] = {}
    paths = []
    taken: set[str] = set()
    for i, f in enumerate(result.findings):
        if f.passed or getattr(f, "flight", None) is not None:  # a recorded flight: nothing to rerun
            continue
        scenario = scenarios.get(f.scenario)
        if scenario is None:
            info[i] = (None, f"no scenario {f.scenario!r} in the campaign")
            continue
        name = counterexample_name(result, f, taken)
        try:
            data, base = counterexample_data(result, f, scenario, name[: -len(".toml")])
            note = _check_counterexample(data, base, scenario, f)
        except (ScenarioError, OSError, ValueError) as exc:  # reading the scenario's own files
            info[i] = (None, f"not written: {' '.join(str(exc).split())}")
            continue
        header = (
            f"quadfl verify counterexample: requirement {f.requirement!r}, scenario {f.scenario!r}, controller "
            f"{f.controller!r}\nworst robustness {f.robustness!r} ({f.method}, seed {f.seed}, {simulations_text(f)})"
            f"\nworst parameters: {json.dumps({k: _json_float(v) for k, v in f.worst_parameters.items()})}"
            f"\nreproduce: quadfl run {name}"
        )
        path = out / name
        path.write_text(dumps_toml(data, header), encoding="utf-8")  # OSError: the caller's one line
        paths.append(path)
        req = _requirement(result, f.requirement)
        if check and req is not None:  # rerun it as `quadfl run` would: one simulation per counterexample
            value, status = reproduce(path, req)
            if not _reproduced(value, status, f):
                note = (
                    f"{note + '; ' if note else ''}quadfl run on it gives robustness {value!r} ({status}), not the "
                    f"batch's {f.robustness!r}"
                )
        info[i] = (name, note)
    return info, paths


# --- markdown -----------------------------------------------------------------------------------
def _md_cell(text: str) -> str:
    return str(text).replace("|", "\\|").replace("\n", " ")


def _violated_at(f: dict) -> str:
    """Where a failed finding is decided: the time and the predicate as written ("" for a pass)."""
    w = f["witness"]
    if not w or not w["violated"]:
        return ""
    when = "" if not isinstance(w["time"], float) else f"t = {w['time']:.4g} s: "
    return f"{when}{w.get('predicate_as_written') or w['predicate']}"


def _summary(data: dict) -> str:
    flights = int(data["counts"].get("flights", 0))
    sims = int(data["counts"]["simulations"])
    if flights and not sims:
        spent = f"{_plural(flights, 'recorded flight')}"
    else:
        spent = f"{data['search']['method']} search, seed {data['search']['seed']}, {sims} simulations"
        spent += f" and {_plural(flights, 'recorded flight')}" if flights else ""
    return (
        f"{data['counts']['pass']} passed, {data['counts']['fail']} failed; {spent} in {data['wall_time_s']:.3g} s "
        f"(quadfl {data['quadfl_version']})"
    )


def _flight_cell(f: dict) -> str:
    """A recorded flight's last column: its file (a flight has no counterexample)."""
    return f"flight: {f['flight'].get('source')}" if f.get("flight") else ""


def side_by_side(data: dict) -> tuple[list[str], list[tuple[str, list[str]]]] | None:
    """(column titles, rows of (requirement, cells)): each requirement's verdict and robustness on every
    scenario x controller and every flight, where the campaign has both; None otherwise."""
    findings = data["findings"]
    if not any(f.get("flight") for f in findings) or all(f.get("flight") for f in findings):
        return None
    columns: list[tuple[str, str]] = []
    for f in findings:
        key = (f["scenario"], f["controller"])
        if key not in columns:
            columns.append(key)
    cells: dict[tuple[str, str, str], str] = {
        (f["requirement"], f["scenario"], f["controller"]): f"{f['verdict']} {f['robustness_text']}" for f in findings
    }
    titles = [f"{s} (flight)" if c == "recorded" else f"{s} / {controller_label(c)}" for s, c in columns]
    rows = [(r["name"], [cells.get((r["name"], s, c), "") for s, c in columns]) for r in data["requirements"]]
    return titles, rows


_COLUMNS = (
    "requirement",
    "scenario",
    "controller",
    "verdict",
    "worst robustness",
    "violated at",
    "simulations",
    "probability (95 % CI)",
    "counterexample",
)


def verdict_markdown(data: dict) -> str:
    """``verdict.md``: a header and one table row per finding, robustness in the formulas' units."""
    lines = [
        f"# quadfl verify: {data['campaign']}",
        "",
        f"{'**PASS**' if data['passed'] else '**FAIL**'}: {_summary(data)}"
        + (" — **interrupted**: the search stopped early" if data["interrupted"] else ""),
        "",
        "| " + " | ".join(_COLUMNS) + " |",
        "|" + "---|" * len(_COLUMNS),
    ]
    for f in data["findings"]:
        p = f["probability"]
        prob = f"{p['violation_rate']:.3g} [{p['ci95'][0]:.3g}, {p['ci95'][1]:.3g}]" if p else ""
        at = _violated_at(f)
        row = [
            f["requirement"],
            f["scenario"],
            controller_label(f["controller"]),
            f"**{f['verdict']}**",
            f["robustness_text"],
            f"`{at}`" if at else "",
            f["simulations_text"],
            prob,
            f"[{f['counterexample']}]({f['counterexample']})" if f["counterexample"] else _flight_cell(f),
        ]
        lines.append("| " + " | ".join(_md_cell(x) for x in row) + " |")
    table = side_by_side(data)
    if table is not None:
        titles, rows = table
        lines += ["", "Side by side (simulated and recorded flights):", ""]
        lines += ["| requirement | " + " | ".join(_md_cell(t) for t in titles) + " |", "|" + "---|" * (len(titles) + 1)]
        lines += ["| " + " | ".join(_md_cell(x) for x in [name, *row]) + " |" for name, row in rows]
    if data.get("flights_note"):
        lines += ["", f"Note: {data['flights_note']}."]
    lines += ["", "Requirements:", ""]
    lines += [f"- `{r['name']}`: `{r['formula']}`" for r in data["requirements"]]
    return "\n".join(lines) + "\n"


# --- HTML and its figures -----------------------------------------------------------------------
FAILING_FIGURES = 3
"""Signal figures drawn per requirement for its failing findings (the worst first); a requirement with
none failing gets one, of its tightest pass. The table has every finding."""


def _eval_term(x: Term, sig: dict[str, np.ndarray], n: int) -> np.ndarray:
    if isinstance(x, Const):
        return np.full(n, float(x.value))
    if isinstance(x, Signal):
        return sig[x.name][0]
    if isinstance(x, Neg):
        return -_eval_term(x.arg, sig, n)
    if isinstance(x, Abs):
        return np.abs(_eval_term(x.arg, sig, n))
    assert isinstance(x, BinOp)
    a, b = _eval_term(x.left, sig, n), _eval_term(x.right, sig, n)
    with np.errstate(all="ignore"):
        return {"+": a + b, "-": a - b, "*": a * b, "/": a / b}[x.op]


def _has_temporal(f, kinds) -> bool:
    if isinstance(f, kinds):
        return True
    return any(
        _has_temporal(getattr(f, a), kinds)
        for a in ("arg", "left", "right")
        if hasattr(f, a) and not isinstance(f, Compare)
    )


def _window_of(req: Requirement | None, t: np.ndarray) -> np.ndarray:
    """The samples a requirement of the form ``always[a, b] φ`` / ``eventually[a, b] φ``, φ without
    temporal operators, looks at; all samples otherwise (a nested window has no one span to show)."""
    from quadfl.verify.stl import Always, Eventually, Until

    tree = req.tree if req is not None else None
    if isinstance(tree, Always | Eventually) and not _has_temporal(tree.arg, (Always, Eventually, Until)):
        eps = 1e-9 * max(1.0, float(t[-1]) if len(t) else 1.0)
        return (t >= tree.interval.lo - eps) & (t <= tree.interval.hi + eps)
    return np.ones(len(t), dtype=bool)


def _rank(value: float) -> float:
    return -math.inf if math.isnan(value) else float(value)


def figure_findings(result) -> list[int]:
    """The findings ``verdict.html`` draws, by index: per requirement its failing findings, the worst
    :data:`FAILING_FIGURES` of them, or, when none fails, its tightest pass."""
    chosen: list[int] = []
    for req in result.campaign.requirements:
        mine = [i for i, f in enumerate(result.findings) if f.requirement == req.name]
        failing = sorted(
            (i for i in mine if not result.findings[i].passed), key=lambda i: _rank(result.findings[i].robustness)
        )
        if failing:
            chosen += failing[:FAILING_FIGURES]
        elif mine:
            chosen.append(min(mine, key=lambda i: _rank(result.findings[i].robustness)))
    return sorted(chosen)


def _signal_figure(result, f, ident: str) -> str | None:
    """The deciding predicate's two sides over time on the worst case (in the formula's unit), the
    requirement's window and the predicate's violation shaded: an inline SVG."""
    from quadfl.verify.figures import COLORS, Series, Span, line_plot

    w = f.witness
    if f.worst_log is None or w is None or w.predicate is None:
        return None
    pred = w.predicate
    log = f.worst_log
    t = np.asarray(log.arrays["t"], dtype=float)
    names = signals_of(pred)
    sig = log_signals(log, names)
    dt = _log_dt(log)
    unit, factor = display_unit(pred)
    left = _eval_term(pred.left, sig, len(t)) / factor
    right = _eval_term(pred.right, sig, len(t)) / factor
    with np.errstate(all="ignore"):
        rho = robustness_trace(pred, sig, dt)[0] if names else np.full(len(t), w.predicate_value)
    window = _window_of(_requirement(result, f.requirement), t)
    spans = []
    if not window.all():
        spans.append(Span(t, window, "requirement's window", "#999999", 0.18))
    spans.append(Span(t, ~(rho >= 0) & window, "predicate violated", "#d62728", 0.22))
    ylim = None
    if not window.all() and window.any():  # the values the requirement looks at, not the transient before
        seen = np.concatenate([left[window], right[window]])
        seen = seen[np.isfinite(seen)]
        if seen.size:
            lo, hi = float(seen.min()), float(seen.max())
            pad = 0.15 * (hi - lo) or 0.1 * max(abs(hi), 1e-12)
            ylim = (lo - pad, hi + pad)
    shown = robustness_text(w.predicate_value, pred)
    return line_plot(
        [
            Series(t, left, _term_text(pred.left), COLORS[0]),
            Series(t, right, _term_text(pred.right), COLORS[1], dashed=True),
        ],
        title=f"{f.requirement}: {_scenario_stem(f.scenario)}, {controller_label(f.controller)} "
        f"({'PASS' if f.passed else 'FAIL'}) on {predicate_text(pred)}",
        xlabel="t [s]",
        ylabel=f"[{unit}]" if unit else "value",
        spans=spans,
        vline=w.time if math.isfinite(w.time) else None,
        note=f"worst: {shown} at t = {w.time:.4g} s" if math.isfinite(w.time) else "",
        ylim=ylim,
        ident=ident,
    )


def _term_text(x: Term) -> str:
    """A term for a legend: a constant as written (``5 cm``), else in the formula's notation."""
    if isinstance(x, Const) and x.text:
        return x.text
    return to_text(x)


def _convergence_figure(group: Sequence, ident: str) -> str | None:
    """Best-so-far worst robustness (in the formula's unit) against simulations spent, one line per
    method: an inline SVG."""
    from quadfl.verify.figures import COLORS, Series, line_plot

    curves = [f for f in group if f.history is not None and len(f.history) > 1]
    if not curves:
        return None
    pred = curves[0].witness.predicate if curves[0].witness is not None else None
    unit, factor = display_unit(pred)
    series = []
    for j, f in enumerate(curves):
        h = np.asarray(f.history, dtype=float) / factor
        series.append(
            Series(np.arange(1, len(h) + 1, dtype=float), h, f"{f.method} (seed {f.seed})", COLORS[j % 6], step=True)
        )
    first = curves[0].first_violation
    c = curves[0]
    return line_plot(
        series,
        title=f"{c.requirement}: {_scenario_stem(c.scenario)}, {controller_label(c.controller)}",
        xlabel="simulations spent",
        ylabel=f"worst robustness so far [{unit}]" if unit else "worst robustness so far",
        hlines=[0.0],
        vline=float(first) if first is not None else None,
        note=f"first violation: #{first}" if first is not None else "",
        ident=ident,
    )


def _esc(text: Any) -> str:
    import html

    return html.escape(str(text), quote=True)


def _link(name: str) -> str:
    from urllib.parse import quote

    return f"<a href='{_esc(quote(name))}'>{_esc(name)}</a>"


def verdict_html(result, data: dict) -> str:
    """``verdict.html``: self-contained (figures inline as SVG): the table (counterexamples as links to
    their files beside it), then per requirement the deciding signal against its threshold on the
    worst simulation of the findings :func:`figure_findings` picks and, for a search, the convergence
    of robustness against simulations spent (beside random search where the result has it)."""
    baseline = list(getattr(result, "baseline", None) or [])
    parts = [
        "<!DOCTYPE html><html><head><meta charset='utf-8'>",
        f"<title>quadfl verify {_esc(data['campaign'])}</title>",
        "<style>body{font-family:sans-serif;max-width:70em;margin:1em auto}table{border-collapse:collapse}"
        "td,th{border:1px solid #ccc;padding:2px 6px;font-size:90%}.PASS{color:#070}.FAIL{color:#b00}"
        "svg{max-width:100%;height:auto}</style></head><body>",
        f"<h1>quadfl verify: {_esc(data['campaign'])}</h1>",
        f"<p class='{'PASS' if data['passed'] else 'FAIL'}'><b>{'PASS' if data['passed'] else 'FAIL'}</b>: "
        f"{_esc(_summary(data))}{' <b>interrupted</b>' if data['interrupted'] else ''}</p>",
        "<table><tr>" + "".join(f"<th>{c}</th>" for c in _COLUMNS) + "</tr>",
    ]
    for f in data["findings"]:
        at = _violated_at(f)
        p = f["probability"]
        prob = f"{p['violation_rate']:.3g} [{p['ci95'][0]:.3g}, {p['ci95'][1]:.3g}]" if p else ""
        parts.append(
            f"<tr><td>{_esc(f['requirement'])}</td><td>{_esc(f['scenario'])}</td>"
            f"<td>{_esc(controller_label(f['controller']))}</td>"
            f"<td class='{f['verdict']}'>{f['verdict']}</td><td>{_esc(f['robustness_text'])}</td>"
            f"<td>{f'<code>{_esc(at)}</code>' if at else ''}</td><td>{_esc(f['simulations_text'])}</td>"
            f"<td>{prob}</td><td>{_link(f['counterexample']) if f['counterexample'] else _esc(_flight_cell(f))}</td></tr>"
        )
    parts.append("</table>")
    table = side_by_side(data)
    if table is not None:
        titles, rows = table
        parts.append("<h2>Side by side (simulated and recorded flights)</h2><table><tr><th>requirement</th>")
        parts.append("".join(f"<th>{_esc(t)}</th>" for t in titles) + "</tr>")
        for name, row in rows:
            tds = "".join(f"<td class='{_esc(c.split(' ')[0])}'>{_esc(c)}</td>" for c in row)
            parts.append(f"<tr><td>{_esc(name)}</td>{tds}</tr>")
        parts.append("</table>")
    if data.get("flights_note"):
        parts.append(f"<p>Note: {_esc(data['flights_note'])}.</p>")
    drawn = figure_findings(result)
    left_out = len(result.findings) - len(drawn)
    if left_out:
        parts.append(
            f"<p>Figures: each requirement's failing findings (the worst {FAILING_FIGURES}) or, where none fails, "
            f"its tightest pass; the table above has all {len(result.findings)}.</p>"
        )
    for req in result.campaign.requirements:
        parts.append(f"<h2>{_esc(req.name)}</h2><p><code>{_esc(req.formula)}</code></p>")
        for i in drawn:
            f = result.findings[i]
            if f.requirement != req.name:
                continue
            svg = _signal_figure(result, f, f"s{i}")
            if svg:
                parts.append(
                    f"<figure>{svg}<figcaption>worst case of {_esc(f.scenario)} / {_esc(controller_label(f.controller))}: "
                    "the deciding predicate's two sides over time, its violation shaded</figcaption></figure>"
                )
            if f.method in ("falsify", "random", "monte-carlo"):
                group = [f] + [
                    b
                    for b in baseline + list(result.findings)
                    if b is not f
                    and (b.requirement, b.scenario, b.controller) == (f.requirement, f.scenario, f.controller)
                ]
                svg = _convergence_figure(group, f"c{i}")
                if svg:
                    parts.append(
                        f"<figure>{svg}<figcaption>worst robustness found against simulations spent</figcaption></figure>"
                    )
    parts.append("</body></html>")
    return "\n".join(parts) + "\n"


# --- all of it ----------------------------------------------------------------------------------
def write_verdict(result, out_dir: str | Path, check_counterexamples: bool = True) -> list[Path]:
    """Write ``verdict.json``, ``verdict.md``, ``verdict.html`` and a counterexample per failed finding
    into ``out_dir`` (created); returns the paths written.

    ``check_counterexamples``: rerun each counterexample file as ``quadfl run`` would (one simulation
    each) and note in ``verdict.json`` (``counterexample_note``) any that does not give the batch's
    robustness bit for bit.
    """
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    info, cex = _write_counterexamples(result, out, check_counterexamples)
    data = verdict_data(result, info)
    paths = []
    p = out / "verdict.json"
    p.write_text(json.dumps(data, indent=2, allow_nan=False) + "\n", encoding="utf-8")
    paths.append(p)
    p = out / "verdict.md"
    p.write_text(verdict_markdown(data), encoding="utf-8")
    paths.append(p)
    p = out / "verdict.html"
    p.write_text(verdict_html(result, data), encoding="utf-8")
    paths.append(p)
    return paths + cex

"""Verify campaigns: controllers, scenarios, an operating envelope, requirements and a search, in one TOML file.

::

    name = "hover-mass"
    controllers = ["paper", { name = "pid", options = { kp = 4.0 } }, "my_law.py:MyLaw"]
                                 # registry names or FILE.py:CLASS (relative to the campaign's folder);
                                 # default ["paper"]
    scenarios = ["sim1", "hover.toml"]   # built-in names or files (relative to the campaign's folder)
    flights = ["flight.npz", "log.ulg", "set.toml", { file = "f.csv.gz", map = "neural-fly" }]
                                 # recorded flights judged beside (or instead of) the scenarios:
                                 # logs (a saved quadfl flight .npz, a PX4 ULog, a CSV), flight-set
                                 # TOMLs ([[flight]] tables) or such tables inline; relative to the
                                 # campaign's folder
    fallback-flights = ["synthetic.csv.gz"]   # judged instead where a flight of ``flights`` is absent
    duration = 10.0              # optional overrides of every scenario's horizon / step [s]
    dt = 0.01

    [envelope]                   # the parameters and distributions of a sweep's [vary], bounded
    "plant.mass" = { uniform = [1.6, 2.4] }
    "realism.rotor_lag" = { list = [0.01, 0.02] }

    [[requirement]]
    name = "altitude-hold"
    formula = "always[8, 10](abs(e_z) <= 5 cm)"

    [search]
    method = "falsify"           # nominal | monte-carlo | falsify | random
    budget = 200                 # simulations per scenario x controller (nominal: ignored)
    seed = 1
    worst-case = false           # falsify / random: true spends the whole budget on the minimum
    population = 8               # falsify / random: simulations per generation (default: CMA-ES's;
                                 # at most MAX_POPULATION)

Every envelope parameter must be bounded for ``falsify`` and ``random`` (``uniform = [lo, hi]`` or
``list``); ``monte-carlo`` also takes ``normal`` (drawn as a sweep draws it). The draws are checked as a
sweep's are (:func:`quadfl.studies.sweep.check_samples`): for ``falsify``/``random`` the corners of
the box, for ``monte-carlo`` every sample. A requirement's windows must each hold a sample at every
scenario's step (:func:`quadfl.verify.monitor.check_windows`). Errors are one line naming the key.

``scenarios`` may be left out where ``flights`` is given. A flight's file must exist when the campaign
is read: an absent one is one line naming it and the folder it was looked for in, unless
``fallback-flights`` is given, whose flights are then judged instead (and the verdict says so). The
flights are read, and their signals and windows checked, by :mod:`quadfl.verify.recorded` before any
simulation.
"""

from __future__ import annotations

import itertools
import os
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np

from quadfl.errors import QuadflError, ScenarioError, did_you_mean
from quadfl.flight.flightset import FlightEntry
from quadfl.scenario.format import Scenario, load_scenario
from quadfl.studies.sweep import SweepSpec, _distribution, _int, _name, _number, _short, check_samples, sample
from quadfl.tomlfile import loads_toml, read_toml
from quadfl.verify.monitor import check_windows
from quadfl.verify.stl import Always, And, Eventually, Formula, Implies, Not, Or, Requirement, Until, parse_requirement

__all__ = [
    "METHODS",
    "SearchSpec",
    "Campaign",
    "load_campaign",
    "parse_campaign",
    "builtin_campaign_names",
    "builtin_campaigns",
    "envelope_spec",
    "MAX_POPULATION",
    "FLIGHT_SUFFIXES",
    "flight_label",
]

METHODS = ("nominal", "monte-carlo", "falsify", "random")
_KEYS = {
    "name",
    "description",
    "controllers",
    "scenarios",
    "flights",
    "fallback-flights",
    "duration",
    "dt",
    "envelope",
    "requirement",
    "search",
}
FLIGHT_SUFFIXES = (".npz", ".ulg", ".csv", ".csv.gz", ".txt", ".txt.gz")
"""Endings of a flight log's file name: cut from it to make the flight's label in a verdict."""
_SEARCH_KEYS = {"method", "budget", "seed", "worst-case", "population"}
_REQUIREMENT_KEYS = {"name", "formula", "description"}
_CONTROLLER_KEYS = {"name", "options"}
MAX_BUDGET = 10_000_000
"""Most simulations a campaign may spend per scenario x controller."""
MAX_POPULATION = 10_000
"""Most simulations of one generation (``[search] population``): CMA-ES asks for them all at once, and
one generation is one batch (beyond 10 000 a generation holds more than its search can learn from:
CMA-ES's default for 20 parameters is 12)."""
MAX_CORNERS = 4096
"""Most corners of a falsification box checked before any run (2^d; beyond it, 4096 random points)."""


@dataclass(frozen=True)
class SearchSpec:
    """The ``[search]`` table.

    Attributes
    ----------
    method : one of :data:`METHODS`.
    budget : simulations per scenario x controller (``nominal``: 1, the budget ignored).
    seed : the seed every draw derives from (samples, CMA-ES, random search).
    worst_case : ``falsify``/``random``: spend the whole budget on the minimum instead of stopping
        once every requirement is violated.
    population : simulations per generation (``falsify``; ``random`` batches of the same size);
        None: CMA-ES's default, 4 + floor(3 ln d).
    """

    method: str = "nominal"
    budget: int = 1
    seed: int = 0
    worst_case: bool = False
    population: int | None = None


@dataclass(frozen=True)
class Campaign:
    """A validated campaign (see the module docstring for the file).

    Attributes
    ----------
    name : label.
    controllers : registry names or resolved ``FILE.py:CLASS`` (the path absolute).
    controller_options : controller -> keyword arguments of its constructor.
    scenarios : (label, scenario) pairs, the overrides applied; the label is the built-in name or
        the file's stem.
    envelope : parameter (:data:`quadfl.sim.run.batch.PARAMETERS`) -> (kind, args) as a sweep's
        ``[vary]``: ``("uniform", (lo, hi))``, ``("list", values)`` or (monte-carlo only)
        ``("normal", (mean, std))``.
    requirements : the ``[[requirement]]`` tables, parsed.
    search : the ``[search]`` table.
    source : the file read (or ``<campaign>``).
    base_dir : the folder relative paths are resolved against.
    data : the parsed TOML.
    flights : (label, flight) pairs of the recorded flights judged (``flights``, or
        ``fallback-flights`` where one of them is absent); the label is the ``name`` given or the
        file's name without its ending (:data:`FLIGHT_SUFFIXES`).
    flights_note : one line saying that ``fallback-flights`` were judged instead, and why ("" if not).
    """

    name: str
    controllers: tuple[str, ...]
    controller_options: dict[str, dict]
    scenarios: tuple[tuple[str, Scenario], ...]
    envelope: dict[str, tuple[str, tuple]]
    requirements: tuple[Requirement, ...]
    search: SearchSpec
    source: str = "<campaign>"
    base_dir: str = "."
    data: dict = field(default_factory=dict)
    flights: tuple[tuple[str, FlightEntry], ...] = ()
    flights_note: str = ""


@contextmanager
def _as_envelope() -> Iterator[None]:
    """A sweep's ``vary.`` messages, naming the campaign's ``envelope.`` instead."""
    try:
        yield
    except ScenarioError as exc:
        text = str(exc)
        if text.startswith("vary."):
            raise ScenarioError("envelope." + text[len("vary.") :]) from None
        if text.startswith("n: "):  # the sweep's run count is the campaign's budget
            raise ScenarioError("search.budget: " + text[len("n: ") :]) from None
        raise


def _unknown(table: dict, allowed: set[str], where: str, source: str) -> None:
    unknown = set(table) - allowed
    if unknown:
        first = sorted(map(str, unknown))[0]
        raise ScenarioError(f"{where}{_name(first)}: unknown key in {source}; {did_you_mean(first, allowed, 'keys')}")


def envelope_spec(scenario: Scenario, envelope: dict[str, tuple[str, tuple]], n: int, seed: int) -> SweepSpec:
    """The sweep spec whose :func:`quadfl.studies.sweep.sample` draws a campaign's Monte Carlo samples
    (n draws of the envelope from ``seed``, parameters in sorted-name order, plus each run's noise seed)."""
    return SweepSpec(
        name="campaign",
        scenario=scenario,
        n=n,
        seed=seed,
        chunk=n,
        band=0.1,
        envelope_points=2,
        vary=dict(envelope),
        data={},
        base_dir=".",
    )


def _search(value: Any, source: str) -> SearchSpec:
    if not isinstance(value, dict):
        raise ScenarioError(f"search: expected a table with method, budget, seed, worst-case, got {_short(value)}")
    _unknown(value, _SEARCH_KEYS, "search.", source)
    method = value.get("method", "nominal")
    if method not in METHODS:
        raise ScenarioError(
            f"search.method: unknown method {_short(method)}; {did_you_mean(str(method), METHODS, 'methods')}"
        )
    budget = _int(value.get("budget", 1), "search.budget", 1)
    if budget > MAX_BUDGET:
        raise ScenarioError(f"search.budget: {budget} simulations exceeds the limit of {MAX_BUDGET}")
    seed = _int(value.get("seed", 0), "search.seed", 0)
    if seed >= 2**63:
        raise ScenarioError(f"search.seed: {seed} is not below 2^63")
    worst = value.get("worst-case", False)
    if not isinstance(worst, bool):
        raise ScenarioError(f"search.worst-case: expected true or false, got {_short(worst)}")
    population = value.get("population")
    if population is not None:
        population = _int(population, "search.population", 2)
        if population > MAX_POPULATION:
            raise ScenarioError(
                f"search.population: {population} simulations per generation exceeds the limit of {MAX_POPULATION}"
            )
    return SearchSpec(method=method, budget=budget, seed=seed, worst_case=worst, population=population)


def _controllers(value: Any, base_dir: Path) -> tuple[tuple[str, ...], dict[str, dict]]:
    from quadfl.scenario.format import check_option_name
    from quadfl.studies.sweep import _controller_ref

    items = [value] if isinstance(value, str | dict) else value
    if not isinstance(items, list) or not items:
        raise ScenarioError(
            'controllers: expected a list of names, "FILE.py:CLASS" or { name = ..., options = {...} }, '
            f"got {_short(value)}"
        )
    names: list[str] = []
    options: dict[str, dict] = {}
    for i, item in enumerate(items):
        key = f"controllers[{i}]"
        opts: dict = {}
        if isinstance(item, dict):
            _unknown(item, _CONTROLLER_KEYS, f"{key}.", "the campaign")
            if "name" not in item:
                raise ScenarioError(f"{key}.name: missing key")
            opts = item.get("options", {})
            if not isinstance(opts, dict):
                raise ScenarioError(f"{key}.options: expected a table of keyword arguments, got {_short(opts)}")
            for k in opts:
                check_option_name(k, f"{key}.options.{k}")
            item = item["name"]
        try:
            ref = _controller_ref(item, base_dir)
        except ScenarioError as exc:
            raise ScenarioError(key + str(exc)[len("controller") :]) from None
        if ref in options:
            raise ScenarioError(f"{key}: controller {_short(item)} is listed twice")
        names.append(ref)
        options[ref] = dict(opts)
    return tuple(names), options


def _scenarios(value: Any, base_dir: Path, data: dict) -> tuple[tuple[str, Scenario], ...]:
    items = [value] if isinstance(value, str) else value
    if not isinstance(items, list) or not items:
        raise ScenarioError(f"scenarios: expected a list of built-in names or files, got {_short(value)}")
    duration = data.get("duration")
    dt = data.get("dt")
    duration = None if duration is None else _number(duration, "duration")
    dt = None if dt is None else _number(dt, "dt")
    out: list[tuple[str, Scenario]] = []
    for i, ref in enumerate(items):
        key = f"scenarios[{i}]"
        if not isinstance(ref, str) or not ref:
            raise ScenarioError(f"{key}: expected a built-in name or a path, got {_short(ref)}")
        path = base_dir / ref
        try:
            is_file = ref.endswith(".toml") and path.is_file()
        except OSError as exc:
            raise ScenarioError(f"{key}: cannot read {_short(ref)}: {exc.strerror or type(exc).__name__}") from None
        try:
            scenario = load_scenario(path if is_file else ref)
        except ScenarioError as exc:
            raise ScenarioError(f"{key}: {exc}") from None
        try:
            scenario = scenario.with_overrides(duration=duration, dt=dt, duration_key="duration")
        except ScenarioError as exc:
            text = str(exc)
            for option in ("--duration", "--dt"):
                if text.startswith(option + ":"):
                    raise ScenarioError(option[2:] + text[len(option) :]) from None
            raise
        label = Path(ref).stem if is_file else ref
        if label in dict(out):
            raise ScenarioError(f"{key}: a scenario called {label!r} is listed twice")
        out.append((label, scenario))
    return tuple(out)


def flight_label(entry: FlightEntry) -> str:
    """A flight's label: its ``name``, else its file's name without the log ending (``.csv.gz``)."""
    if entry.name:
        return entry.name
    name = entry.file.name
    for suffix in sorted(FLIGHT_SUFFIXES, key=len, reverse=True):
        if name.lower().endswith(suffix) and len(name) > len(suffix):
            return name[: -len(suffix)]
    return name


def _flight_list(value: Any, key: str, base_dir: Path) -> tuple[list[FlightEntry], list[str]]:
    """The flights of ``flights`` (or ``fallback-flights``) and the files of it that are absent."""
    from quadfl.flight.flightset import _entry, load_flight_set

    items = [value] if isinstance(value, str | dict) else value
    if not isinstance(items, list) or not items:
        raise ScenarioError(
            f"{key}: expected a list of flight logs (.npz, .ulg, .csv[.gz]), flight-set TOMLs or "
            f"{{ file = ..., format = ..., map = ... }} tables, got {_short(value)}"
        )
    out: list[FlightEntry] = []
    absent: list[str] = []
    for i, item in enumerate(items):
        where = f"{key}[{i}]"
        if isinstance(item, dict):
            file = item.get("file")
            if isinstance(file, str) and file and not (base_dir / file).is_file():
                absent.append(os.path.normpath(base_dir / file))
                continue
            try:
                out.append(_entry(item, i, base_dir, "the campaign"))
            except ScenarioError as exc:
                text = str(exc)
                prefix = f"flight[{i}]"
                raise ScenarioError(
                    where + text[len(prefix) :] if text.startswith(prefix) else f"{where}: {text}"
                ) from None
            continue
        if not isinstance(item, str) or not item:
            raise ScenarioError(
                f"{where}: expected a flight log's path, a flight-set TOML or a table, got {_short(item)}"
            )
        path = base_dir / item
        try:
            present = path.is_file()
        except OSError as exc:
            raise ScenarioError(f"{where}: cannot read {_short(item)}: {exc.strerror or type(exc).__name__}") from None
        if not present:
            absent.append(os.path.normpath(path))
        elif item.endswith(".toml"):
            try:
                out.extend(load_flight_set(path))
            except QuadflError as exc:
                raise ScenarioError(f"{where}: {exc}") from None
        else:
            out.append(FlightEntry(file=path.resolve()))
    return out, absent


def _flights(data: dict, base_dir: Path, source: str) -> tuple[tuple[tuple[str, FlightEntry], ...], str]:
    """The campaign's (label, flight) pairs and the note saying fallback flights were judged ("" if not)."""
    if "flights" not in data:
        if "fallback-flights" in data:
            raise ScenarioError(f"fallback-flights: given without flights in {source}")
        return (), ""
    entries, absent = _flight_list(data["flights"], "flights", base_dir)
    note = ""
    if absent:
        if "fallback-flights" not in data:
            raise ScenarioError(
                f"flights: no such flight log {absent[0]!r} (paths are relative to the campaign's folder"
                f"{'' if len(absent) == 1 else f'; {len(absent) - 1} more absent'})"
            )
        entries, fallback_absent = _flight_list(data["fallback-flights"], "fallback-flights", base_dir)
        if fallback_absent:
            raise ScenarioError(
                f"fallback-flights: no such flight log {fallback_absent[0]!r}, and flights: {absent[0]!r} is absent "
                "too (paths are relative to the campaign's folder; give quadfl verify --flights FILE ...)"
            )
        note = (
            f"flights: {absent[0]!r}{'' if len(absent) == 1 else f' and {len(absent) - 1} more'} absent: "
            "judged fallback-flights instead"
        )
    out: list[tuple[str, FlightEntry]] = []
    for entry in entries:
        label = flight_label(entry)
        if label in dict(out):
            raise ScenarioError(f"flights: two flights are called {label!r}; give each a distinct name")
        out.append((label, entry))
    return tuple(out), note


def _given_flights(paths: list[str], option: str = "--flights") -> tuple[tuple[str, FlightEntry], ...]:
    """The (label, flight) pairs of flights given on the command line (log files or flight-set TOMLs,
    relative to the working folder)."""
    from quadfl.flight.flightset import flight_entries

    entries = flight_entries(list(paths), option)
    out: list[tuple[str, FlightEntry]] = []
    for entry in entries:
        label = flight_label(entry)
        if label in dict(out):
            raise ScenarioError(f"{option}: two flights are called {label!r}")
        out.append((label, entry))
    return tuple(out)


def _requirements(value: Any) -> tuple[Requirement, ...]:
    if not isinstance(value, list) or not value or not all(isinstance(v, dict) for v in value):
        raise ScenarioError("requirement: expected [[requirement]] tables with name and formula (at least one)")
    out: list[Requirement] = []
    for i, table in enumerate(value):
        _unknown(table, _REQUIREMENT_KEYS, f"requirement[{i}].", "the campaign")
        for k in ("name", "formula"):
            if k not in table:
                raise ScenarioError(f"requirement[{i}].{k}: missing key")
        name = table["name"]
        if not isinstance(name, str) or not name or len(name) > 80 or not name.isprintable():
            raise ScenarioError(f"requirement[{i}].name: expected a printable name of 1 to 80 characters")
        if any(r.name == name for r in out):
            raise ScenarioError(f"requirement[{i}].name: {name!r} is used twice")
        out.append(parse_requirement(name, table["formula"]))
    return tuple(out)


def _earliest(f: Formula, offset: float = 0.0) -> float:
    """The largest total lower time bound [s] along any path of nested temporal operators: a
    requirement that looks only past the horizon is vacuous (an empty window passes)."""
    if isinstance(f, Always | Eventually):
        return _earliest(f.arg, offset + f.interval.lo)
    if isinstance(f, Until):
        return max(_earliest(f.left, offset), _earliest(f.right, offset + f.interval.lo))
    if isinstance(f, Not):
        return _earliest(f.arg, offset)
    if isinstance(f, And | Or | Implies):
        return max(_earliest(f.left, offset), _earliest(f.right, offset))
    return offset  # a comparison


def _envelope(value: Any, method: str) -> dict[str, tuple[str, tuple]]:
    if not isinstance(value, dict):
        raise ScenarioError("envelope: expected a table of parameter = { distribution = [...] }")
    with _as_envelope():
        env = {name: _distribution(name, v) for name, v in value.items()}
    for name, (kind, _args) in env.items():
        if kind == "normal" and method in ("falsify", "random"):
            raise ScenarioError(
                f"envelope.{name}: {method} searches a bounded envelope; a normal distribution has no bounds "
                "(use uniform = [lo, hi] or a list)"
            )
    lag = env.get("realism.rotor_lag")
    if lag is not None:  # as a sweep's [vary] refuses it
        low = min(lag[1]) if lag[0] == "list" else (lag[1][0] if lag[0] == "uniform" else -1.0)
        if not low > 0:
            raise ScenarioError(
                "envelope.realism.rotor_lag: values must be > 0 (use a uniform range or a list of positive values)"
            )
    if method in ("falsify", "random") and not env:
        raise ScenarioError(f"envelope: {method} needs at least one parameter to search")
    return env


def box_corners(envelope: dict[str, tuple[str, tuple]]) -> dict[str, np.ndarray]:
    """The corners of a bounded envelope (each list's min and max; uniform's lo and hi), as
    parameter -> (2^d,) values; beyond :data:`MAX_CORNERS`, that many random points of the box."""
    names = sorted(envelope)
    ends = [
        (min(args), max(args)) if kind == "list" else (float(args[0]), float(args[1]))
        for kind, args in (envelope[n] for n in names)
    ]
    if 2 ** len(names) <= MAX_CORNERS:
        pts = np.array(list(itertools.product(*ends)), dtype=float).reshape(-1, len(names))
    else:
        u = np.random.default_rng(0).integers(0, 2, (MAX_CORNERS, len(names)))
        pts = np.where(u == 0, [e[0] for e in ends], [e[1] for e in ends])
    return {n: pts[:, j].copy() for j, n in enumerate(names)}


def _check_envelope(label: str, scenario: Scenario, campaign_env: dict, search: SearchSpec) -> None:
    """Every draw a run can take, checked before any run as a sweep checks its samples."""
    from quadfl.sim.run.batch import check_plant_variation

    if not campaign_env:
        return
    with _as_envelope():
        check_plant_variation(scenario.plant_vehicle, campaign_env, key="vary.")
        if search.method == "monte-carlo":
            spec = envelope_spec(scenario, campaign_env, search.budget, search.seed)
            values = sample(spec)
        else:
            values = box_corners(campaign_env)
            n = len(next(iter(values.values())))
            spec = envelope_spec(scenario, campaign_env, n, search.seed)
            if "realism.seed" not in values:
                values["realism.seed"] = np.full(n, float(scenario.realism.seed))
            _check_limits(scenario, values, n)
        try:
            check_samples(spec, values)
        except ScenarioError as exc:
            raise ScenarioError(f"{exc} (scenario {label!r})") from None


def _check_limits(scenario: Scenario, values: dict[str, np.ndarray], n: int) -> None:
    """A box whose rotor-limit corners put f_min at or above f_max is refused (as a sweep's draws are)."""
    lo, hi = values.get("realism.rotor_limits.min"), values.get("realism.rotor_limits.max")
    if lo is None and hi is None:
        return
    base = scenario.realism.rotor_limits
    lim = None if base is None else np.broadcast_to(np.asarray(base, float).reshape(-1, 2), (4, 2))
    lo_v = lo if lo is not None else np.full(n, lim[:, 0].max() if lim is not None else -np.inf)
    hi_v = hi if hi is not None else np.full(n, lim[:, 1].min() if lim is not None else np.inf)
    if np.any(lo_v >= hi_v):
        raise ScenarioError("vary.realism.rotor_limits: a corner of the envelope has f_min not below f_max")


def parse_campaign(
    data: dict, base_dir: str | Path = ".", source: str = "<campaign>", flights: list[str] | None = None
) -> Campaign:
    """Validate a parsed campaign; errors are one line naming the key (:class:`ScenarioError`).

    ``flights``: judge these flights (log files or flight-set TOMLs, relative to the working folder)
    instead of the file's ``flights`` and ``fallback-flights`` (``quadfl verify --flights``)."""
    from quadfl.control import resolve_controller

    if not isinstance(data, dict):
        raise ScenarioError(f"campaign: expected a table of keys, got {type(data).__name__}")
    _unknown(data, _KEYS, "", source)
    if "requirement" not in data:
        raise ScenarioError(f"requirement: missing key in {source}")
    if "scenarios" not in data and "flights" not in data and not flights:
        raise ScenarioError(f"scenarios: missing key in {source} (give scenarios, flights or both)")
    name = data.get("name", Path(source).stem if source != "<campaign>" else "campaign")
    if not isinstance(name, str) or not name:
        raise ScenarioError(f"name: expected a string, got {_short(name)}")
    search = _search(data.get("search", {}), source)
    requirements = _requirements(data["requirement"])
    envelope = _envelope(data.get("envelope", {}), search.method)
    base = Path(base_dir).absolute()  # FILE.py:CLASS made absolute: a counterexample runs from anywhere
    controllers, options = _controllers(data.get("controllers", ["paper"]), base)
    scenarios = _scenarios(data["scenarios"], base, data) if "scenarios" in data else ()
    if flights:
        recorded, flights_note = _given_flights(flights), ""
    else:
        recorded, flights_note = _flights(data, base, source)
    for label, _entry in recorded:
        if label in dict(scenarios):
            raise ScenarioError(
                f"{'--flights' if flights else 'flights'}: a flight and a scenario are both called {label!r}; "
                "give the flight a name"
            )
    for label, sc in scenarios:
        for req in requirements:
            try:
                check_windows(req.tree, sc.dt, req.name)
            except ScenarioError as exc:
                raise ScenarioError(f"{exc} (scenario {label!r})") from None
            start = _earliest(req.tree)
            if start > sc.duration * (1 + 1e-12):
                raise ScenarioError(
                    f"requirement {req.name!r}: it looks at t >= {start:g} s, past the horizon {sc.duration:g} s "
                    f"of scenario {label!r} (vacuously true); raise duration or move the window"
                )
        _check_envelope(label, sc, envelope, search)
        for i, ref in enumerate(controllers):  # a missing file or class, a failing constructor: one line now
            try:
                resolve_controller(
                    ref,
                    sc.vehicle.params,
                    sc.gains,
                    option=f"controllers[{i}]",
                    options=options[ref] or None,
                    gains_given=sc.gains_given,
                )
            except QuadflError as exc:
                raise type(exc)(f"{exc} (scenario {label!r})") from None
    return Campaign(
        name=name,
        controllers=controllers,
        controller_options=options,
        scenarios=scenarios,
        envelope=envelope,
        requirements=requirements,
        search=search,
        source=source,
        base_dir=str(base),
        data=data,
        flights=recorded,
        flights_note=flights_note,
    )


def builtin_campaign_names() -> list[str]:
    """Names of the campaigns shipped with the package (``quadfl/verify/campaigns/*.toml``)."""
    try:
        files = resources.files("quadfl.verify").joinpath("campaigns")
        return sorted(p.name[:-5] for p in files.iterdir() if p.name.endswith(".toml"))
    except (FileNotFoundError, NotADirectoryError):
        return []


def builtin_campaigns() -> list[tuple[str, str]]:
    """(name, one-line description) of each built-in campaign (its file's ``description``), by name."""
    out = []
    for name in builtin_campaign_names():
        text = resources.files("quadfl.verify").joinpath("campaigns", f"{name}.toml").read_text()
        data = loads_toml(text, f"built-in campaign {name!r}", "campaign")
        out.append((name, str(data.get("description", "")).strip()))
    return out


def load_campaign(name_or_path: str | Path, flights: list[str] | None = None) -> Campaign:
    """Read and validate a campaign: a built-in name (:func:`builtin_campaign_names`) or a TOML file
    (read by :func:`quadfl.tomlfile.read_toml`: its size and nesting bounded before parsing).
    ``flights``: as :func:`parse_campaign`'s."""
    key = str(name_or_path)
    if key in builtin_campaign_names():
        res = resources.files("quadfl.verify").joinpath("campaigns", f"{key}.toml")
        source = f"built-in campaign {key!r}"
        with resources.as_file(res) as path:
            data = loads_toml(res.read_text(), source, "campaign")
            return parse_campaign(data, Path(path).parent, source, flights)
    path = Path(key)
    if not key.endswith(".toml") and not path.exists():
        names = builtin_campaign_names()
        raise ScenarioError(
            f"campaign: no such file or built-in campaign {key!r}"
            + (f"; {did_you_mean(key, names, 'built-in campaigns')} (quadfl verify --list)" if names else "")
        )
    data = read_toml(path, "campaign")
    return parse_campaign(data, path.parent, str(path), flights)

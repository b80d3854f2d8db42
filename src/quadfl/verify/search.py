"""Running a campaign: nominal runs, Monte Carlo, CMA-ES falsification and random search over the envelope.

A campaign's recorded ``flights`` are read, checked and judged first, before any simulation
(:mod:`quadfl.verify.recorded`: one finding per requirement x flight, method ``recorded``); their
findings follow the simulations' in the result.

Per scenario x controller (:func:`run_campaign`), every simulation is judged against every
requirement from the batch's own arrays (:func:`quadfl.verify.signals.compute_signals`,
:func:`quadfl.verify.monitor.robustness` with each simulation's recorded rows), and each
requirement keeps its worst robustness, the parameters and log of the simulation that gave it, its
witness (:func:`quadfl.verify.monitor.explain`) and its best-so-far history.

Methods (``[search] method``):

* ``nominal``: the scenario once, as written (the budget is ignored).
* ``monte-carlo``: ``budget`` draws of the envelope, exactly as a sweep with ``n = budget`` and the
  campaign's seed draws them (:func:`quadfl.studies.sweep.sample`: each run's noise seed too), run in
  chunks of at most :data:`MAX_CHUNK_ROWS` log rows; the violation rate of each requirement with a
  95 % Clopper-Pearson interval (``scipy.stats.binomtest(k, n).proportion_ci(0.95, "exact")``).
* ``falsify``: CMA-ES (pycma, ask/tell) on the envelope's box normalised to [0, 1] per parameter
  (``uniform`` linearly; a ``list`` as equal cells of [0, 1], one per value), started at the centre
  with step 0.3. **One search per requirement**, in the file's order, each minimising that
  requirement's robustness (robustness of different requirements has different units, so their
  minimum is not a meaningful objective); the budget is shared out among the searches still to run
  (an early stop leaves its rest to the next ones), and every simulation is judged against every
  requirement, so each requirement's worst is over all simulations spent. A search stops at its
  requirement's first violation (one already violated is skipped), or with ``worst-case = true``
  spends its share; CMA-ES restarts (next seed) when it converges before that. Each generation's
  population is one :func:`~quadfl.sim.run.batch.simulate_batch` call (split only beyond
  :data:`MAX_CHUNK_ROWS` rows).
* ``random``: uniform random search over the same box and budget (the baseline), in batches of the
  CMA-ES population size; stops once every requirement is violated (or spends the budget with
  ``worst-case``).

A failed simulation (singular or diverged) violates every requirement: its robustness is −inf
(nothing a controller does is worse than losing the vehicle); its witness is taken on the rows it
recorded. A NaN robustness (a term of the formula undefined on a recorded sample, as a division by
zero: :mod:`quadfl.verify.monitor`) is kept as NaN, the value the monitor and ``quadfl run`` give,
and ranks as the worst, with −inf. A requirement is violated when its robustness is < 0 or NaN (0 is a
pass: ``abs(e_z) <= 5 cm`` holds at 5 cm), and passes only when its worst is finite and >= 0
(:func:`quadfl.verify.monitor.passes`). CMA-ES is told a finite stand-in for −inf and NaN (below
every finite value seen), so that its ranking stays sound.

Every draw derives from ``[search] seed`` (``numpy.random.SeedSequence`` of the seed, the method, the
scenario's and controller's positions and the requirement's), so a campaign is reproduced by its
file and seed, whatever the threads, chunks or tasks: each simulation depends only on its own inputs.

On Dask (``run_campaign(..., scheduler="tcp://HOST:PORT")`` or ``client=``; ``quadfl verify
--scheduler``), each batch's simulations run as tasks of at most ``chunk`` simulations
(:func:`run_verify_chunk`: the campaign's parsed file and folder, the scenario's and controller's
positions and the slice's override arrays in; robustness (R, n), statuses and messages out). The
search itself (CMA-ES, the tracks) stays here, so it sees the same numbers in the same order as
in-process, and its findings are the same field for field. Logs are not shipped: each requirement's
worst simulation is rerun here once at the end (a batch of one, bit for bit the same run; a
different robustness, as from a worker of another MuJoCo build, is refused with one line). Ctrl-C (or ``stop.set()``) ends the run at the batch it interrupts and returns what
the finished batches found, ``interrupted=True``.
"""

from __future__ import annotations

import math
import os
import time
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from typing import TYPE_CHECKING, Any

import numpy as np

from quadfl.errors import QuadflError
from quadfl.log import SimLog
from quadfl.scenario.format import Scenario
from quadfl.verify.campaign import Campaign, envelope_spec
from quadfl.verify.finding import Finding
from quadfl.verify.monitor import Witness, explain, passes, robustness, violates
from quadfl.verify.signals import compute_signals
from quadfl.verify.stl import Requirement, signals_of

if TYPE_CHECKING:
    from quadfl.verify.recorded import RecordedFlight

__all__ = [
    "MAX_CHUNK_ROWS",
    "CMA_SIGMA0",
    "Finding",
    "CampaignResult",
    "run_campaign",
    "counterexample_overrides",
    "box_map",
    "run_verify_chunk",
    "signal_names",
    "simulated_parameters",
]

MAX_CHUNK_ROWS = 4_000_000
"""Most log rows (simulations x (steps + 1)) one batch records in full: about 241 bytes a row (the
core log's 26 float64, the applied forces' 4 and the saturation flag), so about 1 GB at most."""

CMA_SIGMA0 = 0.3
"""CMA-ES's initial step on the [0, 1] box (about a third of each parameter's range)."""


@dataclass
class CampaignResult:
    """Every finding of a campaign, its wall time [s] and whether it was interrupted."""

    campaign: Campaign
    findings: list[Finding]
    wall_time: float
    interrupted: bool = False


class _Interrupted(Exception):
    """``stop`` was set."""


def box_map(envelope: dict[str, tuple[str, tuple]]) -> tuple[list[str], Callable[[np.ndarray], dict]]:
    """(names in sorted order, x (N, d) in [0, 1] -> name -> (N,) values) for a bounded envelope:
    uniform [lo, hi] as lo + x (hi − lo), a list of L values as the value of cell floor(x L)."""
    names = sorted(envelope)

    def to_values(x: np.ndarray) -> dict[str, np.ndarray]:
        x = np.clip(np.asarray(x, dtype=float).reshape(-1, len(names)), 0.0, 1.0)
        out = {}
        for j, name in enumerate(names):
            kind, args = envelope[name]
            if kind == "list":
                vals = np.asarray(args, dtype=float)
                out[name] = vals[np.minimum((x[:, j] * len(vals)).astype(int), len(vals) - 1)]
            else:
                lo, hi = float(args[0]), float(args[1])
                out[name] = np.minimum(lo + x[:, j] * (hi - lo), hi)
        return out

    return names, to_values


@dataclass
class _Track:
    """One requirement's running worst on one scenario x controller."""

    values: list[float] = field(default_factory=list)
    best: float = math.inf
    params: dict[str, float] = field(default_factory=dict)
    log: SimLog | None = None
    witness: Witness | None = None
    status: str = "completed"
    message: str = ""
    first: int | None = None
    index: int | None = None
    """The worst simulation's number (0-based, in the order spent); None before the first."""

    @property
    def violated(self) -> bool:
        return self.first is not None


class _Pair:
    """Simulations of one scenario x controller, each judged against every requirement.

    With ``remote`` (a :class:`_Remote`), each batch runs as Dask tasks (:func:`run_verify_chunk`) that
    return robustness and statuses only; the worst simulations' logs and witnesses are rebuilt here at
    the end (:meth:`_rebuild`: that one simulation again, as a batch of one, which is bit for bit the
    same run)."""

    def __init__(
        self,
        scenario: Scenario,
        controller,
        requirements: tuple[Requirement, ...],
        nthread: int,
        tick,
        remote: _Remote | None = None,
    ):
        self.scenario = scenario
        self.controller = controller
        self.requirements = requirements
        self.names = signal_names(requirements)
        self.tracks = [_Track() for _ in requirements]
        self.own: list[int] | None = None  # falsify: simulations each requirement's own search spent
        self.nthread = nthread
        self.tick = tick
        self.remote = remote
        self.spent = 0

    def chunk(self) -> int:
        return max(1, MAX_CHUNK_ROWS // (self.scenario.n_steps + 1))

    def run(self, overrides: dict[str, np.ndarray], n: int) -> np.ndarray:
        """Simulate n runs (in chunks of :meth:`chunk`) and return their robustness (R, n)."""
        out = []
        size = self.chunk()
        for start in range(0, n, size):
            part = {k: v[start : start + size] for k, v in overrides.items()}
            out.append(self._batch(part, min(size, n - start)))
        return np.concatenate(out, axis=1)

    def _batch(self, overrides: dict[str, np.ndarray], n: int) -> np.ndarray:
        dt = self.scenario.dt
        if self.remote is not None:
            rob, status, messages = self.remote.run(overrides, n)
            self._record(rob, status, messages, overrides, n, None)
        else:
            res, sig, rob = _simulate_and_judge(
                self.scenario, self.controller, self.requirements, self.names, overrides, n, self.nthread
            )

            def worst(r: int, j: int) -> tuple[SimLog, Witness]:
                return res.log(j), _witness(self.requirements[r], sig, dt, j, res.rows)

            self._record(rob, res.status, res.messages, overrides, n, worst)
        self.spent += n
        self.tick(n)
        return rob

    def _record(self, rob, status, messages, overrides, n: int, worst) -> None:
        """Each requirement's running worst, first violation and values after one batch; ``worst(r, j)``
        gives simulation j's log and requirement r's witness (None: rebuilt at the end)."""
        for r in range(len(self.requirements)):
            track = self.tracks[r]
            new = None
            for j in range(n):
                value = float(rob[r, j])
                track.values.append(value)
                if track.first is None and violates(value):
                    track.first = self.spent + j + 1
                if _rank(value) < _rank(track.best) or (new is None and track.index is None):  # +inf: the first
                    track.best, new = value, j
            if new is not None:
                track.index = self.spent + new
                track.params = {k: float(v[new]) for k, v in overrides.items()}
                track.status, track.message = str(status[new]), messages[new]
                track.log, track.witness = worst(r, new) if worst is not None else (None, None)

    def _rebuild(self) -> None:
        """The worst logs and witnesses a remote run did not ship: each worst simulation once more, here."""
        dt = self.scenario.dt
        done: dict[int, tuple] = {}
        for r, track in enumerate(self.tracks):
            if track.index is None or track.log is not None:
                continue
            if track.index not in done:
                ov = {k: np.array([v]) for k, v in track.params.items()}
                done[track.index] = _simulate_and_judge(
                    self.scenario, self.controller, self.requirements, self.names, ov, 1, self.nthread
                )
            res, sig, rob = done[track.index]
            if not _same(float(rob[r, 0]), track.best):  # a worker of another build (MuJoCo, numpy) gave another run
                raise QuadflError(
                    f"requirement {self.requirements[r].name!r}: simulation {track.index + 1} gave robustness "
                    f"{track.best!r} on its Dask worker and {float(rob[r, 0])!r} rerun here; run the workers "
                    "on the same versions as this machine"
                )
            track.log = res.log(0)
            track.witness = _witness(self.requirements[r], sig, dt, 0, res.rows)

    def findings(self, campaign: Campaign, scenario: str, controller: str) -> list:
        from scipy.stats import binomtest

        self._rebuild()
        out = []
        search = campaign.search
        for r, (req, track) in enumerate(zip(self.requirements, self.tracks)):
            values = np.asarray(track.values, dtype=float)
            prob = None
            if search.method == "monte-carlo" and len(values):
                k = int(np.sum(~(values >= 0)))  # negative or NaN
                ci = binomtest(k, len(values)).proportion_ci(0.95, method="exact")
                prob = (k / len(values), float(ci.low), float(ci.high))
            out.append(
                Finding(
                    requirement=req.name,
                    scenario=scenario,
                    controller=controller,
                    passed=not track.violated and passes(track.best),
                    robustness=track.best,
                    witness=track.witness or Witness(track.best, -1, math.nan, None, math.nan, (), ""),
                    worst_parameters=simulated_parameters(self.scenario, track.params),
                    simulations=self.spent,
                    history=np.minimum.accumulate(values) if len(values) else values,
                    first_violation=track.first,
                    probability=prob,
                    method=search.method,
                    seed=search.seed,
                    worst_log=track.log,
                    worst_status=track.status,
                    worst_message=track.message,
                    worst_simulation=None if track.index is None else track.index + 1,
                    search_simulations=None if self.own is None else self.own[r],
                )
            )
        return out


def _rank(value: float) -> float:
    """The order of worst: the value, NaN (undefined) as −inf."""
    return -math.inf if math.isnan(value) else value


def _same(a: float, b: float) -> bool:
    """The same robustness: equal, or both NaN."""
    return a == b or (math.isnan(a) and math.isnan(b))


def simulated_parameters(scenario: Scenario, params: dict[str, float]) -> dict[str, float]:
    """``params`` (a simulation's override values) as the simulation used them: ``realism.latency``
    rounded to whole steps dt (:func:`quadfl.sim.run.batch.case`), the others as drawn."""
    out = dict(params)
    if "realism.latency" in out:
        from quadfl.sim.run.batch import case

        sc, _ = case(scenario, {"realism.latency": np.array([out["realism.latency"]])}, 0)
        out["realism.latency"] = float(sc.realism.latency)
    return out


def signal_names(requirements: tuple[Requirement, ...]) -> list[str]:
    """The signals the requirements read, and ``t``, in sorted order."""
    return sorted({"t", *(s for r in requirements for s in signals_of(r.tree))})


def _simulate_and_judge(
    scenario: Scenario,
    controller,
    requirements: tuple[Requirement, ...],
    names: list[str],
    overrides: dict[str, np.ndarray],
    n: int,
    nthread: int,
):
    """One batch: (its :class:`~quadfl.sim.run.batch.BatchResult`, its signals, robustness (R, n)), a failed
    or NaN simulation at −inf. The one place a batch is judged, in-process or in a Dask task."""
    from quadfl.sim.run.batch import simulate_batch

    res = simulate_batch(scenario, n, overrides or None, controller=controller, nthread=nthread, record="full")
    dt = scenario.dt
    sig = compute_signals(res.arrays, dt, names)
    failed = res.status != "completed"
    rob = np.empty((len(requirements), n))
    for r, req in enumerate(requirements):
        v = robustness(req.tree, sig, dt, res.rows)
        rob[r] = np.where(failed, -math.inf, v)  # NaN (undefined) kept: the monitor's and quadfl run's value
    return res, sig, rob


_CAMPAIGN_CACHE: dict[str, Campaign] = {}


def _campaign_from(data: dict, base_dir: str, source: str) -> Campaign:
    """The campaign a task was given as plain data, parsed once per process."""
    import json

    from quadfl.verify.campaign import parse_campaign

    data = {k: v for k, v in data.items() if k not in ("flights", "fallback-flights")}  # judged here, not there
    key = json.dumps([data, base_dir, source], sort_keys=True, default=str)
    campaign = _CAMPAIGN_CACHE.get(key)
    if campaign is None:
        campaign = _CAMPAIGN_CACHE[key] = parse_campaign(data, base_dir, source)
    return campaign


def run_verify_chunk(
    data: dict, base_dir: str, source: str, si: int, ci: int, overrides: dict[str, np.ndarray], nthread: int
) -> dict:
    """One Dask task: simulations with ``overrides`` (name -> (n,) values) of scenario ``si`` flown by
    controller ``ci`` of the campaign parsed from ``data`` (its folder ``base_dir``), judged against every
    requirement. Returns plain data: ``robustness`` (R, n), ``status`` (n,) and ``messages``."""
    campaign = _campaign_from(data, base_dir, source)
    scenario = campaign.scenarios[si][1]
    controller = make_controller(campaign, campaign.controllers[ci], scenario)
    n = len(next(iter(overrides.values()))) if overrides else 1
    reqs = campaign.requirements
    res, _, rob = _simulate_and_judge(scenario, controller, reqs, signal_names(reqs), overrides, n, nthread)
    return {"robustness": rob, "status": res.status, "messages": list(res.messages)}


@dataclass
class _Remote:
    """Where a scenario x controller's batches run: Dask tasks of at most ``task`` simulations each."""

    client: Any
    campaign: Campaign
    si: int
    ci: int
    nthread: int
    task: int | None

    def run(self, overrides: dict[str, np.ndarray], n: int) -> tuple[np.ndarray, np.ndarray, list[str]]:
        c = self.campaign
        size = self.task or max(1, -(-n // _worker_threads(self.client)))
        futures = [
            self.client.submit(
                run_verify_chunk,
                c.data,
                os.path.abspath(c.base_dir),  # a worker's working folder need not be this one's
                c.source,
                self.si,
                self.ci,
                {k: v[start : start + size] for k, v in overrides.items()},
                self.nthread,
                pure=False,
            )
            for start in range(0, n, size)
        ]
        try:
            parts = self.client.gather(futures)  # in submission order
        finally:
            self.client.cancel([f for f in futures if not f.done()])
        return (
            np.concatenate([p["robustness"] for p in parts], axis=1),
            np.concatenate([p["status"] for p in parts]),
            [m for p in parts for m in p["messages"]],
        )


def _worker_threads(client) -> int:
    try:
        return max(1, sum(client.nthreads().values()))
    except Exception:  # a scheduler that does not say
        return 1


def _witness(req: Requirement, sig: dict, dt: float, j: int, rows: np.ndarray) -> Witness:
    if int(rows[j]) == 0:  # failed before its first row: nothing to point at
        return Witness(-math.inf, -1, math.nan, None, math.nan, (), "")
    return explain(req.tree, sig, dt, j, rows)


def _seed(*key: int) -> int:
    """A seed in [1, 2^31 - 1] derived from ``key`` (the campaign's seed first)."""
    return int(np.random.SeedSequence(list(key)).generate_state(1)[0] % (2**31 - 2)) + 1


def _stand_in(values: np.ndarray, seen: list[float]) -> np.ndarray:
    """What CMA-ES is told: −inf (a failure) and NaN (undefined) below every finite value seen, +inf above."""
    finite = [v for v in seen if math.isfinite(v)] + [float(v) for v in values if math.isfinite(v)]
    lo, hi = (min(finite), max(finite)) if finite else (0.0, 0.0)
    out = np.where((values == -math.inf) | np.isnan(values), lo - max(1.0, abs(lo)), values)
    return np.where(out == math.inf, hi + max(1.0, abs(hi)), out)


def _cma(d: int, seed: int, population: int | None):
    import cma

    rng = np.random.default_rng(seed)
    opts: dict[str, Any] = {
        "bounds": [0.0, 1.0],
        "seed": math.nan,  # pycma leaves numpy's global generator alone; draws come from ``randn``
        "randn": lambda *shape: rng.standard_normal(shape),
        "verbose": -9,
        "verb_log": 0,
        "verb_disp": 0,
        "tolfun": 1e-12,
    }
    if population is not None:
        opts["popsize"] = population
    if d == 1:  # pycma 4.6's default cap on the std (a third of the range) fails in one dimension
        opts["maxstd"] = math.inf
    return cma.CMAEvolutionStrategy(d * [0.5], CMA_SIGMA0, opts)


def _default_population(d: int) -> int:
    return 4 + int(3 * math.log(d))


def _falsify(pair: _Pair, campaign: Campaign, si: int, ci: int, check) -> None:
    search = campaign.search
    names, to_values = box_map(campaign.envelope)
    d = len(names)
    pair.own = [0] * len(pair.requirements)
    for r in range(len(pair.requirements)):
        left = search.budget - pair.spent
        share = left // (len(pair.requirements) - r)
        if share <= 0 or (pair.tracks[r].violated and not search.worst_case):
            continue
        used, restart = 0, 0
        es = _cma(d, _seed(search.seed, 3, si, ci, r, restart), search.population)
        seen: list[float] = []
        while used < share:
            check()
            xs = es.ask()
            k = min(len(xs), share - used)
            rob = pair.run(to_values(np.array(xs[:k])), k)[r]
            used += k
            pair.own[r] += k
            if not search.worst_case and pair.tracks[r].violated:
                break
            if k < len(xs):
                break
            es.tell(xs, list(_stand_in(rob, seen)))
            seen += [float(v) for v in rob]
            if es.stop():
                restart += 1
                es = _cma(d, _seed(search.seed, 3, si, ci, r, restart), search.population)


def _random(pair: _Pair, campaign: Campaign, si: int, ci: int, check) -> None:
    search = campaign.search
    names, to_values = box_map(campaign.envelope)
    rng = np.random.default_rng(_seed(search.seed, 2, si, ci))
    size = search.population or _default_population(len(names))
    while pair.spent < search.budget:
        check()
        k = min(size, search.budget - pair.spent)
        pair.run(to_values(rng.random((k, len(names)))), k)
        if not search.worst_case and all(t.violated for t in pair.tracks):
            break


def _monte_carlo(pair: _Pair, campaign: Campaign, check) -> None:
    from quadfl.studies.sweep import sample

    search = campaign.search
    values = sample(envelope_spec(pair.scenario, campaign.envelope, search.budget, search.seed))
    size = pair.chunk()
    for start in range(0, search.budget, size):
        check()
        n = min(size, search.budget - start)
        pair.run({k: v[start : start + n] for k, v in values.items()}, n)


def make_controller(campaign: Campaign, ref: str, scenario: Scenario):
    """Controller ``ref`` of the campaign, built for ``scenario``'s vehicle and gains with its options."""
    from quadfl.control import resolve_controller

    return resolve_controller(
        ref,
        scenario.vehicle.params,
        scenario.gains,
        option="controllers",
        options=campaign.controller_options.get(ref) or None,
        gains_given=scenario.gains_given,
    )


def run_campaign(
    campaign: Campaign,
    *,
    threads: int | None = None,
    progress: Callable[[int, int], None] | None = None,
    stop=None,
    scheduler: str | None = None,
    client=None,
    chunk: int | None = None,
    flights: list[RecordedFlight] | None = None,
) -> CampaignResult:
    """Run every scenario x controller of ``campaign`` with its search; see the module docstring.

    Parameters
    ----------
    threads : threads of each batch (default: all CPUs; on Dask, of each task: default 1).
    progress : called ``(done, total)`` simulations after each batch (a generation or a chunk).
    stop : an object with ``is_set()`` (a ``threading.Event``): once set, the run ends before its
        next batch, as on Ctrl-C.
    scheduler, client : run each batch as Dask tasks (:func:`run_verify_chunk`) on the scheduler at
        this address (``tcp://HOST:PORT``, connected by :func:`quadfl.studies.sweep.connect`: one line
        when it does not answer) or on this ``dask.distributed.Client``. The findings are the same as
        in-process, field for field.
    chunk : on Dask, most simulations per task (default: a batch shared out over the workers' threads).
    flights : the campaign's flights already read and checked
        (:func:`quadfl.verify.recorded.read_campaign_flights`); default: read here, before any simulation.
    """
    if client is not None or scheduler is None:
        return _run_campaign(campaign, threads, progress, stop, client, chunk, flights)
    from quadfl.studies.sweep import connect

    own = connect(scheduler)  # one line, within SCHEDULER_TIMEOUT_S, before any simulation
    try:
        return _run_campaign(campaign, threads, progress, stop, own, chunk, flights)
    finally:
        own.close()


def _run_campaign(campaign: Campaign, threads, progress, stop, client, chunk, flights=None) -> CampaignResult:
    from quadfl.sim.run.batch import Stopped
    from quadfl.verify.recorded import judge_flights

    t0 = time.perf_counter()
    recorded = judge_flights(campaign, flights)  # read and checked before any simulation (one line on bad input)
    search = campaign.search
    per_pair = 1 if search.method == "nominal" else search.budget
    total = per_pair * len(campaign.scenarios) * len(campaign.controllers)
    nthread = threads if threads else (os.cpu_count() or 1)
    task_threads = threads or 1  # each Dask task's (its worker's CPUs are not this machine's)
    done = [0]

    def tick(n: int) -> None:
        done[0] += n
        if progress is not None:
            progress(done[0], total)

    def check() -> None:
        if stop is not None and stop.is_set():
            raise _Interrupted

    findings: list[Finding] = []
    interrupted = False
    for si, (label, scenario) in enumerate(campaign.scenarios):
        for ci, ref in enumerate(campaign.controllers):
            remote = None if client is None else _Remote(client, campaign, si, ci, task_threads, chunk)
            controller = make_controller(campaign, ref, scenario)
            pair = _Pair(scenario, controller, campaign.requirements, nthread, tick, remote)
            try:
                if search.method == "nominal":
                    check()
                    pair.run({}, 1)
                elif search.method == "monte-carlo":
                    _monte_carlo(pair, campaign, check)
                elif search.method == "falsify":
                    _falsify(pair, campaign, si, ci, check)
                else:
                    _random(pair, campaign, si, ci, check)
            except (KeyboardInterrupt, Stopped, _Interrupted):
                interrupted = True
            if pair.spent:
                findings += pair.findings(campaign, label, ref)
            if interrupted:
                return CampaignResult(campaign, findings + recorded, time.perf_counter() - t0, True)
    return CampaignResult(campaign, findings + recorded, time.perf_counter() - t0, interrupted)


def counterexample_overrides(campaign: Campaign, finding: Finding) -> Scenario:
    """The finding's scenario with its worst simulation's parameters folded in, run on MuJoCo and
    flown by the finding's controller: ``simulate(sc, controller=make_controller(campaign, ...))``
    equals that batch simulation bit for bit (the batch's own rule, :func:`quadfl.sim.run.batch.case`).

    A varied plant becomes the scenario's ``plant`` vehicle: the plant vehicle's MuJoCo model with
    those parameters written in (:attr:`quadfl.model.vehicle.Vehicle.model_base`, as the batch
    writes them; the controller keeps ``vehicle``'s model); initial state and realism values are
    set in ``initial`` and ``realism``.
    """
    from quadfl.sim.run.batch import case

    scenario = dict(campaign.scenarios)[finding.scenario]
    sc, plant = case(scenario, {k: np.array([v]) for k, v in finding.worst_parameters.items()}, 0)
    if plant is not None:  # on the plant vehicle's own model, the parameters written in as the batch does
        sc = replace(sc, plant=replace(sc.plant_vehicle, params=plant, model_base=sc.plant_vehicle))
    return replace(
        sc,
        engine="mujoco",
        controller=finding.controller,
        controller_options=dict(campaign.controller_options.get(finding.controller, {})),
    )

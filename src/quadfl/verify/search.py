"""Running a campaign: nominal runs, Monte Carlo, CMA-ES falsification and random search over the envelope.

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
  population is one :func:`~quadfl.sim.batch.simulate_batch` call (split only beyond
  :data:`MAX_CHUNK_ROWS` rows).
* ``random``: uniform random search over the same box and budget (the baseline), in batches of the
  CMA-ES population size; stops once every requirement is violated (or spends the budget with
  ``worst-case``).

A failed simulation (singular or diverged) violates every requirement: its robustness is −inf
(nothing a controller does is worse than losing the vehicle); its witness is taken on the rows it
recorded. A NaN robustness (a NaN in a recorded signal) counts as a failure too. A requirement is
violated when its robustness is < 0 (0 is a pass: ``abs(e_z) <= 5 cm`` holds at 5 cm). CMA-ES is told
a finite stand-in for −inf (below every finite value seen), so that its ranking stays sound.

Every draw derives from ``[search] seed`` (``numpy.random.SeedSequence`` of the seed, the method, the
scenario's and controller's positions and the requirement's), so a campaign is reproduced by its
file and seed. Ctrl-C (or ``stop.set()``) ends the run at the batch it interrupts and returns what
the finished batches found, ``interrupted=True``.
"""

from __future__ import annotations

import math
import os
import time
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np

from quadfl.sim.log import SimLog
from quadfl.sim.scenarios import Scenario
from quadfl.verify.campaign import Campaign, envelope_spec
from quadfl.verify.monitor import Witness, explain, robustness
from quadfl.verify.signals import compute_signals
from quadfl.verify.stl import Requirement, signals_of

__all__ = [
    "MAX_CHUNK_ROWS",
    "CMA_SIGMA0",
    "Finding",
    "CampaignResult",
    "run_campaign",
    "counterexample_overrides",
    "box_map",
]

MAX_CHUNK_ROWS = 4_000_000
"""Most log rows (simulations x (steps + 1)) one batch records in full: about 241 bytes a row (the
core log's 26 float64, the applied forces' 4 and the saturation flag), so about 1 GB at most."""

CMA_SIGMA0 = 0.3
"""CMA-ES's initial step on the [0, 1] box (about a third of each parameter's range)."""


@dataclass
class Finding:
    """The verdict material of one requirement x scenario x controller.

    Attributes
    ----------
    requirement, scenario, controller : names (the scenario's campaign label).
    passed : no simulation violated it (worst robustness >= 0).
    robustness : the worst robustness found, in the units of its predicates (−inf: a simulation failed).
    witness : where the worst simulation's robustness is attained.
    worst_parameters : the worst simulation's override values (``{}`` for nominal).
    simulations : simulations spent on this scenario x controller.
    history : (simulations,) best-so-far worst robustness after each simulation.
    first_violation : simulations spent until the first violation, or None.
    probability : monte-carlo: (violation rate, 95 % Clopper-Pearson lo, hi); else None.
    method, seed : the campaign's search.
    worst_log : the worst simulation's log.
    worst_status, worst_message : that simulation's exit status ("completed", "singular",
        "diverged") and message.
    """

    requirement: str
    scenario: str
    controller: str
    passed: bool
    robustness: float
    witness: Witness
    worst_parameters: dict[str, float]
    simulations: int
    history: np.ndarray
    first_violation: int | None
    probability: tuple[float, float, float] | None
    method: str
    seed: int
    worst_log: SimLog | None = None
    worst_status: str = "completed"
    worst_message: str = ""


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

    @property
    def violated(self) -> bool:
        return self.first is not None


class _Pair:
    """Simulations of one scenario x controller, each judged against every requirement."""

    def __init__(self, scenario: Scenario, controller, requirements: tuple[Requirement, ...], nthread: int, tick):
        self.scenario = scenario
        self.controller = controller
        self.requirements = requirements
        self.names = sorted({"t", *(s for r in requirements for s in signals_of(r.tree))})
        self.tracks = [_Track() for _ in requirements]
        self.nthread = nthread
        self.tick = tick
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
        from quadfl.sim.batch import simulate_batch

        res = simulate_batch(
            self.scenario, n, overrides or None, controller=self.controller, nthread=self.nthread, record="full"
        )
        dt = self.scenario.dt
        sig = compute_signals(res.arrays, dt, self.names)
        failed = res.status != "completed"
        rob = np.empty((len(self.requirements), n))
        for r, req in enumerate(self.requirements):
            v = robustness(req.tree, sig, dt, res.rows)
            rob[r] = np.where(failed | np.isnan(v), -math.inf, v)
            track = self.tracks[r]
            new = None
            for j in range(n):
                track.values.append(float(rob[r, j]))
                if track.first is None and rob[r, j] < 0:
                    track.first = self.spent + j + 1
                if rob[r, j] < track.best or (new is None and track.log is None):  # +inf: the first
                    track.best, new = float(rob[r, j]), j
            if new is not None:
                track.params = {k: float(v[new]) for k, v in overrides.items()}
                track.log = res.log(new)
                track.status, track.message = str(res.status[new]), res.messages[new]
                track.witness = _witness(req, sig, dt, new, res.rows)
        self.spent += n
        self.tick(n)
        return rob

    def findings(self, campaign: Campaign, scenario: str, controller: str) -> list:
        from scipy.stats import binomtest

        out = []
        search = campaign.search
        for req, track in zip(self.requirements, self.tracks):
            values = np.asarray(track.values, dtype=float)
            prob = None
            if search.method == "monte-carlo" and len(values):
                k = int(np.sum(values < 0))
                ci = binomtest(k, len(values)).proportion_ci(0.95, method="exact")
                prob = (k / len(values), float(ci.low), float(ci.high))
            out.append(
                Finding(
                    requirement=req.name,
                    scenario=scenario,
                    controller=controller,
                    passed=not track.violated,
                    robustness=track.best,
                    witness=track.witness or Witness(track.best, -1, math.nan, None, math.nan, (), ""),
                    worst_parameters=dict(track.params),
                    simulations=self.spent,
                    history=np.minimum.accumulate(values) if len(values) else values,
                    first_violation=track.first,
                    probability=prob,
                    method=search.method,
                    seed=search.seed,
                    worst_log=track.log,
                    worst_status=track.status,
                    worst_message=track.message,
                )
            )
        return out


def _witness(req: Requirement, sig: dict, dt: float, j: int, rows: np.ndarray) -> Witness:
    if int(rows[j]) == 0:  # failed before its first row: nothing to point at
        return Witness(-math.inf, -1, math.nan, None, math.nan, (), "")
    return explain(req.tree, sig, dt, j, rows)


def _seed(*key: int) -> int:
    """A seed in [1, 2^31 - 1] derived from ``key`` (the campaign's seed first)."""
    return int(np.random.SeedSequence(list(key)).generate_state(1)[0] % (2**31 - 2)) + 1


def _stand_in(values: np.ndarray, seen: list[float]) -> np.ndarray:
    """What CMA-ES is told: −inf (a failure) below every finite value seen, +inf above."""
    finite = [v for v in seen if math.isfinite(v)] + [float(v) for v in values if math.isfinite(v)]
    lo, hi = (min(finite), max(finite)) if finite else (0.0, 0.0)
    out = np.where(values == -math.inf, lo - max(1.0, abs(lo)), values)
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
) -> CampaignResult:
    """Run every scenario x controller of ``campaign`` with its search; see the module docstring.

    Parameters
    ----------
    threads : threads of each batch (default: all CPUs).
    progress : called ``(done, total)`` simulations after each batch (a generation or a chunk).
    stop : an object with ``is_set()`` (a ``threading.Event``): once set, the run ends before its
        next batch, as on Ctrl-C.
    """
    from quadfl.sim.batch import Stopped

    t0 = time.perf_counter()
    search = campaign.search
    per_pair = 1 if search.method == "nominal" else search.budget
    total = per_pair * len(campaign.scenarios) * len(campaign.controllers)
    nthread = threads if threads else (os.cpu_count() or 1)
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
            pair = _Pair(scenario, make_controller(campaign, ref, scenario), campaign.requirements, nthread, tick)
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
                return CampaignResult(campaign, findings, time.perf_counter() - t0, True)
    return CampaignResult(campaign, findings, time.perf_counter() - t0, interrupted)


def counterexample_overrides(campaign: Campaign, finding: Finding) -> Scenario:
    """The finding's scenario with its worst simulation's parameters folded in, run on MuJoCo and
    flown by the finding's controller: ``simulate(sc, controller=make_controller(campaign, ...))``
    equals that batch simulation bit for bit (the batch's own rule, :func:`quadfl.sim.batch.case`).

    A varied plant becomes the scenario's ``plant`` vehicle: the plant vehicle's MuJoCo model with
    those parameters written in (:attr:`quadfl.model.vehicle.Vehicle.model_base`, as the batch
    writes them; the controller keeps ``vehicle``'s model); initial state and realism values are
    set in ``initial`` and ``realism``.
    """
    from quadfl.sim.batch import case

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

"""Reproduce the paper's numerical results: Table 2, Simulation 1 and Simulation 2."""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from quadfl.log import SimLog
from quadfl.scenario.format import load_scenario
from quadfl.sim.run.simulate import simulate
from quadfl.studies.claims import Claim, sim1_claims, sim2_claims, table2_claims

__all__ = ["PAPER_SCENARIOS", "Reproduction", "reproduce", "format_claims"]

PAPER_SCENARIOS = ("sim1", "sim2-cg1", "sim2-cg2")


@dataclass
class Reproduction:
    """Logs of every paper scenario on the main engine (and the cross-check engine), and the claims."""

    engine: str
    logs: dict[str, SimLog]
    cross_logs: dict[str, SimLog] = field(default_factory=dict)
    claims: list[Claim] = field(default_factory=list)
    seconds: dict[str, float] = field(default_factory=dict)

    @property
    def all_hold(self) -> bool:
        return all(c.holds for c in self.claims)

    def engine_gap(self, name: str) -> float:
        """max_t |p_engine - p_cross| [m] over the common samples of scenario ``name``."""
        a, b = self.logs[name], self.cross_logs.get(name)
        if b is None:
            return float("nan")
        n = min(a.n, b.n)
        return float(np.abs(a.position[:n] - b.position[:n]).max()) if n else float("nan")


def reproduce(
    engine: str = "mujoco",
    cross_check: str | None = "analytic",
    progress: bool = False,
    duration_scale: float = 1.0,
    on_log: Callable[[str, SimLog, bool], None] | None = None,
) -> Reproduction:
    """Run the paper's scenarios and evaluate every claim.

    ``cross_check`` names a second engine whose trajectories are compared with the first (None: skip).
    ``duration_scale`` < 1 shortens every run (for smoke tests; the claims need full length).
    ``on_log(name, log, cross)`` is called after each run (``quadfl reproduce`` starts drawing the
    figures of a log then: :class:`quadfl.viz.plots.PaperFigures`). Every scenario runs on ``engine``
    first, then on ``cross_check``.
    """
    rep = Reproduction(engine=engine, logs={})
    scenarios = {}
    for name in PAPER_SCENARIOS:
        sc = load_scenario(name)
        if duration_scale != 1.0:
            sc = sc.with_overrides(duration=round(sc.duration * duration_scale / sc.dt) * sc.dt)
        scenarios[name] = sc
    runs = [(name, False) for name in PAPER_SCENARIOS] + [(name, True) for name in PAPER_SCENARIOS if cross_check]
    for name, cross in runs:
        t0 = time.perf_counter()
        log = simulate(scenarios[name], cross_check if cross else engine, progress=progress)
        (rep.cross_logs if cross else rep.logs)[name] = log
        rep.seconds[f"{name} ({cross_check})" if cross else name] = time.perf_counter() - t0
        if on_log is not None:
            on_log(name, log, cross)
    rep.claims = (
        table2_claims() + sim1_claims(rep.logs["sim1"]) + sim2_claims(rep.logs["sim2-cg1"], rep.logs["sim2-cg2"])
    )
    return rep


def format_claims(rep: Reproduction) -> str:
    """The paper-claims table as text."""
    rows = [("", "source", "paper", "measured")]
    for c in rep.claims:
        rows.append(("PASS" if c.holds else "FAIL", c.source, c.paper, c.measured))
    widths = [max(len(r[i]) for r in rows) for i in range(3)]
    lines = []
    for r in rows:
        lines.append(f"{r[0]:<{widths[0]}}  {r[1]:<{widths[1]}}  {r[2]:<{widths[2]}}  {r[3]}")
    lines.insert(1, "-" * min(200, sum(widths) + 6 + max(len(r[3]) for r in rows)))
    if rep.cross_logs:
        lines.append("")
        lines.append(
            f"engine cross-check ({rep.engine} vs {next(iter(rep.cross_logs.values())).metadata['engine']}, "
            f"{next(iter(rep.logs.values())).metadata['control']} vs "
            f"{next(iter(rep.cross_logs.values())).metadata['control']} control):"
        )
        for name in rep.logs:
            lines.append(
                f"  {name:<9} max |p_{rep.engine} - p_cross| = {rep.engine_gap(name):.2e} m  (dt = {rep.logs[name].metadata['dt']} s)"
            )
    held = sum(c.holds for c in rep.claims)
    lines.append("")
    lines.append(f"{held} of {len(rep.claims)} paper claims hold")
    return "\n".join(lines)

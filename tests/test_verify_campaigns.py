"""The built-in verify campaigns (src/quadfl/verify/campaigns/): they parse, paper-acceptance passes,
paper-envelope's falsifier finds the worst case eq. (15) predicts, and the falsification benchmark's
failing region is where its analytic steady state says it is."""

from __future__ import annotations

import importlib.util
import math
import tomllib
from importlib import resources

import numpy as np
import pytest

from conftest import ROOT, run_script
from quadfl.control.gains import CG1
from quadfl.model.params import PAPER_PARAMS
from quadfl.sim.run.batch import PARAMETERS, simulate_batch
from quadfl.verify.campaign import builtin_campaign_names, load_campaign, parse_campaign
from quadfl.verify.monitor import robustness
from quadfl.verify.search import run_campaign
from quadfl.verify.signals import compute_signals

BUILTINS = ("paper-acceptance", "paper-envelope", "falsify-benchmark")


def _data(name: str) -> dict:
    return tomllib.loads(resources.files("quadfl.verify").joinpath("campaigns", f"{name}.toml").read_text())


def _campaign(name: str, **changes):
    """A built-in campaign with top-level keys replaced (resolved against the campaigns folder)."""
    folder = resources.files("quadfl.verify").joinpath("campaigns")
    with resources.as_file(folder) as path:
        return parse_campaign({**_data(name), **changes}, path, f"test {name}")


def _bench():
    spec = importlib.util.spec_from_file_location("bench_falsify", ROOT / "scripts" / "bench_falsify.py")
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_builtin_campaigns_parse():
    assert set(BUILTINS) <= set(builtin_campaign_names())
    assert "hover" not in builtin_campaign_names()  # the benchmark's scenario file is not a campaign
    acceptance, envelope, bench = (load_campaign(n) for n in BUILTINS)
    assert acceptance.search.method == "nominal" and not acceptance.envelope
    assert "suite-loop" not in dict(acceptance.scenarios)  # the law is singular at 90 deg tilt
    assert envelope.search.method == "falsify" and envelope.search.worst_case
    assert bench.search.method == "falsify" and len(bench.envelope) == 6
    # paper-envelope judges paper-acceptance's requirements (and one more, for eq. 15)
    same = {r.name: r.formula for r in acceptance.requirements}
    assert {r.name: r.formula for r in envelope.requirements if r.name in same} == same
    assert {"plant.mass", "plant.inertia_scale", "realism.wind.velocity.x", "realism.rotor_limits.max"} <= set(
        envelope.envelope
    )
    for c in (envelope, bench):
        assert set(c.envelope) <= set(PARAMETERS)
        assert all(kind == "uniform" for kind, _ in c.envelope.values())


def test_paper_acceptance_passes_on_its_tightest_scenarios():
    """The three scenarios that set the smallest margins (measured, see the campaign's comments):
    sim2-cg1 (settle, track, altitude), suite-fast-circle (heading, tilt), sim1 (thrust)."""
    c = _campaign("paper-acceptance", scenarios=["sim1", "sim2-cg1", "suite-fast-circle"])
    result = run_campaign(c, threads=2)
    assert len(result.findings) == 3 * len(c.requirements)
    failed = [(f.requirement, f.scenario, f.robustness) for f in result.findings if not f.passed]
    assert not failed
    # The tilt margin is physics, not slack: the fast circle's omega^2 r = 1.5 g asks a tilt of
    # atan(1.5) = 56.31 deg in steady state, so the margin to 60 deg is 3.69 deg; the transient
    # adds < 0.1 deg (measured 56.34 deg).
    tilt = next(f for f in result.findings if f.requirement == "tilt" and f.scenario == "suite-fast-circle")
    assert math.radians(3.5) < tilt.robustness < math.radians(60.0) - math.atan(1.5) + 1e-9


def test_paper_envelope_worst_case_is_the_mass_bound_of_eq_15():
    """CMA-ES over the 10-parameter envelope finds |e_z| from 15 s on within 1 % of the steady
    offset of eqs. (4) and (15) at the mass bound: e_z = -(K3 / K1) (rho - 1) g, rho = 1 +- 0.2.

    Why 1 % holds: by 15 s the slowest closed-loop root (-0.64 /s at rho = 1.2) leaves e^(-9.5) of
    the transient; Sim 1's z_r'' = -(t + 0.1)^(-3/2) / 4 shifts the offset by (ρ − 1) z_r'' K3/K1,
    0.04 %; the envelope's wind (2 m/s, drag 0.05) adds at most 0.55 % (measured one parameter at a
    time on the mass bound), the 10 ms step 0.05 % against 1 ms. A search that stays off the
    bound by more than ~4 g (1 % of the offset is 0.022 m, at 5.4 m per kg) misses it.
    Shortened for speed: dt 10 ms, the one requirement, 60 simulations (about 2 s).
    """
    data = _data("paper-envelope")
    reqs = [r for r in data["requirement"] if r["name"] == "altitude-steady"]
    c = _campaign("paper-envelope", dt=0.01, requirement=reqs, search={**data["search"], "budget": 60})
    (finding,) = run_campaign(c, threads=2).findings
    K1, _, K3, _ = CG1.K[:, 2]
    assert (K1, K3) == pytest.approx((31.6228, 34.9796), abs=1e-4)
    lo, hi = c.envelope["plant.mass"][1]
    rho = hi / PAPER_PARAMS.mass
    predicted = 0.01 - (K3 / K1) * (rho - 1.0) * PAPER_PARAMS.g  # the bound 1 cm minus |e_z|
    assert not finding.passed
    assert abs(finding.robustness - predicted) <= 0.01 * abs(predicted), (finding.robustness, predicted)
    mass = finding.worst_parameters["plant.mass"]
    assert min(abs(mass - lo), abs(mass - hi)) < 0.01 * (hi - lo)


def test_falsify_benchmark_region_fails_at_its_corners_and_passes_elsewhere():
    """One batch: the 8 deepest points of the failing region (|w_x| = |w_y| = 3, heavy plant with a
    full downdraft or light with a full updraft, maximal drag), the box's centre, the 8 corners where
    mass and vertical wind oppose, and 16 uniform points. Each simulation's robustness equals the
    bound minus the analytic steady offset of the benchmark script (its measure of the region rests
    on it) to 2 cm: what is left of the transient at 8 s, |e_ss| e^(sigma 8) with the slowest root
    sigma >= -0.78 /s (rho in [0.95, 1.05]) and a factor of 10 as in tests/test_batch.py; measured 0.5 mm.
    """
    bench = _bench()
    c = load_campaign("falsify-benchmark")
    (_, scenario), req = c.scenarios[0], c.requirements[0]
    bounds = {k: args for k, (_, args) in c.envelope.items()}
    mid = {k: 0.5 * (lo + hi) for k, (lo, hi) in bounds.items()}
    wx, wy, wz = (f"realism.wind.velocity.{a}" for a in "xyz")
    drag = "realism.wind.drag"
    points = []
    for sx in (-1, 1):
        for sy in (-1, 1):
            for heavy in (True, False):
                for conspire in (True, False):
                    down = heavy if conspire else not heavy  # heavy + downdraft (or light + updraft) conspire
                    points.append(
                        {
                            **mid,
                            "plant.mass": bounds["plant.mass"][1 if heavy else 0],
                            wx: 3.0 * sx,
                            wy: 3.0 * sy,
                            wz: -3.0 if down else 3.0,
                            drag: bounds[drag][1],
                        }
                    )
    points.append(mid)
    rng = np.random.default_rng(7)
    points += [{k: float(rng.uniform(lo, hi)) for k, (lo, hi) in bounds.items()} for _ in range(16)]
    ov = {k: np.array([p[k] for p in points]) for k in bounds}
    res = simulate_batch(scenario, overrides=ov, nthread=2)
    assert (res.status == "completed").all()
    sig = compute_signals(res.arrays, scenario.dt, ["e_p"])
    rob = robustness(req.tree, sig, scenario.dt, res.rows)
    params = scenario.vehicle.params
    e_ss = bench.steady_offset(ov, params.mass, params.g)
    r = bench.threshold(c)
    assert r == pytest.approx(0.9)
    np.testing.assert_allclose(rob, r - e_ss, atol=0.02)
    conspiring = np.array([i < 16 and i % 2 == 0 for i in range(len(points))])
    assert (rob[conspiring] < -0.2).all()  # the deepest points fail by ~25 cm
    assert (rob[~conspiring] > 0.1).all()  # the centre, the opposed corners, the uniform draws pass
    assert rob[16] == pytest.approx(r, abs=1e-6)  # the centre: no mismatch, no wind, e_p stays 0


def test_falsify_benchmark_measure_is_small():
    """The region's measure (analytic steady state on 2e5 uniform samples) is a few 1e-4 of the box:
    small enough that 200 uniform draws rarely hit it, not so small that nothing does."""
    bench = _bench()
    p, lo, hi = bench.failing_measure(load_campaign("falsify-benchmark"), 200_000)
    assert 1e-4 < lo and hi < 1e-3, (p, lo, hi)


def test_bench_falsify_script_runs_and_refuses_bad_input():
    """The benchmark script end to end on one seed and a small budget (its table and wall time), and
    a bad argument as one line with exit 2."""
    proc = run_script("bench_falsify.py", "--seeds", "1", "--budget", "18", "--samples", "20000")
    assert proc.returncode == 0, proc.stderr
    lines = proc.stdout.splitlines()
    assert any(line.startswith("| CMA-ES ") and "|     18 |" in line for line in lines), proc.stdout
    assert any(line.startswith("| random search ") for line in lines) and "wall time" in proc.stdout
    bad = run_script("bench_falsify.py", "--seeds", "0")
    assert bad.returncode == 2 and "Traceback" not in bad.stderr and "--seeds" in bad.stderr

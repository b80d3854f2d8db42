"""Verify campaigns (quadfl.verify.campaign) and their searches (quadfl.verify.search) on a run with a
known answer: the paper's controller (CG1) holding a hover while the plant's mass is off by rho.

The law has no integral action, so a plant of mass rho m (controller model m) settles at the offset
of eqs. (4) and (15), e_z = -(K3 / K1) (rho - 1) g (tests/test_batch.py checks it). Over
rho in [0.8, 1.2] the worst |e_z| is at a mass bound, |e_z| = (K3 / K1) 0.2 g = 2.170 m, and
``always[8, 10](abs(e_z) <= THRESHOLD)`` has robustness THRESHOLD - |e_z| there. The transient left at
t = 8 s decays at the slowest root of the real z loop rho s^4 + rho K4 s^3 + rho K3 s^2 + K2 s + K1
(-1.29 at rho = 0.8, -0.64 at rho = 1.2, -0.84 for eq. (15) itself).
"""

from __future__ import annotations

import math
import threading

import numpy as np
import pytest

from quadfl.control.gains import CG1
from quadfl.errors import ScenarioError
from quadfl.model.params import PAPER_PARAMS
from quadfl.sim.run.simulate import simulate
from quadfl.verify.campaign import parse_campaign
from quadfl.verify.monitor import robustness
from quadfl.verify.search import counterexample_overrides, make_controller, run_campaign
from quadfl.verify.signals import log_signals

HOVER = """name = "hover"
duration = 10.0
dt = 0.01
gains = "CG1"
[initial]
position = [0.0, 0.0, 1.0]
[reference]
x = "0"
y = "0"
z = "1"
yaw = "0"
"""

K1, K2, K3, K4 = (float(CG1.K[i, 2]) for i in range(4))
G = PAPER_PARAMS.g
M = PAPER_PARAMS.mass  # 2 kg: the envelope [1.6, 2.4] kg is rho in [0.8, 1.2]
GAIN = (K3 / K1) * G  # |e_z| per unit of |rho - 1| [m]: 10.85 m


def _campaign(tmp_path, formula, search, envelope=None, **extra):
    (tmp_path / "hover.toml").write_text(HOVER)
    data = {
        "scenarios": ["hover.toml"],
        "envelope": {"plant.mass": {"uniform": [0.8 * M, 1.2 * M]}} if envelope is None else envelope,
        "requirement": [{"name": "altitude", "formula": formula}],
        "search": search,
        **extra,
    }
    return parse_campaign(data, tmp_path, "test.toml")


def _slowest(rho):
    return min(-np.roots([rho, rho * K4, rho * K3, K2, K1]).real)


def test_known_offset_constants():
    assert (K1, K3) == pytest.approx((31.6228, 34.9796), abs=1e-4)  # Table 2, CG1
    assert _slowest(1.0) == pytest.approx(0.842, abs=1e-3)  # eq. (15)'s slowest pole


def test_falsify_finds_the_worst_mass_corner(tmp_path):
    c = _campaign(
        tmp_path,
        "always[8, 10](abs(e_z) <= 5 cm)",
        {"method": "falsify", "budget": 40, "seed": 3, "worst-case": True},
    )
    (f,) = run_campaign(c, threads=2).findings
    predicted = 0.05 - GAIN * 0.2  # -2.1203 m at either bound
    assert not f.passed and f.first_violation == 1  # nearly the whole box violates 5 cm
    assert f.simulations == 40 and len(f.history) == 40
    assert np.all(np.diff(f.history) <= 0) and f.history[-1] == f.robustness
    # Within 1 % of the prediction (the bar) needs |rho - bound| below 1 % |pred| / GAIN.
    mass = f.worst_parameters["plant.mass"]
    bound = min((0.8 * M, 1.2 * M), key=lambda b: abs(b - mass))
    assert abs(mass - bound) <= 0.01 * abs(predicted) / GAIN * M
    # The transient at t = 8 s: below C |e_ss| exp(-sigma 8), C = 4 bounding a 4th-order overshoot;
    # sigma at the found bound's rho. Both bounds are within 1 %.
    rho = bound / M
    transient = 4.0 * GAIN * 0.2 * math.exp(-_slowest(rho) * 8.0)  # 3e-4 m at 0.8, 5e-2 m at 1.2
    assert abs(f.robustness - predicted) <= min(transient + 0.01 * abs(predicted) * 0.2, 0.01 * abs(predicted))
    # The witness: the |e_z| predicate inside the window, on the worst log.
    assert f.witness.signals == ("e_z",) and 8.0 <= f.witness.time <= 10.0
    assert f.worst_log is not None and f.worst_status == "completed"


def _violating_fraction(threshold):
    """Fraction of rho ~ U[0.8, 1.2] with the steady |e_z| = GAIN |rho - 1| above ``threshold``."""
    edge = threshold / GAIN  # |rho - 1| beyond which the offset exceeds the threshold
    return max(0.0, 0.2 - edge) * 2 / 0.4


def test_monte_carlo_interval_brackets_the_analytic_probability(tmp_path):
    # 2 m: violated only within 0.016 of each bound (|rho - 1| > 0.1843): p = 0.078. The transient
    # left at t = 8 s (below 1e-2 m, see above) moves that edge by < 1e-3 in rho, p by < 0.005.
    c = _campaign(tmp_path, "always[8, 10](abs(e_z) <= 2.0)", {"method": "monte-carlo", "budget": 300, "seed": 1})
    (f,) = run_campaign(c, threads=2).findings
    p = _violating_fraction(2.0)
    assert p == pytest.approx(0.0784, abs=1e-3)
    rate, lo, hi = f.probability
    assert lo <= p <= hi and lo < rate < hi
    assert f.simulations == 300 and not f.passed and f.first_violation is not None
    # The worst draw is the prediction at its mass, to the transient left at t = 8 s (C = 4, as above).
    rho = f.worst_parameters["plant.mass"] / M
    transient = 4.0 * GAIN * abs(rho - 1) * math.exp(-_slowest(rho) * 8.0)
    assert f.robustness == pytest.approx(2.0 - GAIN * abs(rho - 1), abs=transient)
    assert f.robustness == min(f.history) and abs(rho - 1) > 0.19  # among 300 draws, one within 1 % of a bound
    # Reproducible from the seed whatever the threads and chunks: test_monte_carlo_does_not_depend_on_its_chunks.


def test_falsify_and_random_stop_within_the_generation_of_their_first_violation(tmp_path):
    formula = "always[8, 10](abs(e_z) <= 2.1)"  # violated only within 0.0065 of each bound: p = 3.2 %
    falsify = _campaign(tmp_path, formula, {"method": "falsify", "budget": 60, "seed": 2})
    (f,) = run_campaign(falsify, threads=2).findings
    assert not f.passed and f.robustness < 0 and f.first_violation is not None
    pop = 4  # CMA-ES's default population in one dimension, 4 + floor(3 ln 1)
    assert f.simulations <= f.first_violation + pop - 1  # stopped within the generation that violated
    assert (
        f.worst_parameters["plant.mass"] < 0.8 * M + 0.0065 * M
        or f.worst_parameters["plant.mass"] > 1.2 * M - 0.0065 * M
    )
    rand = _campaign(tmp_path, formula, {"method": "random", "budget": 60, "seed": 2})
    (r,) = run_campaign(rand, threads=2).findings
    # Random search hits the 3.2 % region with probability 1 - 0.968^60 = 86 % (seed 2 does); it
    # stops as soon as every requirement is violated, in batches of CMA-ES's population.
    assert r.first_violation is not None and r.simulations <= r.first_violation + pop - 1
    assert r.simulations % pop == 0 or r.simulations == 60


def test_seeds_reproduce_a_falsification(tmp_path):
    search = {"method": "falsify", "budget": 16, "seed": 7, "worst-case": True}
    c = _campaign(tmp_path, "always[8, 10](abs(e_z) <= 5 cm)", search)
    a = run_campaign(c, threads=2).findings[0]
    np.random.seed(12345)  # numpy's global generator must not matter (pycma draws from its own)
    b = run_campaign(c, threads=1).findings[0]
    assert a.worst_parameters == b.worst_parameters and np.array_equal(a.history, b.history)
    other = _campaign(tmp_path, "always[8, 10](abs(e_z) <= 5 cm)", dict(search, seed=8))
    assert not np.array_equal(run_campaign(other, threads=2).findings[0].history, a.history)


def test_nominal_passes_what_the_law_meets(tmp_path):
    # rho = 1: the law's model is the plant, the hover is an equilibrium, e_z stays at 0 to rounding.
    c = _campaign(tmp_path, "always[8, 10](abs(e_z) <= 5 cm)", {"method": "nominal"}, envelope={})
    (f,) = run_campaign(c).findings
    assert f.passed and f.simulations == 1 and f.first_violation is None
    assert f.robustness == pytest.approx(0.05, abs=1e-9) and f.worst_parameters == {}


def _counterexample(tmp_path, envelope):
    c = _campaign(
        tmp_path,
        "always[8, 10](abs(e_z) <= 5 cm)",
        {"method": "random", "budget": 5, "seed": 4, "worst-case": True},
        envelope=envelope,
    )
    (f,) = run_campaign(c, threads=2).findings
    sc = counterexample_overrides(c, f)
    log = simulate(sc, controller=make_controller(c, f.controller, sc))
    rho = float(robustness(c.requirements[0].tree, log_signals(log, ["e_z"]), sc.dt)[0])
    return f, sc, log, rho


def test_counterexample_reproduces_the_batch_bit_for_bit(tmp_path):
    env = {"initial.position.x": {"uniform": [-0.1, 0.1]}, "initial.velocity.z": {"uniform": [-1.0, 1.0]}}
    f, sc, log, rho = _counterexample(tmp_path, env)
    assert sc.engine == "mujoco" and sc.initial.position[0] == f.worst_parameters["initial.position.x"]
    for name in ("position", "velocity", "attitude", "thrust", "rotor_forces"):
        np.testing.assert_array_equal(log.arrays[name], f.worst_log.arrays[name], err_msg=name)
    assert rho == f.robustness


def test_counterexample_with_a_varied_plant_reproduces_the_batch_bit_for_bit(tmp_path):
    # A varied plant becomes a [plant] vehicle simulated on the nominal vehicle's model with the
    # parameters written in, as the batch writes them (Vehicle.model_base): the same route, so the
    # same bits (a model generated from the parameters instead differed by ~1e-15 m).
    env = {"plant.mass": {"uniform": [0.8 * M, 1.2 * M]}, "plant.Izz": {"uniform": [2.2, 2.4]}}
    f, sc, log, rho = _counterexample(tmp_path, env)
    assert sc.plant is not None and sc.plant.params.mass == f.worst_parameters["plant.mass"]
    for name in ("position", "velocity", "attitude", "thrust", "rotor_forces"):
        np.testing.assert_array_equal(log.arrays[name], f.worst_log.arrays[name], err_msg=name)
    assert rho == f.robustness


def test_stop_keeps_what_was_found(tmp_path):
    c = _campaign(
        tmp_path, "always[8, 10](abs(e_z) <= 5 cm)", {"method": "random", "budget": 40, "seed": 1, "worst-case": True}
    )
    stop = threading.Event()
    seen = []

    def progress(done, total):
        seen.append((done, total))
        stop.set()

    res = run_campaign(c, threads=2, progress=progress, stop=stop)
    assert res.interrupted and seen[0][1] == 40
    (f,) = res.findings
    assert f.simulations == seen[-1][0] < 40 and len(f.history) == f.simulations

    def ctrl_c(done, total):  # Ctrl-C arrives after the first batch
        raise KeyboardInterrupt

    res = run_campaign(c, threads=2, progress=ctrl_c)
    assert res.interrupted and res.findings[0].simulations == 4 and res.findings[0].worst_log is not None


@pytest.mark.parametrize(
    "change, words",
    [
        ({"envelope": {"plant.mass": {"normal": [2.0, 0.1]}}}, ["envelope.plant.mass", "normal"]),
        ({"serach": {"method": "falsify"}}, ["serach", "did you mean 'search'"]),
        ({"search": {"method": "falsfy"}}, ["search.method", "did you mean 'falsify'"]),
        ({"search": {"method": "falsify", "budgets": 3}}, ["search.budgets", "did you mean 'budget'"]),
        ({"envelope": {"plant.mas": {"uniform": [1, 2]}}}, ["envelope.plant.mas", "did you mean 'plant.mass'"]),
        ({"requirement": [{"name": "r", "formula": "always(e_z <= 5 parsecs)"}]}, ["requirement 'r'", "parsecs"]),
        ({"requirement": [{"name": "r", "formula": "always(e_q <= 1)"}]}, ["requirement 'r'", "e_q"]),
        (
            {"requirement": [{"name": "r", "formula": "e_z < 1"}, {"name": "r", "formula": "e_z < 2"}]},
            ["requirement[1].name", "twice"],
        ),
        ({"requirement": [{"name": "r", "formula": "always[20, 30](e_z < 1)"}]}, ["requirement 'r'", "horizon"]),
        ({"controllers": ["pdi"]}, ["controllers[0]", "pdi"]),
        ({"duration": -1.0}, ["duration"]),
        ({"envelope": {"plant.mass": {"uniform": [-1.0, 2.0]}}}, ["envelope.plant.mass", "sample"]),
        (
            {
                "envelope": {
                    "realism.rotor_limits.min": {"uniform": [0, 5]},
                    "realism.rotor_limits.max": {"uniform": [4, 9]},
                }
            },
            ["envelope.realism.rotor_limits", "f_min"],
        ),
        ({"search": {"method": "random", "budget": 3}, "envelope": {}}, ["envelope", "at least one parameter"]),
    ],
)
def test_bad_campaigns_are_one_line(tmp_path, change, words):
    (tmp_path / "hover.toml").write_text(HOVER)
    data = {
        "scenarios": ["hover.toml"],
        "envelope": {"plant.mass": {"uniform": [1.6, 2.4]}},
        "requirement": [{"name": "altitude", "formula": "always(abs(e_z) <= 5 cm)"}],
        "search": {"method": "falsify", "budget": 10},
    }
    data.update(change)
    with pytest.raises(ScenarioError) as err:
        parse_campaign(data, tmp_path, "test.toml")
    text = str(err.value)
    assert "\n" not in text
    for w in words:
        assert w in text, text


def test_monte_carlo_does_not_depend_on_its_chunks(tmp_path, monkeypatch):
    """The draws, their robustness and the interval follow from the seed alone: one thread or two, one
    batch or batches of 3 simulations."""
    import quadfl.verify.search as S

    c = _campaign(tmp_path, "always[8, 10](abs(e_z) <= 2.0)", {"method": "monte-carlo", "budget": 20, "seed": 5})
    whole = run_campaign(c, threads=2).findings[0]
    single = run_campaign(c, threads=1).findings[0]
    assert single.probability == whole.probability and np.array_equal(single.history, whole.history)
    monkeypatch.setattr(S, "MAX_CHUNK_ROWS", 3 * (c.scenarios[0][1].n_steps + 1))  # 3 simulations a batch
    chunks = []
    chunked = run_campaign(c, threads=2, progress=lambda done, total: chunks.append(done)).findings[0]
    assert chunks[:3] == [3, 6, 9] and chunks[-1] == 20
    assert np.array_equal(whole.history, chunked.history) and whole.probability == chunked.probability
    assert whole.worst_parameters == chunked.worst_parameters

"""The robustness monitor: hand-computed values on analytic traces, RTAMT as the oracle on random
formulas and traces, and a closed-loop run whose answer the paper's error dynamics give."""

from __future__ import annotations

import math
import tomllib
import warnings

import numpy as np
import pytest

with warnings.catch_warnings():  # antlr4 4.7, under RTAMT, imports the deprecated typing.io
    warnings.simplefilter("ignore", DeprecationWarning)
    import rtamt  # test-only dependency: the oracle
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from quadfl.errors import ScenarioError
from quadfl.verify.monitor import explain, robustness, robustness_trace, window_samples
from quadfl.verify.signals import compute_signals, log_signals
from quadfl.verify.stl import (
    Abs,
    Always,
    And,
    BinOp,
    Compare,
    Const,
    Eventually,
    Formula,
    Implies,
    Interval,
    Neg,
    Not,
    Or,
    Signal,
    Term,
    Until,
    parse_formula,
)


def rho0(text: str, dt: float, **signals) -> float:
    f = parse_formula(text, signals=None)
    return float(robustness(f, {k: np.asarray(v, float) for k, v in signals.items()}, dt)[0])


# --- three analytic traces, by hand ------------------------------------------------------------
def test_ramp_windows_and_the_end_of_the_trace():
    dt = 0.5
    x = np.arange(11) * dt  # x(t) = t on t = 0 .. 5 s
    # min of 4 - t over t in [1, 3] is at t = 3: 1
    assert rho0("always[1, 3](x <= 4)", dt, x=x) == 1.0
    # max of t - 1.5 over [0, 2]: 0.5 at t = 2
    assert rho0("eventually[0, 2](x >= 1.5)", dt, x=x) == 0.5
    # a window past the end is cut there: [4, 10] s is [4, 5] s, min 4 - 5
    assert rho0("always[4, 10](x <= 4)", dt, x=x) == -1.0
    # an empty window: always holds (+inf), eventually fails (-inf)
    assert rho0("always[6, 10](x <= 4)", dt, x=x) == math.inf
    assert rho0("eventually[6, 10](x <= 4)", dt, x=x) == -math.inf
    # end is the horizon: the last sample, t = 5
    assert rho0("eventually[end, end](x >= 4.5)", dt, x=x) == 0.5
    # bounds between samples round inwards: [0.7, 1.2] s holds only t = 1.0
    assert rho0("always[0.7, 1.2](x <= 4)", dt, x=x) == 3.0
    # nested: at each k in [0, 1] s, max over the next 1 s; the min of those is at k = 0: 1 - 0 ... x = 1
    assert rho0("always[0, 1] eventually[0, 1](x >= 0)", dt, x=x) == 1.0
    # the full robustness signal of always[0, 1](x <= 4) at k: 4 - x[k + 2], cut at the end
    f = parse_formula("always[0, 1](x <= 4)", signals=None)
    trace = robustness_trace(f, {"x": x}, dt)[0]
    expected = [4 - x[min(k + 2, 10)] for k in range(11)]
    np.testing.assert_array_equal(trace, expected)


def test_sine_min_max_and_witness():
    dt = 0.25
    t = np.arange(0, 17) * dt  # 0 .. 4 s, one period of sin(pi t / 2): peak 1 at t = 1, trough -1 at t = 3
    x = np.sin(np.pi * t / 2)
    f = parse_formula("always(x <= 0.8) and eventually[2, 3](x < -0.5)", signals=None)
    sig = {"x": x}
    # always: 0.8 - 1 = -0.2 (at t = 1); eventually: -0.5 - (-1) = 0.5 (at t = 3); and = min
    assert robustness(f, sig, dt)[0] == pytest.approx(-0.2, abs=1e-15)
    w = explain(f, sig, dt)
    assert (w.index, w.time, w.signals) == (4, 1.0, ("x",))
    assert w.predicate == parse_formula("x <= 0.8", signals=None)
    # not flips the sign; implies = max(-rho(left), rho(right)): max(0.2, 0.5)
    assert rho0("not always(x <= 0.8)", dt, x=x) == pytest.approx(0.2, abs=1e-15)
    assert rho0("always(x <= 0.8) implies eventually[2, 3](x < -0.5)", dt, x=x) == pytest.approx(0.5)
    # arithmetic: abs(x) peaks at 1 twice; 2 * abs(x) - 1 <= 0.5 fails by 0.5
    assert rho0("always(2 * abs(x) - 1 <= 0.5)", dt, x=x) == pytest.approx(-0.5, abs=1e-15)


def test_until_by_hand():
    dt = 1.0
    y = np.array([2.0, 2.0, 2.0, -1.0, -1.0, -1.0])  # phi: y > 0 holds on t = 0, 1, 2
    z = np.arange(6) - 2.5  # psi: z > 0 from t = 3
    sig = {"y": y, "z": z}
    # m = 3: min(z_3 = 0.5, min y_0..2 = 2) = 0.5; m >= 4 meets y_3 = -1; m <= 2 has z < 0
    f = parse_formula("y > 0 until[0, 5] z > 0", signals=None)
    assert robustness(f, sig, dt)[0] == 0.5
    w = explain(f, sig, dt)
    assert (w.index, w.signals, w.predicate_value) == (3, ("z",), 0.5)
    # [0, 2]: only m <= 2, where z <= -0.5: max(-2.5, -1.5, -0.5)
    assert rho0("y > 0 until[0, 2] z > 0", dt, **sig) == -0.5
    # [4, 5]: y_3 = -1 lies before every m: -1, decided by y at t = 3
    f45 = parse_formula("y > 0 until[4, 5] z > 0", signals=None)
    assert robustness(f45, sig, dt)[0] == -1.0
    w = explain(f45, sig, dt)
    assert (w.index, w.signals) == (3, ("y",))
    # the robustness signal at every k (until[1, 2]): by the definition, m in [k+1, k+2]
    f12 = parse_formula("y > 0 until[1, 2] z > 0", signals=None)
    expected = []
    for k in range(6):
        vals = [min(z[m], min(y[k:m])) for m in range(k + 1, min(k + 2, 5) + 1)]
        expected.append(max(vals) if vals else -math.inf)
    np.testing.assert_array_equal(robustness_trace(f12, sig, dt)[0], expected)


def test_window_samples_rounding():
    # 10 s at 0.01 s is 1000 samples although 10 / 0.01 = 999.9999999999999
    assert window_samples(Interval(10.0, 20.0), 0.01, 5000) == (1000, 2000)
    assert window_samples(Interval(0.0, math.inf), 0.01, 2001) == (0, 2000)
    assert window_samples(Interval(0.015, 0.018), 0.01, 100) == (2, 1)  # empty: no sample inside


# --- RTAMT as the oracle -----------------------------------------------------------------------
NAMES = ("e_x", "e_z")
_consts = st.sampled_from([0.0, 0.25, 0.5, 1.0, 1.5, 2.0, 3.0])


def _terms() -> st.SearchStrategy[Term]:
    base = st.one_of(st.builds(Const, _consts), st.builds(Signal, st.sampled_from(NAMES)))
    return st.recursive(
        base,
        lambda sub: st.one_of(
            st.builds(Neg, sub),
            st.builds(Abs, sub),
            st.builds(BinOp, st.sampled_from(["+", "-", "*"]), sub, sub),
            st.builds(BinOp, st.just("/"), sub, st.builds(Const, st.sampled_from([0.5, 2.0, 4.0]))),
        ),
        max_leaves=3,
    )


@st.composite
def _interval(draw) -> Interval:
    lo = draw(st.integers(0, 8))
    hi = draw(st.one_of(st.integers(lo, 14), st.just(None)))
    return Interval(float(lo), math.inf if hi is None else float(hi))  # in samples; scaled by dt below


def _formulas() -> st.SearchStrategy[Formula]:
    pred = st.builds(Compare, st.sampled_from(["<", "<=", ">", ">="]), _terms(), _terms())
    return st.recursive(
        pred,
        lambda sub: st.one_of(
            st.builds(Not, sub),
            st.builds(And, sub, sub),
            st.builds(Or, sub, sub),
            st.builds(Implies, sub, sub),
            st.builds(Always, _interval(), sub),
            st.builds(Eventually, _interval(), sub),
            st.builds(Until, _interval(), sub, sub),
        ),
        max_leaves=4,
    )


def _scaled(f: Formula, dt: float) -> Formula:
    """``f`` with its sample-count bounds turned into seconds at step ``dt``."""
    if isinstance(f, Always | Eventually):
        iv = Interval(f.interval.lo * dt, f.interval.hi * dt)
        return type(f)(iv, _scaled(f.arg, dt))
    if isinstance(f, Until):
        return Until(Interval(f.interval.lo * dt, f.interval.hi * dt), _scaled(f.left, dt), _scaled(f.right, dt))
    if isinstance(f, Not):
        return Not(_scaled(f.arg, dt))
    if isinstance(f, And | Or | Implies):
        return type(f)(_scaled(f.left, dt), _scaled(f.right, dt))
    return f


def _rt_term(x: Term) -> str:
    if isinstance(x, Const):
        return repr(x.value)
    if isinstance(x, Signal):
        return x.name
    if isinstance(x, Neg):
        return f"(0.0 - {_rt_term(x.arg)})"
    if isinstance(x, Abs):
        return f"abs({_rt_term(x.arg)})"
    return f"({_rt_term(x.left)} {x.op} {_rt_term(x.right)})"


def _rt(f: Formula, n: int) -> str:
    """RTAMT's text of ``f`` (bounds in samples, sampling period 1 s): `end` is the last sample."""
    if isinstance(f, Compare):
        return f"({_rt_term(f.left)} {f.op} {_rt_term(f.right)})"
    if isinstance(f, Not):
        return f"(not {_rt(f.arg, n)})"
    if isinstance(f, And | Or | Implies):
        word = {And: "and", Or: "or", Implies: "implies"}[type(f)]
        return f"({_rt(f.left, n)} {word} {_rt(f.right, n)})"
    iv = f.interval
    hi = n - 1 if iv.hi == math.inf else int(iv.hi)
    if iv.hi == math.inf and int(iv.lo) == 0:
        bounds = ""  # RTAMT's untimed operator: [0, end] (also checks it against ours)
    else:
        bounds = f"[{int(iv.lo)}:{hi}]"
    if int(iv.lo) > hi:  # 'end' shorter than lo: an empty window, as in a bounded window past the end
        bounds = f"[{int(iv.lo)}:{int(iv.lo)}]"
    if isinstance(f, Until):
        return f"({_rt(f.left, n)} until{bounds} {_rt(f.right, n)})"
    word = "always" if isinstance(f, Always) else "eventually"
    return f"({word}{bounds} {_rt(f.arg, n)})"


def _rtamt_robustness(f: Formula, traces: dict[str, np.ndarray]) -> float:
    n = len(next(iter(traces.values())))
    spec = rtamt.StlDiscreteTimeOfflineSpecification()
    for name in NAMES:
        spec.declare_var(name, "float")
    spec.spec = _rt(f, n)
    spec.parse()
    data = {"time": list(range(n)), **{k: [float(v) for v in traces[k]] for k in NAMES}}
    return float(spec.evaluate(data)[0][1])


_values = st.floats(-4.0, 4.0, allow_nan=False).map(lambda v: round(v * 4) / 4)


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    f=_formulas(),
    data=st.data(),
    lengths=st.lists(st.integers(2, 12), min_size=1, max_size=3),  # RTAMT needs 2 samples
    dt=st.sampled_from([1.0, 0.25, 0.01]),
)
def test_monitor_equals_rtamt(f, data, lengths, dt):
    """A batch of up to 3 traces of different lengths (NaN past each one's end) against RTAMT on each
    trace alone; quadfl's bounds are in seconds at step dt, RTAMT's in samples."""
    n = max(lengths)
    batch = {k: np.full((len(lengths), n), np.nan) for k in NAMES}
    for i, length in enumerate(lengths):
        for k in NAMES:
            batch[k][i, :length] = data.draw(st.lists(_values, min_size=length, max_size=length))
    ours = robustness(_scaled(f, dt), batch, dt, lengths=np.array(lengths))
    for i, length in enumerate(lengths):
        want = _rtamt_robustness(f, {k: batch[k][i, :length] for k in NAMES})
        if math.isinf(want):
            assert ours[i] == want
        else:
            diff = abs(ours[i] - want)
            assert diff <= 1e-12, (f, i, ours[i], want)


# --- a run with a known answer -------------------------------------------------------------------
HEAVY_HOVER = """
name = "hover-heavy"
description = "Hover at 1 m; the plant is 10 % heavier than the controller's model (2.2 kg vs 2.0 kg)."
duration = 20.0
dt = 0.01
gains = "CG1"
engine = "analytic"
[initial]
position = [0.0, 0.0, 1.0]
[reference]
x = "0"
y = "0"
z = "1"
yaw = "0"
[plant]
mass = 2.2
"""


def test_mass_mismatch_offset_matches_the_error_dynamics():
    from quadfl.control.gains import CG1
    from quadfl.scenario.format import parse_scenario
    from quadfl.sim.run.simulate import simulate

    log = simulate(parse_scenario(tomllib.loads(HEAVY_HOVER)))
    f = parse_formula("always[10, 20](abs(e_z) <= 0.1)", "hover")
    rho = float(robustness(f, log_signals(log, ["e_z"]), 0.01)[0])

    k1, k2, k3, k4 = (float(CG1.K[i, 2]) for i in range(4))
    assert (k1, k3) == pytest.approx((31.6228, 34.9796), abs=1e-4)  # Table 2, CG1
    rho_mass, g = 1.1, 9.81
    e_ss = -(k3 / k1) * (rho_mass - 1.0) * g  # eq. (15) with the thrust deficit: -1.0851 m
    # Tolerance: the transient left at t = 10 s. The error obeys eq. (15) driven by a step of size
    # e_ss, so |e_z - e_ss| <= C |e_ss| exp(-sigma t), sigma the slowest decay rate of
    # s^4 + K4 s^3 + K3 s^2 + K2 s + K1; C = 4 bounds the overshoot of a 4th-order response.
    sigma = min(-np.roots([1.0, k4, k3, k2, k1]).real)
    tol = 4.0 * abs(e_ss) * math.exp(-sigma * 10.0)
    assert tol < 5e-3  # the test must still discriminate: 1 % of the offset is 1.1e-2 m
    assert rho == pytest.approx(0.1 - abs(e_ss), abs=tol)
    w = explain(f, log_signals(log, ["e_z"]), 0.01)
    assert w.signals == ("e_z",) and 10.0 <= w.time <= 20.0

    # the same from a batch's arrays: (N, n, ...) -> (N, n) signals, N = 2 copies
    arrays = {k: np.stack([v, v]) for k, v in log.arrays.items()}
    batch = compute_signals(arrays, 0.01, ["e_z"])
    assert batch["e_z"].shape == (2, log.n)
    np.testing.assert_array_equal(robustness(f, batch, 0.01), [rho, rho])


# --- signals ------------------------------------------------------------------------------------
def _arrays(n_sim: int) -> dict[str, np.ndarray]:
    """Hand-made log arrays (n_sim, 5, ...): tilt phi = 0.3, theta = 0.4, yaw 3 rad against a
    reference of -3 rad, two of five rows saturated."""
    n = 5
    shape = (n_sim, n)
    att = np.zeros((*shape, 3))
    att[..., 0], att[..., 1], att[..., 2] = 0.3, 0.4, 3.0
    rate = np.zeros((*shape, 3))
    rate[..., 2] = 2.0  # psi' = 2 rad/s: omega_B = J(alpha) (0, 0, 2), |omega_B| = 2 (J is a rotation's)
    forces = np.tile(np.array([1.0, 2.0, 3.0, 4.0]), (*shape, 1))
    return {
        "t": np.tile(np.arange(n) * 0.01, (n_sim, 1)),
        "position": np.tile(np.array([1.0, 2.0, 3.0]), (*shape, 1)),
        "ref_position": np.tile(np.array([1.0, 0.0, 3.5]), (*shape, 1)),
        "velocity": np.tile(np.array([3.0, 4.0, 0.0]), (*shape, 1)),
        "attitude": att,
        "attitude_rate": rate,
        "thrust": np.full(shape, 10.0),
        "rotor_forces": forces,
        "ref_yaw": np.full(shape, -3.0),
        "saturated": np.tile(np.array([False, True, True, False, True]), (n_sim, 1)),
    }


def test_signals_by_hand_and_batch_shapes():
    from quadfl.verify.signals import SIGNALS

    a = _arrays(2)
    sig = compute_signals(a, 0.01, SIGNALS)
    assert all(v.shape == (2, 5) for v in sig.values())
    first = {k: v[0, 0] for k, v in sig.items()}
    assert (first["e_x"], first["e_y"], first["e_z"], first["e_p"]) == (
        0.0,
        2.0,
        -0.5,
        pytest.approx(math.hypot(2, 0.5)),
    )
    assert first["speed"] == 5.0 and first["z"] == 3.0 and first["u"] == 10.0
    assert first["tilt"] == pytest.approx(math.acos(math.cos(0.3) * math.cos(0.4)), abs=1e-15)
    assert first["omega"] == pytest.approx(2.0, abs=1e-14)
    assert first["e_yaw"] == 6.0  # Euler psi - psi_r, not wrapped
    # heading error: wrapped to (-pi, pi]; at this tilt the heading differs from psi
    R = _rotation(0.3, 0.4, 3.0)
    assert first["e_psi"] == pytest.approx(_wrap(math.atan2(R[1, 0], R[0, 0]) + 3.0), abs=1e-14)
    assert -math.pi < first["e_psi"] <= math.pi
    assert (first["f1"], first["f4"], first["f_min"], first["f_max"]) == (1.0, 4.0, 1.0, 4.0)
    assert first["f3_applied"] == 3.0  # no applied_forces: the commanded ones
    np.testing.assert_array_equal(sig["saturated"][1], [0, 1, 1, 0, 1])
    np.testing.assert_allclose(sig["sat_time"][1], [0, 0.01, 0.02, 0.02, 0.03], rtol=0, atol=1e-15)
    # one run's (n, ...) arrays give (n,) signals equal to the batch's rows
    one = compute_signals({k: v[0] for k, v in a.items()}, 0.01, SIGNALS)
    for k in SIGNALS:
        np.testing.assert_array_equal(one[k], sig[k][0])
    a["applied_forces"] = a["rotor_forces"] * 0.5
    assert compute_signals(a, 0.01, ["f2_applied"])["f2_applied"][0, 0] == 1.0


def _rotation(phi: float, theta: float, psi: float) -> np.ndarray:
    """R = Rx(phi) Ry(theta) Rz(psi), the project's XYZ convention, written out independently."""
    cx, sx, cy, sy, cz, sz = (
        math.cos(phi),
        math.sin(phi),
        math.cos(theta),
        math.sin(theta),
        math.cos(psi),
        math.sin(psi),
    )
    rx = np.array([[1, 0, 0], [0, cx, -sx], [0, sx, cx]])
    ry = np.array([[cy, 0, sy], [0, 1, 0], [-sy, 0, cy]])
    rz = np.array([[cz, -sz, 0], [sz, cz, 0], [0, 0, 1]])
    return rx @ ry @ rz


def _wrap(angle: float) -> float:
    return angle - 2 * math.pi * math.ceil((angle - math.pi) / (2 * math.pi))


def test_lengths_cut_each_simulation_and_explain_respects_them():
    dt = 1.0
    x = np.array([[0.0, 0.0, 0.0, 5.0], [0.0, 0.0, np.nan, np.nan]])  # simulation 1 stopped after 2 rows
    f = parse_formula("always(x <= 1)", signals=None)
    np.testing.assert_array_equal(robustness(f, {"x": x}, dt, lengths=np.array([4, 2])), [-4.0, 1.0])
    w = explain(f, {"x": x}, dt, sim=0, lengths=np.array([4, 2]))
    assert (w.index, w.value) == (3, -4.0)
    w = explain(f, {"x": x}, dt, sim=1, lengths=np.array([4, 2]))
    assert (w.index, w.value) == (0, 1.0)
    # a NaN on a recorded sample (a broken run) is never a pass: NaN through every temporal operator
    bad = np.array([[0.0, np.nan, 0.0, 0.0], [0.0, 0.0, 0.0, 0.0]])
    for text in ("always(x <= 1)", "eventually[0, 1](x <= 1)", "x <= 2 until[0, 1] x <= 1"):
        rho = robustness(parse_formula(text, signals=None), {"x": bad}, dt)
        assert np.isnan(rho[0]) and rho[1] == 1.0, text
    # an unknown signal at monitoring time: one line naming it
    with pytest.raises(ScenarioError, match=r"signal 'y' was not computed \(have: x\)"):
        robustness(parse_formula("y < 1", signals=None), {"x": x}, dt)

"""The requirement language: every construct, units, `end`, precedence, and one-line errors that name
the offending token and its column."""

from __future__ import annotations

import math

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from quadfl.errors import ScenarioError
from quadfl.verify.signals import SIGNALS, check_signal
from quadfl.verify.stl import (
    MAX_DEPTH,
    MAX_FORMULA_CHARS,
    MAX_NODES,
    Abs,
    Always,
    And,
    BinOp,
    Compare,
    Const,
    Eventually,
    Implies,
    Interval,
    Neg,
    Not,
    Or,
    RequirementError,
    Signal,
    Until,
    parse_formula,
    parse_requirement,
    predicates_of,
    signals_of,
    to_text,
)

P = parse_formula
ez, ex, tilt = Signal("e_z"), Signal("e_x"), Signal("tilt")


def lt(a, b):
    return Compare("<", a, b)


def test_every_construct():
    assert P("e_z < 1") == lt(ez, Const(1.0))
    assert P("e_z <= 1") == Compare("<=", ez, Const(1.0))
    assert P("e_z > 1") == Compare(">", ez, Const(1.0))
    assert P("e_z >= 1") == Compare(">=", ez, Const(1.0))
    assert P("always[1, 2] e_z < 1") == Always(Interval(1.0, 2.0), lt(ez, Const(1.0)))
    assert P("eventually[0:3](e_z < 1)") == Eventually(Interval(0.0, 3.0), lt(ez, Const(1.0)))
    assert P("e_x < 1 until[0.5, 2] e_z < 1") == Until(Interval(0.5, 2.0), lt(ex, Const(1.0)), lt(ez, Const(1.0)))
    assert P("not e_z < 1") == Not(lt(ez, Const(1.0)))
    assert P("e_x < 1 and e_z < 1") == And(lt(ex, Const(1.0)), lt(ez, Const(1.0)))
    assert P("e_x < 1 or e_z < 1") == Or(lt(ex, Const(1.0)), lt(ez, Const(1.0)))
    assert P("e_x < 1 implies e_z < 1") == Implies(lt(ex, Const(1.0)), lt(ez, Const(1.0)))
    assert P("abs(e_z) + -e_x * 2 / 4 - 1 < 0") == lt(
        BinOp("-", BinOp("+", Abs(ez), BinOp("/", BinOp("*", Neg(ex), Const(2.0)), Const(4.0))), Const(1.0)),
        Const(0.0),
    )
    assert P("(e_z + 1) * 2 < 3e-1") == lt(BinOp("*", BinOp("+", ez, Const(1.0)), Const(2.0)), Const(0.3))


def test_units_convert_to_si():
    def const(text):
        return P(f"e_z < {text}").right.value

    assert const("35 deg") == pytest.approx(math.radians(35), rel=1e-15)
    assert const("5 cm") == pytest.approx(0.05, rel=1e-15)
    assert const("2 mm") == pytest.approx(0.002, rel=1e-15)
    assert const("1.5 m") == 1.5 and const("0.3 rad") == 0.3 and const("12 N") == 12.0
    assert const("3 m/s") == 3.0 and const("90 deg/s") == pytest.approx(math.pi / 2)
    assert const("0.2 s") == 0.2 and const("200 ms") == pytest.approx(0.2)
    assert P("e_z < 5 cm").right.text == "5 cm"
    # a unit binds to its number before division: 6 m / 2 is 3 m, not 6 (m/2)
    assert P("e_z < 6 m / 2") == lt(ez, BinOp("/", Const(6.0), Const(2.0)))
    # time bounds in s or ms
    assert P("always[200 ms, 1.5 s] e_z < 1").interval == Interval(0.2, 1.5)


def test_end_and_unbounded_operators():
    assert P("always[2, end] e_z < 1").interval == Interval(2.0, math.inf)
    assert P("eventually[end, end] e_z < 1").interval == Interval(math.inf, math.inf)
    assert P("always e_z < 1").interval == Interval(0.0, math.inf)
    assert P("e_x < 1 until e_z < 1").interval == Interval(0.0, math.inf)


def test_precedence():
    a, b, c = lt(ex, Const(1.0)), lt(ez, Const(1.0)), lt(tilt, Const(1.0))
    # and binds tighter than or, or than implies; implies is right-associative
    assert P("e_x < 1 or e_z < 1 and tilt < 1") == Or(a, And(b, c))
    assert P("e_x < 1 implies e_z < 1 implies tilt < 1") == Implies(a, Implies(b, c))
    assert P("e_x < 1 and e_z < 1 implies tilt < 1") == Implies(And(a, b), c)
    # until binds tighter than and; prefix operators tighter than until
    assert P("e_x < 1 and e_z < 1 until[0, 1] tilt < 1") == And(a, Until(Interval(0.0, 1.0), b, c))
    assert P("not e_x < 1 until[0, 1] e_z < 1") == Until(Interval(0.0, 1.0), Not(a), b)
    assert P("always[0, 1] e_x < 1 and e_z < 1") == And(Always(Interval(0.0, 1.0), a), b)
    assert P("always[0, 1] (e_x < 1 and e_z < 1)") == Always(Interval(0.0, 1.0), And(a, b))
    # arithmetic: * before +, left-associative -, unary minus tightest
    assert P("1 - 2 - 3 < e_z").left == BinOp("-", BinOp("-", Const(1.0), Const(2.0)), Const(3.0))
    assert P("1 + 2 * 3 < e_z").left == BinOp("+", Const(1.0), BinOp("*", Const(2.0), Const(3.0)))
    assert P("-e_x * 2 < e_z").left == BinOp("*", Neg(ex), Const(2.0))


def test_round_trip_and_walkers():
    text = "always[10, 20](abs(e_z) <= 10 cm) and (e_x < 1 until[0, end] not tilt > 35 deg)"
    f = P(text)
    assert P(to_text(f)) == f
    assert signals_of(f) == ["e_z", "e_x", "tilt"]
    assert [to_text(p) for p in predicates_of(f)] == [
        "(abs(e_z) <= 0.1)",
        "(e_x < 1.0)",
        f"(tilt > {math.radians(35)!r})",
    ]
    req = parse_requirement("hover", "always[10, 20](abs(e_z) <= 0.1)")
    assert (req.name, req.tree) == ("hover", Always(Interval(10.0, 20.0), Compare("<=", Abs(ez), Const(0.1))))


def test_every_documented_signal_parses():
    for name, sig in SIGNALS.items():
        assert P(f"{name} < 1") == lt(Signal(name), Const(1.0))
        assert sig.unit and sig.description
    assert {"e_p", "e_psi", "e_yaw", "omega", "speed", "f4_applied", "f_min", "f_max", "sat_time"} <= set(SIGNALS)


@pytest.mark.parametrize(
    ("formula", "token", "column"),
    [
        ("e_z < 1 $ 2", "'$'", 9),  # a character outside the whitelist
        ("e_z == 1", "'='", 5),  # not an operator
        ("__import__(os) < 1", "'__import__'", 1),  # no Python: an unknown signal
        ("e_z < len('x')", '"\'"', 11),  # quotes are not in the whitelist
        ("e_zz < 1", "'e_zz'", 1),  # unknown signal, with a hint
        ("e_z < 5 km", "'km'", 9),  # unknown unit
        ("cm < 5", "'cm'", 1),  # a unit without its number
        ("e_z < 1 and", "end of the formula", 12),  # missing operand
        ("(e_z < 1", "end of the formula", 9),  # unclosed parenthesis
        ("e_z < 1)", "')'", 8),  # stray parenthesis
        ("not e_z", "'e_z'", 5),  # a term where a formula belongs
        ("e_z", "'e_z'", 1),  # a term alone
        ("(e_z < 1) + 1 < 2", "'('", 1),  # a formula where a term belongs
        ("always[2, 1] e_z < 1", "'2'", 8),  # bounds out of order
        ("always[1 m, 2] e_z < 1", "'m'", 10),  # a bound in metres
        ("always[1, e_z] e_z < 1", "'e_z'", 11),  # a bound that is not a time
        ("always[1; 2] e_z < 1", "';'", 9),  # a character outside the whitelist
        ("always[1 2] e_z < 1", "'2'", 10),  # missing separator
        ("e_z < 1 e_x", "'e_x'", 9),  # juxtaposed: an operator is missing
        ("abs e_z < 1", "'e_z'", 5),  # abs without parentheses
        ("end < 1", "'end'", 1),  # end outside time bounds
    ],
)
def test_bad_formulas_are_one_line_naming_the_token(formula, token, column):
    with pytest.raises(RequirementError) as err:
        P(formula, "req-1")
    msg = str(err.value)
    assert "\n" not in msg
    assert msg.startswith("requirement 'req-1': ")
    assert token in msg, msg
    assert msg.endswith(f"at column {column}"), msg
    assert isinstance(err.value, ScenarioError)


def test_unknown_signal_suggests_the_nearest():
    with pytest.raises(RequirementError, match=r"unknown signal 'tlit' \(did you mean 'tilt'\?\) at column 8"):
        P("always tlit < 35 deg", "tilt")
    with pytest.raises(ScenarioError, match=r"^unknown signal 'spede'; did you mean 'speed'\?$"):
        check_signal("spede")


def test_size_bounds():
    with pytest.raises(RequirementError, match="formula too long"):
        P("e_z < 1 and " * (MAX_FORMULA_CHARS // 10) + "e_z < 1", "big")
    with pytest.raises(RequirementError, match="nested too deeply"):
        P("(" * (MAX_DEPTH + 1) + "e_z < 1" + ")" * (MAX_DEPTH + 1), "deep")
    with pytest.raises(RequirementError, match="nested too deeply"):
        P("not " * (MAX_DEPTH + 1) + "e_z < 1", "deep")
    with pytest.raises(RequirementError, match="nested too deeply"):
        P("-" * (MAX_DEPTH + 1) + "e_z < 1", "deep")
    with pytest.raises(RequirementError, match="too large"):
        P(" + ".join(["e_z"] * MAX_NODES) + " < 1", "wide")
    # within the bounds: fine
    assert P("(" * (MAX_DEPTH // 2) + "e_z < 1" + ")" * (MAX_DEPTH // 2)) == lt(ez, Const(1.0))
    with pytest.raises(RequirementError, match="must be a string"):
        P(3, "num")  # type: ignore[arg-type]


_WORDS = ["always", "eventually", "until", "and", "or", "not", "implies", "abs", "end", "e_z", "tilt", "x"]
_WORDS += [
    "1",
    "2.5",
    "1e3",
    "cm",
    "deg",
    "m/s",
    "ms",
    "(",
    ")",
    "[",
    "]",
    ",",
    ":",
    "<",
    "<=",
    ">",
    "-",
    "+",
    "*",
    "/",
]


@settings(max_examples=200, deadline=None)
@given(st.lists(st.sampled_from(_WORDS), max_size=25) | st.text(max_size=40).map(lambda s: [s]))
def test_random_input_parses_or_fails_in_one_line(words):
    """Random token sequences and random text: a tree, or a RequirementError, never anything else."""
    text = " ".join(words)
    try:
        f = P(text, "fuzz")
    except RequirementError as exc:
        assert "\n" not in str(exc) and str(exc).startswith("requirement 'fuzz': ")
    else:
        assert P(to_text(f)) == f

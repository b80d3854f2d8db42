"""The requirement language: signal temporal logic over the signals of :mod:`quadfl.verify.signals`.

A formula is parsed by a tokenizer with a whitelist of tokens and a recursive-descent parser into a
typed tree of frozen dataclasses; nothing is ever evaluated as Python, and text length, node count
and nesting depth are bounded. Grammar, loosest binding first::

    formula  := or ['implies' formula]                      (right-associative)
    or       := and {'or' and}
    and      := until {'and' until}
    until    := prefix ['until' [bounds] until]             (right-associative)
    prefix   := 'not' prefix | ('always' | 'eventually') [bounds] prefix | compare
    compare  := sum [('<' | '<=' | '>' | '>=') sum]         (a formula: a comparison, or a
                                                              parenthesised formula)
    sum      := product {('+' | '-') product}
    product  := unary {('*' | '/') unary}
    unary    := '-' unary | atom
    atom     := NUMBER [UNIT] | SIGNAL | 'abs' '(' sum ')' | '(' formula-or-sum ')'
    bounds   := '[' time (',' | ':') time ']'               time := NUMBER [s | ms] | 'end'

Constants take a unit (``35 deg``, ``5 cm``, ``0.2 s``, ``3 m/s``; see :data:`UNITS`) and are
converted to SI; a bare number is SI already. Time bounds are in seconds relative to the current
sample, ``end`` is the horizon (the run's duration); a temporal operator without bounds means
``[0, end]``. ``a < b`` and ``a <= b`` have the same robustness b − a (as in Donzé & Maler 2010).
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass, field
from typing import Literal, TypeAlias

from quadfl.errors import ScenarioError, did_you_mean

__all__ = [
    "RequirementError",
    "UNITS",
    "MAX_FORMULA_CHARS",
    "MAX_NODES",
    "MAX_DEPTH",
    "Const",
    "Signal",
    "Neg",
    "Abs",
    "BinOp",
    "Term",
    "Interval",
    "Compare",
    "Not",
    "And",
    "Or",
    "Implies",
    "Always",
    "Eventually",
    "Until",
    "Formula",
    "Requirement",
    "parse_formula",
    "parse_requirement",
    "constant_value",
    "signals_of",
    "predicates_of",
    "to_text",
]


class RequirementError(ScenarioError):
    """A requirement's formula is invalid: one line naming the requirement, the token and its column."""


UNITS: dict[str, tuple[float, str]] = {
    "deg": (math.pi / 180.0, "rad"),
    "rad": (1.0, "rad"),
    "m": (1.0, "m"),
    "cm": (0.01, "m"),
    "mm": (0.001, "m"),
    "s": (1.0, "s"),
    "ms": (0.001, "s"),
    "N": (1.0, "N"),
    "m/s": (1.0, "m/s"),
    "cm/s": (0.01, "m/s"),
    "rad/s": (1.0, "rad/s"),
    "deg/s": (math.pi / 180.0, "rad/s"),
}
"""Units a constant may carry: name -> (factor to SI, SI unit)."""

MAX_FORMULA_CHARS = 4000
"""Characters of one formula."""
MAX_NODES = 500
"""Nodes of one formula's tree (terms and formulas)."""
MAX_DEPTH = 40
"""Nesting depth of one formula (parentheses, operators)."""

_KEYWORDS = frozenset({"always", "eventually", "until", "and", "or", "not", "implies", "abs", "end"})


# --- the tree -----------------------------------------------------------------------------------
@dataclass(frozen=True)
class Const:
    """A constant, in SI units; ``text`` is how the formula wrote it (``"5 cm"``), ``unit`` the unit it
    was written in (``"cm"``; ``""`` for a bare number, which is SI)."""

    value: float
    text: str = field(default="", compare=False)
    unit: str = field(default="", compare=False)


@dataclass(frozen=True)
class Signal:
    """A signal of :data:`quadfl.verify.signals.SIGNALS`, by name."""

    name: str


@dataclass(frozen=True)
class Neg:
    """Unary minus of a term."""

    arg: Term


@dataclass(frozen=True)
class Abs:
    """|term|."""

    arg: Term


@dataclass(frozen=True)
class BinOp:
    """``left op right`` of two terms."""

    op: Literal["+", "-", "*", "/"]
    left: Term
    right: Term


Term: TypeAlias = Const | Signal | Neg | Abs | BinOp


@dataclass(frozen=True)
class Interval:
    """Time bounds ``[lo, hi]`` in s of a temporal operator, relative to the current sample; ``math.inf``
    stands for ``end`` (the horizon)."""

    lo: float
    hi: float
    text: str = field(default="", compare=False)
    """How the formula wrote the bounds (``"[1 ms, 2 ms]"``; ``""`` when it wrote none)."""


@dataclass(frozen=True)
class Compare:
    """A predicate ``left op right``; robustness right − left for < and <=, left − right for > and >=.
    ``column`` is where its operator stands in the formula (1-based); ``source`` is the predicate as
    the formula wrote it (``"abs(e_z) <= 5 cm"``)."""

    op: Literal["<", "<=", ">", ">="]
    left: Term
    right: Term
    column: int = field(default=0, compare=False)
    source: str = field(default="", compare=False)


@dataclass(frozen=True)
class Not:
    """Negation: robustness −ρ(arg)."""

    arg: Formula


@dataclass(frozen=True)
class And:
    """Conjunction: min."""

    left: Formula
    right: Formula


@dataclass(frozen=True)
class Or:
    """Disjunction: max."""

    left: Formula
    right: Formula


@dataclass(frozen=True)
class Implies:
    """Implication: max(−ρ(left), ρ(right))."""

    left: Formula
    right: Formula


@dataclass(frozen=True)
class Always:
    """``always[lo, hi] arg``: min of ρ(arg) over the window."""

    interval: Interval
    arg: Formula


@dataclass(frozen=True)
class Eventually:
    """``eventually[lo, hi] arg``: max of ρ(arg) over the window."""

    interval: Interval
    arg: Formula


@dataclass(frozen=True)
class Until:
    """``left until[lo, hi] right``: right holds at some m in the window and left on every sample
    from now to m (m excluded)."""

    interval: Interval
    left: Formula
    right: Formula


Formula: TypeAlias = Compare | Not | And | Or | Implies | Always | Eventually | Until
_FORMULA_TYPES = (Compare, Not, And, Or, Implies, Always, Eventually, Until)


@dataclass(frozen=True)
class Requirement:
    """A named requirement: its ``formula`` text and parsed ``tree``."""

    name: str
    formula: str
    tree: Formula


# --- tokens -------------------------------------------------------------------------------------
_TOKEN = re.compile(
    r"""(?P<ws>\s+)
      | (?P<num>(?:\d+\.?\d*|\.\d+)(?:[eE][+-]?\d+)?)
      | (?P<name>[A-Za-z_][A-Za-z_0-9]*)
      | (?P<op><=|>=|[<>+\-*/()\[\],:])""",
    re.VERBOSE,
)


@dataclass(frozen=True)
class _Tok:
    kind: str  # "num", "name", "op", "eof"
    text: str
    col: int  # 1-based


def _tokenize(text: str, err) -> list[_Tok]:
    toks: list[_Tok] = []
    pos = 0
    while pos < len(text):
        m = _TOKEN.match(text, pos)
        if m is None:
            ch = text[pos]
            hint = " (comparisons are <, <=, >, >=)" if ch in "=!" else ""
            raise err(f"unexpected character {ch!r}{hint}", pos + 1)
        kind = m.lastgroup or ""
        if kind != "ws":
            toks.append(_Tok(kind, m.group(), pos + 1))
        pos = m.end()
    toks.append(_Tok("eof", "end of formula", len(text) + 1))
    return toks


# --- parser -------------------------------------------------------------------------------------
class _Parser:
    def __init__(self, text: str, name: str, signals: frozenset[str] | None):
        self.name = name
        self.text = text
        self.signals = signals
        self.toks = _tokenize(text, self.error)
        self.i = 0
        self.depth = 0
        self.nodes = 0

    def error(self, what: str, col: int) -> RequirementError:
        return RequirementError(f"requirement {self.name!r}: {what} at column {col}")

    def unexpected(self, tok: _Tok, expected: str) -> RequirementError:
        shown = "the end of the formula" if tok.kind == "eof" else repr(tok.text)
        return self.error(f"expected {expected}, got {shown}", tok.col)

    @property
    def tok(self) -> _Tok:
        return self.toks[self.i]

    def take(self) -> _Tok:
        tok = self.toks[self.i]
        self.i += 1
        return tok

    def at(self, *texts: str) -> bool:
        return self.tok.kind in ("op", "name") and self.tok.text in texts

    def expect(self, text: str) -> _Tok:
        if not self.at(text):
            raise self.unexpected(self.tok, repr(text))
        return self.take()

    def node(self, tok: _Tok) -> None:
        self.nodes += 1
        if self.nodes > MAX_NODES:
            raise self.error(f"formula too large (more than {MAX_NODES} nodes) near {tok.text!r}", tok.col)

    def enter(self, tok: _Tok) -> None:
        self.depth += 1
        if self.depth > MAX_DEPTH:
            raise self.error(f"formula nested too deeply (more than {MAX_DEPTH} levels) at {tok.text!r}", tok.col)

    # grammar
    def parse(self) -> Formula:
        start = self.tok
        f = self.formula()
        if self.tok.kind != "eof":
            raise self.unexpected(self.tok, "an operator ('and', 'or', 'until', ...) or the end")
        return self.as_formula(f, start)

    def as_formula(self, x: object, tok: _Tok) -> Formula:
        if not isinstance(x, _FORMULA_TYPES):
            raise self.error(
                f"expected a formula (a comparison such as 'e_z < 5 cm'), got a term at {tok.text!r}", tok.col
            )
        return x

    def finite(self, x: BinOp, start: _Tok) -> BinOp:
        """``x`` unless it is made of constants only and their value is not finite (``1 / 0``,
        ``1e308 * 10``): a constant must be a finite number, as a written one must."""
        value = constant_value(x)
        if value is not None and not math.isfinite(value):
            last = self.toks[self.i - 1]
            text = self.text[start.col - 1 : last.col - 1 + len(last.text)]
            raise self.error(f"the constant {text!r} is not a finite number ({value!r})", start.col)
        return x

    def as_term(self, x: object, tok: _Tok) -> Term:
        if isinstance(x, _FORMULA_TYPES):
            raise self.error(f"expected a term, got a formula at {tok.text!r}", tok.col)
        return x  # type: ignore[return-value]

    def formula(self) -> Formula | Term:
        start = self.tok
        left = self.or_()
        if self.at("implies"):
            op = self.take()
            self.node(op)
            self.enter(op)
            right_tok = self.tok
            right = self.formula()
            self.depth -= 1
            left = Implies(self.as_formula(left, start), self.as_formula(right, right_tok))
        return left

    def _binary(self, word: str, sub, cls) -> Formula | Term:
        start = self.tok
        left = sub()
        while self.at(word):
            op = self.take()
            self.node(op)
            right_tok = self.tok
            right = sub()
            left = cls(self.as_formula(left, start), self.as_formula(right, right_tok))
        return left

    def or_(self) -> Formula | Term:
        return self._binary("or", self.and_, Or)

    def and_(self) -> Formula | Term:
        return self._binary("and", self.until, And)

    def until(self) -> Formula | Term:
        start = self.tok
        left = self.prefix()
        if self.at("until"):
            op = self.take()
            self.node(op)
            interval = self.bounds()
            self.enter(op)
            right_tok = self.tok
            right = self.until()
            self.depth -= 1
            return Until(interval, self.as_formula(left, start), self.as_formula(right, right_tok))
        return left

    def prefix(self) -> Formula | Term:
        if self.at("not", "always", "eventually"):
            op = self.take()
            self.node(op)
            self.enter(op)
            interval = self.bounds() if op.text != "not" else None
            arg_tok = self.tok
            arg = self.as_formula(self.prefix(), arg_tok)
            self.depth -= 1
            if op.text == "not":
                return Not(arg)
            assert interval is not None
            return Always(interval, arg) if op.text == "always" else Eventually(interval, arg)
        return self.compare()

    def compare(self) -> Formula | Term:
        start = self.tok
        left = self.sum()
        if self.at("<", "<=", ">", ">="):
            op = self.take()
            self.node(op)
            right_tok = self.tok
            right = self.sum()
            last = self.toks[self.i - 1]
            source = self.text[start.col - 1 : last.col - 1 + len(last.text)]
            return Compare(op.text, self.as_term(left, start), self.as_term(right, right_tok), op.col, source)  # type: ignore[arg-type]
        return left

    def sum(self) -> Formula | Term:
        start = self.tok
        left = self.product()
        while self.at("+", "-"):
            op = self.take()
            self.node(op)
            right_tok = self.tok
            right = self.product()
            left = self.finite(BinOp(op.text, self.as_term(left, start), self.as_term(right, right_tok)), start)  # type: ignore[arg-type]
        return left

    def product(self) -> Formula | Term:
        start = self.tok
        left = self.unary()
        while self.at("*", "/"):
            op = self.take()
            self.node(op)
            right_tok = self.tok
            right = self.unary()
            left = self.finite(BinOp(op.text, self.as_term(left, start), self.as_term(right, right_tok)), start)  # type: ignore[arg-type]
        return left

    def unary(self) -> Formula | Term:
        if self.at("-"):
            op = self.take()
            self.node(op)
            self.enter(op)
            arg_tok = self.tok
            arg = self.as_term(self.unary(), arg_tok)
            self.depth -= 1
            return Neg(arg)
        return self.atom()

    def atom(self) -> Formula | Term:
        tok = self.tok
        self.node(tok)
        if tok.kind == "num":
            self.take()
            value = float(tok.text)
            if not math.isfinite(value):
                raise self.error(f"number {tok.text!r} out of range", tok.col)
            unit = self.unit()
            if unit is None:
                return Const(value, tok.text)
            scaled = value * UNITS[unit][0]
            if not math.isfinite(scaled):
                raise self.error(f"number {tok.text!r} {unit} out of range", tok.col)
            return Const(scaled, f"{tok.text} {unit}", unit)
        if tok.kind == "name" and tok.text == "abs":
            self.take()
            self.expect("(")
            self.enter(tok)
            arg_tok = self.tok
            arg = self.as_term(self.sum(), arg_tok)
            self.depth -= 1
            self.expect(")")
            return Abs(arg)
        if tok.kind == "name" and tok.text not in _KEYWORDS:
            self.take()
            if tok.text in UNITS:
                raise self.error(f"unit {tok.text!r} without a number", tok.col)
            if self.signals is not None and tok.text not in self.signals:
                hint = did_you_mean(tok.text, self.signals, "signals")
                raise self.error(f"unknown signal {tok.text!r} ({hint})", tok.col)
            return Signal(tok.text)
        if self.at("("):
            self.take()
            self.enter(tok)
            inner = self.formula()
            self.depth -= 1
            self.expect(")")
            return inner
        raise self.unexpected(tok, "a number, a signal, 'abs' or '('")

    def unit(self) -> str | None:
        tok = self.tok
        if tok.kind != "name" or tok.text in _KEYWORDS:
            return None
        nxt, after = self.toks[self.i + 1], self.toks[self.i + 2] if self.i + 2 < len(self.toks) else None
        if nxt.text == "/" and after is not None and f"{tok.text}/{after.text}" in UNITS:
            self.i += 3
            return f"{tok.text}/{after.text}"
        if tok.text in UNITS:
            self.i += 1
            return tok.text
        raise self.error(f"unknown unit {tok.text!r} (units: {', '.join(UNITS)})", tok.col)

    def bounds(self) -> Interval:
        if not self.at("["):
            return Interval(0.0, math.inf)
        open_tok = self.take()
        lo_tok = self.tok
        lo = self.time()
        if not self.at(",", ":"):
            raise self.unexpected(self.tok, "',' between the time bounds")
        self.take()
        hi_tok = self.tok
        hi = self.time()
        close = self.expect("]")
        if lo > hi:
            raise self.error(f"time bounds out of order: {lo_tok.text!r} after {hi_tok.text!r}", lo_tok.col)
        return Interval(lo, hi, self.text[open_tok.col - 1 : close.col])

    def time(self) -> float:
        tok = self.take()
        if tok.kind == "name" and tok.text == "end":
            return math.inf
        if tok.kind != "num":
            raise self.unexpected(tok, "a time bound (seconds, or 'end')")
        value = float(tok.text)
        unit_tok = self.tok
        unit = self.unit()
        if unit is not None:
            if UNITS[unit][1] != "s":
                raise self.error(f"time bound in {unit!r}; use s or ms", unit_tok.col)
            value *= UNITS[unit][0]
        if not math.isfinite(value):
            raise self.error(f"time bound {tok.text!r} out of range", tok.col)
        return value


def parse_formula(text: str, name: str = "formula", signals: object = "default") -> Formula:
    """Parse ``text`` into a formula tree.

    Parameters
    ----------
    text : the formula, e.g. ``"always[10, 20](abs(e_z) <= 10 cm)"``.
    name : the requirement's name, for error messages.
    signals : the valid signal names: by default those of :data:`quadfl.verify.signals.SIGNALS`;
        ``None`` accepts any name.

    Raises
    ------
    RequirementError
        One line: ``requirement 'NAME': <what> at column <c>``.
    """
    if not isinstance(text, str):
        raise RequirementError(f"requirement {name!r}: formula must be a string, got {type(text).__name__}")
    if len(text) > MAX_FORMULA_CHARS:
        raise RequirementError(
            f"requirement {name!r}: formula too long ({len(text)} characters, at most {MAX_FORMULA_CHARS})"
        )
    if signals == "default":
        from quadfl.verify.signals import SIGNALS

        valid: frozenset[str] | None = frozenset(SIGNALS)
    else:
        valid = None if signals is None else frozenset(signals)  # type: ignore[call-overload]
    return _Parser(text, name, valid).parse()


def parse_requirement(name: str, formula: str) -> Requirement:
    """A :class:`Requirement` from its ``name`` and ``formula`` text (:func:`parse_formula`)."""
    return Requirement(name, formula, parse_formula(formula, name))


def constant_value(x: Term) -> float | None:
    """The value of a term made of constants only (``1 / 0`` is inf, ``0 / 0`` NaN, as IEEE 754
    gives them), or None when it reads a signal."""
    if isinstance(x, Const):
        return x.value
    if isinstance(x, Signal):
        return None
    if isinstance(x, Neg | Abs):
        v = constant_value(x.arg)
        return None if v is None else (-v if isinstance(x, Neg) else abs(v))
    left, right = constant_value(x.left), constant_value(x.right)
    if left is None or right is None:
        return None
    if x.op == "+":
        return left + right
    if x.op == "-":
        return left - right
    if x.op == "*":
        return left * right
    if right == 0.0:  # x / 0: inf (NaN for 0 / 0), where Python raises
        return math.nan if left == 0.0 or math.isnan(left) else math.inf
    return left / right


# --- walking the tree ---------------------------------------------------------------------------
_CHILDREN: dict[type, tuple[str, ...]] = {
    **{cls: ("left", "right") for cls in (Compare, BinOp, And, Or, Implies, Until)},
    **{cls: ("arg",) for cls in (Not, Always, Eventually, Neg, Abs)},
    Const: (),
    Signal: (),
}


def _children(x: Formula | Term) -> tuple[Formula | Term, ...]:
    return tuple(getattr(x, a) for a in _CHILDREN[type(x)])


def signals_of(x: Formula | Term) -> list[str]:
    """The signal names ``x`` uses, each once, in order of appearance."""
    out: list[str] = []
    stack: list[Formula | Term] = [x]
    while stack:
        node = stack.pop()
        if isinstance(node, Signal) and node.name not in out:
            out.append(node.name)
        stack.extend(reversed(_children(node)))
    return out


def predicates_of(f: Formula) -> list[Compare]:
    """The comparisons of ``f``, in order of appearance."""
    out: list[Compare] = []
    stack: list[Formula | Term] = [f]
    while stack:
        node = stack.pop()
        if isinstance(node, Compare):
            out.append(node)
        else:
            stack.extend(reversed(_children(node)))
    return out


def _num(v: float) -> str:
    return "end" if v == math.inf else repr(float(v))


def to_text(x: Formula | Term) -> str:
    """``x`` written back as a formula, fully parenthesised, constants in SI (parses to an equal tree,
    up to constants' ``text``)."""
    if isinstance(x, Const):
        return repr(x.value) if x.value >= 0 else f"({x.value!r})"
    if isinstance(x, Signal):
        return x.name
    if isinstance(x, Neg):
        return f"(-{to_text(x.arg)})"
    if isinstance(x, Abs):
        return f"abs({to_text(x.arg)})"
    if isinstance(x, BinOp | Compare):
        return f"({to_text(x.left)} {x.op} {to_text(x.right)})"
    if isinstance(x, Not):
        return f"(not {to_text(x.arg)})"
    if isinstance(x, And | Or | Implies):
        word = {And: "and", Or: "or", Implies: "implies"}[type(x)]
        return f"({to_text(x.left)} {word} {to_text(x.right)})"
    if isinstance(x, Always | Eventually):
        word = "always" if isinstance(x, Always) else "eventually"
        return f"({word}[{_num(x.interval.lo)}, {_num(x.interval.hi)}] {to_text(x.arg)})"
    assert isinstance(x, Until)
    iv = x.interval
    return f"({to_text(x.left)} until[{_num(iv.lo)}, {_num(iv.hi)}] {to_text(x.right)})"

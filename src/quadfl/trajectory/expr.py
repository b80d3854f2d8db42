"""The reference expression language: scenario files are data, never code.

A reference axis is one scalar expression in ``t`` [s]. The text is parsed by Python's :mod:`ast`
(``mode="eval"``) and the tree is checked against a whitelist before anything is built; nothing of
the text is ever evaluated. The sympy expression is then built node by node from the checked tree,
with the same sympy objects that ``sympy.parse_expr`` made before (so every valid expression means
what it meant: ``Integer`` for integer literals, ``Float(text)`` for the others).

Accepted:

* numeric literals (integer or decimal, ``1e-3`` style exponents), finite, ``|x| <= 1e15``;
* the symbol ``t`` and the constants ``pi`` and ``E`` (``e`` is the same constant);
* ``+ - * /``, powers ``**`` (``^`` is also a power, as before), unary ``+`` and ``-``, parentheses;
* calls with one positional argument of :data:`FUNCTIONS` (smooth functions only).

Anything else (attribute access, subscripts, other names, keywords, lambdas, comprehensions,
strings, comparisons, conditionals, ...) is rejected with one line naming the axis and the offending
token. Bounds keep every accepted expression cheap: text length, tree size and depth, literal size,
constant exponents, the size of exact numbers sympy would compute, the size of each derivative and a
time budget for differentiating one axis. Past a bound the expression is "too large" or "too
complex"; nothing hangs.
"""

from __future__ import annotations

import ast
import math
import operator
import time
import warnings
from typing import NoReturn, cast

import sympy as sp

from quadfl.errors import ReferenceError_

__all__ = [
    "T",
    "FUNCTIONS",
    "CONSTANTS",
    "parse",
    "derivatives",
    "tree_size",
    "MAX_LENGTH",
    "MAX_NODES",
    "MAX_DEPTH",
    "MAX_LITERAL",
    "MAX_EXPONENT",
    "MAX_EXACT_BITS",
    "MAX_DERIVATIVE_SIZE",
    "TIME_BUDGET",
]

T = sp.Symbol("t", real=True)

_ARITHMETIC = {ast.Add: operator.add, ast.Sub: operator.sub, ast.Mult: operator.mul, ast.Div: operator.truediv}
"""The binary operators besides ** (which has its own bounds), as functions."""

MAX_LENGTH = 1000
"""Characters of one expression."""
MAX_NODES = 400
"""Nodes (numbers, names, operations, calls) of one expression's syntax tree."""
MAX_DEPTH = 100
"""Nesting depth of the syntax tree (a sum of n terms nests n deep)."""
MAX_LITERAL = 1e15
"""Largest magnitude of a numeric literal (integers up to 10**15 are exact in float64)."""
MAX_LITERAL_CHARS = 40
"""Characters of one numeric literal (a decimal literal's digits set its sympy precision)."""
MAX_EXPONENT = 1000
"""Largest magnitude of a constant exponent, as in ``t**3`` or ``(1 + t)**(3/2)``."""
MAX_EXACT_BITS = 4096
"""Bound on the bits of an exact (integer or rational) number sympy could form from the literals and
constant exponents; without it ``9**9**9`` or ``(3*t)**1000**...`` would be computed exactly."""
MAX_DERIVATIVE_SIZE = 20_000
"""Nodes of one derivative (predicted before differentiating, and checked after)."""
TIME_BUDGET = 2.0
"""Seconds for differentiating one axis (checked between the derivative orders)."""

FUNCTIONS = {
    name: getattr(sp, name)
    for name in ("sin", "cos", "tan", "exp", "log", "sqrt", "sinh", "cosh", "tanh", "asin", "acos", "atan")
}
"""The callable functions, each of one argument."""
_FLOAT_FUNCTIONS = {name: getattr(math, name) for name in FUNCTIONS}
CONSTANTS = {"pi": sp.pi, "E": sp.E, "e": sp.E}
_CONSTANT_VALUES = {"pi": math.pi, "E": math.e, "e": math.e}

# Names people may try that are well-known but not smooth: a clearer message than "unknown function".
_NON_SMOOTH = {
    "abs": "Abs",
    "Abs": "Abs",
    "sign": "sign",
    "Heaviside": "Heaviside",
    "Piecewise": "Piecewise",
    "floor": "floor",
    "ceiling": "ceiling",
    "ceil": "ceiling",
    "frac": "frac",
    "Min": "Min",
    "Max": "Max",
    "min": "Min",
    "max": "Max",
    "Mod": "Mod",
    "re": "re",
    "im": "im",
    "arg": "arg",
    "DiracDelta": "DiracDelta",
    "round": "round",
}

_ALLOWED = f"use numbers, t, pi, E, + - * / ** and {', '.join(FUNCTIONS)}"

_BINOPS = {ast.Add: "+", ast.Sub: "-", ast.Mult: "*", ast.Div: "/", ast.Pow: "**"}
_OTHER_OPS = {
    ast.Mod: "%",
    ast.FloorDiv: "//",
    ast.MatMult: "@",
    ast.LShift: "<<",
    ast.RShift: ">>",
    ast.BitOr: "|",
    ast.BitAnd: "&",
    ast.BitXor: "^",
    ast.Not: "not",
    ast.Invert: "~",
    ast.Eq: "==",
    ast.NotEq: "!=",
    ast.Lt: "<",
    ast.LtE: "<=",
    ast.Gt: ">",
    ast.GtE: ">=",
    ast.Is: "is",
    ast.IsNot: "is not",
    ast.In: "in",
    ast.NotIn: "not in",
    ast.And: "and",
    ast.Or: "or",
}


def _show(text: str, limit: int = 60) -> str:
    r = repr(text)
    return r if len(r) <= limit else r[: limit - 4] + "..." + r[0]


def _one_line(msg: object) -> str:
    return " ".join(str(msg).split())


class _Reject(Exception):
    """Internal: a rejection, turned into a ReferenceError_ naming the axis."""


def _what(node: ast.AST, seg: str) -> str:
    """How to name a disallowed node in a message."""
    tok = _show(seg, 40)
    if isinstance(node, ast.Attribute):
        return f"attribute access {_show('.' + node.attr, 40)}"
    if isinstance(node, ast.Subscript):
        return f"subscript {tok}"
    if isinstance(node, ast.Lambda):
        return "'lambda'"
    if isinstance(node, ast.ListComp | ast.SetComp | ast.DictComp | ast.GeneratorExp):
        return f"comprehension {tok}"
    if isinstance(node, ast.JoinedStr | ast.FormattedValue):
        return f"f-string {tok}"
    if isinstance(node, ast.NamedExpr):
        return "assignment ':='"
    if isinstance(node, ast.Compare):
        return f"comparison {_OTHER_OPS.get(type(node.ops[0]), '?')!r}"
    if isinstance(node, ast.BoolOp):
        return f"{_OTHER_OPS.get(type(node.op), '?')!r}"
    if isinstance(node, ast.IfExp):
        return "conditional 'if ... else'"
    if isinstance(node, ast.Tuple):
        return f"tuple {tok} (not a scalar expression)"
    if isinstance(node, ast.List):
        return f"list {tok} (not a scalar expression)"
    if isinstance(node, ast.Set | ast.Dict):
        return f"set or dict {tok} (not a scalar expression)"
    if isinstance(node, ast.Starred):
        return f"unpacking {tok}"
    if isinstance(node, ast.Await | ast.Yield | ast.YieldFrom):
        return f"{type(node).__name__.lower()} {tok}"
    return f"{type(node).__name__} {tok}"


class _Val:
    """A built node: its sympy expression and what the bounds need to know about it."""

    __slots__ = ("expr", "const", "bits", "cbits", "mag", "has_t", "has_log")

    def __init__(self, expr, const, bits, cbits, mag, has_t, has_log):
        self.expr = expr
        self.const = const  # float value if the node does not depend on t, else None
        self.bits = bits  # bound on the bits of any exact number sympy forms in this node
        self.cbits = cbits  # ... of its numeric coefficient, which a power raises ((3 t)**k = 3**k t**k)
        self.mag = mag  # bound on |log2| of the numeric coefficients formed in this node
        self.has_t = has_t
        self.has_log = has_log


class _Parser:
    def __init__(self, src: str, text: str):
        self.src = src
        self.text = text

    def seg(self, node: ast.AST) -> str:
        s = ast.get_source_segment(self.src, node)
        return s if s is not None else type(node).__name__

    def tok(self, node: ast.AST) -> str:
        return _show(self.seg(node), 40)

    def reject(self, message: str, hint: bool = False) -> NoReturn:
        raise _Reject(f"{message} in {_show(self.text)}" + (f"; {_ALLOWED}" if hint else ""))

    # ---- pass 1: the whitelist, on the syntax tree alone -------------------------------------
    def check(self, node: ast.AST) -> None:
        if isinstance(node, ast.Constant):
            v = node.value
            if isinstance(v, bool) or v is None or v is Ellipsis:
                self.reject(f"the constant {v!r} is not allowed", True)
            if isinstance(v, str | bytes):
                self.reject(f"string {self.tok(node)} is not allowed", True)
            if isinstance(v, complex):
                self.reject(f"imaginary number {self.tok(node)} is not allowed", True)
            if not isinstance(v, int | float):  # pragma: no cover - no other literal exists
                self.reject(f"literal {self.tok(node)} is not allowed", True)
            if len(self.seg(node)) > MAX_LITERAL_CHARS:
                self.reject(f"numeric literal {self.tok(node)} is too long (over {MAX_LITERAL_CHARS} characters)")
            if isinstance(v, float) and not math.isfinite(v):
                self.reject(f"numeric literal {self.tok(node)} is not finite")
            if abs(v) > MAX_LITERAL:
                self.reject(f"numeric literal {self.tok(node)} is too large (|x| > {MAX_LITERAL:g})")
            return
        if isinstance(node, ast.Name):
            if node.id == "t" or node.id in CONSTANTS:
                return
            if node.id in FUNCTIONS:
                self.reject(f"function {node.id!r} without an argument (call it, as in {node.id}(t))")
            self.reject(f"unknown symbol {node.id!r} (only t and the constants pi and E are allowed)")
        if isinstance(node, ast.BinOp):
            if type(node.op) not in _BINOPS:
                self.reject(f"operator {_OTHER_OPS.get(type(node.op), type(node.op).__name__)!r} is not allowed", True)
            self.check(node.left)
            self.check(node.right)
            return
        if isinstance(node, ast.UnaryOp):
            if not isinstance(node.op, ast.UAdd | ast.USub):
                self.reject(f"operator {_OTHER_OPS.get(type(node.op), type(node.op).__name__)!r} is not allowed", True)
            self.check(node.operand)
            return
        if isinstance(node, ast.Call):
            func = node.func
            if not isinstance(func, ast.Name):
                self.reject(f"call of {self.tok(func)} is not allowed (only calls of {', '.join(FUNCTIONS)})")
            name = func.id
            if name not in FUNCTIONS:
                if name in _NON_SMOOTH:
                    raise _Reject(
                        f"{name}() is not smooth ({_NON_SMOOTH[name]}) in {_show(self.text)}; "
                        "the controller needs continuous derivatives"
                    )
                self.reject(f"unknown function {name!r} (the functions are {', '.join(FUNCTIONS)})")
            if node.keywords:
                kw = node.keywords[0]
                self.reject(f"keyword argument {(kw.arg or '**') + '='!r} of {name}() is not allowed")
            for a in node.args:
                if isinstance(a, ast.Starred):
                    self.reject(f"unpacking {self.tok(a)} in {name}() is not allowed")
            if len(node.args) != 1:
                self.reject(f"{name}() takes exactly one argument, got {len(node.args)}")
            self.check(node.args[0])
            return
        self.reject(f"{_what(node, self.seg(node))} is not allowed", True)

    # ---- pass 2: build, with the bounds checked before each sympy operation ------------------
    def build(self, node: ast.AST) -> _Val:
        if isinstance(node, ast.Constant):
            v = node.value
            if isinstance(v, int):
                nbits = v.bit_length() + 1
                return _Val(sp.Integer(v), float(v), nbits, nbits, _log2(v), False, False)
            v = cast(float, v)  # pass 1 let only int and float literals through
            # sympy.parse_expr turned a decimal literal into Float('<its text>'): the same here
            return _Val(sp.Float(self.seg(node)), v, 0, 0, _log2(v), False, False)
        if isinstance(node, ast.Name):
            if node.id == "t":
                return _Val(T, None, 0, 0, 0.0, True, False)
            return _Val(CONSTANTS[node.id], _CONSTANT_VALUES[node.id], 0, 0, 2.0, False, False)
        if isinstance(node, ast.UnaryOp):
            a = self.build(node.operand)
            neg = isinstance(node.op, ast.USub)
            expr = -a.expr if neg else +a.expr
            const = None if a.const is None else (-a.const if neg else a.const)
            return _Val(expr, const, a.bits, a.cbits, a.mag, a.has_t, a.has_log)
        if isinstance(node, ast.BinOp):
            a, b = self.build(node.left), self.build(node.right)
            op = type(node.op)
            if op is ast.Pow:
                return self._power(node, a, b)
            has_t, has_log = a.has_t or b.has_t, a.has_log or b.has_log
            bits = a.bits + b.bits + 1
            additive = op in (ast.Add, ast.Sub)
            if not has_t:
                cbits = bits
            else:  # sympy distributes a power over a product's factors, not over a sum's terms
                cbits = 0 if additive else a.cbits + b.cbits + 1
            mag = (max(a.mag, b.mag) + 1.0) if additive else (a.mag + b.mag)
            self._check_bits(node, bits)
            const = None
            if op is ast.Div and b.const == 0.0:
                self.reject(f"{self.tok(node)} divides by zero")
            apply = _ARITHMETIC[op]  # the same operator on the float estimate and on the sympy tree
            if a.const is not None and b.const is not None:
                const = apply(a.const, b.const)
                self._check_const(node, const)
            return _Val(apply(a.expr, b.expr), const, bits, cbits, mag, has_t, has_log)
        # a call of one of FUNCTIONS (pass 1 let nothing else through)
        call = cast(ast.Call, node)
        name = cast(ast.Name, call.func).id
        a = self.build(call.args[0])
        bits = a.bits
        if name == "exp" and a.has_t and a.has_log:
            bits = self._amplified(a.bits, a.mag)  # exp(c*log(x)) becomes x**c
        self._check_bits(node, bits)
        const = None
        if a.const is not None:
            try:
                const = _FLOAT_FUNCTIONS[name](a.const)
            except (ValueError, ZeroDivisionError):
                self.reject(f"{self.tok(node)} is undefined")
            except OverflowError:
                self.reject(f"{self.tok(node)} overflows")
            self._check_const(node, const)
        cbits = bits if const is not None else 0
        return _Val(FUNCTIONS[name](a.expr), const, bits, cbits, a.mag, a.has_t, a.has_log or name == "log")

    def _power(self, node, a: _Val, b: _Val) -> _Val:
        has_t, has_log = a.has_t or b.has_t, a.has_log or b.has_log
        const = None
        if b.const is not None:
            ev = b.const
            if not abs(ev) <= MAX_EXPONENT:
                self.reject(f"the exponent of {self.tok(node)} is too large (|{ev:.6g}| > {MAX_EXPONENT})")
            k = max(1.0, float(math.ceil(abs(ev))))
            cbits = int(a.cbits * k) + b.bits + 1
            bits = max(a.bits, cbits) + b.bits + 1
            mag = a.mag * k + b.mag
            self._check_bits(node, bits)
            if a.const is not None:
                try:
                    const = a.const**ev
                except ZeroDivisionError:
                    self.reject(f"{self.tok(node)} divides by zero")
                except OverflowError:
                    self.reject(f"{self.tok(node)} overflows")
                if isinstance(const, complex):
                    self.reject(f"{self.tok(node)} is not a real number")
                self._check_const(node, const)
        else:
            bits = a.bits + b.bits + 1
            mag = a.mag + b.mag
            if b.has_log:  # b**(c*log(x)) may become x**c
                bits = self._amplified(bits, b.mag)
                mag = min(mag * 2.0 ** min(b.mag, 64.0), 1e6)
            cbits = 0
            self._check_bits(node, bits)
        return _Val(a.expr**b.expr, const, bits, cbits if const is None else bits, mag, has_t, has_log)

    def _amplified(self, bits: int, mag: float) -> int:
        if mag > 64:
            return MAX_EXACT_BITS + 1 if bits > 0 else 0
        return int(bits * max(1.0, 2.0**mag))

    def _check_bits(self, node, bits: int) -> None:
        if bits > MAX_EXACT_BITS:
            self.reject(f"{self.tok(node)} is too large: its exact numbers could exceed {MAX_EXACT_BITS} bits")

    def _check_const(self, node, value) -> None:
        if not math.isfinite(value):
            self.reject(f"{self.tok(node)} overflows")


def _log2(v: float) -> float:
    v = abs(float(v))
    return abs(math.log2(v)) if v > 0 else 0.0


def _shape(tree: ast.AST) -> tuple[int, int]:
    """(number of expression nodes, depth), iteratively (no recursion on hostile input); stops
    counting past :data:`MAX_NODES`."""
    count, depth = 0, 0
    stack = [(tree, 0)]
    while stack:
        node, d = stack.pop()
        if isinstance(node, ast.expr):
            count += 1
            depth = max(depth, d)
            if count > MAX_NODES:
                break
        for child in ast.iter_child_nodes(node):
            stack.append((child, d + 1))
    return count, depth


def parse(text: str, where: str) -> sp.Expr:
    """The sympy expression of ``text`` (see the module docstring), or :class:`ReferenceError_` with one
    line ``{where}: ...`` naming the offending token."""
    if not isinstance(text, str):
        raise ReferenceError_(f"{where}: expected an expression string, got {type(text).__name__}")
    if len(text) > MAX_LENGTH:
        raise ReferenceError_(f"{where}: expression too long ({len(text)} characters; the limit is {MAX_LENGTH})")
    # ``^`` is a power with the precedence of ``**``, as sympy's convert_xor made it before (a plain
    # token swap: strings, where a ``^`` could hide, are rejected anyway).
    src = text.strip().replace("^", "**")
    if not src:
        raise ReferenceError_(f"{where}: empty expression")
    try:
        with warnings.catch_warnings():  # e.g. SyntaxWarning "invalid decimal literal": not a second line
            warnings.simplefilter("ignore")
            tree = ast.parse(src, mode="eval")
    except SyntaxError as exc:
        raise ReferenceError_(f"{where}: cannot parse {_show(text)}: {_one_line(exc.msg)}") from None
    except (ValueError, RecursionError, MemoryError, OverflowError) as exc:
        raise ReferenceError_(
            f"{where}: cannot parse {_show(text)} ({type(exc).__name__}: {_one_line(exc)[:80]})"
        ) from None
    count, depth = _shape(tree)
    if count > MAX_NODES:
        raise ReferenceError_(f"{where}: expression too large (more than {MAX_NODES} terms and operations)")
    if depth > MAX_DEPTH:
        raise ReferenceError_(f"{where}: expression too deeply nested (more than {MAX_DEPTH} levels)")
    p = _Parser(src, text)
    try:
        p.check(tree.body)
        val = p.build(tree.body)
    except _Reject as exc:
        raise ReferenceError_(f"{where}: {exc}") from None
    except RecursionError:
        raise ReferenceError_(f"{where}: expression too deeply nested") from None
    except Exception as exc:  # a checked tree should always build; never a traceback if not
        raise ReferenceError_(f"{where}: cannot build {_show(text)} ({type(exc).__name__})") from None
    expr = val.expr
    if not isinstance(expr, sp.Expr):  # pragma: no cover - every allowed operation gives an Expr
        raise ReferenceError_(f"{where}: {_show(text)} is not a scalar expression")
    if expr.has(sp.I):
        raise ReferenceError_(f"{where}: {_show(text)} is not real (it has the imaginary unit)")
    return expr


def tree_size(expr: sp.Basic, limit: int | None = None) -> int:
    """Nodes of ``expr`` as a tree (shared subexpressions counted each time); stops past ``limit``."""
    n = 0
    for _ in sp.preorder_traversal(expr):
        n += 1
        if limit is not None and n > limit:
            break
    return n


def _predicted_derivative_size(expr: sp.Basic) -> int:
    """An estimate (from above, before sympy's simplifications) of the size of d expr / dt: the
    product rule over Mul, the chain rule through functions and powers. Linear in the tree size."""
    memo: dict = {}

    def go(x) -> tuple[int, int, bool]:  # (size, derivative size, depends on t)
        r = memo.get(x)
        if r is not None:
            return r
        if x is T:
            r = (1, 1, True)
        elif not x.args:
            r = (1, 0, False)
        else:
            subs = [go(a) for a in x.args]
            s = 1 + sum(a for a, _, _ in subs)
            if not any(h for _, _, h in subs):
                r = (s, 0, False)
            else:
                if x.is_Add:
                    d = 1 + sum(b for _, b, _ in subs)
                elif x.is_Mul:
                    d = 1 + sum(s - a + b for a, b, h in subs if h)
                elif x.is_Pow:
                    (sb, db, hb), (se, de, he) = subs
                    d = 2 + s + (db if hb else 0) + ((s + sb + de) if he else 0)
                else:  # a function: f'(g) g'
                    d = 2 + 2 * s + sum(b for _, b, _ in subs)
                r = (s, d, True)
        memo[x] = r
        return r

    return go(expr)[1]


def derivatives(expr: sp.Expr, order: int, where: str, budget: float = TIME_BUDGET) -> list[sp.Expr]:
    """[expr, expr', ..., expr^(order)] by ``sympy.diff``, each step bounded: the predicted and the
    actual size of every derivative (:data:`MAX_DERIVATIVE_SIZE`) and the time spent (``budget``)."""
    start = time.perf_counter()
    chain = [expr]
    try:
        if tree_size(expr, MAX_DERIVATIVE_SIZE) > MAX_DERIVATIVE_SIZE:
            raise ReferenceError_(f"{where}: expression too complex (more than {MAX_DERIVATIVE_SIZE} nodes)")
        for k in range(1, order + 1):
            predicted = _predicted_derivative_size(chain[-1])
            if predicted > MAX_DERIVATIVE_SIZE:
                raise ReferenceError_(
                    f"{where}: too complex: its derivative of order {k} would have about {predicted} nodes "
                    f"(limit {MAX_DERIVATIVE_SIZE})"
                )
            d = sp.diff(chain[-1], T)
            if tree_size(d, MAX_DERIVATIVE_SIZE) > MAX_DERIVATIVE_SIZE:
                raise ReferenceError_(
                    f"{where}: too complex: its derivative of order {k} has more than {MAX_DERIVATIVE_SIZE} nodes"
                )
            chain.append(d)
            elapsed = time.perf_counter() - start
            if elapsed > budget:
                raise ReferenceError_(
                    f"{where}: too complex: differentiating took more than {budget:g} s "
                    f"(order {k} of {order} after {elapsed:.1f} s)"
                )
    except RecursionError:
        raise ReferenceError_(f"{where}: too complex to differentiate (nested too deeply)") from None
    except (ArithmeticError, ValueError, TypeError, MemoryError) as exc:
        raise ReferenceError_(f"{where}: cannot differentiate ({type(exc).__name__})") from None
    return chain

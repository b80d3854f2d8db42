"""A common policy network (dense layers, tanh/ReLU, elementwise pre-processing) as a flat program of
float64 numbers, and its forward pass as a scalar kernel the compiled closed loop calls.

A trained policy is most often a multilayer perceptron: ``Gemm``/``MatMul`` + ``Add`` layers with
``Tanh`` or ``Relu`` between them, behind an observation normalisation (``Sub``, ``Div``, ``Clip``).
:func:`from_onnx` follows an ONNX graph from its input to one output and writes each operation on
that path into a *program* (:class:`Program`): a float64 vector

    [MAGIC, n_ops, n_in, n_out, width, (code, n_in, n_out, payload...) per operation]

with the weights row-major (``DENSE``: W (n_out x n_in), then b), so that a numba kernel can run it
without Python objects (:func:`forward`, :func:`forward_rows`; fastmath off, so each operation is
IEEE double arithmetic in a fixed order). A graph with anything else on that path (a convolution, a
second dynamic input, a ``Softmax``) is refused with :class:`NotAnMLP`; the policy then runs in
onnxruntime (:mod:`quadfl.control.policy`).

Arithmetic is float64 whatever the graph's type: a float64 graph (``hover.onnx`` is exported so)
agrees with onnxruntime to rounding (~1e-15); a float32 one to float32 rounding (~1e-7 on actions
of order 1), since onnxruntime sums in float32.

:func:`forward` is plain Python until the engine compiles it (:mod:`quadfl.sim.engine.policy_law`
marks it as one of its kernels); :func:`compiled_rows` is :func:`forward_rows` compiled, for a policy
controller outside the compiled loop: by the engine with its kernels where the engine is imported
(:data:`ENGINE_ROWS`, one compiled forward pass shared with the compiled policy law), else by numba
on its own (``cache=True``).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

__all__ = [
    "MAGIC",
    "HEADER",
    "DENSE",
    "ADD",
    "SUB",
    "MUL",
    "DIV",
    "CLIP",
    "TANH",
    "RELU",
    "SIGMOID",
    "CAST32",
    "NotAnMLP",
    "Program",
    "from_layers",
    "from_onnx",
    "forward",
    "forward_rows",
    "compiled_rows",
]

MAGIC = 20260.0  # the first number of every program (a check that a vector is one)
HEADER = 5  # MAGIC, n_ops, n_in, n_out, width
# Operation codes. DENSE y = W x + b; ADD/SUB/MUL/DIV y = x op c elementwise (c a vector of n);
# CLIP y = min(max(x, lo), hi) (two scalars); TANH, RELU, SIGMOID elementwise; CAST32 rounds to float32.
DENSE, ADD, SUB, MUL, DIV, CLIP, TANH, RELU, SIGMOID, CAST32 = 1, 2, 3, 4, 5, 6, 7, 8, 9, 10
_NAMES = {
    DENSE: "dense",
    ADD: "add",
    SUB: "sub",
    MUL: "mul",
    DIV: "div",
    CLIP: "clip",
    TANH: "tanh",
    RELU: "relu",
    SIGMOID: "sigmoid",
    CAST32: "cast32",
}


class NotAnMLP(ValueError):
    """The network holds an operation :func:`forward` does not run (it runs in its own runtime instead)."""


@dataclass(frozen=True)
class Program:
    """A network as a flat program (module docstring).

    Attributes
    ----------
    code : the program, float64 (1-D, contiguous).
    n_in, n_out : input and output sizes.
    width : the widest intermediate vector (the kernel's scratch needs 2 x width).
    ops : the operations' names in order (``dense 22->64``, ``tanh 64``, ...), for messages and docs.
    """

    code: np.ndarray
    n_in: int
    n_out: int
    width: int
    ops: tuple[str, ...]

    def __call__(self, x: np.ndarray) -> np.ndarray:
        """The forward pass of rows x (N, n_in) or one x (n_in,), float64, by the compiled kernel."""
        a = np.ascontiguousarray(np.asarray(x, dtype=np.float64))
        one = a.ndim == 1
        rows = a[None] if one else a
        if rows.shape[-1] != self.n_in:
            raise ValueError(f"the network takes {self.n_in} inputs, got {rows.shape[-1]}")
        y = np.empty((rows.shape[0], self.n_out))
        compiled_rows()(self.code, rows, y, np.empty(2 * self.width))
        return y[0] if one else y


def from_layers(n_in: int, layers: Sequence[tuple]) -> Program:
    """A program from a list of operations: ``("dense", W (out, in), b (out,))``, ``("add"|"sub"|"mul"|
    "div", c)`` (c a scalar or a vector), ``("clip", lo, hi)``, ``("tanh",)``, ``("relu",)``, ``("sigmoid",)``,
    ``("cast32",)``."""
    codes = {v: k for k, v in _NAMES.items()}
    parts: list[np.ndarray] = []
    names: list[str] = []
    n = int(n_in)
    width = n
    for layer in layers:
        kind = layer[0]
        if kind not in codes:
            raise NotAnMLP(f"unknown operation {kind!r}")
        code = codes[kind]
        if code == DENSE:
            W = np.asarray(layer[1], dtype=np.float64)
            b = np.zeros(W.shape[0]) if layer[2] is None else np.asarray(layer[2], dtype=np.float64).reshape(-1)
            if W.ndim != 2 or W.shape[1] != n or b.shape != (W.shape[0],):
                raise NotAnMLP(f"dense layer of shape {W.shape} (bias {b.shape}) after {n} numbers")
            m = W.shape[0]
            parts.append(np.concatenate([[code, n, m], W.ravel(), b]))
            names.append(f"dense {n}->{m}")
            n = m
            width = max(width, n)
        elif code in (ADD, SUB, MUL, DIV):
            c = np.broadcast_to(np.asarray(layer[1], dtype=np.float64).reshape(-1), (n,))
            parts.append(np.concatenate([[code, n, n], c]))
            names.append(f"{kind} {n}")
        elif code == CLIP:
            lo = -np.inf if layer[1] is None else float(layer[1])
            hi = np.inf if layer[2] is None else float(layer[2])
            parts.append(np.array([code, n, n, lo, hi]))
            names.append(f"clip {n} [{lo:g}, {hi:g}]")
        else:
            parts.append(np.array([code, n, n], dtype=np.float64))
            names.append(f"{kind} {n}")
    head = np.array([MAGIC, len(parts), n_in, n, width], dtype=np.float64)
    code_vec = np.ascontiguousarray(np.concatenate([head, *parts]) if parts else head)
    return Program(code_vec, int(n_in), n, width, tuple(names))


# ---- ONNX --------------------------------------------------------------------------------------------


def from_onnx(path: str | Path, output: str | int = 0) -> Program:
    """The program of the path from an ONNX graph's single input to its output ``output`` (a name or
    an index; default the first, which SB3's documented export makes the actions).

    Raises
    ------
    NotAnMLP
        An operation on that path that :func:`forward` does not run, or one that combines two
        inputs that both depend on the observation.
    """
    import onnx
    from onnx import numpy_helper

    model = onnx.load(str(path))
    g = model.graph
    consts: dict[str, np.ndarray] = {t.name: numpy_helper.to_array(t) for t in g.initializer}
    inputs = [i.name for i in g.input if i.name not in consts]
    if len(inputs) != 1:
        raise NotAnMLP(f"the graph has {len(inputs)} inputs ({', '.join(inputs)}); a policy has one")
    outs = [o.name for o in g.output]
    target = outs[output] if isinstance(output, int) else output
    if target not in outs:
        raise NotAnMLP(f"no output {target!r} (outputs: {', '.join(outs)})")
    n_in = _input_size(g.input, inputs[0])

    producer = {o: node for node in g.node for o in node.output}
    needed: set[int] = set()
    stack = [target]
    seen: set[str] = set()
    while stack:  # the nodes the output depends on
        name = stack.pop()
        if name in seen or name not in producer:
            continue
        seen.add(name)
        node = producer[name]
        needed.add(id(node))
        stack.extend(i for i in node.input if i)

    dynamic = {inputs[0]}
    layers: list[tuple] = []
    for node in g.node:
        if id(node) not in needed:
            continue
        op = node.op_type
        if op == "Constant":
            consts[node.output[0]] = numpy_helper.to_array(node.attribute[0].t)
            continue
        dyn = [i for i in node.input if i in dynamic]
        if not dyn:  # a constant subexpression (a Shape of a weight, ...): not supported beyond Constant
            raise NotAnMLP(f"node {node.name or op} ({op}) computes a constant this reader does not fold")
        if len(dyn) > 1:
            raise NotAnMLP(f"node {node.name or op} ({op}) combines two observation-dependent inputs")
        layers.extend(_translate(node, dyn[0], consts))
        dynamic.update(node.output)
    if target not in dynamic:
        raise NotAnMLP(f"output {target!r} does not depend on the input")
    return from_layers(n_in, layers)


def _input_size(graph_inputs, name: str) -> int:
    for i in graph_inputs:
        if i.name == name:
            dims = i.type.tensor_type.shape.dim
            if len(dims) != 2 or not dims[1].dim_value:
                raise NotAnMLP(f"input {name!r}: expected shape (batch, n), got {len(dims)} dimensions")
            return int(dims[1].dim_value)
    raise NotAnMLP(f"no input {name!r}")  # pragma: no cover - the caller found it in the graph


def _attr(node, name: str, default: Any) -> Any:
    from onnx import helper

    for a in node.attribute:
        if a.name == name:
            return helper.get_attribute_value(a)
    return default


def _const(consts: dict, name: str, node) -> np.ndarray:
    if name not in consts:
        raise NotAnMLP(f"node {node.name or node.op_type}: input {name!r} is neither a weight nor a constant")
    return np.asarray(consts[name], dtype=np.float64)


def _translate(node, x: str, consts: dict) -> list[tuple]:
    """The program operations of one ONNX node whose observation-dependent input is ``x``."""
    op = node.op_type
    ins = list(node.input)
    if op == "Gemm":
        if ins[0] != x or _attr(node, "transA", 0):
            raise NotAnMLP(f"Gemm {node.name}: the observation must be its first, untransposed input")
        W = _const(consts, ins[1], node)
        W = W if _attr(node, "transB", 0) else W.T  # stored (out, in)
        alpha, beta = float(_attr(node, "alpha", 1.0)), float(_attr(node, "beta", 1.0))
        b = _const(consts, ins[2], node) * beta if len(ins) > 2 and ins[2] else None
        return [("dense", W * alpha if alpha != 1.0 else W, b)]
    if op == "MatMul":
        if ins[0] != x:
            raise NotAnMLP(f"MatMul {node.name}: the observation must be its first input")
        W = _const(consts, ins[1], node)
        if W.ndim != 2:
            raise NotAnMLP(f"MatMul {node.name}: weight of {W.ndim} dimensions")
        return [("dense", W.T, None)]
    if op in ("Add", "Sub", "Mul", "Div"):
        other = ins[1] if ins[0] == x else ins[0]
        c = _const(consts, other, node)
        if c.size > 1 and c.ndim > 1 and any(d != 1 for d in c.shape[:-1]):
            raise NotAnMLP(f"{op} {node.name}: constant of shape {c.shape}")
        if ins[0] == x or op in ("Add", "Mul"):
            return [(op.lower(), c.reshape(-1))]
        if op == "Sub":  # c - x
            return [("mul", -1.0), ("add", c.reshape(-1))]
        raise NotAnMLP(f"Div {node.name}: a constant divided by the observation")
    if op == "Clip":
        lo = _attr(node, "min", None)
        hi = _attr(node, "max", None)
        if len(ins) > 1 and ins[1]:
            lo = float(_const(consts, ins[1], node))
        if len(ins) > 2 and ins[2]:
            hi = float(_const(consts, ins[2], node))
        return [("clip", lo, hi)]
    if op in ("Tanh", "Relu", "Sigmoid"):
        return [(op.lower(),)]
    if op in ("Identity", "Flatten", "Reshape", "Squeeze", "Unsqueeze") and ins[0] == x:
        if op == "Reshape":  # (batch, n) -> (batch, n) only
            shape = _const(consts, ins[1], node)
            if shape.shape != (2,) or shape[0] not in (-1, 0, 1):
                raise NotAnMLP(f"Reshape {node.name}: to {shape.tolist()}")
        return []
    if op == "Cast":
        to = int(_attr(node, "to", 0))
        return [("cast32",)] if to == 1 else []  # TensorProto.FLOAT: round to float32; DOUBLE: nothing
    raise NotAnMLP(f"operation {op} ({node.name}) is not a dense layer, activation or elementwise constant")


# ---- the forward pass (a kernel: numba-compilable, no allocation) ------------------------------------


def forward(prog, x, y, scratch):
    """y = network(x) for one input ``x`` (n_in,) into ``y`` (n_out,), ``scratch`` (2 width,) float64.

    Each dense layer sums W[o, j] x[j] over j in order, then adds b[o]; tanh and exp (sigmoid) are
    the C library's."""
    nops = int(prog[1])
    width = int(prog[4])
    n = int(prog[2])
    src = 0
    dst = width
    for j in range(n):
        scratch[j] = x[j]
    p = HEADER
    for _ in range(nops):
        code = int(prog[p])
        ni = int(prog[p + 1])
        no = int(prog[p + 2])
        p += 3
        if code == DENSE:
            # y_o = (sum over j in order of W[o, j] x_j) + b_o; four outputs at a time, each its own
            # chain of additions (the order of each sum unchanged, the four chains in flight together).
            b = p + no * ni
            o = 0
            while o + 4 <= no:
                r0, r1, r2, r3 = p + o * ni, p + (o + 1) * ni, p + (o + 2) * ni, p + (o + 3) * ni
                a0 = a1 = a2 = a3 = 0.0
                for j in range(ni):
                    xj = scratch[src + j]
                    a0 += prog[r0 + j] * xj
                    a1 += prog[r1 + j] * xj
                    a2 += prog[r2 + j] * xj
                    a3 += prog[r3 + j] * xj
                scratch[dst + o] = a0 + prog[b + o]
                scratch[dst + o + 1] = a1 + prog[b + o + 1]
                scratch[dst + o + 2] = a2 + prog[b + o + 2]
                scratch[dst + o + 3] = a3 + prog[b + o + 3]
                o += 4
            while o < no:
                row = p + o * ni
                acc = 0.0
                for j in range(ni):
                    acc += prog[row + j] * scratch[src + j]
                scratch[dst + o] = acc + prog[b + o]
                o += 1
            p = b + no
            src, dst = dst, src
            n = no
        elif code == ADD:
            for j in range(n):
                scratch[src + j] = scratch[src + j] + prog[p + j]
            p += n
        elif code == SUB:
            for j in range(n):
                scratch[src + j] = scratch[src + j] - prog[p + j]
            p += n
        elif code == MUL:
            for j in range(n):
                scratch[src + j] = scratch[src + j] * prog[p + j]
            p += n
        elif code == DIV:
            for j in range(n):
                scratch[src + j] = scratch[src + j] / prog[p + j]
            p += n
        elif code == CLIP:
            lo, hi = prog[p], prog[p + 1]
            for j in range(n):
                v = scratch[src + j]
                if v < lo:
                    v = lo
                if v > hi:
                    v = hi
                scratch[src + j] = v
            p += 2
        elif code == TANH:
            for j in range(n):
                scratch[src + j] = math.tanh(scratch[src + j])
        elif code == RELU:
            for j in range(n):
                v = scratch[src + j]
                scratch[src + j] = v if v > 0.0 else 0.0 * v
        elif code == SIGMOID:
            for j in range(n):
                scratch[src + j] = 1.0 / (1.0 + math.exp(-scratch[src + j]))
        elif code == CAST32:
            for j in range(n):
                scratch[src + j] = np.float64(np.float32(scratch[src + j]))
    for j in range(n):
        y[j] = scratch[src + j]


def forward_rows(prog, x, y, scratch):
    """:func:`forward` of every row of ``x`` (N, n_in) into ``y`` (N, n_out)."""
    for i in range(x.shape[0]):
        forward(prog, x[i], y[i], scratch)


def _rows(prog, x, y, scratch):
    for i in range(x.shape[0]):
        _forward(prog, x[i], y[i], scratch)


_forward: Any = forward  # what _rows calls: forward, or its numba dispatcher once compiled_rows() has run
_COMPILED: Any = None

ENGINE_ROWS: Callable[[], Any] | None = None
"""Set by :mod:`quadfl.sim.engine.kernels` (this layer does not import the engine): returns
:func:`forward_rows` as the engine's compiled kernel (its numba dispatcher, calling the engine's
compiled :func:`forward`, both in the engine's cache). None where the engine is not imported."""


def compiled_rows():
    """:func:`forward_rows` compiled (fastmath off), built on first use: the engine's kernel
    (:data:`ENGINE_ROWS`), else numba's own (``cache=True``); plain Python under ``NUMBA_DISABLE_JIT=1``."""
    global _COMPILED, _forward
    if _COMPILED is None:
        import os

        if os.environ.get("NUMBA_DISABLE_JIT", "0") not in ("", "0"):
            _COMPILED = forward_rows
        elif ENGINE_ROWS is not None:
            _COMPILED = ENGINE_ROWS()
        else:
            from numba import njit

            # (the engine's jit() may have rebound forward to its own dispatcher: compile the Python)
            _forward = njit(cache=True)(getattr(forward, "py_func", forward))
            _COMPILED = njit(cache=True)(_rows)
    return _COMPILED

"""Waypoint references: minimum-snap piecewise polynomials through timed waypoints.

A course is a table of rows ``[t, x, y, z, yaw]`` (times strictly increasing). Each of the four flat
outputs (x, y, z and yaw) is a piecewise polynomial of degree 7 that passes through its waypoint
values at the waypoint times and minimises the snap cost (Mellinger & Kumar, ICRA 2011)

    J = integral over [t_0, t_n] of (d^4 p / dt^4)^2 dt,

with the derivatives of orders 1..3 at both ends given (at rest by default: velocity, acceleration and
jerk zero) and free at the interior knots.

Why degree 7, and why the result is C^6: the minimiser over all functions with a square-integrable
4th derivative satisfies p^(8) = 0 on each segment (a degree-7 polynomial), and the boundary terms of
the first variation, p^(4) dp''' - p^(5) dp'' + p^(6) dp' - p^(7) dp at each knot, vanish for the free
interior dp', dp'', dp''' only if p^(4), p^(5) and p^(6) are continuous there (p^(7) jumps: it is the
multiplier of the waypoint constraint). So snap, which the paper's law feeds forward (eq. 14), exists
and is continuous everywhere on [t_0, t_n]. ``tests/test_waypoints.py`` checks this against an
independent solve that only imposes continuity through the 4th derivative.

Yaw uses the same minimum-snap polynomials (the law needs psi_r, psi_r', psi_r'';
minimum snap is smoother than the minimum jerk that would suffice), so ``start``/``end`` rows carry
(x, y, z, yaw) derivatives alike.

Formulation (derivative space, Richter, Bry & Roy, ISRR 2013): each segment is the septic Hermite
interpolant of the derivatives of orders 0..3 at its two knots, in normalised time tau = (t - t_i) / h_i
in [0, 1], so the segment matrix is the same fixed, well-conditioned 8 x 8 for every segment and only
scales by powers of h_i. The snap cost is a quadratic form in the knot derivatives; the free ones solve
one symmetric positive definite system (Cholesky, scipy.linalg), shared by the four outputs. The
unknowns are made dimensionless per knot (T_i^k p^(k), T_i the mean length of the adjacent segments).
Derivatives are exact, from the coefficients.

Outside [t_0, t_n] the reference holds the end waypoint at rest (zero derivatives). A scenario whose
start (end) is not at rest must therefore not begin before t_0 (run past t_n); the scenario parser
enforces it.
"""

from __future__ import annotations

import functools
import json
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import numpy.typing as npt

from quadfl.errors import ScenarioError, did_you_mean
from quadfl.trajectory.reference import POSITION_ORDER, YAW_ORDER, ReferenceSample

__all__ = [
    "WaypointTrajectory",
    "METHODS",
    "hermite_coefficients",
    "derivative_cost",
    "min_derivative_knots",
    "parse_waypoint_reference",
    "reference_from_metadata",
    "WAYPOINT_KEYS",
    "MAX_WAYPOINTS",
    "check_duration",
]

METHODS = ("min-snap",)
"""Supported ``[reference] method`` values."""

WAYPOINT_KEYS = ("waypoints", "method", "start", "end")
"""Keys of a waypoint ``[reference]`` table."""

MAX_WAYPOINTS = 100_000
"""Most rows in a course: the solve is O(n) (about 5 ms per 1000 waypoints), parsing the rows too."""
VALUE_LIMIT = 1e10
"""Largest |x|, |y|, |z| [m] or |yaw| [rad] of a waypoint: MuJoCo's mjMAXVAL (as for the initial state)."""
TIME_LIMIT = 1e9
"""Largest |t| [s] of a waypoint (about 32 years; far beyond any horizon of MAX_STEPS steps)."""
MIN_SEGMENT = 1e-6
"""Shortest segment [s]: with |values| <= VALUE_LIMIT the snap, ~ |dx| / h^4 and the cost ~ h^-7, stay finite."""

SNAP = 4
"""Order of the minimised derivative (4: snap). Segments have degree 2 * SNAP - 1 = 7."""

_NDERIV = SNAP  # derivatives of orders 0..SNAP-1 are shared at the knots
_NCOEF = 2 * SNAP


@functools.cache
def _hermite_matrices(r: int = SNAP) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(A, A^-1, Q) for degree 2r-1 polynomials q(tau) = sum_j c_j tau^j on [0, 1].

    A maps coefficients to the endpoint derivatives (q(0), ..., q^(r-1)(0), q(1), ..., q^(r-1)(1));
    Q is the Gram matrix of int_0^1 (q^(r))^2 dtau in the Hermite (endpoint-derivative) basis.
    """
    n = 2 * r
    A = np.zeros((n, n))
    for k in range(r):
        A[k, k] = math.factorial(k)
        for j in range(k, n):
            A[r + k, j] = math.factorial(j) / math.factorial(j - k)
    Qc = np.zeros((n, n))
    for i in range(r, n):
        for j in range(r, n):
            fi = math.factorial(i) / math.factorial(i - r)
            fj = math.factorial(j) / math.factorial(j - r)
            Qc[i, j] = fi * fj / (i + j - 2 * r + 1)
    Ainv = np.linalg.inv(A)
    Ainv[0] = 0.0
    Ainv[0, 0] = 1.0  # c_0 = q(0) exactly: the spline passes through its waypoints bit for bit
    Q = Ainv.T @ Qc @ Ainv
    Q = 0.5 * (Q + Q.T)
    for a in (A, Ainv, Q):
        a.setflags(write=False)
    return A, Ainv, Q


def _segment_endpoint_vectors(times: np.ndarray, knots: np.ndarray) -> np.ndarray:
    """Normalised endpoint derivatives b (S, 2r, m) of each segment: b_k = h^k p^(k)."""
    h = np.diff(times)
    r = knots.shape[1]
    scale = h[:, None] ** np.arange(r)[None, :]  # (S, r)
    left = knots[:-1] * scale[..., None]
    right = knots[1:] * scale[..., None]
    return np.concatenate([left, right], axis=1)


def hermite_coefficients(times: npt.ArrayLike, knots: np.ndarray) -> np.ndarray:
    """Polynomial coefficients (S, 8, m) in normalised time of the septic Hermite spline.

    Parameters
    ----------
    times : (n,) knot times [s], strictly increasing.
    knots : (n, 4, m) derivatives of orders 0..3 at each knot, per output (units of the output per s^k).

    Segment i is p(t) = sum_j c[i, j] tau^j with tau = (t - t_i) / h_i; p^(k)(t) = q^(k)(tau) / h_i^k.
    """
    times = np.asarray(times, dtype=float)
    knots = np.asarray(knots, dtype=float)
    _, Ainv, _ = _hermite_matrices(knots.shape[1])
    b = _segment_endpoint_vectors(times, knots)
    return np.einsum("jk,skm->sjm", Ainv, b)


def derivative_cost(times: npt.ArrayLike, coefficients: np.ndarray, r: int = SNAP) -> np.ndarray:
    """int (d^r p / dt^r)^2 dt over the whole course, per output (m,), from coefficients (S, 2r, m)."""
    times = np.asarray(times, dtype=float)
    c = np.asarray(coefficients, dtype=float)
    A, _, Q = _hermite_matrices(r)
    b = np.einsum("jk,skm->sjm", A, c)  # back to endpoint derivatives: cost in one quadratic form
    h = np.diff(times)
    return np.einsum("s,sjm,jk,skm->m", h ** (1 - 2 * r), b, Q, b)


def min_derivative_knots(times: npt.ArrayLike, values: np.ndarray, start: np.ndarray, end: np.ndarray) -> np.ndarray:
    """Knot derivatives (n, 4, m) of the minimum-snap spline through ``values`` at ``times``.

    Parameters
    ----------
    times : (n,) strictly increasing [s], n >= 2.
    values : (n, m) waypoint values.
    start, end : (3, m) derivatives of orders 1..3 at t_0 and t_n.

    The free unknowns (orders 1..3 at the n - 2 interior knots) couple only to the adjacent knots, so
    the reduced system is banded (half-bandwidth 2 r - 1 - 1 = 5) and is solved by a banded Cholesky
    factorisation (``scipy.linalg.solveh_banded``): O(n) time and memory, where a dense matrix would
    need (4 n)^2 doubles (47.7 GiB at n = 20 000). Non-finite results (overflow) raise ValueError.
    """
    times = np.asarray(times, dtype=float)
    values = np.asarray(values, dtype=float)
    n, m = values.shape
    r = SNAP
    h = np.diff(times)
    knots = np.zeros((n, r, m))
    knots[:, 0] = values
    knots[0, 1:] = start
    knots[-1, 1:] = end
    if n == 2:
        return knots
    _, _, Q = _hermite_matrices(r)
    # Dimensionless unknowns z = T_i^k p^(k) per knot (T_i: mean length of the adjacent segments), and
    # segment weights (h_ref / h_i)^(2r-1): every entry of the system is O(1) for comparable segments.
    T = np.empty(n)
    T[0], T[-1] = h[0], h[-1]
    T[1:-1] = 0.5 * (h[:-1] + h[1:])
    h_ref = float(np.mean(h))
    powers = np.arange(r)
    # Segment s couples knot s (local rows 0..r-1) and knot s+1 (rows r..2r-1): M_s = w_s G_s Q G_s with
    # b = G z for the segment's 2r endpoint derivatives, b_k = h^k p^(k) = (h / T)^k z_k.
    g = np.concatenate([(h / T[:-1])[:, None] ** powers, (h / T[1:])[:, None] ** powers], axis=1)  # (S, 2r)
    w = (h_ref / h) ** (2 * r - 1)
    M = w[:, None, None] * g[:, :, None] * Q[None] * g[:, None, :]  # (S, 2r, 2r)
    z = knots * (T[:, None] ** powers)[..., None]  # (n, r, m)
    # Free unknowns: knot i in 1..n-2, order k in 1..r-1 -> index (i - 1) (r - 1) + (k - 1).
    nf = r - 1
    size = (n - 2) * nf
    bw = 2 * nf - 1  # knot i's last free unknown to knot i + 1's last: (i nf + nf - 1) - ((i - 1) nf) = 2 nf - 1
    ab = np.zeros((bw + 1, size))  # upper banded form: ab[bw + a - b, b] = A[a, b], a <= b
    rhs = np.zeros((size, m))
    # Assemble per segment s: the free local rows are orders 1..r-1 of knot s (if interior) and of
    # knot s+1 (if interior); the others are fixed (values, and the end derivatives).
    loc_free = np.r_[1:r, r + 1 : 2 * r]  # local indices of orders 1..r-1 of both knots
    zb = np.concatenate([z[:-1], z[1:]], axis=1)  # (S, 2r, m) local unknowns
    fixed_mask = np.ones((n - 1, 2 * r), dtype=bool)
    fixed_mask[:, loc_free] = False
    fixed_mask[0, 1:r] = True  # knot 0: end derivatives given
    fixed_mask[-1, r + 1 :] = True  # knot n-1 likewise
    zf = np.where(fixed_mask[..., None], zb, 0.0)
    contrib = -np.einsum("sab,sbm->sam", M, zf)  # (S, 2r, m): -M_{., fixed} z_fixed
    # Global free index of each local row (-1 where fixed).
    seg = np.arange(n - 1)
    gidx = np.full((n - 1, 2 * r), -1)
    gidx[:, 1:r] = (seg - 1)[:, None] * nf + np.arange(nf)  # knot s, interior if s >= 1
    gidx[:, r + 1 :] = seg[:, None] * nf + np.arange(nf)  # knot s+1, interior if s+1 <= n-2
    gidx[fixed_mask] = -1
    for a in range(2 * r):
        ia = gidx[:, a]
        ok = ia >= 0
        np.add.at(rhs, ia[ok], contrib[ok, a])
        for b in range(2 * r):
            ib = gidx[:, b]
            sel = ok & (ib >= ia) & (ib >= 0)
            if sel.any():
                np.add.at(ab, (bw + ia[sel] - ib[sel], ib[sel]), M[sel, a, b])
    if not (np.isfinite(ab).all() and np.isfinite(rhs).all()):
        raise ValueError("the snap system overflows")
    import scipy.linalg  # here, not at import: a scenario without waypoints never needs it

    try:
        sol = scipy.linalg.solveh_banded(ab, rhs, check_finite=False)
    except np.linalg.LinAlgError as exc:
        raise ValueError(f"the snap system is not positive definite ({exc})") from None
    z[1:-1, 1:] = sol.reshape(n - 2, nf, m)
    knots = z / (T[:, None] ** powers)[..., None]
    knots[:, 0] = values  # exact, not round-tripped through the scaling
    return knots


def _derivative_tables(coefficients: np.ndarray, orders: int) -> np.ndarray:
    """(orders+1, S, 2r, m): coefficients of q^(k)(tau) (in tau), k = 0..orders."""
    S, n, m = coefficients.shape
    out = np.zeros((orders + 1, S, n, m))
    out[0] = coefficients
    for k in range(1, orders + 1):
        j = np.arange(1, n)
        out[k, :, :-1] = out[k - 1, :, 1:] * j[None, :, None]
    return out


@dataclass(frozen=True, eq=False)
class WaypointTrajectory:
    """A minimum-snap course through timed waypoints; the interface of :class:`~quadfl.trajectory.reference.Trajectory`.

    Construct with :meth:`from_waypoints`. Attributes
    ----------
    times : (n,) waypoint times [s].
    values : (n, 4) waypoint (x, y, z [m], yaw [rad]).
    start, end : (3, 4) derivatives of orders 1..3 of (x, y, z, yaw) at t_0 and t_n [m/s^k, rad/s^k].
    method : "min-snap".
    knots : (n, 4, 4) the solved derivatives of orders 0..3 at every knot, per output.
    coefficients : (n-1, 8, 4) per segment, normalised-time polynomial coefficients (see
        :func:`hermite_coefficients`).
    """

    times: np.ndarray
    values: np.ndarray
    start: np.ndarray
    end: np.ndarray
    method: str
    knots: np.ndarray = field(repr=False)
    coefficients: np.ndarray = field(repr=False)
    _matrix: np.ndarray = field(repr=False)

    @classmethod
    def from_waypoints(
        cls,
        waypoints: Sequence[Sequence[float]],
        *,
        start: Sequence[Sequence[float]] | None = None,
        end: Sequence[Sequence[float]] | None = None,
        method: str = "min-snap",
    ) -> WaypointTrajectory:
        """Solve the course. ``waypoints`` (n, 5) rows [t, x, y, z, yaw]; ``start``/``end`` up to 3 rows
        (velocity, acceleration, jerk) of (x, y, z, yaw), missing rows zero. Raises :class:`ScenarioError`."""
        table = {"waypoints": waypoints, "method": method}
        if start is not None:
            table["start"] = start
        if end is not None:
            table["end"] = end
        return parse_waypoint_reference(table)

    @classmethod
    def _solve(
        cls, times: np.ndarray, values: np.ndarray, start: np.ndarray, end: np.ndarray, method: str
    ) -> WaypointTrajectory:
        knots = min_derivative_knots(times, values, start, end)
        coefficients = hermite_coefficients(times, knots)
        # Per segment, (8, orders+1 * 4): tau powers -> d^k/dtau^k of the four outputs.
        tables = _derivative_tables(coefficients, POSITION_ORDER)  # (orders+1, S, 8, 4)
        matrix = np.ascontiguousarray(np.moveaxis(tables, 0, 2).reshape(len(times) - 1, _NCOEF, -1))
        for a in (times, values, start, end, knots, coefficients, matrix):
            a.setflags(write=False)
        return cls(times, values, start, end, method, knots, coefficients, matrix)

    # -- the Trajectory interface ----------------------------------------------------------------
    @property
    def expressions(self) -> dict[str, Any]:
        """JSON-ready description (log metadata ``reference``); :func:`reference_from_metadata` inverts it."""
        return {
            "waypoints": np.column_stack([self.times, self.values]).tolist(),
            "method": self.method,
            "start": self.start.tolist(),
            "end": self.end.tolist(),
        }

    @property
    def duration(self) -> float:
        """t_n - t_0 [s]."""
        return float(self.times[-1] - self.times[0])

    def sample(self, t: np.ndarray | float) -> ReferenceSample:
        """The reference and its derivatives at time(s) t [s] (exact, from the coefficients)."""
        t = np.asarray(t, dtype=float)
        flat = t.reshape(-1)
        times = self.times
        seg = np.clip(np.searchsorted(times, flat, side="right") - 1, 0, len(times) - 2)
        h = times[seg + 1] - times[seg]
        tau = (flat - times[seg]) / h
        before, after = flat < times[0], flat > times[-1]
        tau = np.where(before, 0.0, np.where(after, 1.0, tau))
        orders = POSITION_ORDER
        powers = tau[:, None] ** np.arange(_NCOEF)  # (N, 8); tau in [0, 1]
        vals = np.empty((flat.size, orders + 1, 4))
        # One small matrix product per segment sampled; the samples grouped by segment (a stable sort)
        # so that a course of many segments costs O(N log N), not one pass over the N times per segment.
        order = np.argsort(seg, kind="stable")
        bounds = np.flatnonzero(np.diff(seg[order])) + 1
        for rows in np.split(order, bounds) if flat.size else ():
            vals[rows] = (powers[rows] @ self._matrix[seg[rows[0]]]).reshape(-1, orders + 1, 4)
        with np.errstate(over="ignore"):  # an overflow is a non-finite sample, refused by the callers
            vals *= (h[:, None] ** -np.arange(orders + 1)[None, :])[..., None]  # d^k/dt^k = h^-k d^k/dtau^k
        outside = before | after
        if outside.any():
            vals[outside, 1:] = 0.0  # held at rest outside the course
        position = vals[:, :, :3].reshape(t.shape + (orders + 1, 3))
        yaw = vals[:, : YAW_ORDER + 1, 3].reshape(t.shape + (YAW_ORDER + 1,))
        return ReferenceSample(position=position, yaw=yaw)

    def check_finite(self, t: np.ndarray) -> None:
        """Raise naming the key if a value or derivative is not finite (cannot happen after validation)."""
        s = self.sample(t)
        bad = ~(np.isfinite(s.position).all(axis=(-1, -2)) & np.isfinite(s.yaw).all(axis=-1))
        if bad.any():
            raise ScenarioError(f"reference.waypoints: the course is not finite at t = {np.asarray(t)[bad][0]:g} s")

    def snap_cost(self) -> np.ndarray:
        """int (d^4/dt^4)^2 dt of (x, y, z, yaw) over [t_0, t_n], shape (4,) [m^2/s^7, rad^2/s^7]."""
        return derivative_cost(self.times, self.coefficients)


# ---- parsing ------------------------------------------------------------------------------------


def _number_row(row: Any, key: str, length: int) -> list[float]:
    if not isinstance(row, list | tuple | np.ndarray) or len(row) != length:
        raise ScenarioError(f"{key}: expected a row of {length} numbers, got {_show(row)}")
    out = []
    for v in row:
        if isinstance(v, bool) or not isinstance(v, int | float | np.integer | np.floating):
            raise ScenarioError(f"{key}: expected numbers, got {_show(v)}")
        try:
            finite = math.isfinite(v)
        except OverflowError:  # an integer beyond the float range (tomllib reads integers of any size)
            finite = False
        if not finite:
            raise ScenarioError(f"{key}: values must be finite, got {_show(v)}")
        out.append(float(v))
    return out


def _derivative_rows(value: Any, key: str) -> np.ndarray:
    """Up to 3 rows (velocity, acceleration, jerk) of (x, y, z, yaw); missing rows are zero."""
    rows = np.zeros((SNAP - 1, 4))
    if value is None:
        return rows
    if not isinstance(value, list | tuple | np.ndarray) or not 1 <= len(value) <= SNAP - 1:
        raise ScenarioError(
            f"{key}: expected 1 to {SNAP - 1} rows [x, y, z, yaw] of derivatives "
            f"(velocity, acceleration, jerk), got {_show(value)}"
        )
    for k, row in enumerate(value):
        rows[k] = _number_row(row, f"{key}[{k}]", 4)
    return rows


def parse_waypoint_reference(
    table: Mapping[str, Any], duration: float | None = None, key: str = "reference"
) -> WaypointTrajectory:
    """Validate a waypoint ``[reference]`` table and solve the course; one-line :class:`ScenarioError`.

    ``duration`` [s], the scenario's horizon: a course not at rest at its end must not be run past its
    last waypoint (:func:`check_duration`), nor one not at rest at its start begin before its first
    one, at t = 0. At most :data:`MAX_WAYPOINTS` rows; times and values bounded by :data:`TIME_LIMIT`
    and :data:`VALUE_LIMIT`; a course whose derivatives overflow is refused.
    """
    if not isinstance(table, Mapping):
        raise ScenarioError(f"{key}: expected a table, got {_show(table)}")
    for k in ("x", "y", "z", "yaw"):
        if k in table:
            raise ScenarioError(f"{key}.{k}: give either waypoints or x, y, z, yaw expressions, not both")
    unknown = set(table) - set(WAYPOINT_KEYS)
    if unknown:
        bad = sorted(map(str, unknown))[0]
        shown = bad if bad.isidentifier() and len(bad) <= 40 else _show(bad, 40)
        raise ScenarioError(
            f"{key}.{shown}: unknown key in a waypoint reference; {did_you_mean(bad, WAYPOINT_KEYS, 'keys')}"
        )
    rows = table.get("waypoints")
    if not isinstance(rows, list | tuple | np.ndarray):
        raise ScenarioError(f"{key}.waypoints: expected a list of rows [t, x, y, z, yaw], got {_show(rows)}")
    if len(rows) < 2:
        raise ScenarioError(f"{key}.waypoints: need at least 2 rows [t, x, y, z, yaw], got {len(rows)}")
    if len(rows) > MAX_WAYPOINTS:
        raise ScenarioError(f"{key}.waypoints: {len(rows)} rows exceed the limit of {MAX_WAYPOINTS}")
    data = np.array([_number_row(r, f"{key}.waypoints[{i}]", 5) for i, r in enumerate(rows)])
    for col, (what, limit, unit) in enumerate((("time", TIME_LIMIT, "s"),) + (("value", VALUE_LIMIT, "m or rad"),) * 4):
        big = np.abs(data[:, col]) > limit
        if big.any():
            i = int(np.argmax(big))
            raise ScenarioError(f"{key}.waypoints[{i}]: {what} {data[i, col]:g} exceeds {limit:g} {unit} in magnitude")
    times = data[:, 0]
    steps = np.diff(times)
    if np.any(steps <= 0):
        i = int(np.argmax(steps <= 0)) + 1
        raise ScenarioError(
            f"{key}.waypoints[{i}]: times must be strictly increasing, got t = {times[i]:g} s after {times[i - 1]:g} s"
        )
    if steps.min() < 1e-6 * steps.max():
        raise ScenarioError(
            f"{key}.waypoints: segment lengths from {steps.min():g} to {steps.max():g} s differ by "
            "more than 10^6 (the course would be ill-conditioned)"
        )
    if steps.min() < MIN_SEGMENT:
        i = int(np.argmin(steps)) + 1
        raise ScenarioError(
            f"{key}.waypoints[{i}]: a segment of {steps.min():g} s is shorter than {MIN_SEGMENT:g} s "
            "(its derivatives would overflow)"
        )
    method = table.get("method", "min-snap")
    if method not in METHODS:
        raise ScenarioError(f"{key}.method: unknown method {_show(method)}; choose one of {', '.join(METHODS)}")
    start = _derivative_rows(table.get("start"), f"{key}.start")
    end = _derivative_rows(table.get("end"), f"{key}.end")
    if np.any(start != 0) and times[0] > 0 and duration is not None:
        raise ScenarioError(
            f"{key}.start: the course is not at rest at its first waypoint (t = {times[0]:g} s) "
            "but the run starts before it, at t = 0; start the waypoints at t = 0"
        )
    try:
        with np.errstate(all="ignore"):
            traj = WaypointTrajectory._solve(times.copy(), data[:, 1:].copy(), start, end, str(method))
    except ValueError as exc:
        raise ScenarioError(f"{key}.waypoints: the minimum-snap course cannot be solved ({exc})") from None
    if not (np.isfinite(traj.knots).all() and np.isfinite(traj._matrix).all()):
        raise ScenarioError(
            f"{key}.waypoints: the course's derivatives overflow (values up to "
            f"{np.abs(data[:, 1:]).max():g} over segments as short as {steps.min():g} s)"
        )
    if duration is not None:
        check_duration(traj, duration, "duration")
    return traj


def check_duration(reference: Any, duration: float, key: str = "duration") -> None:
    """Refuse a horizon that runs a waypoint course past its last waypoint while it is not at rest there.

    Parameters
    ----------
    reference : the scenario's reference; anything but a :class:`WaypointTrajectory` passes.
    duration : the run's horizon [s] (the run covers [0, duration]).
    key : the key or option that set ``duration`` (``"duration"``, ``"--duration"``, a sweep's key).

    Raises
    ------
    ScenarioError
        One line naming ``key`` and the course's last time.
    """
    if not isinstance(reference, WaypointTrajectory):
        return
    t_end = float(reference.times[-1])
    if np.any(reference.end != 0) and duration > t_end:
        raise ScenarioError(
            f"{key}: {duration:g} s runs the waypoint course past its last waypoint (t = {t_end:g} s), "
            f"where it is not at rest (reference.end); use a duration <= {t_end:g} s or end the course at rest"
        )


def _show(value: Any, limit: int = 60) -> str:
    text = repr(value)
    return text if len(text) <= limit else text[: limit - 3] + "..."


@functools.lru_cache(maxsize=32)
def _from_json(text: str) -> WaypointTrajectory:
    return parse_waypoint_reference(json.loads(text))


def reference_from_metadata(meta: Mapping[str, Any]):
    """The reference of a log from its metadata ``reference`` entry: waypoints or expressions (cached)."""
    if "waypoints" in meta:
        return _from_json(json.dumps({k: meta[k] for k in WAYPOINT_KEYS if k in meta}, sort_keys=True))
    return _expression_trajectory(tuple(str(meta[k]) for k in ("x", "y", "z", "yaw")))


@functools.lru_cache(maxsize=32)
def _expression_trajectory(expressions: tuple[str, str, str, str]):
    from quadfl.trajectory.reference import Trajectory

    return Trajectory.from_strings(*expressions)

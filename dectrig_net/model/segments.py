"""Sensing segments: an accurate, compact representation of x(t) over [t0, t0 + h].

The plant sends each sensor a segment whenever its input changes (and when a
segment runs out) instead of a stream of samples. A segment is a Chebyshev
interpolant of degree ``NODES - 1`` at Chebyshev points of the first kind;
for the smooth, slow trajectories of a plant under a held input it is accurate
to about 1e-13 relative, so a sensor finds its trigger instant by root
finding on it, with no time quantisation.
"""

from __future__ import annotations

import base64
import math
import os
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, Generic, TypeVar

import numpy as np
from numpy.polynomial import chebyshev as C

from dectrig_net.model.systems import Matrix, Vector

NODES = 20
# Chebyshev points of the first kind on [-1, 1] and the matrix that maps
# values at them to coefficients (interpolation, computed once).
_XI = np.cos(np.pi * (np.arange(NODES)[::-1] + 0.5) / NODES)
TO_COEFFS = np.linalg.inv(C.chebvander(_XI, NODES - 1))
# Grid on which sign changes are looked for before polishing with brentq.
_SCAN = 96
# The fast single-component search scans a fixed grid over the whole segment, so the
# values there are one matrix product per segment instead of a Clenshaw recurrence
# over a fresh grid per search. 128 intervals: finer than the h / 96 promised below.
_FIXED_SCAN = 128
_FIXED_XI = np.linspace(-1.0, 1.0, _FIXED_SCAN + 1)
_FIXED_S = 0.5 * (_FIXED_XI + 1.0)  # fractions of the segment
_FIXED_MAT = C.chebvander(_FIXED_XI, NODES - 1)  # (grid, NODES): values = mat @ coeffs
_FIXED_MAT_T = _FIXED_MAT.T  # the same view every time (``.T`` makes a new one per call)
_FIXED_S_LIST: list[float] = _FIXED_S.tolist()


_T = TypeVar("_T")


class _once(Generic[_T]):
    """``functools.cached_property`` without its lock (Python 3.11 takes one on every first
    access, which costs more than some of these take to compute; there is one per segment
    and sensor step). Computing twice from two threads would give the same value."""

    def __init__(self, fn: Callable[[Any], _T]) -> None:
        self.fn, self.name, self.__doc__ = fn, fn.__name__, fn.__doc__

    def __get__(self, obj: Any, owner: Any = None) -> _T:
        if obj is None:
            return self  # type: ignore[return-value]
        value = self.fn(obj)
        obj.__dict__[self.name] = value  # later lookups find it before this descriptor
        return value


def node_offsets(h: float) -> Vector:
    """Times since t0 of the interpolation nodes of a segment of length h."""
    return 0.5 * h * (_XI + 1.0)


@dataclass(frozen=True, init=False)
class Segment:
    """x_c(t) for the components ``comps`` on [t0, t0 + h].

    ``coeffs`` has one row per component in ``comps`` (Chebyshev coefficients
    in the variable ``xi = 2 (t - t0) / h - 1``).
    """

    t0: float
    h: float
    comps: tuple[int, ...]
    coeffs: Matrix

    def __init__(self, t0: float, h: float, comps: tuple[int, ...], coeffs: Matrix) -> None:
        # What the frozen dataclass's own __init__ does (the four fields, nothing else),
        # without its object.__setattr__ per field: a run makes n + 1 segments per input
        # change, and that __init__ cost three times this.
        d = self.__dict__
        d["t0"], d["h"], d["comps"], d["coeffs"] = t0, h, comps, coeffs

    @property
    def t1(self) -> float:
        """End of the segment, ``t0 + h`` (plant seconds)."""
        return self.t0 + self.h

    @staticmethod
    def from_values(t0: float, h: float, comps: tuple[int, ...], values: Matrix) -> Segment:
        """values: shape (len(comps), NODES), x at ``t0 + node_offsets(h)``."""
        return Segment(t0, h, comps, np.asarray(values, dtype=float) @ TO_COEFFS.T)

    def _xi(self, t: float | Vector) -> float | Vector:
        return 2.0 * (np.asarray(t, dtype=float) - self.t0) / self.h - 1.0

    def __call__(self, t: float | Vector) -> Matrix:
        """Values of every carried component at t (shape (len(comps),) or (len(comps), N))."""
        return C.chebval(self._xi(t), self.coeffs.T)

    def component(self, k: int) -> Segment:
        """The same segment restricted to row k (a 1-component segment)."""
        seg = Segment(self.t0, self.h, (self.comps[k],), self.coeffs[k : k + 1])
        rows = self.__dict__.get("rows")
        if rows is not None:  # already made here: the same floats, so hand them down
            seg.__dict__["rows"] = [rows[k]]
        # its grid values, when asked for, are row k of this segment's (``grid_array``)
        seg.__dict__["_row_of"] = (self, k)
        return seg

    def source(self) -> tuple[Segment, int] | None:
        """(the segment this one was cut from by :meth:`component`, its row there), or
        None: its coefficients and grid values are that row's, the very floats."""
        return self.__dict__.get("_row_of")

    @_once
    def rows(self) -> list[tuple[float, float, list[float]]]:
        """Per row, for scalar Clenshaw without numpy overhead: the last two coefficients
        and the others from the third-to-last down to the first, as Python floats."""
        return [(row[-1], row[-2], row[-3::-1]) for row in self.coeffs.tolist()]

    @_once
    def grid_array(self) -> Matrix:
        """Per row, the values on the fixed scan grid (its times are t0 + h * s for s in
        ``_FIXED_S``), shape (len(comps), grid): what the compiled search reads.

        Each row is its own product ``coeffs[k] @ _FIXED_MAT.T``, the rows stacked in one
        matmul call (numpy runs the same per-row product for each element of the stack:
        a product of the whole matrix would use another BLAS routine and round
        differently). A component (``component``) takes its row of its segment's, so the
        plant's segment computes the rows of all its sensors in one call, the first time a
        sensor searches; a segment decoded from the wire computes its own the same way."""
        of = self.__dict__.get("_row_of")
        if of is not None:
            whole, k = of
            return whole.grid_array[k : k + 1]
        return (self.coeffs[:, None, :] @ _FIXED_MAT_T)[:, 0, :]

    @_once
    def grid(self) -> list[list[float]]:
        """``grid_array`` as Python lists (the same floats): the pure-Python search walks
        a few dozen of them, cheaper in a loop than in numpy calls."""
        return self.grid_array.tolist()

    def values(self, t: float) -> Vector:
        """Every row at a scalar t: ``[self.value(k, t) for k in rows]`` as an array, the
        same floats (compiled once ``use_compiled`` has loaded the compiled search)."""
        if _compiled_values is not None:
            out = np.empty(len(self.comps))
            _compiled_values(self.coeffs, self.t0, self.h, t, out)
            return out
        return np.array([self.value(k, t) for k in range(len(self.comps))])

    def value(self, k: int, t: float) -> float:
        """Row k at a scalar t: the same Clenshaw recurrence, operation for operation,
        as ``numpy.polynomial.chebyshev.chebval``, so the same float as ``self(t)[k]``
        (compiled once ``use_compiled`` has loaded the compiled search: the same float)."""
        if _compiled_value is not None:
            return _compiled_value(self.coeffs, k, self.t0, self.h, t)
        c_last, c_next, rest = self.rows[k]
        x = 2.0 * (t - self.t0) / self.h - 1.0
        x2 = 2 * x
        c0, c1 = c_next, c_last
        for ci in rest:
            c0, c1 = ci - c1, c0 + c1 * x2
        return c0 + c1 * x

    def tail(self) -> float:
        """Size of the last two coefficients relative to the largest: an accuracy gauge."""
        scale = float(np.max(np.abs(self.coeffs))) or 1.0
        return float(np.max(np.abs(self.coeffs[:, -2:]))) / scale

    def to_wire(self) -> dict[str, object]:
        """JSON-ready dict: t0, h, comps and the coefficients as base64 little-endian
        float64 (exact; :meth:`from_wire` gives back the same floats)."""
        return {
            "t0": self.t0,
            "h": self.h,
            "comps": list(self.comps),
            # float64 little-endian, base64: exact like JSON's repr, at 40 % of its size
            # (the plant sends a segment to every sensor on each input change).
            "coeffs": base64.b64encode(self.coeffs.astype("<f8").tobytes()).decode("ascii"),
        }

    @staticmethod
    def from_wire(d: dict[str, object]) -> Segment:
        """Inverse of :meth:`to_wire`; raises ValueError on bad base64, a wrong shape,
        ``h <= 0`` or non-finite ``t0`` or coefficients."""
        comps = tuple(int(c) for c in d["comps"])  # type: ignore[union-attr]
        raw, size = d["coeffs"], 8 * len(comps) * NODES
        if not isinstance(raw, str) or len(raw) != 4 * math.ceil(size / 3):
            raise ValueError("segment coefficients are not a base64 float64 array of its shape")
        try:
            data = base64.b64decode(raw, validate=True)
        except ValueError:
            raise ValueError("segment coefficients are not base64") from None
        if len(data) != size:
            raise ValueError("segment has the wrong shape")
        coeffs = np.frombuffer(data, dtype="<f8").astype(float).reshape(len(comps), NODES)
        t0, h = float(d["t0"]), float(d["h"])  # type: ignore[arg-type]
        if not (h > 0 and math.isfinite(t0)):
            raise ValueError("segment has a bad start or length")
        if not np.all(np.isfinite(coeffs)):
            raise ValueError("segment has non-finite coefficients")
        return Segment(t0, h, comps, coeffs)


def first_crossing(g: Callable[[Vector], Vector], a: float, b: float) -> float | None:
    """First t in [a, b] where g(t) >= 0, or None.

    ``g`` is vectorised. If g(a) >= 0 the answer is a. Otherwise the interval
    is scanned for the first sign change, which is then polished by brentq to
    about 1e-15 s. (Two crossings closer together than the scan spacing,
    h / 96, would be missed: a touch-and-go of the trigger function inside a
    sub-millisecond window.)
    """
    if not b >= a:
        return None
    ts = np.linspace(a, b, _SCAN + 1)
    vals = g(ts)
    if vals[0] >= 0.0:
        return a
    hits = np.nonzero(vals >= 0.0)[0]
    if hits.size == 0:
        return None
    j = int(hits[0])
    lo, hi = float(ts[j - 1]), float(ts[j])
    if vals[j] == 0.0:
        return hi

    def g1(s: float) -> float:
        return float(g(np.array([s]))[0])

    return _polish(g1, lo, hi)


# The compiled twin of the level search (``compiled_search.level_crossing``), once
# ``use_compiled`` has loaded it; None: the pure-Python search below.
_compiled: Callable[..., tuple[int, float, float, float]] | None = None
_compiled_values: Callable[..., None] | None = None  # ``compiled_search.values``
_compiled_batch: Callable[..., None] | None = None  # ``compiled_search.level_crossings``
_compiled_value: Callable[..., float] | None = None  # ``compiled_search.value``
# Level searches run in pure Python in this process, and after how many of them the
# compiled search is loaded (None: never; ``use_compiled(after=...)``).
_searches = 0
_compile_after: int | None = None


def use_compiled(on: bool = True, *, after: int = 0) -> bool:
    """Run :func:`first_level_crossing` compiled (numba) in this process, or (``on``
    False) in pure Python again; returns whether the compiled search is in force.

    With ``after`` > 0, the pure-Python search goes on until this process has run that
    many level searches, and the compiled one is loaded then (in the middle of a run:
    both give the same floats, ``compiled_search`` says why, the tests check it, so this
    changes only the speed). Why: loading numba and its cached code costs about 0.5 s of
    CPU once per process, which a short run does not win back. ``simulate`` sets this;
    the role processes of ``dectrig run`` never do (a stall of that length in a real-time
    role would miss its trigger instants). Without numba installed, or with the
    environment variable ``DECTRIG_COMPILED=0``, the pure-Python search stays
    (``DECTRIG_COMPILED=1`` makes ``simulate`` load it at once). The first
    use on a machine compiles (seconds), later ones load numba's cache."""
    global _compiled, _compiled_values, _compiled_batch, _compiled_value, _compile_after
    if not on or os.environ.get("DECTRIG_COMPILED", "1") == "0":
        _compiled = _compiled_values = _compiled_batch = _compiled_value = None
        _compile_after = None
    elif _compiled is None:
        if _searches < after:
            _compile_after = after
            return False
        _compile_after = None
        try:
            from dectrig_net.model import compiled_search
        # ImportError: numba is not installed; RuntimeError: numba found no directory it
        # can write its cache to (``cache=True`` raises at decoration). Either way the
        # pure-Python search stays, with the same results.
        except (ImportError, RuntimeError):
            return False
        _compiled = compiled_search.level_crossing
        _compiled_values = compiled_search.values
        _compiled_batch = compiled_search.level_crossings
        _compiled_value = compiled_search.value
    return _compiled is not None


def first_level_crossing(
    seg: Segment,
    k: int,
    held: float,
    w2: float,
    a: float,
    b: float,
    g: Callable[[Vector], Vector],
) -> float | None:
    """``first_crossing`` of g(t) = (held - x(t))^2 - w2 x(t)^2, x = row k of ``seg``.

    The same answer, much cheaper: the sign change is looked for on the segment's
    fixed grid (values computed once per segment, walked in plain Python, or compiled:
    ``use_compiled``, the same floats) and polished
    by secant steps on a scalar Clenshaw evaluation of g, ending on the first float at
    which the scalar g is >= 0 (so the answer does not depend on the path of the
    search). ``g`` must be that function, vectorised; it is the fallback if the grid
    values and the scalar evaluation disagree about a sign (rounding, within ulps of a
    root that sits on a grid point), where the general search decides.
    """
    if not b >= a:
        return None
    kernel = _compiled
    if kernel is None and _compile_after is not None:
        global _searches
        _searches += 1
        if _searches >= _compile_after:
            use_compiled()
            kernel = _compiled
    if kernel is not None:
        status, root, lo, hi = kernel(seg.coeffs, seg.grid_array, _FIXED_S, k, seg.t0,
                                      seg.h, held, w2, a, b)
        if status == 0:  # compiled_search.FOUND
            return root
        if status == 1:  # NONE
            return None
        if status == 2:  # GENERAL
            return first_crossing(g, a, b)
        return _polish(_level_g(seg, k, held, w2), lo, hi)  # POLISH
    return _level_search(seg, k, held, w2, a, b, g)


def level_crossings(seg: Segment, queries: list[float]) -> list[list[float]] | None:
    """The compiled search of :func:`first_level_crossing` for several rows of ``seg`` in
    one call. ``queries`` holds five floats per search, (k, held, w2, a, b) with a <= b,
    one after the other; each gives [status, t, lo, hi] of
    ``compiled_search.level_crossing`` on row k, the floats a search of that row alone
    gets (status 0: t is the instant; 1: none; 2 or 3: the caller runs
    :func:`first_level_crossing` itself, which takes the fallback). None when the
    compiled search is not in force (``use_compiled``): then each search runs alone."""
    batch = _compiled_batch
    if batch is None:
        return None
    count = len(queries) // 5
    out = np.empty((count, 4))
    # fromiter: half the cost of np.array on a list of tuples (~1.6 us, once per segment)
    flat = np.fromiter(queries, float, 5 * count).reshape(count, 5)
    batch(seg.coeffs, seg.grid_array, _FIXED_S, seg.t0, seg.h, flat, out)
    return out.tolist()


def _level_g(seg: Segment, k: int, held: float, w2: float) -> Callable[[float], float]:
    """g(t) = (held - x(t))^2 - w2 x(t)^2 for a scalar t, x row k of ``seg`` by Clenshaw's
    recurrence (``Segment.value`` inlined: the innermost loop of a run)."""
    c_last, c_next, rest = seg.rows[k]
    t0, h = seg.t0, seg.h

    def g1(t: float) -> float:
        xi = 2.0 * (t - t0) / h - 1.0
        xi2 = 2 * xi
        c0, c1 = c_next, c_last
        for ci in rest:
            c0, c1 = ci - c1, c0 + c1 * xi2
        x = c0 + c1 * xi
        d = held - x
        return d * d - w2 * x * x

    return g1


def _level_search(
    seg: Segment,
    k: int,
    held: float,
    w2: float,
    a: float,
    b: float,
    g: Callable[[Vector], Vector],
) -> float | None:
    """The pure-Python search of :func:`first_level_crossing` (given b >= a): the
    reference the compiled one (``compiled_search``) is tested against, and what the role
    processes run."""
    t0, h = seg.t0, seg.h
    g1 = _level_g(seg, k, held, w2)
    g_a = g1(a)
    if g_a >= 0.0:
        return a
    xs = seg.grid[k]
    i0 = _grid_count(t0, h, a)  # grid points in (a, b]
    i1 = _grid_count(t0, h, b)
    j = i0
    if 0.0 < w2 < 1.0 and held != 0.0:
        # g < 0 exactly between the two levels where |held - x| = w |x| (to rounding,
        # which the checks of g1 at the bracket's ends below catch): one comparison.
        w = math.sqrt(w2)
        lvl_a, lvl_b = held / (1.0 + w), held / (1.0 - w)
        lvl_lo, lvl_hi = (lvl_a, lvl_b) if held > 0.0 else (lvl_b, lvl_a)
        while j < i1 and lvl_lo < xs[j] < lvl_hi:
            j += 1
    else:
        while j < i1:
            x = xs[j]
            d = held - x
            if d * d - w2 * x * x >= 0.0:
                break
            j += 1
    if j < i1:
        lo, hi = (t0 + h * _FIXED_S_LIST[j - 1] if j > i0 else a), t0 + h * _FIXED_S_LIST[j]
        x = xs[j]
        d = held - x
        g_hi = d * d - w2 * x * x  # the grid's value: only a start for the secant
    else:
        lo = t0 + h * _FIXED_S_LIST[i1 - 1] if i1 > i0 else a
        if not b > lo:
            return None
        hi = b  # b is off the grid: the piece after the last grid point
        g_hi = g1(hi)
        if g_hi < 0.0:
            return None
    if lo != a:
        x = xs[j - 1]
        d = held - x
        g_lo = d * d - w2 * x * x
    else:
        g_lo = g_a
    # Fast: secant steps from the grid's values, accepted if they end on a float where
    # the scalar g1 turns >= 0 inside the bracket (in all but rounding-level cases).
    if g_lo < 0.0 <= g_hi:
        root = _secant(g1, lo, hi, g_lo, g_hi)
        if root is not None:
            found = _first_float(g1, root, lo, hi)
            if found is not None:
                return found
    # Careful: the scalar g1 at both ends decides, the general search if they disagree.
    g_hi = g1(hi)
    if g_hi < 0.0:
        return first_crossing(g, a, b) if j < i1 else None
    if lo != a:
        g_lo = g1(lo)
        if g_lo >= 0.0:
            return first_crossing(g, a, b)
    if g_hi == 0.0:
        return hi
    return _polish(g1, lo, hi)


def _grid_count(t0: float, h: float, t: float) -> int:
    """How many times of the fixed grid, t0 + h * s (numpy's float for float), are <= t:
    ``bisect_right`` on them, from an estimate without building the list."""
    s = _FIXED_S_LIST
    last = len(s)
    j = int((t - t0) / h * _FIXED_SCAN)  # clamped to [0, last] (no min/max calls: hot)
    if j < 0:
        j = 0
    elif j > last:
        j = last
    while j < last and t0 + h * s[j] <= t:
        j += 1
    while j > 0 and t0 + h * s[j - 1] > t:
        j -= 1
    return j


def _secant(
    g1: Callable[[float], float], lo: float, hi: float, g_lo: float, g_hi: float
) -> float | None:
    """The root of g1 in (lo, hi) to within rounding by secant steps (superlinear; on a
    bracket much shorter than the segment g1 is nearly straight, so three or four evaluations
    suffice); None if an iterate leaves the bracket or it does not settle (then bisect)."""
    width = hi - lo
    p, g_p = hi, g_hi
    r = lo + width * (g_lo / (g_lo - g_hi))
    for _ in range(10):
        g_r = g1(r)
        if g_r == g_p:
            return None
        step = g_r * (r - p) / (g_r - g_p)
        p, g_p = r, g_r
        r -= step
        if not lo < r <= hi:
            return None
        # Once a step is this small the next one is below rounding: r is the root to
        # within the last few floats.
        if abs(step) <= 1e-8 * width:
            return r
    return None


def _first_float(g1: Callable[[float], float], r: float, lo: float, hi: float) -> float | None:
    """The first float in (lo, hi] at which g1 >= 0 after one where it is < 0, found within
    a few floats of r; None if there is none that close."""
    if g1(r) >= 0.0:
        for _ in range(4):
            below = math.nextafter(r, -math.inf)
            if below <= lo:
                return None
            if g1(below) < 0.0:
                return r
            r = below
    else:
        for _ in range(4):
            r = math.nextafter(r, math.inf)
            if r > hi:
                return None
            if g1(r) >= 0.0:
                return r
    return None


def _polish(g1: Callable[[float], float], lo: float, hi: float) -> float:
    """The first instant in (lo, hi] where g1 >= 0, given g1(lo) < 0 <= g1(hi)."""
    # Only this rare fallback needs scipy.optimize (0.15-0.3 s of CPU to import), so it is
    # imported here; a networked role has it already (dectrig_net.net.role_node).
    from scipy.optimize import brentq

    root = float(brentq(g1, lo, hi, xtol=1e-15, rtol=8.9e-16))
    # Mostly brentq lands on the sign change itself or next to it: check the two
    # neighbouring floats (two evaluations instead of a bisection's five or six).
    if lo < root <= hi:
        if g1(root) >= 0.0:
            below = math.nextafter(root, -math.inf)
            if below <= lo or g1(below) < 0.0:
                return root
        else:
            above = math.nextafter(root, math.inf)
            if above <= hi and g1(above) >= 0.0:
                return above
    # Narrow the bracket around brentq's answer and bisect to a few ulps, returning
    # its upper end: the first representable instant at which the condition holds.
    near_hi = min(hi, root + 4e-15)
    if g1(near_hi) >= 0.0:
        hi = near_hi
    near_lo = max(lo, root - 4e-15)
    if g1(near_lo) < 0.0:
        lo = near_lo
    for _ in range(200):
        mid = 0.5 * (lo + hi)
        if not lo < mid < hi:
            break
        if g1(mid) >= 0.0:
            hi = mid
        else:
            lo = mid
    return hi

"""The level-crossing search of :func:`~dectrig_net.model.segments.first_level_crossing`,
compiled with numba: the same float operations in the same order, so the same instants.

Why: the search is the innermost loop of ``simulate`` (one per sensor and segment, some
four per transmission) and in CPython each of its scalar Clenshaw evaluations costs about
a microsecond; compiled, the whole search costs about that.

Why it gives the same floats as the pure-Python reference (``segments._level_search``,
which the role processes of ``dectrig run`` execute): numba compiles without ``fastmath``
(IEEE 754 arithmetic: no reassociation, no contraction of a multiply and an add into a
fused multiply-add, no reciprocal approximations), every operation below is the reference's
in the same order (Clenshaw's recurrence, the levels, the secant steps, ``nextafter``), and
``math.sqrt`` is correctly rounded in both. ``tests/unit/model/test_compiled_search.py`` checks
it bit for bit, with hypothesis on random segments and on every search of real runs; and
every ``simulate --json`` of the built-ins is unchanged.

The rare fallbacks (brentq polishing, the general search) stay in Python: the kernel
returns a status saying which one to run, on which bracket.

Imported only by :func:`~dectrig_net.model.segments.use_compiled` (numba's import costs
about 0.2 s of CPU); compiled code is cached (``cache=True``: numba's ``__pycache__``
beside this file, or its per-user cache directory when that is not writable, or
``NUMBA_CACHE_DIR``), so only the first use on a machine compiles (seconds).
"""

from __future__ import annotations

import math

import numba
import numpy as np

# What the kernel found: an instant, none, or which Python fallback decides.
FOUND, NONE, GENERAL, POLISH = 0, 1, 2, 3

_NAN = math.nan


@numba.njit(cache=True)
def _g1(t: float, coeffs: np.ndarray, k: int, t0: float, h: float, held: float,
        w2: float) -> float:
    """g(t) = (held - x(t))^2 - w2 x(t)^2, x(t) row k of ``coeffs`` by Clenshaw's
    recurrence: the reference's ``g1``, operation for operation."""
    xi = 2.0 * (t - t0) / h - 1.0
    xi2 = 2 * xi
    n = coeffs.shape[1]
    c0, c1 = coeffs[k, n - 2], coeffs[k, n - 1]
    for i in range(n - 3, -1, -1):
        c0, c1 = coeffs[k, i] - c1, c0 + c1 * xi2
    x = c0 + c1 * xi
    d = held - x
    return d * d - w2 * x * x


@numba.njit(cache=True)
def _grid_count(s: np.ndarray, t0: float, h: float, t: float) -> int:
    """``segments._grid_count``: how many grid times t0 + h * s[j] are <= t (``s`` is
    ``segments._FIXED_S``, the grid's fractions of the segment, 0 to 1)."""
    last = s.shape[0]
    j = int((t - t0) / h * (last - 1))
    if j < 0:
        j = 0
    elif j > last:
        j = last
    while j < last and t0 + h * s[j] <= t:
        j += 1
    while j > 0 and t0 + h * s[j - 1] > t:
        j -= 1
    return j


@numba.njit(cache=True)
def level_crossing(coeffs: np.ndarray, grid: np.ndarray, s: np.ndarray, k: int, t0: float,
                   h: float, held: float, w2: float, a: float, b: float
                   ) -> tuple[int, float, float, float]:
    """The search of ``segments._level_search`` (same arguments, with the coefficient and
    grid matrices, the grid's fractions ``s`` and the row k): (FOUND, t, _, _),
    (NONE, ...), (GENERAL, ...) for the general search on [a, b], or (POLISH, _, lo, hi)
    for brentq on (lo, hi]."""
    g_a = _g1(a, coeffs, k, t0, h, held, w2)
    if g_a >= 0.0:
        return FOUND, a, _NAN, _NAN
    i0 = _grid_count(s, t0, h, a)
    i1 = _grid_count(s, t0, h, b)
    j = i0
    if 0.0 < w2 < 1.0 and held != 0.0:
        w = math.sqrt(w2)
        lvl_a, lvl_b = held / (1.0 + w), held / (1.0 - w)
        if held > 0.0:
            lvl_lo, lvl_hi = lvl_a, lvl_b
        else:
            lvl_lo, lvl_hi = lvl_b, lvl_a
        while j < i1 and lvl_lo < grid[k, j] < lvl_hi:
            j += 1
    else:
        while j < i1:
            x = grid[k, j]
            d = held - x
            if d * d - w2 * x * x >= 0.0:
                break
            j += 1
    if j < i1:
        lo = t0 + h * s[j - 1] if j > i0 else a
        hi = t0 + h * s[j]
        x = grid[k, j]
        d = held - x
        g_hi = d * d - w2 * x * x
    else:
        lo = t0 + h * s[i1 - 1] if i1 > i0 else a
        if not b > lo:
            return NONE, _NAN, _NAN, _NAN
        hi = b
        g_hi = _g1(hi, coeffs, k, t0, h, held, w2)
        if g_hi < 0.0:
            return NONE, _NAN, _NAN, _NAN
    if lo != a:
        x = grid[k, j - 1]
        d = held - x
        g_lo = d * d - w2 * x * x
    else:
        g_lo = g_a
    if g_lo < 0.0 <= g_hi:
        root = _secant(coeffs, k, t0, h, held, w2, lo, hi, g_lo, g_hi)
        if root == root:  # not NaN: the secant settled
            found = _first_float(coeffs, k, t0, h, held, w2, root, lo, hi)
            if found == found:
                return FOUND, found, _NAN, _NAN
    g_hi = _g1(hi, coeffs, k, t0, h, held, w2)
    if g_hi < 0.0:
        return (GENERAL if j < i1 else NONE), _NAN, _NAN, _NAN
    if lo != a:
        g_lo = _g1(lo, coeffs, k, t0, h, held, w2)
        if g_lo >= 0.0:
            return GENERAL, _NAN, _NAN, _NAN
    if g_hi == 0.0:
        return FOUND, hi, _NAN, _NAN
    return POLISH, _NAN, lo, hi


@numba.njit(cache=True)
def _secant(coeffs: np.ndarray, k: int, t0: float, h: float, held: float, w2: float,
            lo: float, hi: float, g_lo: float, g_hi: float) -> float:
    """``segments._secant`` (NaN for its None)."""
    width = hi - lo
    p, g_p = hi, g_hi
    r = lo + width * (g_lo / (g_lo - g_hi))
    for _ in range(10):
        g_r = _g1(r, coeffs, k, t0, h, held, w2)
        if g_r == g_p:
            return _NAN
        step = g_r * (r - p) / (g_r - g_p)
        p, g_p = r, g_r
        r -= step
        if not lo < r <= hi:
            return _NAN
        if abs(step) <= 1e-8 * width:
            return r
    return _NAN


@numba.njit(cache=True)
def _first_float(coeffs: np.ndarray, k: int, t0: float, h: float, held: float, w2: float,
                 r: float, lo: float, hi: float) -> float:
    """``segments._first_float`` (NaN for its None)."""
    if _g1(r, coeffs, k, t0, h, held, w2) >= 0.0:
        for _ in range(4):
            below = math.nextafter(r, -math.inf)
            if below <= lo:
                return _NAN
            if _g1(below, coeffs, k, t0, h, held, w2) < 0.0:
                return r
            r = below
    else:
        for _ in range(4):
            r = math.nextafter(r, math.inf)
            if r > hi:
                return _NAN
            if _g1(r, coeffs, k, t0, h, held, w2) >= 0.0:
                return r
    return _NAN


@numba.njit(cache=True)
def values(coeffs: np.ndarray, t0: float, h: float, t: float, out: np.ndarray) -> None:
    """Every row of ``coeffs`` at the scalar t into ``out`` (one float per row):
    ``Segment.value`` (Clenshaw's recurrence, operation for operation) row by row. The
    caller makes ``out``: an array made here and returned costs numba a conversion to a
    Python object per call (an unpickling hook and a new array) that took longer than the
    recurrence."""
    rows, n = coeffs.shape
    x = 2.0 * (t - t0) / h - 1.0
    x2 = 2 * x
    for k in range(rows):
        c0, c1 = coeffs[k, n - 2], coeffs[k, n - 1]
        for i in range(n - 3, -1, -1):
            c0, c1 = coeffs[k, i] - c1, c0 + c1 * x2
        out[k] = c0 + c1 * x


@numba.njit(cache=True)
def level_crossings(coeffs: np.ndarray, grid: np.ndarray, s: np.ndarray, t0: float,
                    h: float, queries: np.ndarray, out: np.ndarray) -> None:
    """:func:`level_crossing` for several rows of one segment in one call: query q is
    ``queries[q] = (k, held, w2, a, b)`` (the row k as a float), its answer
    ``out[q] = (status, t, lo, hi)``, each the very floats :func:`level_crossing` returns
    for it alone. Why: the plant's new segment reaches every sensor at once, and one
    dispatch from Python for all of their searches costs about what one search's did."""
    for q in range(queries.shape[0]):
        status, root, lo, hi = level_crossing(
            coeffs, grid, s, int(queries[q, 0]), t0, h, queries[q, 1], queries[q, 2],
            queries[q, 3], queries[q, 4])
        out[q, 0] = status
        out[q, 1] = root
        out[q, 2] = lo
        out[q, 3] = hi


@numba.njit(cache=True)
def value(coeffs: np.ndarray, k: int, t0: float, h: float, t: float) -> float:
    """Row k of ``coeffs`` at the scalar t: ``Segment.value``, operation for operation
    (what a sensor sends when it transmits)."""
    n = coeffs.shape[1]
    x = 2.0 * (t - t0) / h - 1.0
    x2 = 2 * x
    c0, c1 = coeffs[k, n - 2], coeffs[k, n - 1]
    for i in range(n - 3, -1, -1):
        c0, c1 = coeffs[k, i] - c1, c0 + c1 * x2
    return c0 + c1 * x

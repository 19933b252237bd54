"""The compiled crossing search (numba) gives the pure-Python search's floats, bit for bit.

The pure-Python search (``segments._level_search``) is the reference: the role processes
of ``dectrig run`` execute it, ``simulate`` the compiled twin
(``dectrig_net.model.compiled_search``), and ``run`` must equal ``simulate`` bit for bit.
Checked here on random segments (hypothesis), on each helper of the search apart (so that
the rare branches, a secant that leaves its bracket or the neighbouring-float walk, are
compared too, not only where a whole search happens to reach them), and on a whole run.
"""

from __future__ import annotations

import json
import math
from collections import Counter
from collections.abc import Iterator

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from dectrig_net.model import segments
from dectrig_net.model.segments import NODES, Segment, first_level_crossing, use_compiled

pytest.importorskip("numba")  # the pure-Python search alone has nothing to compare
from dectrig_net.model import compiled_search as cs


@pytest.fixture(autouse=True)
def _restore() -> Iterator[None]:
    """Each test leaves the process with the compiled search as it found it."""
    before = segments._compiled is not None
    yield
    use_compiled(before)


def _both(seg: Segment, k: int, held: float, w2: float, a: float, b: float
          ) -> tuple[float | None, float | None]:
    """(pure Python, compiled) answers of first_level_crossing on the same input."""

    def g(ts: np.ndarray) -> np.ndarray:
        x = seg(ts)[k]
        return (held - x) ** 2 - w2 * x * x

    use_compiled(False)
    ref = first_level_crossing(seg, k, held, w2, a, b, g)
    assert use_compiled(True)
    got = first_level_crossing(seg, k, held, w2, a, b, g)
    return ref, got


def _same(x: float | None, y: float | None) -> bool:
    """The same answer: both None, or the same float64 bits."""
    if x is None or y is None:
        return x is None and y is None
    return np.float64(x).tobytes() == np.float64(y).tobytes()


# A smooth trajectory piece: coefficients decaying like an analytic function's, so that
# the crossings are those a plant's segment has (a level crossed once or twice).
@st.composite
def cases(draw: st.DrawFn) -> tuple[Segment, int, float, float, float, float]:
    rows = draw(st.integers(1, 3))
    scale = draw(st.floats(1e-6, 1e3))
    rate = draw(st.floats(0.05, 2.0))
    raw = draw(st.lists(st.floats(-1.0, 1.0), min_size=rows * NODES, max_size=rows * NODES))
    coeffs = np.array(raw).reshape(rows, NODES) * scale * np.exp(-rate * np.arange(NODES) * 3)
    t0 = draw(st.floats(0.0, 1e3))
    h = draw(st.sampled_from([1e-4, 0.002, 0.05, 1.0]))
    seg = Segment(t0, h, tuple(range(rows)), coeffs)
    k = draw(st.integers(0, rows - 1))
    fa, fb = sorted(draw(st.lists(st.floats(0.0, 1.0), min_size=2, max_size=2)))
    a, b = t0 + fa * h, t0 + fb * h
    x_a = seg.value(k, a)
    # held near x(a) (the usual case: just transmitted), or anywhere, or zero
    held = draw(st.one_of(
        st.floats(0.8, 1.2).map(lambda f: f * x_a),
        st.floats(-2.0, 2.0).map(lambda f: f * scale),
        st.just(0.0),
    ))
    w2 = draw(st.one_of(st.floats(1e-8, 0.25), st.floats(0.25, 4.0), st.just(0.0)))
    return seg, k, held, w2, a, b


@settings(max_examples=400, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(cases())
def test_compiled_search_is_the_python_search_bit_for_bit(
    case: tuple[Segment, int, float, float, float, float],
) -> None:
    ref, got = _both(*case)
    assert _same(ref, got), (ref, got)


def test_the_random_searches_reach_every_outcome() -> None:
    """The kernel's outcomes over segments like a plant's: crossings found, none, and the
    fallbacks to Python; each compared with the reference."""
    rng = np.random.default_rng(11)
    seen: Counter[int] = Counter()
    for _ in range(3000):
        rows = 1
        coeffs = rng.normal(size=(rows, NODES)) * np.exp(-0.6 * np.arange(NODES))
        seg = Segment(float(rng.uniform(0, 10)), 0.05, (0,), coeffs)
        a = seg.t0 + float(rng.uniform(0.0, 0.9)) * seg.h
        held = seg.value(0, a) * float(rng.uniform(0.9, 1.1))
        w2 = float(rng.uniform(0.0, 0.1)) ** 2
        status = cs.level_crossing(seg.coeffs, seg.grid_array, segments._FIXED_S, 0,
                                   seg.t0, seg.h, held, w2, a, seg.t1)[0]
        seen[status] += 1
        ref, got = _both(seg, 0, held, w2, a, seg.t1)
        assert _same(ref, got), (ref, got)
    # on this seed: about 2950 found, 30 polished by brentq, 20 with none
    assert seen[cs.FOUND] > 500 and seen[cs.NONE] > 5 and seen[cs.POLISH] > 5, seen


@settings(max_examples=300, deadline=None)
@given(cases(), st.floats(0.0, 1.0))
def test_each_helper_is_the_python_one(
    case: tuple[Segment, int, float, float, float, float], f: float
) -> None:
    seg, k, held, w2, a, b = case
    g1 = segments._level_g(seg, k, held, w2)
    t = seg.t0 + f * seg.h
    assert _same(g1(t), cs._g1(t, seg.coeffs, k, seg.t0, seg.h, held, w2))
    assert segments._grid_count(seg.t0, seg.h, t) == cs._grid_count(segments._FIXED_S, seg.t0,
                                                                    seg.h, t)
    lo, hi = (a, b) if a < b else (seg.t0, seg.t1)
    g_lo, g_hi = g1(lo), g1(hi)
    if g_lo < 0.0 <= g_hi:  # the secant's precondition, as the search calls it
        ref = segments._secant(g1, lo, hi, g_lo, g_hi)
        got = cs._secant(seg.coeffs, k, seg.t0, seg.h, held, w2, lo, hi, g_lo, g_hi)
        assert _same(ref, None if math.isnan(got) else got)
    if lo < t <= hi:
        ref = segments._first_float(g1, t, lo, hi)
        got = cs._first_float(seg.coeffs, k, seg.t0, seg.h, held, w2, t, lo, hi)
        assert _same(ref, None if math.isnan(got) else got)


@settings(max_examples=200, deadline=None)
@given(cases(), st.floats(0.0, 1.0))
def test_values_are_the_scalar_values(
    case: tuple[Segment, int, float, float, float, float], f: float
) -> None:
    """``Segment.values`` compiled (what the plant reads its state off) is the pure-Python
    ``Segment.value`` row by row, and so is ``Segment.value`` compiled."""
    seg = case[0]
    t = seg.t0 + f * seg.h
    use_compiled(False)
    ref = seg.values(t)
    scalar = [seg.value(k, t) for k in range(len(seg.comps))]
    assert use_compiled(True)
    got = seg.values(t)
    assert ref.tobytes() == got.tobytes()
    assert ref.tolist() == scalar
    # ``Segment.value`` compiled (what a transmitting sensor sends): the same Python floats
    compiled = [seg.value(k, t) for k in range(len(seg.comps))]
    assert all(type(v) is float for v in compiled)
    assert np.array(compiled).tobytes() == np.array(scalar).tobytes()


def test_first_float_walks_the_same_way_near_a_root() -> None:
    """Right at a sign change, where both walks of ``_first_float`` run (the random helper
    test lands there rarely)."""
    rng = np.random.default_rng(12)
    walked = 0
    for _ in range(300):
        coeffs = rng.normal(size=(1, NODES)) * np.exp(-0.8 * np.arange(NODES))
        seg = Segment(float(rng.uniform(0, 10)), 0.05, (0,), coeffs)
        held, w2 = seg.value(0, seg.t0) * 1.05, 0.01
        g1 = segments._level_g(seg, 0, held, w2)
        root = segments._level_search(seg, 0, held, w2, seg.t0, seg.t1, lambda ts: ts)
        if root is None or root == seg.t0:
            continue
        for r in (root, math.nextafter(root, -math.inf), math.nextafter(root, math.inf),
                  math.nextafter(math.nextafter(root, -math.inf), -math.inf)):
            ref = segments._first_float(g1, r, seg.t0, seg.t1)
            got = cs._first_float(seg.coeffs, 0, seg.t0, seg.h, held, w2, r, seg.t0, seg.t1)
            assert _same(ref, None if math.isnan(got) else got)
            walked += 1
    assert walked > 200


def test_a_whole_run_is_the_same_either_way(monkeypatch: pytest.MonkeyPatch) -> None:
    """``simulate`` of batch-reactor (2 s, some 270 transmissions) with the compiled search,
    with the pure-Python one, and switching from one to the other in the middle of the run
    (``engine.COMPILE_AFTER``): the same summary, bit for bit (``wall_time`` aside)."""
    from dectrig_net.scenario import load_scenario
    from dectrig_net.sim import engine
    from dectrig_net.sim.prepare import prepare

    monkeypatch.delenv("DECTRIG_COMPILED", raising=False)
    setup = prepare(load_scenario("batch-reactor"), duration=2.0)

    def summary() -> str:
        s = engine.simulate(setup)
        s.pop("wall_time")
        return json.dumps(s, sort_keys=True)

    assert use_compiled(True)
    fast = summary()
    use_compiled(False)
    monkeypatch.setattr(segments, "_searches", 0)
    monkeypatch.setattr(engine, "COMPILE_AFTER", 500)
    switched = summary()
    assert segments._compiled is not None and segments._searches == 500  # mid-run
    monkeypatch.setenv("DECTRIG_COMPILED", "0")
    slow = summary()
    assert segments._compiled is None
    assert fast == slow == switched
    assert '"transmissions": ' in fast and json.loads(fast)["coordination"]["rounds"] > 800


def test_simulate_loads_it_only_after_enough_searches(monkeypatch: pytest.MonkeyPatch) -> None:
    """A short run stays in pure Python (numba's loading would cost more than it saves)."""
    from dectrig_net.scenario import load_scenario
    from dectrig_net.sim import engine
    from dectrig_net.sim.prepare import prepare

    monkeypatch.delenv("DECTRIG_COMPILED", raising=False)
    use_compiled(False)
    monkeypatch.setattr(segments, "_searches", 0)
    engine.simulate(prepare(load_scenario("batch-reactor"), duration=0.5))
    assert segments._compiled is None and 0 < segments._searches < engine.COMPILE_AFTER


def test_without_numba_the_python_search_stays(monkeypatch: pytest.MonkeyPatch) -> None:
    import sys

    import dectrig_net.model

    use_compiled(False)
    monkeypatch.setitem(sys.modules, "numba", None)  # ``import numba`` raises ImportError
    monkeypatch.delitem(sys.modules, "dectrig_net.model.compiled_search")
    monkeypatch.delattr(dectrig_net.model, "compiled_search")
    assert use_compiled(True) is False  # the import fails: pure Python, no error
    assert segments._compiled is None


@settings(max_examples=200, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.lists(cases(), min_size=1, max_size=5))
def test_the_batched_search_is_each_search_alone(
    cases_: list[tuple[Segment, int, float, float, float, float]],
) -> None:
    """``segments.level_crossings`` (one compiled call for several rows of one segment, as
    the plant's new segment reaches every sensor) gives each row what the compiled search
    of that row alone gives, and, where it settles, the pure-Python reference's instant."""
    seg0 = cases_[0][0]
    # one segment with a row per case (its row k), on the first case's time span
    coeffs = np.stack([c[0].coeffs[c[1]] for c in cases_])
    seg = Segment(seg0.t0, seg0.h, tuple(range(len(cases_))), coeffs)
    queries = []
    for k, (own, _, held, w2, a, b) in enumerate(cases_):
        # the case's search window, as fractions of its own segment, on this one
        fa, fb = (a - own.t0) / own.h, (b - own.t0) / own.h
        lo = seg.t0 + fa * seg.h
        queries.append((k, held, w2, lo, max(lo, min(seg.t1, seg.t0 + fb * seg.h))))
    flat = [float(v) for q in queries for v in q]
    assert use_compiled(True)
    got = segments.level_crossings(seg, flat)
    assert got is not None and len(got) == len(queries)
    for (k, held, w2, a, b), answer in zip(queries, got, strict=True):
        alone = cs.level_crossing(seg.coeffs, seg.grid_array, segments._FIXED_S, k, seg.t0,
                                  seg.h, held, w2, a, b)
        assert np.array(answer).tobytes() == np.array(alone, dtype=float).tobytes()
        comp = seg.component(k)
        assert comp.source() == (seg, k)
        use_compiled(False)
        ref = first_level_crossing(comp, 0, held, w2, a, b, lambda ts, c=comp, h=held, w=w2:
                                   (h - c(ts)[0]) ** 2 - w * c(ts)[0] ** 2)
        assert use_compiled(True)
        if answer[0] == cs.FOUND:
            assert _same(ref, answer[1])
        elif answer[0] == cs.NONE:
            assert ref is None
    use_compiled(False)
    assert segments.level_crossings(seg, flat) is None  # pure Python: each alone

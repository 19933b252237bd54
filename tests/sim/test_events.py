"""Exact event instants against an independent computation, and the other triggers."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
from scipy.linalg import expm
from scipy.optimize import brentq
from support import ROOT

from dectrig_net.scenario import load_scenario
from dectrig_net.sim.engine import simulate
from dectrig_net.sim.prepare import prepare

BATCH = load_scenario("batch-reactor")


def _exact_first_events(setup, count: int) -> list[tuple[float, int]]:
    """The decentralized trigger by expm propagation and bisection, from scratch."""
    sys_, d = setup.system, setup.design
    A, B, K = sys_.A, sys_.B, sys_.K
    n, m = A.shape[0], B.shape[1]
    aug = np.zeros((n + m, n + m))
    aug[:n, :n], aug[:n, n:] = A, B
    x = np.array(setup.scenario.initial.x0, float)
    xs = np.array(setup.scenario.initial.xs0, float)
    t_last = -d.T.copy()
    t = 0.0
    events: list[tuple[float, int]] = []

    def state(x0: np.ndarray, u: np.ndarray, s: float) -> np.ndarray:
        return (expm(aug * s) @ np.concatenate([x0, u]))[:n]

    while len(events) < count:
        u = K @ xs
        fired = [
            i
            for i in range(n)
            if t >= t_last[i] + d.T[i] and (xs[i] - x[i]) ** 2 >= (d.w[i] * x[i]) ** 2
        ]
        if fired:
            for i in fired:
                xs[i], t_last[i] = x[i], t
                events.append((t, i + 1))
            continue
        best = (np.inf, -1)
        for i in range(n):
            start = max(t, t_last[i] + d.T[i])

            def g(
                s: float, i: int = i, x: np.ndarray = x, u: np.ndarray = u, t: float = t
            ) -> float:
                y = state(x, u, s - t)[i]
                return (xs[i] - y) ** 2 - (d.w[i] * y) ** 2

            # The screen steps one matrix exponential along the grid (the same flow map,
            # E(h)^k = E(kh), to ~1e-13): it only brackets the first crossing, and the
            # root is then found with a fresh expm at every point brentq tries.
            grid = np.linspace(start, start + 0.2, 2001)
            step = expm(aug * (grid[1] - grid[0]))
            z = expm(aug * (start - t)) @ np.concatenate([x, u])
            ys = np.empty(grid.size)
            for k in range(grid.size):
                ys[k] = z[i]
                z = step @ z
            vals = (xs[i] - ys) ** 2 - (d.w[i] * ys) ** 2
            hit = np.nonzero(vals >= 0)[0]
            if hit.size == 0:
                continue
            j = hit[0]
            root = grid[0] if j == 0 else brentq(g, grid[j - 1], grid[j], xtol=1e-15)
            best = min(best, (root, i))
        t_ev, i = best
        x = state(x, u, t_ev - t)
        t = t_ev
        xs[i], t_last[i] = x[i], t
        events.append((t, i + 1))
    return events


def test_event_instants_match_independent_bisection() -> None:
    setup = prepare(BATCH, duration=0.2)
    s = simulate(setup)
    ours = sorted((t, e["index"]) for e in s["sensors"] for t in e["times"])
    ref = _exact_first_events(setup, 12)
    for (t1, i1), (t2, i2) in zip(ours[:12], ref, strict=True):
        assert i1 == i2
        assert abs(t1 - t2) < 1e-9, (t1, t2)


def test_simulate_agrees_with_solve_ivp_reference() -> None:
    import sys

    sys.path.insert(0, str(ROOT / "bench"))
    from naive_reference import naive_decentralized

    setup = prepare(BATCH, duration=3.0)
    d, sy = setup.design, setup.system
    ref = naive_decentralized(
        sy.A, sy.B, sy.K, d.w, d.T, np.array(BATCH.initial.x0), np.array(BATCH.initial.xs0), 3.0
    )
    s = simulate(setup)
    for e, r in zip(s["sensors"], ref, strict=True):
        assert e["transmissions"] == len(r)
        assert np.max(np.abs(np.array(e["times"]) - np.array(r))) < 1e-6


def test_nonlinear_plant_integration_error_is_small() -> None:
    """The plant's DOP853 segments against a much tighter Radau reference."""
    from scipy.integrate import solve_ivp

    from plant.logic import Propagator

    setup = prepare(load_scenario("nonlinear"))
    sy = setup.system
    prop = Propagator(sy, 0.05)
    x0, u = np.array([2.8, -2.6]), np.atleast_1d(sy.k(np.array([2.9, -2.7])))
    ours = prop.nodes(x0, u)
    ref = solve_ivp(
        lambda _t, x: sy.f(x, u),
        (0, 0.05),
        x0,
        method="Radau",
        t_eval=prop.s,
        rtol=1e-13,
        atol=1e-15,
    ).y
    assert np.max(np.abs(ours - ref)) < 1e-10


@pytest.mark.parametrize("trigger", ["centralized", "periodic"])
def test_other_triggers_stabilise_and_respect_their_rules(trigger: str) -> None:
    scn = replace(BATCH, run=replace(BATCH.run, trigger=trigger))
    setup = prepare(scn, duration=3.0)
    s = simulate(setup)
    assert s["V_end"] < 1e-3 * s["V0"]
    if trigger == "periodic":
        P = float(np.min(setup.design.T))
        for e in s["sensors"]:
            ticks = np.array(e["times"]) / P
            assert np.allclose(ticks, np.round(ticks), atol=1e-9)
    else:  # Theorem 1: the centralized trigger's intervals are at least T_i
        for e in s["sensors"]:
            assert np.all(np.diff(e["times"]) >= e["T"] * (1 - 1e-9))


def test_no_dwell_accumulation_is_detected_and_reported() -> None:
    scn = replace(BATCH, run=replace(BATCH.run, trigger="no-dwell"))
    s = simulate(prepare(scn, duration=3.0))
    assert s["stopped"] is not None
    assert "accumulates" in s["stopped"]["reason"]
    assert s["stopped"]["time"] < 3.0


def test_max_silence_forces_a_transmission() -> None:
    scn = replace(BATCH, run=replace(BATCH.run, max_silence=0.02))
    s = simulate(prepare(scn, duration=2.0))
    for e in s["sensors"]:
        assert np.max(np.diff(e["times"])) <= 0.02 + 1e-12

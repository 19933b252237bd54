"""The code a user would write instead: scipy solve_ivp with event functions.

An independent implementation of the decentralized trigger for an LTI
scenario (it shares nothing with the package but the scenario's numbers):
integrate the closed loop between events with solve_ivp, stop at the first
sensor whose dwell has expired and whose condition fires, update x_s, go on.
Used by the benchmark (speed and agreement) and by a test (agreement).
"""

from __future__ import annotations

import numpy as np
from scipy.integrate import solve_ivp


def naive_decentralized(
    A: np.ndarray,
    B: np.ndarray,
    K: np.ndarray,
    w: np.ndarray,
    T: np.ndarray,
    x0: np.ndarray,
    xs0: np.ndarray,
    duration: float,
    rtol: float = 1e-12,
) -> list[list[float]]:
    n = len(x0)
    x, xs = np.array(x0, float), np.array(xs0, float)
    t_last = -np.array(T, float)
    times: list[list[float]] = [[] for _ in range(n)]
    t = 0.0

    def fire(i: int, t_now: float, x_now: np.ndarray) -> None:
        xs[i] = x_now[i]
        t_last[i] = t_now
        times[i].append(t_now)

    def due(t_now: float, x_now: np.ndarray) -> list[int]:
        return [
            i
            for i in range(n)
            if t_now >= t_last[i] + T[i] and abs(xs[i] - x_now[i]) >= w[i] * abs(x_now[i])
        ]

    while t < duration:
        for i in due(t, x):
            fire(i, t, x)
        u = K @ xs
        # Integrate to the next dwell expiry (conditions switch on there) or an event.
        expiries = [t_last[i] + T[i] for i in range(n) if t_last[i] + T[i] > t]
        t_stop = min([duration, *expiries])
        armed = [i for i in range(n) if t_last[i] + T[i] <= t]

        def make_event(i: int, xs_i: float):
            def ev(_t: float, y: np.ndarray) -> float:
                return (xs_i - y[i]) ** 2 - (w[i] * y[i]) ** 2

            ev.terminal = True  # type: ignore[attr-defined]
            ev.direction = 1  # type: ignore[attr-defined]
            return ev

        events = [make_event(i, xs[i]) for i in armed]
        sol = solve_ivp(
            lambda _t, y, u=u: A @ y + B @ u,
            (t, t_stop),
            x,
            method="DOP853",
            events=events or None,
            rtol=rtol,
            atol=1e-6 * rtol * float(np.max(np.abs(x))),
        )
        if sol.status == 1:  # an event
            k = next(j for j, te in enumerate(sol.t_events) if len(te))
            t_ev = float(sol.t_events[k][0])
            x = sol.y_events[k][0]
            fire(armed[k], t_ev, x)
            t = t_ev
        else:
            t, x = float(sol.t[-1]), sol.y[:, -1]
    return times

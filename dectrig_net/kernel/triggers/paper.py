"""The paper's triggers (Tallapragada and Chopra) and the oracle it is compared with.

All three evaluate the condition as a smooth function whose first root on the segment
is found by root finding, so the instants are exact to about 1e-15 s.
"""

from __future__ import annotations

import numpy as np

from dectrig_net.kernel.triggers.base import SensorTrigger, after, function_event, level_event
from dectrig_net.model.segments import Segment
from dectrig_net.model.systems import Vector


class Decentralized(SensorTrigger):
    """The paper's decentralized trigger, eq. (15): sensor i transmits at

        t_{j+1} = min { t >= t_j + T_i : |x_{i,s} - x_i(t)| >= w_i |x_i(t)| },  t_0 = -T_i.

    Information: local only (its own x_i and the last value it sent); w_i and T_i from
    the design (Theorem 4), or pushed down by the controller (Theorem 3)."""

    name = "decentralized"

    def search_start(self, seg: Segment, now: float) -> float:
        """max(now, seg.t0, t_j + T_i): the dwell T_i after the last transmission."""
        # max(now, t0, t_last + T) without the call (the sensor's hot path): the first
        # of the largest, as max() returns it
        start, t0, armed = now, seg.t0, self.t_last + self.T
        if t0 > start:
            start = t0
        if armed > start:
            start = armed
        return start

    def level_query(self, seg: Segment, now: float) -> tuple[float, float]:
        """(w_i^2, :meth:`search_start`): :meth:`next_event` is that level search."""
        return self.w * self.w, self.search_start(seg, now)

    def next_event(self, seg: Segment, held: float, now: float) -> float:
        """First t >= max(now, t_j + T_i) with (x_{i,s} - x_i(t))^2 >= w_i^2 x_i(t)^2, eq. (15)."""
        return level_event(seg, self.index, held, *self.level_query(seg, now))


class NoDwell(SensorTrigger):
    """The decentralized condition without dwell time (Remark 1: it may accumulate
    events): t_{j+1} = min { t > t_j : |x_{i,s} - x_i(t)| >= w_i |x_i(t)| }.

    Information: local only."""

    name = "no-dwell"
    dwell = False

    def search_start(self, seg: Segment, now: float) -> float:
        """Strictly after t_last (no dwell): ``after(t_last, now, seg.t0)``."""
        return after(self.t_last, now, seg.t0)

    def level_query(self, seg: Segment, now: float) -> tuple[float, float]:
        """(w_i^2, :meth:`search_start`): :meth:`next_event` is that level search."""
        return self.w * self.w, self.search_start(seg, now)

    def next_event(self, seg: Segment, held: float, now: float) -> float:
        """First t > t_j, t >= now, with (x_{i,s} - x_i(t))^2 >= w_i^2 x_i(t)^2 (Remark 1)."""
        return level_event(seg, self.index, held, *self.level_query(seg, now))


class Centralized(SensorTrigger):
    """The centralized oracle the paper's Theorem 1 is stated for: sensor i transmits at
    the first t > t_j with |x_{i,s} - x_i(t)| >= w_i |x(t)| (the whole state's norm).

    Information: the whole state x(t) at every sensor (the plant sends every
    component), which no decentralized sensor has; Theorem 1 guarantees intervals of at
    least T_i."""

    name = "centralized"
    sensing = "full"

    def search_start(self, seg: Segment, now: float) -> float:
        """Strictly after t_last (no dwell enforced): ``after(t_last, now, seg.t0)``."""
        return after(self.t_last, now, seg.t0)

    def next_event(self, seg: Segment, held: float, now: float) -> float:
        """First t > t_j, t >= now, with (x_{i,s} - x_i(t))^2 >= w_i^2 |x(t)|^2 (Theorem 1)."""
        w2, k = self.w * self.w, seg.comps.index(self.index - 1)

        def g(ts: Vector) -> Vector:
            x = seg(ts)
            return (held - x[k]) ** 2 - w2 * np.sum(x * x, axis=0)

        return function_event(seg, g, self.search_start(seg, now))

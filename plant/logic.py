"""The plant role (no I/O): integrates the dynamics and serves sensing segments.

Whenever the input changes, and when the current segment runs out, the plant
computes the trajectory x(t0 + s), s in [0, h], under the held input and
sends each sensor a Chebyshev segment of its component (all components for
the centralized oracle trigger). Sensing is the physical channel: it is never
impaired. The plant's own state between events is read off the same
segment, so plant and sensors see one trajectory.

LTI segments are exact: x(t0 + s) = exp(M s) [x; u] with M = [[A, B], [0, 0]],
and the matrices exp(M s_k) at the node offsets are computed once. Other
systems are integrated with DOP853 at rtol 1e-12 (its error is checked in the
tests against a much tighter reference).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from dectrig_net.kernel.protocol import Envelope, Out
from dectrig_net.kernel.topology import sensor_name
from dectrig_net.model.segments import NODES, TO_COEFFS, Segment, node_offsets
from dectrig_net.model.systems import ControlSystem, LinearSystem, Matrix, Vector
from plant import telemetry

DIVERGED = 1e100  # |x| beyond this: V = x'Px would overflow float64 (about 1e308)
TELEMETRY_RATE = 1000.0  # rows per plant second: dense enough for the paper's figures
_GL_X, _GL_W = np.polynomial.legendre.leggauss(NODES)  # exact to degree 2 NODES - 1


class Propagator:
    """x over [0, h] from x0 under a constant input u: values at the segment nodes."""

    def __init__(self, system: ControlSystem, h: float) -> None:
        self.system = system
        self.h = h
        self.s = node_offsets(h)
        self._expm: Matrix | None = None
        if isinstance(system, LinearSystem):
            n, m = system.n, system.m
            from scipy.linalg import expm  # here: the logger reads this module, no scipy

            aug = np.zeros((n + m, n + m))
            aug[:n, :n] = system.A
            aug[:n, n:] = system.B
            self._expm = np.stack([expm(aug * s)[:n] for s in self.s])  # (NODES, n, n+m)

    def coeffs(self, x0: Vector, u: Vector) -> Matrix:
        """The segment's Chebyshev coefficients, shape (n, NODES): the node values, then
        the interpolation. (Composing the two into one matrix would save a product but
        change the instants in the last bits, which the closed loop amplifies to ~1e-10 s
        over 10 s; this keeps them the same as before.)"""
        return self.nodes(x0, u) @ TO_COEFFS.T

    def nodes(self, x0: Vector, u: Vector) -> Matrix:
        """Shape (n, NODES)."""
        if self._expm is not None:
            z = np.concatenate([x0, u])
            return (self._expm @ z).T
        # Imported here: scipy.integrate adds ~25 ms of start-up to every process,
        # and LTI plants (and the other roles) never need it.
        from scipy.integrate import solve_ivp

        sol = solve_ivp(
            lambda _t, x: self.system.f(x, u),
            (0.0, self.h),
            x0,
            method="DOP853",
            t_eval=self.s,
            rtol=1e-12,
            atol=1e-14 * max(1.0, float(np.max(np.abs(x0)))),
        )
        if not sol.success:
            raise RuntimeError(f"plant integration failed: {sol.message}")
        return sol.y


class PlantLogic:
    """The plant role: x' = f(x, u) under the input last received (held between
    updates), served to the sensors as segments of length ``segment`` (s).

    ``x0`` is the initial state; ``xs0`` the sensed state the controller's first input
    was computed from, u(0) = k(xs0). With ``full_state_sensing`` every sensor gets all
    components (the centralized oracle trigger), otherwise sensor i gets component i.
    ``telemetry_rate`` is in rows per plant second (0: none).
    """

    name = "plant"

    def __init__(
        self,
        system: ControlSystem,
        *,
        x0: Vector,
        xs0: Vector,
        segment: float,
        full_state_sensing: bool,
        telemetry_rate: float = TELEMETRY_RATE,
    ) -> None:
        self.system = system
        self.n = system.n
        self.x = np.array(x0, dtype=float)
        # Before t = 0 the controller has applied u = k(x_s(0)).
        self.u = np.atleast_1d(np.asarray(system.k(np.array(xs0, dtype=float)), dtype=float))
        self.t = 0.0
        self.h = segment
        self.prop = Propagator(system, segment)
        self.full = full_state_sensing
        self._comps = tuple(range(self.n))
        self._sensors = [sensor_name(i + 1) for i in range(self.n)]
        self.seg: Segment | None = None
        self.seg_end = 0.0  # first event: the initial segment at t = 0
        self.rate = telemetry_rate
        self._next_row = 0  # index k of the next telemetry row at k / rate
        self.V0 = float(system.V(self.x))
        self.V_end = self.V0
        self.inputs_applied = 0
        self.segments_sent = 0
        self.telemetry_rows = 0
        self._halt: str | None = None
        self._cost: tuple[Matrix, Matrix] | None = None  # (Q, R) of J, if it is tracked
        self.cost = 0.0

    def next_time(self) -> float:
        """The end of the current segment (s), when a new one must be sent."""
        return self.seg_end

    def halted(self) -> str | None:
        """Why the run must stop: the state diverged (|x|_inf >= DIVERGED), else None."""
        return self._halt

    def step(self, t: float, inbox: list[Envelope]) -> list[Out]:
        """On a new input (the last "u" of the right shape) or at the segment's end: move
        the state to t, then send every sensor a new segment from x(t) under the input
        now held; halt instead if the state diverged."""
        out: list[Out] = []
        new_u = None
        for env in inbox:
            if env.kind == "u":
                u = np.asarray(env.body["u"], dtype=float)
                if u.shape == self.u.shape:
                    new_u = u
                    self.inputs_applied += 1
        if new_u is None and t < self.seg_end:
            return out
        out.extend(self._advance(t))
        # |x|_inf < DIVERGED, in Python floats (numpy's max costs more on 4 numbers); a NaN
        # fails the comparison as it did np.max's
        if not all([abs(v) < DIVERGED for v in self.x.tolist()]):
            # No segment from a state beyond floating point: stop the run and say why.
            self._halt = (
                f"the plant state diverged (|x| >= {DIVERGED:g}) at t = {t:.6f} s: the loop "
                "is unstable here (in real time the delays may be too long for it)"
            )
            return out
        if new_u is not None:
            self.u = new_u
        out.extend(self._new_segment(t))
        return out

    def finish(self, t_end: float) -> list[Out]:
        """Move the state to ``t_end`` (telemetry through it) and record V(x(t_end))."""
        out = self._advance(t_end, include_end=True)
        self.V_end = float(self.system.V(self.x))
        return out

    def report(self) -> dict[str, Any]:
        """V at the start and end, the final state, counts of inputs applied, segments
        sent and telemetry rows, and the cost J if it was tracked (``track_cost``)."""
        return {
            "V0": self.V0,
            "V_end": self.V_end,
            "x_end": self.x.tolist(),
            "inputs_applied": self.inputs_applied,
            "segments_sent": self.segments_sent,
            "telemetry_rows": self.telemetry_rows,
            **({"cost": self.cost} if self._cost is not None else {}),
        }

    # -- internals -------------------------------------------------------------
    def _advance(self, t: float, include_end: bool = False) -> list[Out]:
        """Move the state to time t, emitting telemetry. In real time a plant that steps
        late may find t past its segment's end: it then follows the dynamics segment by
        segment, since a polynomial read that far beyond its interval is garbage (a stall
        of one segment length made V grow to 1e49)."""
        if self.seg is None or (t <= self.t and not include_end):
            return []
        rows: list[Out] = []
        while t > self.seg.t1:
            rows += self._along(self.seg.t1, False)
            self.seg = Segment(self.t, self.h, self._comps, self.prop.coeffs(self.x, self.u))
        return rows + self._along(t, include_end)

    def _along(self, t: float, include_end: bool) -> list[Out]:
        """Move the state to t (within the current segment), emitting telemetry."""
        rows = self._telemetry(t, include_end)
        if self._cost is not None and t > self.t:
            self.cost += self._stage_cost(self.t, t)
        if t > self.t:
            # Scalar Clenshaw per component: the same floats as self.seg(t), less overhead.
            self.x = self.seg.values(t)
        self.t = t
        return rows

    def track_cost(self, Q: Matrix, R: Matrix) -> None:
        """Integrate the quadratic cost J = int_0^t x'Qx + u'Ru ds along the run (the
        report's ``cost``): off unless asked (``dectrig compare``)."""
        self._cost = (np.asarray(Q, dtype=float), np.asarray(R, dtype=float))

    def _stage_cost(self, a: float, b: float) -> float:
        """int_a^b x'Qx + u'Ru ds on the current segment under the held u: Gauss-Legendre
        with NODES points, exact to rounding for x'Qx (a polynomial of degree
        2 (NODES - 1) in s) times nothing else."""
        assert self.seg is not None and self._cost is not None
        Q, R = self._cost
        half = 0.5 * (b - a)
        xs = self.seg(a + half * (_GL_X + 1.0))  # (n, NODES)
        xqx = np.einsum("ik,ij,jk->k", xs, Q, xs)
        return float(half * (_GL_W @ xqx) + (b - a) * float(self.u @ R @ self.u))

    def telemetry_off(self) -> None:
        """Compute no telemetry rows: in a run that nobody observes (``simulate`` without
        an observer, ``run`` without a logger) they would only cost time."""
        self.rate = 0.0

    def _telemetry(self, t: float, include_end: bool) -> list[Out]:
        """The rows k / rate in (self.t, t] (and t itself at the end) as the segment they
        lie on: the observer evaluates them (plant/telemetry.py), off the run's path."""
        assert self.seg is not None
        if self.rate <= 0.0:  # telemetry off: nobody observes it (``simulate`` alone)
            return []
        k0, k_end = self._next_row, int(np.floor(t * self.rate + 1e-9))
        end = t if include_end and (k_end < k0 or k_end / self.rate < t) else None
        if k_end < k0 and end is None:
            return []
        k1 = self._next_row = max(k_end + 1, k0)
        self.telemetry_rows += k1 - k0 + (end is not None)
        return [Out("obs", "", telemetry.body(self.seg, k0, k1, end, self.rate, self.u))]

    def _new_segment(self, t: float) -> list[Out]:
        """Compute the segment from (t, x, u) and address it (or its components) to the sensors."""
        # Its scalar rows are made when first read (pure Python only: compiled, the values
        # come from the coefficients) and handed down to components made after that.
        self.seg = seg_all = Segment(t, self.h, self._comps, self.prop.coeffs(self.x, self.u))
        self.seg_end = t + self.h
        self.segments_sent += self.n
        out = []
        for i, dst in enumerate(self._sensors):
            seg = seg_all if self.full else seg_all.component(i)
            # The Segment itself: in-process nothing is encoded; the network layer
            # converts it to its wire form at the socket (Segment.to_wire/from_wire).
            out.append(Out("segment", dst, {"segment": seg}))
        return out


__all__ = ["NODES", "PlantLogic", "Propagator"]

"""The sensor role: one state component's transmissions, by its trigger law (no I/O).

Sensor i knows only its own sensing segment x_i(t) (every component for a law with
``sensing = "full"``), the value it last sent (x_{i,s}) and its law's state. The law
(:class:`~dectrig_net.kernel.triggers.SensorTrigger`) says when to transmit; this role
holds what every law shares: the segment, x_{i,s}, the instants, the longest allowed
silence (``run.max_silence``) and the guard against accumulating events. With the
paper's decentralized trigger, eq. (15), sensor i transmits at

    t_{j+1} = min { t >= t_j + T_i : |x_{i,s} - x_i(t)| >= w_i |x_i(t)| },

found as the first root of g(t) = (x_{i,s} - x_i(t))^2 - w_i^2 x_i(t)^2 on the segment:
the instant is exact to about 1e-15 s.
"""

from __future__ import annotations

import math
from typing import Any

from dectrig_net.kernel.protocol import Envelope, Out
from dectrig_net.kernel.topology import sensor_name
from dectrig_net.kernel.triggers import SensorTrigger
from dectrig_net.model.segments import Segment, level_crossings


class SensorLogic:
    """Sensor ``index`` (1-based) running ``law``, the controller holding ``held``."""

    def __init__(
        self,
        index: int,
        *,
        law: SensorTrigger,
        held: float,
        max_silence: float | None = None,
        accumulation_events: int = 100,
        accumulation_window: float = 1e-6,
    ) -> None:
        self.index = index  # 1-based, as in the paper
        self.name = sensor_name(index)
        self.law = law
        self.trigger = law.name
        self.held = float(held)  # x_{i,s}: the value the controller holds
        self.max_silence = max_silence
        self.acc_events = accumulation_events
        self.acc_window = accumulation_window
        self.now = -math.inf
        self.seg: Segment | None = None
        self.candidate = math.inf
        self.times: list[float] = []
        self._halt: str | None = None
        # After a transmission at t the next search is postponed to the next step: the
        # candidate is then only its lower bound, and _deferred the t it is searched for.
        # Why: the transmission changes u, so a new segment comes, at t itself on an ideal
        # link, and the search on the old one would be thrown away (one of the five
        # searches per transmission). The result is the same: see ``step``.
        self._deferred: float | None = None

    @property
    def w(self) -> float:
        """w_i in force (the law's; the controller may raise it, Theorem 3)."""
        return self.law.w

    @property
    def T(self) -> float:
        """T_i in force: the law's minimum inter-event time (0 for a law without dwell)."""
        return self.law.T

    # -- the Role protocol -------------------------------------------------
    @property
    def transmission_count(self) -> int:
        """Number of transmissions so far."""
        return len(self.times)

    def next_time(self) -> float:
        """The next transmission instant: the law's next event on the held segment or, if
        sooner, t_last + ``max_silence``; inf if neither. Right after a transmission it is
        only a lower bound (the law's search start) until the next step searches."""
        return self.candidate

    def halted(self) -> str | None:
        """Why the sensor stopped (the accumulation guard tripped), or None while it runs."""
        return self._halt

    def step(self, t: float, inbox: list[Envelope]) -> list[Out]:
        """Take the inbox at t (``segment``: a new x(t); ``params``: the controller's push,
        passed to the law), search again where needed, and transmit x_i(t) if that next
        instant is <= t or the controller asked for a sample; returns the ``tx`` messages
        and their observations."""
        self.now = t
        changed = False
        sample = False  # the controller asked for a sample now (synchronous re-sampling)
        for env in inbox:
            if env.kind == "segment":
                self.seg = env.body["segment"]
                changed = True
            elif env.kind == "params":
                sample = self.law.on_params(t, env.body) or sample
                changed = True
        if changed:
            self._deferred = None
        elif self._deferred is not None:
            # Nothing new since the last transmission: its postponed search, exactly as it
            # would have run at the end of that step (the state is the same, now too).
            self.now = self._deferred
            self._deferred = None
            self._recompute()
            self.now = t
        # Granted at its own candidate with nothing new: searching again from t would
        # return t itself (the condition holds there), so the search is skipped.
        if changed or self.candidate != t:
            self._recompute()
        return self._act(t, sample)

    def _act(self, t: float, sample: bool) -> list[Out]:
        """The end of a step at t, the candidate computed: transmit if it is due (or the
        controller asked for a sample), else nothing."""
        if self.seg is not None and self._halt is None:
            if self.candidate <= t:
                out = self._transmit(t)
                self._postpone()
                return out
            if sample and self.times[-1:] != [t]:  # what it sent at t is fresh already
                out = self._transmit(t, sample=True)
                self._recompute()
                return out
        return []

    def finish(self, t_end: float) -> list[Out]:
        """Nothing to flush at the end of a run (no messages)."""
        return []

    def report(self) -> dict[str, Any]:
        """``times``: the transmission instants t_j (s)."""
        # The summary takes w_i and T_i from the design (the same in every process).
        return {"times": list(self.times)}

    # -- stepping ahead (``RoleRunner.propose``) ------------------------------
    # Everything ``step`` changes, the law's state included. A step transmits at most
    # once, so the list of transmission times is kept as its length and last entry.
    _STATE = ("now", "seg", "candidate", "held", "_halt", "_deferred")

    def snapshot(self) -> tuple[Any, ...]:
        """Everything :meth:`step` changes (the law's state too), for ``RoleRunner.propose``."""
        state = tuple(getattr(self, a) for a in self._STATE)
        return state, self.law.snapshot(), len(self.times), self.times[-1:]

    def restore(self, snap: tuple[Any, ...]) -> None:
        """Undo the steps since :meth:`snapshot` took ``snap``."""
        state, law, n, last = snap
        for a, v in zip(self._STATE, state, strict=True):
            setattr(self, a, v)
        self.law.restore(law)
        del self.times[n:]
        if len(self.times) < n:  # the step being restored had transmitted
            self.times.extend(last)

    # -- transmitting --------------------------------------------------------
    def _transmit(self, t: float, sample: bool = False) -> list[Out]:
        assert self.seg is not None
        # past the segment's end (late in real time) the last sensed value stands
        value = self.seg.value(self.seg.comps.index(self.index - 1), min(t, self.seg.t1))
        self.held = value
        self.law.on_transmit(t, value)
        self.times.append(t)
        n = self.acc_events
        if len(self.times) >= n and self.times[-1] - self.times[-n] < self.acc_window:
            self._halt = (
                f"sensor {self.index}: {n} transmissions within "
                f"{self.times[-1] - self.times[-n]:.3g} s ending at t = {t:.9f} s; the trigger "
                "without dwell time accumulates events (Remark 1), run stopped"
            )
        body: dict[str, Any] = {"index": self.index, "value": value, "t": t}
        if sample:
            body["sample"] = True
        return [
            Out("tx", "controller", body),
            Out("obs", "", {"kind": "tx", "sensor": self.index, "t": t, "value": value}),
        ]

    def _recompute(self) -> None:
        self.candidate = self._candidate()

    def _postpone(self) -> None:
        """Right after a transmission: the candidate as a lower bound, its search left to
        the next step (see ``_deferred``); a clocked or halted sensor computes it now."""
        if self.law.clocked or self._halt is not None or self.seg is None:
            self._recompute()
            return
        self._deferred = self.now
        # the search's result is inf or >= its start, and then min'ed with the silence term
        self.candidate = self._bounded(self.law.search_start(self.seg, self.now))

    def _candidate(self) -> float:
        if self.seg is None or self._halt is not None:
            return math.inf
        cand = self.law.next_event(self.seg, self.held, self.now)
        return cand if self.law.clocked else self._bounded(cand)

    def _bounded(self, cand: float) -> float:
        """The candidate: ``cand`` or, if sooner, the end of the longest allowed silence."""
        if self.max_silence is not None:
            cand = min(cand, max(self.now, self.law.t_last + self.max_silence))
        return cand


def step_together(sensors: list[SensorLogic], t: float, segs: list[Segment]) -> list[list[Out]]:
    """``[s.step(t, [a "segment" message carrying seg]) for s, seg in zip(sensors, segs)]``:
    the same steps, outputs and states, with the level searches of all the sensors whose
    segment is a row of one segment (the plant's new one, cut by ``Segment.component``)
    run in one compiled call (``segments.level_crossings``).

    Why: the plant's new segment reaches every sensor in the same superstep, and per
    search the dispatch from Python (the law's call chain, numba's argument checks) cost
    more than the compiled search itself. ``simulate``'s lean loop calls this there; the
    role processes step one by one. A sensor whose law is not a level search
    (``SensorTrigger.level_search`` False, or clocked), which is halted, whose search starts
    past the segment's end, or whose search the compiled kernel leaves to a fallback,
    searches alone exactly as its ``step`` would; so does every one when the compiled
    search is not in force."""
    whole: Segment | None = None
    queries: list[float] = []  # (row, held, w2, start, end) per batched search, flat
    batched: list[SensorLogic] = []
    for s, seg in zip(sensors, segs, strict=True):
        # ``step``'s handling of a segment message, nothing else in the inbox
        s.now = t
        s.seg = seg
        s._deferred = None
        law = s.law
        src = seg.source()
        if (law.level_search and src is not None and s._halt is None and not law.clocked
                and (whole is None or src[0] is whole) and seg.comps == (s.index - 1,)):
            query = law.level_query(seg, t)
            if query is not None:
                w2, start = query
                end = seg.t0 + seg.h
                if start <= end:  # else level_event's rule past the end (and not NaN)
                    whole = src[0]
                    queries += (src[1], s.held, w2, start, end)
                    batched.append(s)
                    continue
        s._recompute()
    answers = level_crossings(whole, queries) if whole is not None else None
    if answers is None:
        for s in batched:
            s._recompute()
    else:
        inf = math.inf
        for s, (status, root, _, _) in zip(batched, answers, strict=True):
            if status == 0.0:  # compiled_search.FOUND: level_event's root
                s.candidate = s._bounded(root)
            elif status == 1.0:  # NONE: level_event's inf
                s.candidate = s._bounded(inf)
            else:  # a fallback: the search alone takes it
                s._recompute()
    # ``_act`` does nothing unless the candidate is due (no sample was asked for)
    return [s._act(t, False) if s.candidate <= t else [] for s in sensors]

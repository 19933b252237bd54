"""The trigger interface: a sensor's transmission law as a small pure object, and the
controller-side hooks some laws need.

A sensor role (:class:`sensors.logic.SensorLogic`) owns what every law shares: the
sensing segment x(t) it holds, the value x_{i,s} the controller holds, the list of its
transmission instants, the longest allowed silence and the accumulation guard. What
differs between laws is a :class:`SensorTrigger`:

* its **state** (dwell, thresholds, a clock tick, a dynamic variable, ...): the
  instance's attributes, copied by :meth:`SensorTrigger.snapshot` so that a sensor can
  compute a step ahead and take it back (``RoleRunner.propose``);
* :meth:`~SensorTrigger.next_event`: on the segment it holds, the first instant
  t >= now at which it transmits (inf if none on this segment);
* :meth:`~SensorTrigger.on_transmit`: it has just sent x_i(t);
* :meth:`~SensorTrigger.on_params`: the controller pushed a message down the
  controller-to-sensors link (the paper's parameter update, thresholds of another law,
  or a request to sample now: synchronous re-sampling).

Laws never see a clock or a socket, so the same object runs in ``simulate``, in a
virtual-time ``run`` (bit for bit) and in real time.

The controller side is a :class:`ControllerTrigger` (optional): told of every reception,
it may push thresholds to the sensors and ask some of them to sample at once.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any, ClassVar

import numpy as np

from dectrig_net.model.segments import Segment, first_crossing, first_level_crossing
from dectrig_net.model.systems import Vector


@dataclass(frozen=True)
class SensorContext:
    """What a sensor's law is built from (the same in every process of a run).

    ``w`` and ``T`` are sensor i's design values w_i and T_i (Theorem 4); ``period`` is
    ``run.period`` or, unset, min_j T_j; ``params`` the scenario's ``[trigger]`` table
    (validated by the scenario loader for the built-in laws)."""

    index: int  # 1-based, as in the paper
    n: int
    w: float
    T: float
    period: float
    duration: float
    params: Mapping[str, Any] = field(default_factory=dict)
    w_all: tuple[float, ...] = ()  # every sensor's w_j (the design is known everywhere)
    x0: tuple[float, ...] = ()  # the initial state (for laws whose defaults scale with it)

    @property
    def w_min2(self) -> float:
        """min_j w_j^2 over every sensor (this one's alone if ``w_all`` is empty)."""
        return min(v * v for v in (self.w_all or (self.w,)))

    def per_sensor(self, key: str, default: float | None = None) -> float:
        """This sensor's entry of the list ``params[key]`` (one value per sensor)."""
        value = self.params.get(key)
        if value is None:
            if default is None:
                raise KeyError(f"trigger.{key}")
            return float(default)
        return float(value[self.index - 1])  # type: ignore[index]


class SensorTrigger:
    """The sensor-side law of a trigger (base class; subclasses are the built-in laws
    and user triggers, ``run.trigger = "python"``).

    Class attributes say what the law needs from the rest of the testbed:

    ``sensing``
        ``"own"``: the plant sends the sensor its own component x_i(t);
        ``"full"``: every component (an oracle, as the centralized trigger).
    ``clocked``
        True: the law transmits only on a grid of instants (periodic, PETC): no
        ``run.max_silence`` bound, and its next instant is computed at once after a
        transmission instead of in the next step.
    ``dwell``
        True: the design's T_i is the law's guaranteed minimum inter-event time (the
        summary's ``T``); False: the law has none (the summary says 0).

    ``t_last`` is the last transmission instant (before the first, the law's t_0);
    ``run.max_silence`` counts from it.
    """

    name: ClassVar[str] = ""
    sensing: ClassVar[str] = "own"
    clocked: ClassVar[bool] = False
    dwell: ClassVar[bool] = True

    def __init__(self, ctx: SensorContext) -> None:
        self.index = ctx.index
        self.k = ctx.index - 1  # the component's row in a full-state segment
        self.w = float(ctx.w)
        self.T = float(ctx.T) if self.dwell else 0.0
        # t_0 = -T_i lets the sensor transmit at t = 0 if its condition holds.
        self.t_last = -self.T

    # -- the law ------------------------------------------------------------------
    def search_start(self, seg: Segment, now: float) -> float:
        """A lower bound of :meth:`next_event` (where its search begins): right after a
        transmission the sensor reports it as its next time and searches only if granted
        there with nothing new. Default: ``max(now, t0)``."""
        return max(now, seg.t0)

    def __init_subclass__(cls, **kwargs: Any) -> None:
        """Set ``level_search``: True only where :meth:`next_event` is the very method
        written beside the class's :meth:`level_query` (a subclass that overrides
        ``next_event`` alone, as ``Dynamic`` and ``Mixed`` do, searches its own condition)."""
        super().__init_subclass__(**kwargs)
        owner = next(k for k in cls.__mro__ if "level_query" in k.__dict__)
        cls.level_search = owner is not SensorTrigger and cls.next_event is owner.next_event

    # True: next_event(seg, held, now) is level_event(seg, index, held, *level_query(seg,
    # now)), set per class by __init_subclass__
    level_search: ClassVar[bool] = False

    def level_query(self, seg: Segment, now: float) -> tuple[float, float] | None:
        """(w2, start) when :meth:`next_event` is exactly
        ``level_event(seg, self.index, held, w2, start)`` (the paper's level condition
        |x_{i,s} - x_i(t)| >= w_i |x_i(t)| from ``start`` on: ``level_search``), so that
        a caller may run that search itself, several sensors' in one compiled call
        (``sensors.logic.step_together``); None (this default) for any other law."""
        return None

    def next_event(self, seg: Segment, held: float, now: float) -> float:
        """The first t >= now at which the sensor transmits, x(t) being ``seg`` and
        ``held`` the value the controller holds; inf if none before ``seg.t1``. ``now``
        may lie beyond ``seg.t1`` (late in real time): the last sensed value stands."""
        raise NotImplementedError

    def on_transmit(self, t: float, value: float) -> None:
        """The sensor sent ``value`` = x_i(t) at t."""
        self.t_last = t

    def on_params(self, t: float, body: Mapping[str, Any]) -> bool:
        """The controller's message (``w``, ``T``, ``V_s`` and whatever its
        :class:`ControllerTrigger` adds) arrived at t. Returns True to transmit at t
        whatever the condition (a request to sample: synchronous re-sampling). The
        default takes the paper's update: w_i and T_i (Theorem 3)."""
        self.w = float(body["w"][self.index - 1])
        if self.dwell:
            self.T = float(body["T"][self.index - 1])
        return bool(body.get("sample", False))

    # -- stepping ahead -----------------------------------------------------------
    def snapshot(self) -> dict[str, Any]:
        """The law's state: a shallow copy of its attributes (so attributes are values:
        reassign them, never change a list in place, or override both methods)."""
        return self.__dict__.copy()

    def restore(self, snap: dict[str, Any]) -> None:
        """Put back the state ``snap`` taken by :meth:`snapshot` (replaces every attribute)."""
        self.__dict__.clear()
        self.__dict__.update(snap)


def own_component(seg: Segment, index: int) -> int:
    """Row of component ``index`` (1-based) in ``seg``."""
    return seg.comps.index(index - 1)


def level_event(seg: Segment, index: int, held: float, w2: float, start: float) -> float:
    """The first t >= start on ``seg`` with (held - x_i(t))^2 >= w2 x_i(t)^2, inf if none.

    Past the segment's end (late in real time) the last sensed value stands for the
    present (a polynomial read beyond its interval is garbage): ``start`` if the
    condition holds at ``seg.t1``, inf otherwise."""
    k = seg.comps.index(index - 1)

    def g(ts: Vector) -> Vector:
        xi = seg(ts)[k]
        return (held - xi) ** 2 - w2 * xi * xi

    end = seg.t0 + seg.h  # seg.t1, without the property's call (a run's hot path)
    if start > end:
        return start if float(g(np.array([end]))[0]) >= 0.0 else math.inf
    # The same search as first_crossing specialised to one component: a run's hot path.
    root = first_level_crossing(seg, k, held, w2, start, end, g)
    return math.inf if root is None else root


def function_event(seg: Segment, g: Any, start: float) -> float:
    """The first t >= start on ``seg`` with g(t) >= 0 (``g`` vectorised), inf if none;
    past the segment's end, ``start`` if g(seg.t1) >= 0."""
    end = seg.t0 + seg.h  # seg.t1, without the property's call (a run's hot path)
    if start > end:
        return start if float(g(np.array([end]))[0]) >= 0.0 else math.inf
    root = first_crossing(g, start, end)
    return math.inf if root is None else root


def after(t_last: float, now: float, t0: float) -> float:
    """max(now, t0, t_last), strictly after t_last: a law without dwell may transmit
    again as soon as its condition holds, but not twice at one instant."""
    start = max(now, t0, t_last)
    if start <= t_last:
        start = math.nextafter(t_last, math.inf)
    return start


# -- the controller side ---------------------------------------------------------------


@dataclass(frozen=True)
class Push:
    """What a :class:`ControllerTrigger` sends down: ``extra`` goes in the body of the
    message to every sensor (beside ``w``, ``T`` and ``V_s``); the sensors in ``sample``
    (1-based) are asked to transmit at once."""

    extra: Mapping[str, Any] = field(default_factory=dict)
    sample: frozenset[int] = frozenset()


class ControllerTrigger:
    """The controller-side part of a law (optional; base class, does nothing).

    The controller calls :meth:`on_reception` after every transmission it takes (``x_s``
    already holds the new value, ``body`` is the transmission's body: ``sample`` is True
    when it answered a request) and :meth:`on_time` at :meth:`next_time`. Either may
    return a :class:`Push`."""

    def next_time(self) -> float:
        """The next instant at which the controller calls :meth:`on_time` (default inf: never)."""
        return math.inf

    def on_reception(
        self, t: float, index: int, x_s: Vector, body: Mapping[str, Any]
    ) -> Push | None:
        """Called after the controller took sensor ``index``'s (1-based) transmission at t;
        return a :class:`Push` to send thresholds or sample requests, or None (the default)."""
        return None

    def on_time(self, t: float, x_s: Vector) -> Push | None:
        """Called at :meth:`next_time` with the held state ``x_s``; a :class:`Push` or None."""
        return None

    def report(self) -> dict[str, Any]:
        """Extra results for the controller's report."""
        return {}

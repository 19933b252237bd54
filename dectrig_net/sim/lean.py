"""The lean superstep loop of ``simulate``: the coordinator's supersteps and the runners'
delivery, without the bookkeeping that only the networked run needs.

:class:`~dectrig_net.kernel.protocol.Coordinator` and
:class:`~dectrig_net.kernel.protocol.RoleRunner` are written for processes that talk
over a network: each answer is a ``Done`` (counts and earliest delivery per receiver),
the coordinator keeps expected counts and per-role dictionaries keyed by name, and the
runner summarises what it sent for the grant it may forward. In one process none of
that is needed; per superstep the in-process engine spent about as long on it as on the
roles themselves (``bench/bench_simulate.py --profile``). This loop keeps what decides
a result and nothing else:

* the superstep times: ``t = max(0, min_r min(next_r, pending_r))``, the active roles
  those with ``min(next_r, pending_r) <= t``, in the roles' order, as
  ``Coordinator.advance`` computes them (the same comparisons, so the same floats and
  the same ``rounds``), where ``pending_r`` is the earliest delivery among the messages
  role r holds (what the coordinator's ``_pending`` tracks from the answers);
* each active role is handed the messages due by t in the canonical order (delivery
  time, sender, sequence number), their bodies checked as ``RoleRunner.step`` does
  (refused ones counted in ``rejected``), and what it emits passes through the very
  ``Link`` objects of its runner (``Link.transmit``: each link draws its loss and
  jitter from its own seeded stream, in the order it carries messages, so any
  impairment is the same here as in the general path);
* no active role sees a message sent in its own superstep: one sent to a role still to
  step waits until every active role has stepped, any other arrives at once; the first
  role (in the roles' order) to halt fixes the end at that superstep's t;
* when the active roles are sensors each holding one new segment (the plant's answer to
  an input: one superstep in four on batch-reactor), they step at once
  (``sensors.logic.step_together``), their level searches in one compiled call: the same
  steps, since no role sees another's output of its superstep and a sensor's step
  touches only its own state.

It calls the role objects themselves (``plant/``, ``sensors/``, ``controller/``): the
float operations of a run are theirs, in the same order. What it does not cover is a
shared medium (``[network.medium]``), whose state machine lives in the controller's
runner and decides deliveries at the receiver: there ``simulate`` takes the general
path (:func:`covers`). ``tests/unit/sim/test_lean.py`` compares the two paths bit for
bit over random scenarios (trigger laws, links, sensor counts), the general path being
the reference.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from dectrig_net.kernel.protocol import Envelope, Out, RoleRunner, well_formed
from dectrig_net.model.segments import Segment
from dectrig_net.sim.prepare import Setup
from sensors.logic import SensorLogic, step_together

Observer = Callable[[str, list[Out]], None]

# Step the sensors the plant's new segment reaches all at once (``_fan_out``); False:
# one by one, as the general path does (``bench/bench_simulate.py`` measures both side
# by side; the results are the same either way).
TOGETHER = True


def covers(setup: Setup) -> bool:
    """Whether the lean loop runs ``setup``: every scenario without a shared medium (the
    medium decides deliveries in the controller's runner, which only the general path
    has). Links of any kind are covered: their draws are the senders' own streams."""
    return not setup.scenario.network.medium.shared


@dataclass
class LeanRun:
    """How a lean run ended: supersteps granted (the coordinator's ``rounds``), the first
    halt reason and its time (None if the run went to its duration)."""

    rounds: int
    halt: str | None
    halt_time: float | None


def run_lean(
    runners: dict[str, RoleRunner], names: list[str], duration: float,
    observer: Observer | None,
) -> LeanRun:
    """Run the roles of ``runners`` (in the order ``names``) from t = 0 to ``duration``
    or the first halt, as the coordinator and the runners would (see the module's
    docstring); leaves each runner's ``rejected`` count and links' statistics as the
    general path does. No runner may have a shared medium (:func:`covers`)."""
    n_roles = len(names)
    index = {name: i for i, name in enumerate(names)}
    runs = [runners[name] for name in names]
    assert all(r.medium is None for r in runs), "a shared medium needs the general path"
    roles = [r.role for r in runs]
    sensing = [isinstance(role, SensorLogic) for role in roles]
    fan_out = TOGETHER
    steps = [role.step for role in roles]
    next_times = [role.next_time for role in roles]
    halteds = [role.halted for role in roles]
    links = [r.links for r in runs]
    observed = [r.observed for r in runs]
    # per sender and receiver: [receiver's index, the link or None (sensing), next seq]
    routes: list[dict[str, list[Any]]] = [{} for _ in names]
    rejected = [0] * n_roles
    inf = math.inf
    nxt = [-inf] * n_roles  # everyone takes part in the first step at t = 0
    pend = [inf] * n_roles  # earliest delivery among the messages each role holds
    boxes: list[list[Envelope]] = [[] for _ in names]
    # min(next, pending) per role, as the coordinator compares them: -inf at first
    due = [-inf] * n_roles
    # True for an active role of the current superstep that has not stepped yet: what is
    # sent to it waits (in ``held``) until every active role has stepped
    waiting = [False] * n_roles
    held: list[tuple[int, Envelope]] = []
    order_key = Envelope.order_key
    rounds = 0
    t_prev = 0.0
    halt: str | None = None
    halt_time: float | None = None
    span = range(n_roles)
    watching = observer is not None  # observations are collected only for an observer
    while halt is None:
        # Coordinator.advance: t = max(0, min over the roles of min(next, pending)). The
        # builtin min returns the first of the smallest as the coordinator's loop does;
        # they differ only on a NaN in first place, which the loop ignores (then it runs).
        t = smallest = min(due)
        if t != t:
            t = inf
            for d in due:
                if d < t:
                    t = d
        if not t > 0.0:
            t = t if t == 0.0 else 0.0
        if t > duration:
            break
        if t < t_prev:
            raise RuntimeError(f"time would go backwards: {t} < {t_prev}")
        t_prev = t
        rounds += 1
        if t is smallest and due.count(t) == 1:
            # the usual case: t is the smallest due time itself (no NaN ahead, not raised
            # to 0), so the roles due by t are those due at t, and one role is
            active = [due.index(t)]
        else:
            active = [i for i in span if due[i] <= t]
        together = None
        if len(active) > 1:
            for i in active:
                waiting[i] = True
            if fan_out:
                together = _fan_out(active, boxes, sensing, roles, t)
        for i in active:
            waiting[i] = False
            # RoleRunner.step: the messages due by t, in the canonical order, checked.
            box = boxes[i]
            valid: list[Envelope] = []  # a new list: the role never holds its inbox's list
            if together is not None:  # stepped already, all at once (``_fan_out``)
                outs = together[i]
            elif box:
                if len(box) == 1:
                    if box[0].deliver <= t:  # the usual case: that message, due now
                        valid = box
                        box = boxes[i] = []
                else:
                    ready = [e for e in box if e.deliver <= t]
                    if len(ready) == len(box):
                        box = boxes[i] = []
                    elif ready:
                        box = boxes[i] = [e for e in box if e.deliver > t]
                    if len(ready) > 1:
                        ready.sort(key=order_key)
                    valid = ready
                if not all(map(well_formed, valid)):  # rare: keep the others, count the refused
                    valid = _checked(valid, rejected, i)
                outs = steps[i](t, valid)
            else:
                outs = steps[i](t, valid)
            # What it still holds is all due later (what it is sent now comes below).
            p = pend[i] = min([e.deliver for e in box]) if box else inf
            a = nxt[i] = next_times[i]()
            due[i] = p if p < a else a
            reason = halteds[i]()
            if reason is not None and halt is None:
                halt, halt_time = reason, t
            if not outs:
                continue
            # RoleRunner.route without a medium: the links decide delivery or loss. A
            # message arrives at once (Coordinator.done's pending, the receiver's inbox)
            # unless its receiver is still to step in this superstep.
            obs: list[Out] = []
            name, to, seen = names[i], routes[i], observed[i]
            for o in outs:
                kind = o.kind
                if kind == "obs":
                    if watching:
                        obs.append(o)
                    continue
                dst = o.dst
                route = to.get(dst)
                if route is None:  # first message to dst: its index, its link, seq 0
                    route = to[dst] = [index[dst], links[i].get(dst), 0]
                j, link, seq = route
                deliver = t if link is None else link.transmit(t)
                if deliver is None:
                    if seen:
                        obs.append(Out("obs", "", {"kind": "drop", "link": link.name,
                                                   "t": t}))
                    continue
                route[2] = seq + 1
                env = Envelope(kind, name, dst, seq, t, deliver, o.body)
                if waiting[j]:
                    held.append((j, env))
                else:
                    boxes[j].append(env)
                    if deliver < pend[j]:
                        pend[j] = deliver
                        a = nxt[j]
                        due[j] = deliver if deliver < a else a
                if link is not None and seen:
                    obs.append(Out("obs", "", {"kind": "latency", "link": link.name,
                                               "t": t, "latency": deliver - t}))
            if obs:  # (only collected for an observer)
                observer(name, obs)  # type: ignore[misc]
        if held:  # every active role has stepped: what waited for that arrives now
            for j, env in held:
                boxes[j].append(env)
                d = env.deliver
                if d < pend[j]:
                    pend[j] = d
                    a = nxt[j]
                    due[j] = d if d < a else a
            held = []
    for i, r in enumerate(runs):
        r.rejected += rejected[i]
    return LeanRun(rounds, halt, halt_time)


def _fan_out(active: list[int], boxes: list[list[Envelope]], sensing: list[bool],
             roles: list[Any], t: float) -> dict[int, list[Out]] | None:
    """The plant's new segment reaching the sensors: if every active role is a sensor whose
    inbox holds one message, a segment due by t, they step here at once
    (``sensors.logic.step_together``: their searches in one compiled call), their boxes
    emptied, and this returns each one's outputs; else None (nothing done). The same
    steps as one by one: in a superstep no role sees another's output of that superstep,
    and a sensor's step touches only its own state."""
    segs: list[Segment] = []
    for i in active:
        box = boxes[i]
        if not sensing[i] or len(box) != 1:
            return None
        env = box[0]
        seg = env.body.get("segment") if env.kind == "segment" else None
        # what ``well_formed`` accepts without a check, due by t
        if not isinstance(seg, Segment) or not env.deliver <= t:
            return None
        segs.append(seg)
    sensors = [roles[i] for i in active]
    outs = step_together(sensors, t, segs)
    for i in active:
        boxes[i] = []
    return dict(zip(active, outs, strict=True))


def _checked(ready: list[Envelope], rejected: list[int], i: int) -> list[Envelope]:
    """The messages of ``ready`` that are ``well_formed``, in order; each
    refused one counted in ``rejected[i]`` (``RoleRunner.step``'s rule)."""
    valid = [env for env in ready if well_formed(env)]
    rejected[i] += len(ready) - len(valid)
    return valid

"""Role processes and the supervisor over zenoh.

A role process wraps one :class:`RoleRunner` around a :class:`Bus`:

* virtual clock: it acts only on grants from the supervisor's coordinator
  (see ``protocol``), after it holds every message sent to it so far;
* real-time clock: it acts when the scaled wall clock reaches its next event;
  a message takes effect when it really arrives plus its emulated latency.

Keys inside the run's namespace::

    net/<role>          network messages to a role (envelopes)
    clock/grant/<role>  supervisor -> an active role: a superstep
    clock/done          roles -> supervisor: its result
    ctl/prepare, ctl/ready, ctl/start, ctl/finish, ctl/abort, ctl/halt
    report/<role>       a role's final results
    telemetry/<role>    observations for the logger
    status/<role>       progress heartbeats (real time)
    alive/<role>        liveliness tokens
"""

from __future__ import annotations

import math
import signal
import time
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from typing import Any

from dectrig_net.console import say
from dectrig_net.engine import runner_report, summarize
from dectrig_net.protocol import (
    Coordinator,
    Done,
    Envelope,
    Grant,
    Out,
    RoleRunner,
    finite,
    validate_body,
)
from dectrig_net.roles import (
    C2P_LINK,
    Setup,
    c2s_link,
    make_runner,
    role_names,
    s2c_link,
    sensor_name,
)
from dectrig_net.segments import Segment
from dectrig_net.stats import DelayHistogram
from dectrig_net.transport import (
    MAX_PAYLOAD,
    Bus,
    Inbound,
    TransportError,
    decode,
    finite_or_none,
    run_key,
)

START_TIMEOUT = 60.0  # a role waits this long for the supervisor's start
# zenoh's own transport lease: a process that stops answering (hung, SIGSTOP) is dropped
# by its peers after this long, which removes its liveliness token.
DEFAULT_LEASE = 10.0
STEP_TIMEOUT = 30.0  # a missing message or answer within one superstep is a fault
ROLE_WAIT = 15.0  # the supervisor waits this long for every role's liveliness
LOGGER_WAIT = 60.0  # the logger may still be writing when the roles are done


class RunAborted(RuntimeError):
    pass


class RoleLost(RunAborted):
    """A role's liveliness token vanished (crash, kill, hang past the lease)."""

    def __init__(self, role: str, t: float, message: str) -> None:
        super().__init__(message)
        self.role = role
        self.t = t


def step_timeout(lease: float) -> float:
    """Waiting for an answer is a fault only well after zenoh's lease would have shown a
    hung peer: the timeout is a backstop, the lease is the detector."""
    return max(3.0 * lease, 5.0)


# Who may send what to whom on net/<dst> (kinds as in the role logic).
def _allowed(src: str, dst: str, kind: str) -> bool:
    if dst == "plant":
        return src == "controller" and kind == "u"
    if dst == "controller":
        return src.startswith("sensor/") and kind == "tx"
    if dst.startswith("sensor/"):
        return (src, kind) in (("plant", "segment"), ("controller", "params"))
    return False


def _count(x: Any) -> bool:
    return isinstance(x, int) and not isinstance(x, bool) and 0 <= x < 1 << 62


def parse_control(payload: bytes, key: str) -> dict[str, Any] | None:
    """A control message of this run (carries its key), or None for anything else."""
    if len(payload) > MAX_PAYLOAD:
        return None
    try:
        o = decode(payload)
    except ValueError:
        return None
    if not isinstance(o, dict) or o.get("k") != key:
        return None
    return o


def install_signal_handlers() -> None:
    """SIGTERM/SIGINT become SystemExit so ``finally`` closes the zenoh session."""

    def handler(signum: int, _frame: Any) -> None:
        raise SystemExit(128 + signum)

    signal.signal(signal.SIGTERM, handler)
    signal.signal(signal.SIGINT, handler)


def _inf(x: float | None) -> float:
    return math.inf if x is None else float(x)


def _segment_to_wire(env: Envelope) -> Envelope:
    """Roles pass Segment objects; on the wire a segment travels as Segment.to_wire()."""
    seg = env.body.get("segment")
    if not isinstance(seg, Segment):
        return env
    return replace(env, body={**env.body, "segment": seg.to_wire()})


def _segment_from_wire(env: Envelope) -> Envelope:
    """The inverse at reception (a bad segment raises ValueError, TypeError or KeyError)."""
    if env.kind != "segment":
        return env
    return replace(env, body={**env.body, "segment": Segment.from_wire(env.body["segment"])})


def done_to_wire(d: Done) -> dict[str, Any]:
    return {
        "name": d.name,
        "step": d.step,
        "next_time": finite_or_none(d.next_time),
        "pending_min": finite_or_none(d.pending_min),
        "sent": {k: [c, finite_or_none(t)] for k, (c, t) in d.sent.items()},
        "halt": d.halt,
        "tx": d.transmissions,
    }


def done_from_wire(o: dict[str, Any]) -> Done:
    return Done(
        str(o["name"]),
        int(o["step"]),
        _inf(o["next_time"]),
        _inf(o["pending_min"]),
        {str(k): (int(v[0]), _inf(v[1])) for k, v in o["sent"].items()},
        o.get("halt"),
        int(o.get("tx", 0)),
    )


@dataclass
class RoleNode:
    setup: Setup
    name: str
    bus: Bus
    runner: RoleRunner = field(init=False)
    malformed: int = 0
    obs_sent: int = 0
    # link -> its measured wall latencies (real time), in bounded memory
    transport: dict[str, DelayHistogram] = field(default_factory=dict)
    early: list[Inbound] = field(default_factory=list)  # received before the start
    # Real time only, in wall seconds: ideal trigger instant -> the send really done
    # (sensors), and a sensor's send -> the input applied (plant).
    delays: dict[str, DelayHistogram] = field(default_factory=dict)
    key: str = ""  # the run's key: messages without it are foreign (counted, ignored)
    lease: float = DEFAULT_LEASE
    # src -> (lowest seq not yet seen, seqs seen above it): rejects replays and duplicates
    _seen: dict[str, tuple[int, set[int]]] = field(default_factory=dict)
    # src -> number of its messages that count: a sensor dropped after a crash is cut off
    # after what the coordinator acknowledged, whatever else it published before dying
    _cut: dict[str, int] = field(default_factory=dict)
    _last_grant: tuple[int, float] = (0, -math.inf)

    def __post_init__(self) -> None:
        self.runner = make_runner(self.setup, self.name)
        self.bus.subscribe(f"net/{self.name}")
        self.bus.subscribe(f"clock/grant/{self.name}")
        self.bus.subscribe("ctl/*")
        # Publishers exist before the token so that the supervisor's readiness
        # check can see them matched: zenoh drops a put that has no known subscriber.
        self.out_keys = [f"net/{d}" for d in self._destinations()]
        self.control_keys = ["clock/done", f"report/{self.name}"]
        for key in [*self.out_keys, *self.control_keys, f"telemetry/{self.name}", "ctl/ready"]:
            self.bus.declare(key)
        # The supervisor's token going away (killed launcher, lost router) ends the role.
        self.bus.watch_liveliness("alive/supervisor")
        self.bus.token(f"alive/{self.name}")

    def _destinations(self) -> list[str]:
        n = self.setup.n
        sensors = [sensor_name(i) for i in range(1, n + 1)]
        return {"plant": sensors, "controller": ["plant", *sensors]}.get(self.name, ["controller"])

    def _ready(self, with_logger: bool) -> bool:
        keys = [*self.out_keys, *self.control_keys, "ctl/ready"]
        if with_logger:
            keys.append(f"telemetry/{self.name}")
        return all(self.bus.matched(k) for k in keys)

    # -- message handling --------------------------------------------------
    def _fresh(self, src: str, seq: int) -> bool:
        """Each sender's sequence numbers are used once; a sender's stream arrives almost
        in order (one publisher), so a small window above the lowest gap suffices."""
        base, ahead = self._seen.get(src, (0, set()))
        if seq < base or seq in ahead or seq >= base + 4096:
            return False
        ahead.add(seq)
        while base in ahead:
            ahead.discard(base)
            base += 1
        self._seen[src] = (base, ahead)
        return True

    def _net(self, msg: Inbound, realtime: tuple[float, float] | None) -> None:
        o = parse_control(msg.payload, self.key)
        try:
            if o is None:
                raise ValueError("foreign or undecodable")
            env = _segment_from_wire(Envelope.from_wire(o))
            if env.dst != self.name or not _allowed(env.src, env.dst, env.kind):
                raise ValueError("misaddressed")
            if not (0.0 <= env.sent <= env.deliver) or env.seq < 0:
                raise ValueError("bad times")
            if env.kind == "tx" and env.body.get("index") != int(env.src.split("/")[1]):
                raise ValueError("a sensor speaks only for itself")
            validate_body(env)  # here, not only at delivery: a bad one must not be counted
        except (ValueError, TypeError, KeyError, IndexError):
            self.malformed += 1
            return
        if env.seq >= self._cut.get(env.src, 1 << 62):
            return  # sent by a dropped role after its last acknowledged step: void
        if not self._fresh(env.src, env.seq):
            self.malformed += 1
            return
        if realtime is not None:
            wall0, speed = realtime
            arrival = (msg.arrival - wall0) * speed
            link = self._link_in(env)
            if link:
                self.transport.setdefault(link, DelayHistogram()).add((arrival - env.sent) / speed)
            env = Envelope(
                env.kind,
                env.src,
                env.dst,
                env.seq,
                env.sent,
                arrival + (env.deliver - env.sent),
                env.body,
            )
        self.runner.receive(env)

    def _link_in(self, env: Envelope) -> str | None:
        if env.kind == "tx":
            return s2c_link(int(env.src.split("/")[-1]))
        if env.kind == "u":
            return C2P_LINK
        if env.kind == "params":
            return c2s_link(int(self.name.split("/")[-1]))
        return None

    def _publish(self, sent: list[Envelope], obs: list[Out]) -> None:
        for env in sent:
            self.bus.publish(f"net/{env.dst}", {**_segment_to_wire(env).to_wire(), "k": self.key})
        if obs:
            self.obs_sent += len(obs)
            self.bus.publish(
                f"telemetry/{self.name}",
                {"role": self.name, "obs": [o.body for o in obs], "k": self.key},
            )

    def _control(self, msg: Inbound) -> dict[str, Any] | None:
        o = parse_control(msg.payload, self.key)
        if o is None:
            self.malformed += 1
        return o

    def _grant(self, o: dict[str, Any]) -> Grant | None:
        """A grant of this run, strictly: steps and times only move forward."""
        step, t, expected, drop = o.get("step"), o.get("t"), o.get("expected"), o.get("drop", {})
        last_step, last_t = self._last_grant
        if not (_count(step) and finite(t) and _count(expected) and isinstance(drop, dict)):
            return None
        if step <= last_step or t < last_t:
            return None
        if not all(isinstance(k, str) and _count(v) for k, v in drop.items()):
            return None
        self._last_grant = (step, float(t))
        for src, limit in drop.items():
            self._apply_cut(src, limit)
        return Grant(step, float(t), (self.name,), {self.name: expected})

    def _apply_cut(self, src: str, limit: int) -> None:
        if src in self._cut:
            return
        self._cut[src] = limit
        void = [e for e in self.runner.inbox if e.src == src and e.seq >= limit]
        if void:
            self.runner.inbox = [e for e in self.runner.inbox if not (e.src == src
                                                                      and e.seq >= limit)]
            self.runner.received -= len(void)

    # -- main loop ---------------------------------------------------------
    def serve(self) -> None:
        start = self._wait_start()
        if start.get("clock") == "realtime":
            self._serve_realtime(float(start["wall0"]), float(start["speed"]))
        else:
            self._serve_virtual()

    def _wait_start(self) -> dict[str, Any]:
        deadline = time.monotonic() + START_TIMEOUT
        while time.monotonic() < deadline:
            msg = self.bus.get(0.1)
            if msg is None:
                continue
            if msg.key.endswith("net/" + self.name) or "clock/grant/" in msg.key:
                # Callbacks of different keys may enqueue out of order: keep for later.
                self.early.append(msg)
            elif msg.key.endswith("ctl/prepare"):
                o = self._control(msg)
                if o is not None and self._ready(bool(o.get("logger"))):
                    self.bus.publish(
                        "ctl/ready",
                        {"role": self.name, "k": self.key, "scenario": self.setup.fingerprint},
                    )
            elif msg.key.endswith("ctl/start"):
                o = self._control(msg)
                if o is not None and (
                    o.get("clock") == "virtual"
                    or (o.get("clock") == "realtime" and finite(o.get("wall0"))
                        and finite(o.get("speed")) and o["speed"] > 0)
                ):
                    return o
            elif msg.key.endswith("ctl/abort"):
                self._abort(msg, "before start")
            elif msg.key == "@alive":
                self._supervisor_presence(msg)
        raise RunAborted(f"{self.name}: no start from the supervisor within {START_TIMEOUT:.0f} s")

    def _serve_virtual(self) -> None:
        pending: list[Grant] = []
        # Network messages not yet handed to the runner. A grant says how many messages
        # the role must hold (those sent in earlier supersteps); one sent by another role
        # in the *same* superstep may already have arrived, and taking it now would act
        # on it a microstep early, so the outcome would depend on arrival timing.
        held: list[Inbound] = []
        while True:
            wait = step_timeout(self.lease)
            msg = self.early.pop(0) if self.early else self.bus.get(wait)
            if msg is None:
                raise RunAborted(f"{self.name}: no message from the supervisor for {wait:.0f} s")
            key = msg.key
            if key.endswith("net/" + self.name):
                held.append(msg)
            elif key.endswith(f"clock/grant/{self.name}"):
                o = self._control(msg)
                grant = None if o is None else self._grant(o)
                if grant is not None:
                    pending.append(grant)
                elif o is not None:
                    self.malformed += 1
            elif key.endswith("ctl/finish"):
                o = self._control(msg)
                if o is not None and finite(o.get("t_end")):
                    self._finish(float(o["t_end"]))
                    return
            elif key.endswith("ctl/abort"):
                self._abort(msg)
            elif key == "@alive":
                self._supervisor_presence(msg)
            while pending:
                want = pending[0].expected[self.name]
                # Arrival order is send order here: every message of an earlier superstep
                # reached the router before the grant did, so the first ones are those.
                while self.runner.received < want and held:
                    self._net(held.pop(0), None)
                if self.runner.received < want:
                    break
                g = pending.pop(0)
                sent, obs, done = self.runner.step(g.t, g.step)
                self._publish(sent, obs)
                self.bus.publish("clock/done", {**done_to_wire(done), "k": self.key})

    def _serve_realtime(self, wall0: float, speed: float) -> None:
        duration = self.setup.duration
        rt = (wall0, speed)
        last_status = 0.0
        while True:
            now = (time.time() - wall0) * speed
            due = min(self.runner.role.next_time(), self.runner.pending_min())
            if now >= duration:
                self._finish(duration)
                self._linger()
                return
            if due <= now:
                ideal = self.runner.role.next_time()
                applied = [e for e in self.runner.inbox if e.kind == "u" and e.deliver <= now]
                sent, obs, done = self.runner.step(now)
                self._publish(sent, obs)
                self._note_delays(wall0, speed, ideal, now, sent, applied)
                if done.halt:
                    self.bus.publish(
                        "ctl/halt",
                        {"role": self.name, "reason": done.halt, "t": now, "k": self.key},
                    )
            wait = (min(due, duration) - now) / speed
            msg = self.bus.get(min(max(wait, 0.0), 0.05))
            while msg is not None:
                key = msg.key
                if key.endswith("net/" + self.name):
                    self._net(msg, rt)
                elif key.endswith("ctl/abort"):
                    self._abort(msg)
                elif key == "@alive":
                    self._supervisor_presence(msg)
                elif key.endswith("ctl/finish"):
                    o = self._control(msg)
                    if o is not None and finite(o.get("t_end")):
                        self._finish(min(float(o["t_end"]), now))
                        return
                msg = self.bus.get(0)
            if self.early:
                for m in self.early:
                    if m.key.endswith("net/" + self.name):
                        self._net(m, rt)
                self.early.clear()
            if time.monotonic() - last_status > 0.25:
                last_status = time.monotonic()
                self.bus.publish(
                    f"status/{self.name}",
                    {
                        "t": now,
                        "tx": int(getattr(self.runner.role, "transmission_count", 0)),
                        "lag": max(0.0, (time.time() - wall0) * speed - now),
                        "k": self.key,
                    },
                )

    def _note_delays(
        self,
        wall0: float,
        speed: float,
        ideal: float,
        now: float,
        sent: list[Envelope],
        applied: list[Envelope],
    ) -> None:
        """Real-time instrumentation: how late the network sends and the actuation are."""
        done = (time.time() - wall0) * speed  # plant time once the publications are out
        if ideal <= now and any(e.kind == "tx" for e in sent):
            self.delays.setdefault("send_delay", DelayHistogram()).add((done - ideal) / speed)
        for e in applied:
            t_tx = e.body.get("t_tx")
            if isinstance(t_tx, (int, float)) and math.isfinite(t_tx):
                self.delays.setdefault("actuation_delay", DelayHistogram()).add(
                    (done - t_tx) / speed
                )

    def _linger(self, timeout: float = 10.0) -> None:
        """Stay connected until the supervisor ends the run, so that leaving is not
        mistaken for a crash (real time: each role reaches the end on its own)."""
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            msg = self.bus.get(0.1)
            if msg is None:
                continue
            if msg.key == "@alive":
                if msg.payload.startswith(b"DELETE"):
                    return
            elif msg.key.endswith(("ctl/finish", "ctl/abort")) and self._control(msg):
                return

    def _supervisor_presence(self, msg: Inbound) -> None:
        if msg.payload.startswith(b"DELETE"):
            raise RunAborted("the supervisor is gone (launcher stopped or router lost)")

    def _abort(self, msg: Inbound, when: str = "") -> None:
        """Only the supervisor of this run can abort it; say why, as it told us."""
        o = self._control(msg)
        if o is None:
            return
        reason = o.get("reason")
        why = f": {reason}" if isinstance(reason, str) and reason else ""
        raise RunAborted(f"aborted by the supervisor{' ' + when if when else ''}{why}"[:500])

    def _finish(self, t_end: float) -> None:
        obs = self.runner.role.finish(t_end)
        self._publish([], obs)
        rep = runner_report(self.runner)
        rep["malformed"] = self.malformed
        rep["obs_sent"] = self.obs_sent
        if self.transport:
            rep["transport"] = {k: [h.mean, h.high] for k, h in self.transport.items()}
        if self.delays:
            rep["delays"] = {k: h.to_wire() for k, h in self.delays.items()}
        rep["k"] = self.key
        self.bus.publish(f"report/{self.name}", rep)


def run_role(
    setup: Setup, name: str, connect: str, run_id: str, lease: float = DEFAULT_LEASE
) -> int:
    """Entry point of ``dectrig plant|controller|sensor``."""
    install_signal_handlers()
    try:
        bus = Bus(connect, run_id, lease_ms=round(1000 * lease))
    except TransportError as exc:
        say(f"dectrig {name}: {exc}")
        return 1
    try:
        RoleNode(setup, name, bus, key=run_key(), lease=lease).serve()
        time.sleep(0.05)  # let the last publications leave before closing
        return 0
    except RunAborted as exc:
        say(f"dectrig {name}: {exc}")
        return 1
    finally:
        bus.close()


class Supervisor:
    """Drives a networked run: waits for the roles, runs the clock, collects the summary."""

    def __init__(
        self,
        setup: Setup,
        bus: Bus,
        *,
        clock: str = "virtual",
        speed: float = 1.0,
        progress: Any = None,
        on_fault: str = "stop",
        lease: float = DEFAULT_LEASE,
        key: str = "",
        diagnose: Callable[[str], dict[str, str]] | None = None,
    ) -> None:
        self.setup = setup
        self.bus = bus
        self.clock = clock
        self.speed = speed
        self.names = role_names(setup.n)
        self.progress = progress
        self.on_fault = on_fault
        self.lease = lease
        self.key = key
        # role -> abnormal process states ({"router": "killed by SIGKILL"}), from the
        # launcher that owns the processes; None when the roles were started by hand
        self.diagnose = diagnose
        self.malformed = 0  # foreign or broken messages on the supervisor's keys
        self.alive: set[str] = set()
        self.lost: dict[str, float] = {}
        self.lost_order: list[str] = []  # roles in the order their tokens vanished
        self.lost_wall: dict[str, float] = {}  # when the loss was seen (time.time())
        self._handled: set[str] = set()  # losses already acted on
        self.dropped: set[str] = set()  # sensors the run goes on without (--on-fault continue)
        self.acked: dict[tuple[str, str], int] = {}  # (src, dst) -> messages acknowledged
        self._finishing = False
        self.left: set[str] = set()  # roles gone after the finish
        self.coord_messages = 0
        self.tx_so_far: dict[str, int] = {}
        bus.subscribe("clock/done")
        bus.subscribe("ctl/ready")
        self.grant_keys = {n: f"clock/grant/{n}" for n in self.names}
        for key in [
            *self.grant_keys.values(),
            "ctl/prepare",
            "ctl/start",
            "ctl/finish",
            "ctl/abort",
        ]:
            bus.declare(key)
        self.with_logger = False
        self.logger_report: dict[str, Any] | None = None
        self.reports: dict[str, dict[str, Any]] = {}
        bus.subscribe("report/**")
        bus.subscribe("ctl/halt")
        bus.subscribe("status/**")
        bus.watch_liveliness("alive/**")

    def _presence(self, msg: Inbound, t: float) -> None:
        kind, key = msg.payload.decode().split(" ", 1)
        role = key.split("alive/", 1)[-1]
        if role not in (*self.names, "logger"):
            return  # a foreign token on alive/** says nothing about this run's roles
        if kind == "PUT":
            self.alive.add(role)
        elif self._finishing:
            self.alive.discard(role)  # leaving after the finish is the normal end
            self.left.add(role)
        elif role not in self.lost:
            self.alive.discard(role)
            self.lost[role] = t
            self.lost_wall[role] = msg.arrival
            self.lost_order.append(role)

    def _waited(self) -> list[str]:
        """Who must be up before the start: the roles, and the logger if there is one."""
        return [*self.names, "logger"] if self.with_logger else list(self.names)

    def wait_for_roles(self, timeout: float = ROLE_WAIT) -> None:
        deadline = time.monotonic() + timeout
        while set(self._waited()) - self.alive:
            left = deadline - time.monotonic()
            if left <= 0:
                missing = ", ".join(sorted(set(self._waited()) - self.alive))
                raise RunAborted(f"these roles did not come up within {timeout:.0f} s: {missing}")
            msg = self.bus.get(min(left, 0.1))
            if msg is not None and msg.key == "@alive":
                self._presence(msg, 0.0)

    def prepare(self, timeout: float = ROLE_WAIT) -> None:
        """Ask until every role says its publishers are matched, and ours are too."""
        ready: set[str] = set()
        deadline = time.monotonic() + timeout
        last = 0.0
        while True:
            ours = all(self.bus.matched(k) for k in self.grant_keys.values()) and self.bus.matched(
                "ctl/start"
            )
            if ours and ready >= set(self._waited()):
                return
            if time.monotonic() > deadline:
                missing = ", ".join(sorted(set(self._waited()) - ready)) or "the supervisor"
                raise RunAborted(f"not connected within {timeout:.0f} s: {missing}")
            if time.monotonic() - last > 0.1:
                last = time.monotonic()
                self.bus.publish("ctl/prepare", {"logger": self.with_logger, "k": self.key})
            msg = self.bus.get(0.02)
            if msg is None:
                continue
            if msg.key.endswith("ctl/ready"):
                o = self._parse(msg)
                if o is not None:
                    self._check_fingerprint(o)
                    ready.add(str(o.get("role")))
            elif msg.key == "@alive":
                self._presence(msg, 0.0)
                self._check_lost(0.0)

    def _check_fingerprint(self, ready: dict[str, Any]) -> None:
        role, theirs = ready.get("role"), ready.get("scenario")
        if role in self._waited() and theirs != self.setup.fingerprint:
            raise RunAborted(
                f"{role} loaded a different scenario or seed (fingerprint {theirs}, the "
                f"supervisor's {self.setup.fingerprint}): give every process the same "
                "scenario, --seed and --duration"
            )

    def _parse(self, msg: Inbound) -> dict[str, Any] | None:
        """A message of this run on a supervisor key; anything else is counted and dropped."""
        o = parse_control(msg.payload, self.key)
        if o is None:
            self.malformed += 1
        return o

    def _check_lost(self, t: float, coord: Coordinator | None = None) -> None:
        """Act on vanished roles. Under ``--on-fault continue`` a lost sensor is dropped and
        the run goes on; any other loss ends the run, naming who failed first."""
        new = [r for r in self.lost_order if r not in self._handled]
        if not new:
            return
        self._handled.update(new)
        first = new[0]
        states = self.diagnose(first) if self.diagnose is not None else {}
        if "router" in states:
            # Every role loses its connection at once: the router is the one to blame.
            raise RunAborted(
                f"the router {states['router']} at plant time {t:.6f} s; "
                "every role lost its connection"
            )
        how = states.get(first, "crashed, was killed or stopped answering")
        message = f"role {first} disappeared at plant time {self.lost[first]:.6f} s ({how})"
        sensors_only = all(r.startswith("sensor/") for r in new)
        if not sensors_only:
            first = next(r for r in new if not r.startswith("sensor/"))
            how = states.get(first, "crashed, was killed or stopped answering")
            raise RunAborted(
                f"role {first} disappeared at plant time {self.lost[first]:.6f} s ({how})"
            )
        if self.on_fault != "continue":
            raise RoleLost(first, self.lost[first], message)
        for role in new:
            self.dropped.add(role)
            if coord is not None:
                coord.drop(role)
            say(f"dectrig: {role} lost at plant time {self.lost[role]:.6f} s "
                f"({states.get(role, 'crashed, killed or hung')}); going on without it")

    def run(self) -> dict[str, Any]:
        wall0 = time.perf_counter()
        stopped: str | None
        if self.clock == "virtual":
            self.bus.publish("ctl/start", {"clock": "virtual", "k": self.key})
            coord = Coordinator(self.names, self.setup.duration)
            try:
                self._drive(coord)
                t_end, stopped = coord.end_time, coord.halt
            except RoleLost as exc:  # --on-fault stop: end here, with what the others have
                t_end, stopped = exc.t, str(exc)
            coordination = {"rounds": coord.rounds, "messages": self.coord_messages}
        else:
            start = time.time() + 0.3
            self.bus.publish(
                "ctl/start",
                {"clock": "realtime", "wall0": start, "speed": self.speed, "k": self.key},
            )
            t_end, stopped = self._wait_realtime(start)
            coordination = {"rounds": 0, "messages": 0}
        self._finishing = True
        # The logger records why a run stopped early (it does not see clock/done).
        # "lost": roles that will send no report (a logger need not wait for them)
        self.bus.publish(
            "ctl/finish",
            {"t_end": t_end, "stopped": stopped, "lost": sorted(self.lost), "k": self.key},
        )
        reports = self._collect_reports(t_end)
        transport: dict[str, dict[str, Any]] = {}
        for rep in reports.values():
            for link, (mean, mx) in rep.get("transport", {}).items():
                transport[link] = {"transport_mean": mean, "transport_max": mx}
        lost_sensors = {r: t for r, t in self.lost.items() if r.startswith("sensor/")}
        summary = summarize(
            self.setup,
            reports,
            clock=self.clock,
            end_time=t_end,
            stopped=stopped,
            coordination=coordination,
            wall_time=time.perf_counter() - wall0,
            lost={int(r.split("/")[1]): t for r, t in lost_sensors.items()} or None,
            extra_links=transport,
        )
        # Only when something happened, so that an undisturbed run's summary stays
        # identical to ``dectrig simulate``'s.
        if lost_sensors:
            summary["lost"] = {
                r: {
                    "time": t,
                    "detected_wall": self.lost_wall.get(r),
                    "transmissions_before": self.tx_so_far.get(r, 0),
                    "dropped": r in self.dropped,
                }
                for r, t in lost_sensors.items()
            }
        if self.malformed:
            summary.setdefault("malformed", {})["supervisor"] = self.malformed
        delays: dict[str, DelayHistogram] = {}
        for rep in reports.values():
            for kind, wire in rep.get("delays", {}).items():
                try:
                    delays.setdefault(str(kind), DelayHistogram()).merge(
                        DelayHistogram.from_wire(wire)
                    )
                except (ValueError, AttributeError):
                    self.malformed += 1
        if delays:  # real time only: the pooled distribution over every role, wall seconds
            summary["delays"] = {
                kind: {"n": h.n, "p50": h.quantile(0.5), "p99": h.quantile(0.99), "max": h.high}
                for kind, h in delays.items()
                if h.n
            }
        return summary

    def _drive(self, coord: Coordinator) -> None:
        last_progress = 0.0
        while (grant := coord.plan()) is not None:
            for name in grant.active:
                g: dict[str, Any] = {
                    "step": grant.step,
                    "t": grant.t,
                    "expected": grant.expected[name],
                    "k": self.key,
                }
                if self.dropped:
                    # What each dropped sensor sent that counts: up to its last acknowledged
                    # step. The receiver voids the rest, so the cut does not depend on timing.
                    g["drop"] = {d: self.acked.get((d, name), 0) for d in sorted(self.dropped)}
                self.bus.publish(self.grant_keys[name], g)
            self.coord_messages += len(grant.active)
            timeout = step_timeout(self.lease)
            deadline = time.monotonic() + timeout
            while not coord.complete:
                msg = self.bus.get(max(0.0, min(0.5, deadline - time.monotonic())))
                if msg is None:
                    self._check_lost(grant.t, coord)
                    if time.monotonic() > deadline:
                        raise RunAborted(
                            f"no answer to superstep {grant.step} (t = {grant.t}) "
                            f"within {timeout:.0f} s"
                        )
                    continue
                if msg.key == "@alive":
                    self._presence(msg, grant.t)
                    self._check_lost(grant.t, coord)
                elif msg.key.endswith("clock/done"):
                    o = self._parse(msg)
                    if o is None:
                        continue
                    try:
                        done = done_from_wire(o)
                        coord.done(done)
                    except (ValueError, KeyError, TypeError, RuntimeError, AttributeError):
                        self.malformed += 1  # not an answer to this step
                        continue
                    for dst, (count, _first) in done.sent.items():
                        self.acked[(done.name, dst)] = self.acked.get((done.name, dst), 0) + count
                    self.coord_messages += 1
                    if done.name.startswith("sensor/"):
                        self.tx_so_far[done.name] = done.transmissions
            if self.progress is not None and time.monotonic() - last_progress > 0.2:
                last_progress = time.monotonic()
                self.progress(grant.t, sum(self.tx_so_far.values()), None)

    def _wait_realtime(self, wall0: float) -> tuple[float, str | None]:
        duration = self.setup.duration
        while True:
            now = (time.time() - wall0) * self.speed
            if now >= duration + 0.05 * self.speed:
                return duration, None
            msg = self.bus.get(0.1)
            if msg is None:
                continue
            if msg.key == "@alive":
                self._presence(msg, now)
                if now < duration:
                    try:
                        self._check_lost(now)
                    except RoleLost as exc:
                        return exc.t, str(exc)
            elif msg.key.endswith("ctl/halt"):
                o = self._parse(msg)
                if o is not None and finite(o.get("t")) and isinstance(o.get("reason"), str):
                    return float(o["t"]), o["reason"]
            elif "report/" in msg.key:
                self._take_report(msg)
            elif "status/" in msg.key:
                o = self._parse(msg)
                if o is None or not finite(o.get("t")) or not _count(o.get("tx", 0)):
                    continue
                role = msg.key.split("status/", 1)[1]
                self.tx_so_far[role] = int(o.get("tx", 0))  # also for a loss report
                if role == "plant" and self.progress is not None:
                    self.progress(
                        float(o["t"]),
                        sum(v for k, v in self.tx_so_far.items() if k.startswith("sensor/")),
                        max(0.0, now - float(o["t"])),
                    )

    def wait_logger(self, timeout: float = LOGGER_WAIT) -> dict[str, Any]:
        if self.logger_report is not None:
            return self.logger_report
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            msg = self.bus.get(0.2)
            if msg is not None and "report/" in msg.key:
                self._take_report(msg)
                if self.logger_report is not None:
                    return self.logger_report
        raise RunAborted(f"the logger did not finish its recording within {timeout:.0f} s")

    def _take_report(self, msg: Inbound) -> None:
        role = msg.key.split("report/", 1)[1]
        try:
            rep = decode(msg.payload)  # no size limit: a long run's report is big
        except ValueError:
            rep = None
        if not isinstance(rep, dict) or rep.get("k") != self.key:
            self.malformed += 1
            return
        if role in self.names:
            self.reports.setdefault(role, rep)  # the first of this run is the one
        elif role == "logger":
            # it goes into the summary: the run's key must not
            self.logger_report = {k: v for k, v in rep.items() if k != "k"}
        else:
            self.malformed += 1

    def _collect_reports(self, t_end: float) -> dict[str, dict[str, Any]]:
        deadline = time.monotonic() + step_timeout(self.lease)
        want = set(self.names) - set(self.lost)  # a lost role has nothing to report
        gone_since: float | None = None
        while want - set(self.reports):
            if (self.left & want) - set(self.reports):
                # Its report may still be on its way (another path than liveliness), but
                # not for long: a role that left without one crashed while finishing.
                gone_since = gone_since or time.monotonic()
                if time.monotonic() - gone_since > 2.0:
                    gone = ", ".join(sorted((self.left & want) - set(self.reports)))
                    raise RunAborted(f"role {gone} exited without its final report")
            msg = self.bus.get(max(0.0, min(0.2, deadline - time.monotonic())))
            if msg is None:
                if time.monotonic() > deadline:
                    missing = ", ".join(sorted(want - set(self.reports)))
                    raise RunAborted(f"no final report from: {missing}")
                continue
            if "report/" in msg.key:
                self._take_report(msg)
            elif msg.key == "@alive":
                self._presence(msg, t_end)
        return self.reports


def supervise(
    setup: Setup,
    connect: str,
    run_id: str,
    *,
    clock: str = "virtual",
    speed: float = 1.0,
    progress: Any = None,
    with_logger: bool = False,
    on_fault: str = "stop",
    lease: float = DEFAULT_LEASE,
    diagnose: Callable[[str], dict[str, str]] | None = None,
    key: str | None = None,
) -> dict[str, Any]:
    bus = Bus(connect, run_id, lease_ms=round(1000 * lease))
    key = run_key() if key is None else key
    try:
        bus.token("alive/supervisor")
        sup = Supervisor(
            setup,
            bus,
            clock=clock,
            speed=speed,
            progress=progress,
            on_fault=on_fault,
            lease=lease,
            key=key,
            diagnose=diagnose,
        )
        sup.with_logger = with_logger
        try:
            # Inside the try: a role refused while preparing must hear the abort too.
            sup.wait_for_roles()
            sup.prepare()
            summary = sup.run()
            if with_logger:
                # The logger reports only after its footer is written: the file is whole.
                summary["recording"] = sup.wait_logger()
            return summary
        except BaseException as exc:
            if isinstance(exc, RunAborted):
                reason = str(exc)
            elif isinstance(exc, (SystemExit, KeyboardInterrupt)):
                reason = "the launcher was interrupted or terminated"
            else:
                reason = f"the supervisor failed ({type(exc).__name__})"
            bus.publish("ctl/abort", {"k": key, "reason": reason[:300]})
            raise
    finally:
        bus.close()

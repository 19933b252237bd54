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
import sys
import time
from dataclasses import dataclass, field
from typing import Any

from dectrig_net.engine import runner_report, summarize
from dectrig_net.protocol import Coordinator, Done, Envelope, Grant, Out, RoleRunner
from dectrig_net.roles import Setup, make_runner, role_names
from dectrig_net.transport import Bus, Inbound, decode, finite_or_none

START_TIMEOUT = 60.0  # a role waits this long for the supervisor's start
STEP_TIMEOUT = 30.0  # a missing message or answer within one superstep is a fault
ROLE_WAIT = 15.0  # the supervisor waits this long for every role's liveliness
LOGGER_WAIT = 60.0  # the logger may still be writing when the roles are done


class RunAborted(RuntimeError):
    pass


def install_signal_handlers() -> None:
    """SIGTERM/SIGINT become SystemExit so ``finally`` closes the zenoh session."""

    def handler(signum: int, _frame: Any) -> None:
        raise SystemExit(128 + signum)

    signal.signal(signal.SIGTERM, handler)
    signal.signal(signal.SIGINT, handler)


def _inf(x: float | None) -> float:
    return math.inf if x is None else float(x)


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
    transport: dict[str, list[float]] = field(default_factory=dict)  # link -> wall latencies
    early: list[Inbound] = field(default_factory=list)  # received before the start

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
        sensors = [f"sensor/{i}" for i in range(1, n + 1)]
        return {"plant": sensors, "controller": ["plant", *sensors]}.get(self.name, ["controller"])

    def _ready(self, with_logger: bool) -> bool:
        keys = [*self.out_keys, *self.control_keys, "ctl/ready"]
        if with_logger:
            keys.append(f"telemetry/{self.name}")
        return all(self.bus.matched(k) for k in keys)

    # -- message handling --------------------------------------------------
    def _net(self, msg: Inbound, realtime: tuple[float, float] | None) -> None:
        try:
            env = Envelope.from_wire(decode(msg.payload))
            if env.dst != self.name:
                raise ValueError("misaddressed")
        except (ValueError, TypeError, KeyError):
            self.malformed += 1
            return
        if realtime is not None:
            wall0, speed = realtime
            arrival = (msg.arrival - wall0) * speed
            link = self._link_in(env)
            if link:
                self.transport.setdefault(link, []).append((arrival - env.sent) / speed)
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
            return f"sensor_to_controller/{env.src.split('/')[-1]}"
        if env.kind == "u":
            return "controller_to_plant"
        if env.kind == "params":
            return f"controller_to_sensors/{self.name.split('/')[-1]}"
        return None

    def _publish(self, sent: list[Envelope], obs: list[Out]) -> None:
        for env in sent:
            self.bus.publish(f"net/{env.dst}", env.to_wire())
        if obs:
            self.obs_sent += len(obs)
            self.bus.publish(
                f"telemetry/{self.name}", {"role": self.name, "obs": [o.body for o in obs]}
            )

    def _control(self, msg: Inbound) -> dict[str, Any] | None:
        try:
            o = decode(msg.payload)
            return o if isinstance(o, dict) else None
        except ValueError:
            self.malformed += 1
            return None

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
                    self.bus.publish("ctl/ready", {"role": self.name})
            elif msg.key.endswith("ctl/start"):
                o = self._control(msg)
                if o is not None:
                    return o
            elif msg.key.endswith("ctl/abort"):
                raise RunAborted("aborted by the supervisor before start")
        raise RunAborted(f"{self.name}: no start from the supervisor within {START_TIMEOUT:.0f} s")

    def _serve_virtual(self) -> None:
        pending: list[Grant] = []
        while True:
            msg = self.early.pop(0) if self.early else self.bus.get(STEP_TIMEOUT)
            if msg is None:
                raise RunAborted(
                    f"{self.name}: no message from the supervisor for {STEP_TIMEOUT:.0f} s"
                )
            key = msg.key
            if key.endswith("net/" + self.name):
                self._net(msg, None)
            elif key.endswith(f"clock/grant/{self.name}"):
                o = self._control(msg)
                if o is not None:
                    pending.append(
                        Grant(
                            int(o["step"]),
                            float(o["t"]),
                            (self.name,),
                            {self.name: int(o["expected"])},
                        )
                    )
            elif key.endswith("ctl/finish"):
                o = self._control(msg)
                if o is not None:
                    self._finish(float(o["t_end"]))
                    return
            elif key.endswith("ctl/abort"):
                raise RunAborted("aborted by the supervisor")
            elif key == "@alive":
                self._supervisor_presence(msg)
            while pending and self.runner.received >= pending[0].expected[self.name]:
                g = pending.pop(0)
                sent, obs, done = self.runner.step(g.t, g.step)
                self._publish(sent, obs)
                self.bus.publish("clock/done", done_to_wire(done))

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
                sent, obs, done = self.runner.step(now)
                self._publish(sent, obs)
                if done.halt:
                    self.bus.publish("ctl/halt", {"role": self.name, "reason": done.halt, "t": now})
            wait = (min(due, duration) - now) / speed
            msg = self.bus.get(min(max(wait, 0.0), 0.05))
            while msg is not None:
                key = msg.key
                if key.endswith("net/" + self.name):
                    self._net(msg, rt)
                elif key.endswith("ctl/abort"):
                    raise RunAborted("aborted by the supervisor")
                elif key == "@alive":
                    self._supervisor_presence(msg)
                elif key.endswith("ctl/finish"):
                    o = self._control(msg)
                    if o is not None:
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
                    },
                )

    def _linger(self, timeout: float = 10.0) -> None:
        """Stay connected until the supervisor ends the run, so that leaving is not
        mistaken for a crash (real time: each role reaches the end on its own)."""
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            msg = self.bus.get(0.1)
            if msg is not None and (msg.key.endswith(("ctl/finish", "ctl/abort"))
                                    or msg.payload.startswith(b"DELETE")):
                return

    def _supervisor_presence(self, msg: Inbound) -> None:
        if msg.payload.startswith(b"DELETE"):
            raise RunAborted("the supervisor is gone (launcher stopped or router lost)")

    def _finish(self, t_end: float) -> None:
        obs = self.runner.role.finish(t_end)
        self._publish([], obs)
        rep = runner_report(self.runner)
        rep["malformed"] = self.malformed
        rep["obs_sent"] = self.obs_sent
        if self.transport:
            rep["transport"] = {k: [sum(v) / len(v), max(v)] for k, v in self.transport.items()}
        self.bus.publish(f"report/{self.name}", rep)


def run_role(setup: Setup, name: str, connect: str, run_id: str) -> int:
    """Entry point of ``dectrig plant|controller|sensor``."""
    install_signal_handlers()
    bus = Bus(connect, run_id)
    try:
        RoleNode(setup, name, bus).serve()
        time.sleep(0.05)  # let the last publications leave before closing
        return 0
    except RunAborted as exc:
        print(f"dectrig {name}: {exc}", file=sys.stderr)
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
    ) -> None:
        self.setup = setup
        self.bus = bus
        self.clock = clock
        self.speed = speed
        self.names = role_names(setup.n)
        self.progress = progress
        self.alive: set[str] = set()
        self.lost: dict[str, float] = {}
        self.lost_order: list[str] = []  # roles in the order their tokens vanished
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
        if kind == "PUT":
            self.alive.add(role)
        else:
            self.alive.discard(role)
            self.lost.setdefault(role, t)
            self.lost_order.append(role)

    def wait_for_roles(self, timeout: float = ROLE_WAIT) -> None:
        deadline = time.monotonic() + timeout
        while set(self.names) - self.alive:
            left = deadline - time.monotonic()
            if left <= 0:
                missing = ", ".join(sorted(set(self.names) - self.alive))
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
            if ours and ready >= set(self.names):
                return
            if time.monotonic() > deadline:
                missing = ", ".join(sorted(set(self.names) - ready)) or "the supervisor"
                raise RunAborted(f"not connected within {timeout:.0f} s: {missing}")
            if time.monotonic() - last > 0.1:
                last = time.monotonic()
                self.bus.publish("ctl/prepare", {"logger": self.with_logger})
            msg = self.bus.get(0.02)
            if msg is None:
                continue
            if msg.key.endswith("ctl/ready"):
                o = decode(msg.payload)
                if isinstance(o, dict):
                    ready.add(str(o.get("role")))
            elif msg.key == "@alive":
                self._presence(msg, 0.0)
                self._check_lost(0.0)

    def _check_lost(self, t: float) -> None:
        if self.lost:
            role = self.lost_order[0]
            when = self.lost[role]
            raise RunAborted(
                f"role {role} disappeared (crashed or killed) at plant time {when:.6f} s"
            )

    def run(self) -> dict[str, Any]:
        wall0 = time.perf_counter()
        if self.clock == "virtual":
            self.bus.publish("ctl/start", {"clock": "virtual"})
            coord = Coordinator(self.names, self.setup.duration)
            self._drive(coord)
            t_end, stopped = coord.end_time, coord.halt
            coordination = {"rounds": coord.rounds, "messages": self.coord_messages}
        else:
            start = time.time() + 0.3
            self.bus.publish(
                "ctl/start", {"clock": "realtime", "wall0": start, "speed": self.speed}
            )
            t_end, stopped = self._wait_realtime(start)
            coordination = {"rounds": 0, "messages": 0}
        self.bus.publish("ctl/finish", {"t_end": t_end})
        reports = self._collect_reports(t_end)
        transport: dict[str, dict[str, Any]] = {}
        for rep in reports.values():
            for link, (mean, mx) in rep.get("transport", {}).items():
                transport[link] = {"transport_mean": mean, "transport_max": mx}
        return summarize(
            self.setup,
            reports,
            clock=self.clock,
            end_time=t_end,
            stopped=stopped,
            coordination=coordination,
            wall_time=time.perf_counter() - wall0,
            extra_links=transport,
        )

    def _drive(self, coord: Coordinator) -> None:
        last_progress = 0.0
        while (grant := coord.plan()) is not None:
            for name in grant.active:
                self.bus.publish(
                    self.grant_keys[name],
                    {"step": grant.step, "t": grant.t, "expected": grant.expected[name]},
                )
            self.coord_messages += len(grant.active)
            deadline = time.monotonic() + STEP_TIMEOUT
            while not coord.complete:
                msg = self.bus.get(max(0.0, min(0.5, deadline - time.monotonic())))
                if msg is None:
                    self._check_lost(grant.t)
                    if time.monotonic() > deadline:
                        raise RunAborted(
                            f"no answer to superstep {grant.step} (t = {grant.t}) "
                            f"within {STEP_TIMEOUT:.0f} s"
                        )
                    continue
                if msg.key == "@alive":
                    self._presence(msg, grant.t)
                    self._check_lost(grant.t)
                elif msg.key.endswith("clock/done"):
                    try:
                        done = done_from_wire(decode(msg.payload))
                        coord.done(done)
                    except (ValueError, KeyError, TypeError, RuntimeError):
                        continue  # not an answer to this step: ignore (counted by nobody)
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
                    self._check_lost(now)
            elif msg.key.endswith("ctl/halt"):
                o = decode(msg.payload)
                return float(o["t"]), str(o["reason"])
            elif "report/" in msg.key:
                self._take_report(msg)
            elif "status/" in msg.key and self.progress is not None:
                o = decode(msg.payload)
                role = msg.key.split("status/", 1)[1]
                self.tx_so_far[role] = int(o.get("tx", 0))
                if role == "plant":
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
            if msg is not None and msg.key.endswith("report/logger"):
                rep = decode(msg.payload)
                if isinstance(rep, dict):
                    return rep
        raise RunAborted(f"the logger did not finish its recording within {timeout:.0f} s")

    def _take_report(self, msg: Inbound) -> None:
        role = msg.key.split("report/", 1)[1]
        try:
            rep = decode(msg.payload)
        except ValueError:
            return
        if not isinstance(rep, dict):
            return
        if role in self.names:
            self.reports[role] = rep
        elif role == "logger":
            self.logger_report = rep

    def _collect_reports(self, t_end: float) -> dict[str, dict[str, Any]]:
        deadline = time.monotonic() + STEP_TIMEOUT
        while set(self.names) - set(self.reports):
            msg = self.bus.get(max(0.0, min(0.5, deadline - time.monotonic())))
            if msg is None:
                if time.monotonic() > deadline:
                    missing = ", ".join(sorted(set(self.names) - set(self.reports)))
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
) -> dict[str, Any]:
    bus = Bus(connect, run_id)
    try:
        bus.token("alive/supervisor")
        sup = Supervisor(setup, bus, clock=clock, speed=speed, progress=progress)
        sup.wait_for_roles()
        sup.prepare()
        try:
            return sup.run()
        except BaseException:
            bus.publish("ctl/abort", {})
            raise
    finally:
        bus.close()

"""``dectrig run``: a router and every role as its own OS process, then the supervisor.

Processes are started with ``subprocess`` (never a fork after zenoh is open)
in their own process group, so a terminal's Ctrl-C reaches only the launcher,
which then shuts the run down in order. Every child also watches its parent
(the router by pid, the roles by the supervisor's liveliness token), so even a
SIGKILLed launcher leaves nothing running.
"""

from __future__ import annotations

import os
import secrets
import signal
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from dectrig_net.auth import new_run_key
from dectrig_net.faults import DEFAULT_LEASE, RunAborted
from dectrig_net.roles import Setup, role_names
from dectrig_net.scenario import to_toml
from dectrig_net.supervisor import supervise
from dectrig_net.transport import RUN_KEY_ENV

ROUTER_START_TIMEOUT = 10.0
SHUTDOWN_GRACE = 2.0


def new_run_id() -> str:
    return f"run-{secrets.token_hex(4)}"


def cli_command(*args: str) -> list[str]:
    return [sys.executable, "-m", "dectrig_net", *args]


@dataclass
class ProcessGroup:
    """The run's child processes; ``close`` leaves none of them behind."""

    procs: dict[str, subprocess.Popen[bytes]] = field(default_factory=dict)

    env: dict[str, str] | None = None  # the children's environment (None: ours)

    def start(
        self, name: str, argv: list[str], *, stdout: int | None = None, stderr: int | None = None
    ) -> subprocess.Popen[bytes]:
        proc = subprocess.Popen(
            argv,
            stdin=subprocess.DEVNULL,
            stdout=stdout if stdout is not None else subprocess.DEVNULL,
            stderr=stderr,
            start_new_session=True,
            env=self.env,
        )
        self.procs[name] = proc
        return proc

    def pids(self) -> dict[str, int]:
        return {name: p.pid for name, p in self.procs.items()}

    def state(self, name: str) -> str | None:
        """How a child is doing if not well (None: running normally)."""
        p = self.procs.get(name)
        if p is None:
            return None
        rc = p.poll()
        if rc is not None:
            if rc < 0:
                return f"was killed by {signal.Signals(-rc).name}"
            return f"exited with status {rc}"
        try:
            state = Path(f"/proc/{p.pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
        except (OSError, IndexError):
            return None
        return "is stopped (SIGSTOP?) and not responding" if state in ("T", "t") else None

    def diagnose(self, first: str, settle: float = 0.5) -> dict[str, str]:
        """Abnormal states of the run's processes. A killed process's token vanishes a
        moment before the process can be reaped, so wait briefly for ``first`` to show;
        if it merely exited on its own, the router may be the real culprit: wait for it."""
        deadline = time.monotonic() + settle
        while True:
            states = {n: st for n in self.procs if (st := self.state(n)) is not None}
            mine = states.get(first, "")
            if "router" in states or time.monotonic() > deadline:
                return states
            if mine and not mine.startswith("exited"):
                return states
            time.sleep(0.02)

    def close(self, order: list[str], grace: float = SHUTDOWN_GRACE) -> None:
        """Wait briefly for a clean exit, then SIGTERM, then SIGKILL; in ``order``."""
        names = [n for n in order if n in self.procs] + [n for n in self.procs if n not in order]
        deadline = time.monotonic() + grace
        for n in names:
            # The router and the viewer serve until told to stop, and a stopped (hung) process never
            # exits by itself: waiting for either would only delay the end.
            if n in ("router", "viewer") or (self.state(n) or "").startswith("is stopped"):
                continue
            p = self.procs[n]
            try:
                p.wait(timeout=max(0.0, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                pass
        for sig, wait in ((signal.SIGTERM, grace), (signal.SIGKILL, grace)):
            alive = [self.procs[n] for n in names if self.procs[n].poll() is None]
            if not alive:
                break
            for p in alive:
                try:
                    os.killpg(p.pid, sig)
                    if sig == signal.SIGTERM:
                        # a stopped process acts on SIGTERM only once it runs again
                        os.killpg(p.pid, signal.SIGCONT)
                except ProcessLookupError:
                    pass
            end = time.monotonic() + wait
            for p in alive:
                try:
                    p.wait(timeout=max(0.0, end - time.monotonic()))
                except subprocess.TimeoutExpired:
                    pass


def start_router(group: ProcessGroup, listen: str, lease: float = DEFAULT_LEASE) -> str:
    """Start ``dectrig router`` and read the endpoint it really listens on."""
    proc = group.start(
        "router",
        cli_command(
            "router", "--listen", listen, "--parent-pid", str(os.getpid()), "--lease", repr(lease)
        ),
        stdout=subprocess.PIPE,
    )
    assert proc.stdout is not None
    result: list[str] = []

    def read() -> None:
        line = proc.stdout.readline().decode().strip() if proc.stdout else ""
        result.append(line)

    reader = threading.Thread(target=read, daemon=True)
    reader.start()
    reader.join(ROUTER_START_TIMEOUT)
    if not result or not result[0].startswith("tcp/"):
        try:  # its output ended: it is exiting (it said why on stderr)
            rc = proc.wait(timeout=2.0) if result else None
        except subprocess.TimeoutExpired:
            rc = None
        if rc is not None:
            raise RunAborted(f"the router could not start (exit status {rc}); no role was started")
        raise RunAborted(f"the router did not start within {ROUTER_START_TIMEOUT:.0f} s")
    return result[0]


@dataclass
class Launch:
    setup: Setup
    clock: str = "virtual"
    speed: float = 1.0
    listen: str = "tcp/127.0.0.1:0"
    run_id: str = field(default_factory=new_run_id)
    progress: Callable[[float, int, float | None], None] | None = None
    logger_args: list[str] | None = None  # argv tail for the logger process, None: no logger
    on_started: Callable[[dict[str, int]], None] | None = None
    summary: dict[str, Any] | None = None
    group: ProcessGroup = field(default_factory=ProcessGroup)
    on_fault: str = "stop"  # a lost sensor: stop the run, or continue without it
    lease: float = DEFAULT_LEASE  # seconds until a silent (hung) process counts as lost
    # Shared only with our children (environment, not argv: /proc/<pid>/cmdline is
    # world-readable), so that nobody else can speak for the run.
    run_key: bytes = field(default_factory=new_run_key)
    # Told the run id and the router's endpoint once the router listens, so that a user's
    # own zenoh tools can join the run (the CLI prints them on stderr).
    on_router: Callable[[str, str], None] | None = None
    # argv of a process that lives as long as the run beside the roles (the web viewer).
    viewer_argv: list[str] | None = None

    def _diagnose(self, first: str) -> dict[str, str]:
        states = self.group.diagnose(first)
        router = self.group.procs.get("router")
        if router is not None and states.get("router", "").startswith("is stopped"):
            # A hung router never recovers the run, and every session blocked on it (a
            # put under congestion control, a close) would wait for zenoh's own timeouts:
            # killing it resets those connections, so the run ends now.
            try:
                os.killpg(router.pid, signal.SIGKILL)
            except ProcessLookupError:
                pass
        return states

    def run(self) -> dict[str, Any]:
        names = role_names(self.setup.n)
        self.group.env = {**os.environ, RUN_KEY_ENV: self.run_key.hex()}
        with tempfile.TemporaryDirectory(prefix="dectrig-") as tmp:
            scenario_file = Path(tmp) / "scenario.toml"
            # Every process reads the same fully resolved scenario (CLI overrides included).
            scenario_file.write_text(to_toml(self.setup.scenario))
            common = [str(scenario_file), "--run-id", self.run_id, "--seed", str(self.setup.seed),
                      "--direct"]
            try:
                endpoint = start_router(self.group, self.listen, self.lease)
                if self.on_router is not None:
                    self.on_router(self.run_id, endpoint)
                if self.viewer_argv is not None:
                    # rerun's banner and logs would drown the run's own lines
                    self.group.start("viewer", self.viewer_argv, stderr=subprocess.DEVNULL)
                if self.logger_args is not None:
                    self.group.start(
                        "logger",
                        cli_command("logger", *common, "--connect", endpoint, *self.logger_args),
                    )
                for name in names:
                    if name.startswith("sensor/"):
                        argv = cli_command(
                            "sensor", *common, "--connect", endpoint, "--index", name.split("/")[1]
                        )
                    else:
                        argv = cli_command(name, *common, "--connect", endpoint)
                    self.group.start(name, [*argv, "--lease", repr(self.lease)])
                if self.on_started is not None:
                    self.on_started(self.group.pids())
                self.summary = supervise(
                    self.setup,
                    endpoint,
                    self.run_id,
                    clock=self.clock,
                    speed=self.speed,
                    progress=self.progress,
                    with_logger=self.logger_args is not None,
                    on_fault=self.on_fault,
                    lease=self.lease,
                    diagnose=self._diagnose,
                    key=self.run_key,
                    direct=True,
                )
                return self.summary
            finally:
                self.group.close(["logger", *names, "router", "viewer"])

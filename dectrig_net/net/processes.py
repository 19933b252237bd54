"""The run's child processes: forked from this one when that is safe, started as fresh
interpreters otherwise, and closed in order so that none is left behind.

Forking is safe only while this process is single-threaded (no zenoh session opened, rerun
not imported: their threads would be lost in the child). A forked child takes the command
line it would have had as its process title, so ``ps`` (and the tests) see the same thing
either way. Only the standard library and the light parts of the runtime at module level:
``dectrig run`` imports this before numpy and scipy (see :class:`EarlyLogger`).
"""

from __future__ import annotations

import os
import secrets
import select
import signal
import subprocess
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from dectrig_net.net.faults import (
    check_stop,
    install_signal_handlers,
    reset_stops,
    stops_blocked,
    unblock_stops,
)
from dectrig_net.net.timings import mark

SHUTDOWN_GRACE = 2.0
LOGGER_FINALISE = 8.0  # s: more for the logger to finish its file after SIGTERM
SPAWN_ENV = "DECTRIG_SPAWN"  # "1": never fork, start every child as a fresh interpreter
# "0": fork the logger when the router is up, as before EarlyLogger (for benchmarks: the
# two side by side in one tree, bench/bench_startup.py)
EARLY_LOGGER_ENV = "DECTRIG_EARLY_LOGGER"
INHERITED_FD = 3  # where a forked child finds the one pipe it was given (fork(inherit_fd=))
START_WRITE_TIMEOUT = 5.0  # s: the early logger's start message must be read by then


def new_run_id() -> str:
    """A fresh random run id, ``run-`` and 8 hex digits (the run's zenoh namespace)."""
    return f"run-{secrets.token_hex(4)}"


def cli_command(*args: str) -> list[str]:
    """The command line of ``dectrig ARGS`` with this interpreter (for spawned children)."""
    return [sys.executable, "-m", "dectrig_net", *args]


def can_fork() -> bool:
    """Whether forking this process is safe: POSIX and a single thread (see above)."""
    if os.environ.get(SPAWN_ENV) == "1" or not hasattr(os, "fork"):
        return False
    try:
        return len(os.listdir("/proc/self/task")) == 1
    except OSError:
        return False


class Forked:
    """A forked child with the part of ``subprocess.Popen``'s interface the group uses."""

    def __init__(self, pid: int, stdout: Any = None) -> None:
        self.pid = pid
        self.stdout = stdout
        self.returncode: int | None = None

    def poll(self) -> int | None:
        """The child's exit code (negative: the signal that ended it), or None while it runs;
        reaps it without blocking.
        """
        if self.returncode is None:
            try:
                pid, status = os.waitpid(self.pid, os.WNOHANG)
            except ChildProcessError:  # reaped elsewhere: gone all the same
                self.returncode = -signal.SIGKILL
                return self.returncode
            if pid:
                self.returncode = os.waitstatus_to_exitcode(status)
        return self.returncode

    def wait(self, timeout: float | None = None) -> int:
        """Until the child has exited (or ``timeout`` wall seconds: TimeoutExpired); its exit
        code.
        """
        end = None if timeout is None else time.monotonic() + timeout
        delay = 0.001
        while (rc := self.poll()) is None:
            if end is not None and time.monotonic() >= end:
                raise subprocess.TimeoutExpired(str(self.pid), timeout or 0.0)
            # short at first: a role ends a moment after the run does
            time.sleep(delay if end is None else min(delay, max(0.0, end - time.monotonic())))
            delay = min(2 * delay, 0.02)
        return rc


def _forked_child(name: str, title: str, env: dict[str, str] | None, stdout_fd: int | None,
                  target: Callable[[], int | None], inherit_fd: int | None = None) -> None:
    """The life of a forked child: never returns into the launcher's code."""
    code = 1
    try:
        # SIGTERM/SIGINT are blocked (ProcessGroup.fork): the launcher's record of them is
        # not ours, and the handlers are installed before either can arrive.
        reset_stops()
        install_signal_handlers()
        unblock_stops()
        os.setsid()  # its own process group, like start_new_session
        devnull = os.open(os.devnull, os.O_RDWR)
        os.dup2(devnull, 0)
        os.dup2(stdout_fd if stdout_fd is not None else devnull, 1)
        if inherit_fd is not None:  # the one pipe the child reads, as INHERITED_FD
            os.dup2(inherit_fd, INHERITED_FD)
        # like close_fds: the run's pipes stay with their owners
        os.closerange(3 if inherit_fd is None else INHERITED_FD + 1, 1 << 16)
        try:  # first: it needs the environment block as the kernel laid it out
            from setproctitle import setproctitle

            setproctitle(title)
        except ImportError:  # the title is a courtesy (ps, tests); the run works without
            pass
        if env is not None:
            os.environ.clear()
            os.environ.update(env)
        result = target()
        code = 0 if result is None else int(result)
    except SystemExit as exc:
        code = exc.code if isinstance(exc.code, int) else 1
    except BaseException:
        import traceback

        traceback.print_exc()
    finally:
        try:
            mark("exit", name)
            sys.stdout.flush()
            sys.stderr.flush()
        finally:
            os._exit(code)


@dataclass
class ProcessGroup:
    """The run's child processes; ``close`` leaves none of them behind."""

    procs: dict[str, subprocess.Popen[bytes] | Forked] = field(default_factory=dict)

    env: dict[str, str] | None = None  # the children's environment (None: ours)

    def start(
        self, name: str, argv: list[str], *, stdout: int | None = None, stderr: int | None = None
    ) -> subprocess.Popen[bytes]:
        """Start the child ``name`` as a new process (``argv``, in its own process group, with
        the group's environment) and keep it for :meth:`close`.
        """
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

    def fork(
        self, name: str, argv: list[str], target: Callable[[], int | None],
        *, stdout_fd: int | None = None, inherit_fd: int | None = None,
    ) -> Forked:
        """Run ``target`` in a forked child titled ``argv`` (what ``start`` would run); the
        child keeps ``inherit_fd`` as :data:`INHERITED_FD` (its other descriptors but
        stdio are closed)."""
        sys.stdout.flush()
        sys.stderr.flush()
        # Blocked across the fork: a handler raising inside an at-fork hook is ignored
        # (the lost SIGTERM of a start-up), and the child must not be signalled before it
        # has its own handlers. A signal pending meanwhile arrives at the unblock.
        with stops_blocked():
            pid = os.fork()
            if pid == 0:
                mark("setup", name)
                _forked_child(name, " ".join(argv), self.env, stdout_fd, target, inherit_fd)
            proc = Forked(pid)
            self.procs[name] = proc  # type: ignore[assignment]
        check_stop()  # in case the handler's raise went where it was ignored
        return proc

    def pids(self) -> dict[str, int]:
        """role name -> pid of every child started so far."""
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
            if not first:  # asked how everyone is now (no one lost yet): no settling
                return states
            mine = states.get(first, "")
            if "router" in states or time.monotonic() > deadline:
                return states
            if mine and not mine.startswith("exited"):
                return states
            time.sleep(0.02)

    def close(self, order: list[str], grace: float = SHUTDOWN_GRACE) -> None:
        """Wait briefly for a clean exit, then SIGTERM, then SIGKILL; in ``order``."""
        names = [n for n in order if n in self.procs] + [n for n in self.procs if n not in order]
        logger = self.procs.get("logger")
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
                    # the logger finalises on SIGTERM (waiting for its sinks if they were
                    # still opening: seconds on a loaded machine); a SIGKILL would leave its
                    # file without footer
                    more = LOGGER_FINALISE if sig == signal.SIGTERM and p is logger else 0.0
                    p.wait(timeout=max(0.0, end + more - time.monotonic()))
                except subprocess.TimeoutExpired:
                    pass


class EarlyLogger:
    """The logger process, forked first thing in ``dectrig run`` (before numpy, scipy, zenoh
    and the run's design are imported or computed), so that importing rerun (0.3-0.5 s of
    CPU, see ``viz.preload``) runs on the other core while this process prepares the run,
    instead of after the router is up, when every role competes for the cores. On a 2-core
    machine that import was what a short run with the logger waited for at its end.

    The child imports rerun and the logger's modules and waits for one start message on a
    pipe (:meth:`start`: the run's ``Setup``, the router's endpoint, the sinks, the children's
    environment with the run key; pickled, from this very process, never over the network
    and never in a file). End of file instead (:meth:`cancel`, or this process gone): the
    run never started, and it exits 0 having opened no sink and written no file. Its process
    title names the run id from the start (``ps`` and the tests find it), then the command
    line a spawned logger would have.
    """

    def __init__(self, group: ProcessGroup, run_id: str) -> None:
        r, w = os.pipe()
        try:  # room for the whole message: start() never waits on a stopped child
            import fcntl

            fcntl.fcntl(w, fcntl.F_SETPIPE_SZ, 1 << 20)
        except (ImportError, AttributeError, OSError):
            pass
        self._w: int | None = w
        try:
            self.proc = group.fork("logger", cli_command("logger", "--run-id", run_id),
                                   _early_logger_main, inherit_fd=r)
        finally:
            os.close(r)

    def start(self, **message: Any) -> bool:
        """Send the start message (keywords of ``viz.logger.run_early_logger``), once; False
        when the child could not take it whole within ``START_WRITE_TIMEOUT`` (gone, or
        stopped with the pipe full): it then exits on a torn message, and the supervisor
        finds the logger lost as it would any other."""
        import pickle

        data = memoryview(pickle.dumps(message, protocol=pickle.HIGHEST_PROTOCOL))
        w, self._w = self._w, None
        if w is None:
            return False
        try:
            os.set_blocking(w, False)
            end = time.monotonic() + START_WRITE_TIMEOUT
            while data:
                try:
                    data = data[os.write(w, data):]
                except BlockingIOError:
                    left = end - time.monotonic()
                    if left <= 0 or not select.select([], [w], [], left)[1]:
                        return False
            return True
        except BrokenPipeError:
            return False
        finally:
            os.close(w)

    def cancel(self) -> None:
        """The run will not start: the child reads end of file and exits 0."""
        w, self._w = self._w, None
        if w is not None:
            os.close(w)

    def abandon(self) -> None:
        """The run will not start and the launcher is leaving: the child, which has opened
        nothing before its start message, is killed at once rather than waited for (a
        SIGTERM waits for its imports to let the handler run: seconds on a loaded
        machine, and it was once SIGKILLed after the logger's 8 s all the same)."""
        self.cancel()
        try:
            os.killpg(self.proc.pid, signal.SIGKILL)
        except ProcessLookupError:
            pass


def _early_logger_main() -> int:
    from viz import preload  # standard library only

    preload.start()  # the import of rerun, after its allocator's settings (preload.bound_memory)
    from viz.logger import run_early_logger  # numpy, zenoh: meanwhile, on this thread

    return run_early_logger(INHERITED_FD)


"""The Rerun logger process: ``dectrig logger``.

It subscribes to the run's ``telemetry/**``, ``report/**`` and ``ctl/*``
keys. The zenoh callbacks only enqueue (the :class:`Bus` does that): a slow
logger must never stall the plant or the sensors, so all decoding and logging
happens here on the main thread, in batches (``send_columns``).

The run is complete when every role's final report has arrived *and* the
observations received equal the sum of the roles' ``obs_sent`` (reports and
telemetry travel on different keys and may overtake each other). The
recording is then finalised (flushed, footer written) and only after that is
``report/logger`` published, so a supervisor that has the report knows the
file is whole. The recording is finalised on every other way out too:
``ctl/abort``, the supervisor's token vanishing, SIGTERM/SIGINT, an error.
"""

from __future__ import annotations

import contextlib
import gc
import os
import signal
import threading
import time
from pathlib import Path
from typing import TYPE_CHECKING, Any

from dectrig_net.kernel.topology import role_names
from dectrig_net.net.console import say
from dectrig_net.net.faults import install_signal_handlers, start_timeout
from dectrig_net.net.timings import mark
from dectrig_net.net.transport import Bus, Inbound, TransportError, run_key
from dectrig_net.sim.prepare import Setup
from viz import preload
from viz.sinks import check_sinks, new_recording, open_sinks, parse_logger_args
from viz.without_pandas import keep_pandas_out

if TYPE_CHECKING:
    from viz.recorder import Recorder

START_TIMEOUT = 60.0  # from the logger's start to the supervisor's ctl/start
IDLE_TIMEOUT = 60.0  # a running run that sends nothing for this long is given up
COMPLETE_WAIT = 10.0  # after ctl/finish: how long to wait for missing reports/observations
FLUSH_EVERY = 0.2  # wall seconds between send_columns batches (live viewers see this lag)
# ... when nobody watches (a file only). Every send_columns call makes one chunk per entity,
# and the file sink keeps an entry per chunk in memory for the footer's manifest, which it
# writes when the file is finalised (rerun's FileSink, ``write_footer``): 1,991 bytes each,
# measured with and without the footer side by side (bench/logger_memory.py). That grows
# with the run however bounded the rest is, so a file-only logger makes few, large chunks:
# at 20 s, about 35 chunks per flush for the batch reactor (the plant's 4 entities, x_s,
# 3 per sensor, the links, the D(T, t) panel's 7), 1.7 chunks/s, ~0.2 MB a minute. (At
# 2 s and 1 s it was 18 chunks/s, 2 MB a minute, and every call costs the same CPU whatever
# its rows.) The footer stays: without it the file does not verify (``rerun rrd verify``)
# and cannot be opened as a ``rerun.chunk.LazyStore``. A killed logger loses at most this
# much telemetry; every other way out flushes all of it.
FLUSH_EVERY_FILE = 20.0
FLUSH_ROWS = 100_000  # ... or sooner when this many rows wait (~20 s of a 4-sensor run)
BATCH_WAIT = 0.03  # wall seconds between batches of messages while the run goes
CDF_EVERY = 1.0  # wall seconds between redraws of the D(T, t) panel during the run
CDF_EVERY_FILE = 20.0  # ... into a file only: 7 chunks a redraw (see FLUSH_EVERY_FILE)
OPEN_WAIT = 60.0  # a run that ends before the sinks are open waits this long for them


class LoggerNode:
    """The logger process's node: subscribes to the run's telemetry on ``bus``, hands it to
    the recorder, and writes it to the sinks (a file, a live server) once they are open;
    nothing it was given is dropped before the file is finalised.
    """
    def __init__(
        self,
        setup: Setup,
        bus: Bus,
        run_id: str,
        *,
        record: Path | None,
        serve: bool,
        port: int | None = None,
        opener: SinkOpener | None = None,
    ) -> None:
        self.setup = setup
        self.bus = bus
        self.run_id = run_id
        self.record = None if record is None else Path(record).absolute()
        self.names = role_names(setup.n)
        self.reports: dict[str, dict[str, Any]] = {}
        self.gone: set[str] = set()  # roles lost mid-run: no report will come
        self.clock: str | None = None
        self.t_end: float | None = None
        self.stopped: str | None = None
        self.started = False
        self.finalised = False
        self.malformed = 0
        self.flush_every = FLUSH_EVERY if serve else FLUSH_EVERY_FILE
        self.cdf_every = CDF_EVERY if serve else CDF_EVERY_FILE
        # The bus admits only messages sealed with the run's key, so a foreign publisher
        # in the namespace can neither end nor fake the run.
        bus.subscribe("ctl/*")
        bus.subscribe("telemetry/**")
        bus.subscribe("report/**", limit=None)  # a long run's report is big
        for key in ("ctl/ready", "report/logger"):
            bus.declare(key)
        bus.watch_liveliness("alive/supervisor")
        bus.token("alive/logger")
        # Subscribed, the logger answers the supervisor at once (in a virtual-time run, see
        # ``handle``); rerun is imported and the sinks opened meanwhile (``opener``, on a
        # thread: 0.5 s, seconds on a loaded machine, and every run with a logger waited for
        # it before it could start). What arrives before they are open waits in ``held`` and
        # is recorded in order as soon as they are; the recording is the same. The sinks
        # cannot fail for a reason known beforehand (``check_sinks`` ran before the logger
        # connected); if they fail anyway, the logger says why and leaves, which fails the
        # run.
        self.opener = opener if opener is not None else SinkOpener(
            run_id, self.record, serve, port, setup.n, bool(setup.scenario.controller.updates),
            medium=setup.scenario.network.medium.shared)
        self.opener.joined()
        self.recorder: Recorder | None = None  # once the sinks are open
        self.rec: Any = None
        self.held: list[Inbound] = []  # telemetry received before the sinks were open
        self.received: dict[str, int] = {}  # observations received, per role
        self.meta: dict[str, Any] = {}

    def attach(self) -> str | None:
        """Once the opener is done: the recording's static parts, then what was held.
        The problem if the sinks could not be opened."""
        if self.opener.error is not None:
            return self.opener.error
        from viz.recorder import Recorder, metadata

        self.rec = self.opener.rec
        self.recorder = Recorder(self.setup)
        self.meta = metadata(self.setup, self.run_id, self.clock)
        self.recorder.log_static(self.rec, self.meta)
        held, self.held = self.held, []
        for msg in held:
            self._telemetry(msg.body)
        return None

    # -- the loop ------------------------------------------------------------
    def expected(self) -> int | None:
        """Observations the roles say they sent, once every report is in."""
        if set(self.names) - self.gone - set(self.reports):
            return None
        return sum(int(r.get("obs_sent", 0)) for r in self.reports.values())

    def complete(self) -> bool:
        """Every report is in and, from each role that reported, as many observations as
        it says it sent. Counted per role: a total would let what a lost role sent before
        it went stand in for what another's telemetry still has on its way."""
        if self.expected() is None or self.recorder is None:
            return False
        return all(self.received.get(role, 0) >= int(rep.get("obs_sent", 0))
                   for role, rep in self.reports.items())

    def serve(self) -> int:
        """Record until the run is complete (0) or ends otherwise (1); always finalise."""
        t0 = time.monotonic()
        # as long as the supervisor may wait for everyone to come up (faults.start_timeout)
        wait_start = max(START_TIMEOUT, start_timeout(self.setup.n + 3))
        last_msg = last_flush = last_cdf = t0
        finish_at: float | None = None
        while True:
            if self.recorder is None and self.opener.done.is_set():
                problem = self.attach()
                if problem is not None:
                    return self.fail(problem)
            now = time.monotonic()
            if not self.started and now - t0 > wait_start:
                return self.finalise(f"no start from the supervisor within {wait_start:.0f} s")
            if self.started and now - last_msg > IDLE_TIMEOUT:
                return self.finalise(f"nothing received for {IDLE_TIMEOUT:.0f} s")
            if finish_at is not None and now - finish_at > COMPLETE_WAIT:
                return self.finalise(
                    f"incomplete after {COMPLETE_WAIT:.0f} s: reports from "
                    f"{sorted(self.reports)}, observations {self.recorder.observations} "
                    f"of {self.expected()}"
                )
            if self.started and finish_at is None:
                # Mid-run nothing here is urgent: wake a few dozen times a second and take
                # all that queued, rather than once per message; every wake-up takes the GIL
                # from the zenoh thread and a core from the roles, whose supersteps are the
                # run's wall time.
                time.sleep(BATCH_WAIT)
                msg = self.bus.get(0)
            else:
                msg = self.bus.get(0.05)
            # Drain everything that is queued before doing slower work.
            while msg is not None:
                last_msg = time.monotonic()
                outcome = self.handle(msg)
                if outcome is not None:
                    return self.finalise(outcome)
                if self.t_end is not None and finish_at is None:
                    finish_at = time.monotonic()
                if self.complete() and self.t_end is not None:
                    return self.finalise(None)
                if self.recorder is not None and self.recorder.pending_rows() > FLUSH_ROWS:
                    break
                msg = self.bus.get(0)
            if self.complete() and self.t_end is not None:
                return self.finalise(None)
            if self.recorder is None:
                continue
            now = time.monotonic()
            if now - last_flush > self.flush_every or self.recorder.pending_rows() > FLUSH_ROWS:
                last_flush = now
                self.recorder.flush(self.rec)
            if self.recorder.cdf_dirty and now - last_cdf > self.cdf_every:
                last_cdf = now
                self.recorder.log_cdf(self.rec, self.recorder.t_max)

    def handle(self, msg: Inbound) -> str | None:
        """Process one message; a string ends the recording early (the reason)."""
        key = msg.key
        if key == "@alive":
            if str(msg.body).startswith("DELETE"):
                return "the supervisor is gone (launcher stopped or router lost)"
            return None
        o = msg.body
        if key == "ctl/ready":
            return None  # the roles (and we) answering the supervisor
        # Each process speaks for itself; control comes from the supervisor alone.
        if key.startswith(("telemetry/", "report/")):
            speaker = key.split("/", 1)[1]
        elif key == "ctl/halt":
            speaker = str(o.get("role")) if isinstance(o, dict) else ""
        else:
            speaker = "supervisor"
        if not isinstance(o, dict) or msg.sender != speaker:
            self.malformed += 1
            return None
        if key.startswith("telemetry/"):
            obs = o.get("obs")
            self.received[speaker] = self.received.get(speaker, 0) + (
                len(obs) if isinstance(obs, list) else 0)
            if self.recorder is None:
                self.held.append(msg)
            else:
                self._telemetry(o)
        elif key.startswith("report/"):
            role = key.split("report/", 1)[1]
            if role in self.names:
                self.reports[role] = o
        elif key.endswith("ctl/prepare"):
            # In real time, rerun's import and the sinks' opening (0.3-0.6 s of CPU) must not
            # run beside the roles' first second, whose delays are measured: ready only once
            # they are open (the supervisor asks again every 0.1 s). A virtual-time run is
            # only slowed a little by them, and waited for them in full before.
            if o.get("clock") == "realtime" and self.recorder is None:
                return None
            if self.bus.matched("ctl/ready"):
                self.bus.publish(
                    "ctl/ready",
                    {"role": "logger", "scenario": self.setup.fingerprint},
                )
        elif key.endswith("ctl/start"):
            self.started = True
            self.clock = str(o.get("clock", "virtual"))
            if self.recorder is not None:  # else it goes with the static parts
                self.meta["clock"] = self.clock
                self.recorder.log_meta(self.rec, self.meta)
        elif key.endswith("ctl/finish"):
            self.t_end = float(o["t_end"])
            # Roles lost mid-run (--on-fault continue) send no report: do not wait for one.
            lost = o.get("lost")
            if isinstance(lost, list):
                self.gone |= {str(r) for r in lost} & set(self.names)
            if o.get("stopped") and self.stopped is None:
                self.stopped = str(o["stopped"])
        elif key.endswith("ctl/halt"):
            self.stopped = self.stopped or str(o.get("reason"))
        elif key.endswith("ctl/abort"):
            return "aborted by the supervisor"
        return None

    def _telemetry(self, o: dict[str, Any]) -> None:
        assert self.recorder is not None
        for body in o.get("obs", []):
            try:
                self.recorder.add(body)
            except (KeyError, TypeError, ValueError, IndexError):
                self.malformed += 1  # counted as received: it was sent

    # -- the end -------------------------------------------------------------
    def finalise(self, problem: str | None) -> int:
        """Flush, write the result and the footer, then report. Safe to call twice."""
        if self.finalised:
            return 0 if problem is None else 1
        self.finalised = True
        # A second Ctrl-C or the launcher's SIGTERM must not cut the footer in half.
        old = {s: signal.signal(s, signal.SIG_IGN) for s in (signal.SIGTERM, signal.SIGINT)}
        try:
            if self.recorder is None and not self.started:
                self._drain()  # a ctl/start or telemetry already here counts
            if self.recorder is None and not self.started and not self.held and (
                    self.opener.cancel()):
                # Ended before the run started and before the sinks were being opened:
                # nothing to record, and no file (see SinkOpener).
                self._report_failure(f"{problem or 'ended'} before the run started; no "
                                     "recording made", prefix="")
                return 1
            if self.recorder is None:
                # Ended before the sinks were open: they are, soon, and the recording
                # holds what came until now, as any recording that ends early.
                self.opener.done.wait(OPEN_WAIT)
                failed = self.attach() if self.opener.done.is_set() else (
                    f"the sinks did not open within {OPEN_WAIT:.0f} s")
                if failed is not None:
                    self._report_failure(failed)
                    return 1
            assert self.recorder is not None
            t_end = self.t_end if self.t_end is not None else self.recorder.t_max
            self.recorder.end(t_end)
            self.recorder.flush(self.rec)
            self.recorder.log_cdf(self.rec, t_end)
            result = {
                "complete": problem is None,
                "problem": problem,
                "clock": self.clock,
                "t_end": self.t_end,
                "stopped": self.stopped,
                "observations": self.recorder.observations,
                "expected": self.expected(),
                "rows": self.recorder.rows,
                "malformed_telemetry": self.malformed,
                # Times are in the transmission rows already; keep the rest for inspect.
                "reports": {
                    k: {f: v for f, v in r.items() if f != "times"}
                    for k, r in self.reports.items()
                },
            }
            self.recorder.log_result(self.rec, result)
            self.rec.flush()
            self.rec.disconnect()  # writes the footer
            if problem is not None:
                say(f"dectrig logger: warning: {problem}; recording finalised")
            report = {
                "path": None if self.record is None else str(self.record),
                "rows": self.recorder.rows,
                "observations": self.recorder.observations,
                "expected": self.expected(),
                "complete": problem is None,
            }
            if problem is not None:
                report["problem"] = problem
            try:
                self.bus.publish("report/logger", report)
                mark("finalised", "logger")
            except Exception:  # the router may be gone already: the file is what matters
                pass
        finally:
            for s, h in old.items():
                signal.signal(s, h)
        return 0 if problem is None else 1

    def _drain(self) -> None:
        """Take in what is queued (ending the run is decided already)."""
        for _ in range(100_000):  # bounded: the queue holds what came before the end
            msg = self.bus.get(0)
            if msg is None:
                return
            with contextlib.suppress(Exception):
                self.handle(msg)

    def fail(self, problem: str) -> int:
        """The sinks could not be opened: nothing to finalise; say so and leave (1), which
        ends the run (the supervisor sees the logger's token go)."""
        self.finalised = True
        self._report_failure(problem)
        return 1

    def _report_failure(self, problem: str, prefix: str = "cannot record or serve: ") -> None:
        say(f"dectrig logger: {prefix}{problem}")
        try:
            self.bus.publish("report/logger", {
                "path": None if self.record is None else str(self.record), "rows": 0,
                "observations": 0, "expected": self.expected(), "complete": False,
                "problem": f"{prefix}{problem}"})
        except Exception:  # the router may be gone already
            pass


class SinkOpener:
    """Opens the sinks on a thread of its own, once rerun is imported (``viz.preload``,
    started here if the process has not started it already), while the main thread
    connects to zenoh and answers the supervisor: ``done`` is set when ``rec`` (sinks
    attached) or ``error`` (why not) is there. Only these threads touch rerun until then.

    The opening thread is started by the main thread, at the process's own priority: rerun's
    batcher and file writer threads, created with the recording and its sinks, write the
    whole run. Created from the niced import thread they ran at nice 10 to the end, and on
    a loaded machine a finalisation waiting on them outlasted the launcher's patience (a
    file without footer, the fault matrix's ``launcher-SIGINT-0.86`` at load 20-35).

    A stop before the run started (``cancel``; or SIGTERM/SIGINT seen on ``stop_fd``, the
    signal module's wakeup pipe, before the logger has ``joined`` the run) makes it open
    nothing: then no file is made at all. The niced import takes seconds on a loaded
    machine (2-3 s at load 15-23 for its 0.5 s of CPU, and no thread can take its nice back
    without privilege), and a logger stopped in start-up that waited for it to write an
    empty file outlasted the launcher's grace and left the file without footer (the fault
    matrix's ``logger-SIGSTOP-0.49``). The pipe is there because the main thread can be
    inside zenoh's ``open`` (Rust, holding no Python frame) when the signal comes, and runs
    the Python handler only once that returns; the C-level handler writes the pipe at
    once."""

    def __init__(self, run_id: str, record: Path | None, serve: bool, port: int | None,
                 n: int, updates: bool, *, medium: bool = False,
                 stop_fd: int | None = None) -> None:
        self.done = threading.Event()
        self.medium = medium  # the layout gets the shared medium's views
        self.rec: Any = None
        self.error: str | None = None
        self.cancelled = False  # nothing was opened, nor will be
        self._args = (run_id, record, serve, port, n, updates)
        self._stop_fd = stop_fd
        self._lock = threading.Lock()  # cancel against the start of the opening
        self._opening = False
        self._joined = False
        preload.start()
        threading.Thread(target=self._open, name="open-sinks", daemon=True).start()

    def cancel(self) -> bool:
        """Open nothing if the opening has not begun: True then (no file is made, ``done``
        is set as soon as rerun's import lets ``_open`` see it); False if the sinks are
        being opened or are open already (wait for ``done``: the opening itself is quick,
        it runs at the process's priority)."""
        with self._lock:
            if not self._opening:
                self.cancelled = True
            return self.cancelled

    def joined(self) -> None:
        """The logger is on the bus: from now on the main thread decides (``cancel``), from
        what it received, and a signal no longer cancels the opening by itself."""
        with self._lock:
            self._joined = True

    def _stop_seen(self) -> bool:
        """SIGTERM or SIGINT arrived (the signal module's wakeup pipe, written by the
        C-level handler whatever the main thread is doing)."""
        if self._stop_fd is None:
            return False
        try:
            got = os.read(self._stop_fd, 64)
        except (BlockingIOError, OSError):
            return False
        return any(b in (signal.SIGTERM, signal.SIGINT) for b in got)

    def _open(self) -> None:
        run_id, record, serve, port, n, updates = self._args
        self.error = preload.wait()
        mark("imported", "logger")
        with self._lock:
            if not self._joined and self._stop_seen():
                self.cancelled = True
            self._opening = not self.cancelled
        try:
            if self.cancelled:
                self.error = "stopped before the recording was opened"
            elif self.error is None:
                from viz.blueprint import default_blueprint

                rec = new_recording(run_id)
                open_sinks(rec, record=record, serve=serve,
                           blueprint=default_blueprint(n, updates, medium=self.medium),
                           port=port)
                self.rec = rec
                mark("sinks", "logger")
        except Exception as exc:  # rerun cannot open a sink (file or port), or is broken
            self.error = str(exc) or type(exc).__name__
        finally:
            # rerun's objects are old for good: collections of the old generation would
            # walk them all (the logger allocates a lot per message)
            gc.freeze()
            gc.enable()
            self.done.set()


def run_logger(
    setup: Setup,
    connect: str,
    run_id: str,
    *,
    record: Path | None = None,
    serve: bool = False,
    port: int | None = None,
    direct: bool = False,
) -> int:
    """Entry point of ``dectrig logger``: the exit code."""
    install_signal_handlers()
    keep_pandas_out()  # nothing here uses it (viz.without_pandas)
    if record is None and not serve:
        say("dectrig logger: needs --record PATH or --serve")
        return 2
    # What can be known to fail is checked before the logger says it is there: after that
    # the run starts without waiting for the sinks.
    try:
        record = check_sinks(record, serve, port)
        record = None if record is None else record.absolute()
    except ValueError as exc:
        say(f"dectrig logger: cannot record or serve: {exc}")
        return 2
    opener = SinkOpener(run_id, record, serve, port, setup.n,
                        bool(setup.scenario.controller.updates),
                        medium=setup.scenario.network.medium.shared, stop_fd=stop_pipe())
    bus: Bus | None = None
    node: LoggerNode | None = None
    try:
        bus = Bus(connect, run_id, name="logger", key=run_key(), direct=direct)
        node = LoggerNode(setup, bus, run_id, record=record, serve=serve, port=port,
                          opener=opener)
        code = node.serve()
        time.sleep(0.05)  # let report/logger leave before the session closes
        return code
    except TransportError as exc:
        say(f"dectrig logger: {exc}")
        finalise_unjoined(setup, run_id, opener, str(exc))
        return 1
    except SystemExit as exc:
        mark("stop signal", "logger")
        if node is not None:
            node.finalise(f"stopped by signal (exit {exc.code})")
        else:
            finalise_unjoined(setup, run_id, opener, f"stopped by signal (exit {exc.code})")
        return 1
    except Exception as exc:
        if node is not None:
            node.finalise(f"logger error: {exc!r}")
        raise
    finally:
        if bus is not None:
            bus.close()


def run_early_logger(fd: int) -> int:
    """The early logger's life (``dectrig_net.net.processes.EarlyLogger``): read the start
    message from ``fd`` to its end, then live as :func:`run_logger`. Nothing came (the
    launcher gave up before the run started): exit 0, no sink opened. A torn message (the
    launcher could not send it whole): exit 1."""
    import pickle

    chunks = []
    while chunk := os.read(fd, 1 << 16):
        chunks.append(chunk)
    os.close(fd)
    if not chunks:
        return 0
    try:
        start = pickle.loads(b"".join(chunks))
    except Exception:  # a short write by a launcher that could not wait
        say("dectrig logger: the launcher's start message was cut short")
        return 1
    os.environ.clear()
    os.environ.update(start["env"])
    with contextlib.suppress(ImportError):  # the title is a courtesy (ps, tests)
        from setproctitle import setproctitle

        setproctitle(start["title"])
    record, serve, port = parse_logger_args(start["logger_args"])
    return run_logger(start["setup"], start["endpoint"], start["run_id"], record=record,
                      serve=serve, port=port, direct=start["direct"])


def stop_pipe() -> int | None:
    """The read end of a pipe the C-level signal handler writes each SIGTERM/SIGINT's
    number to (``signal.set_wakeup_fd``), for the sink opener; None where that cannot be
    set (not the main thread)."""
    r, w = os.pipe()
    os.set_blocking(r, False)
    os.set_blocking(w, False)
    try:
        signal.set_wakeup_fd(w, warn_on_full_buffer=False)
    except ValueError:
        os.close(r)
        os.close(w)
        return None
    return r


def finalise_unjoined(setup: Setup, run_id: str, opener: SinkOpener, problem: str) -> None:
    """Stopped before it had joined the run (a signal while zenoh opened, say): the file
    asked for is whole all the same, with the run's metadata and why it holds nothing
    (``inspect`` then says the run recorded nothing, rather than failing on a file
    without footer)."""
    old = {s: signal.signal(s, signal.SIG_IGN) for s in (signal.SIGTERM, signal.SIGINT)}
    try:
        if opener.cancel():
            say(f"dectrig logger: {problem} before the run started; no recording made")
            return
        if not opener.done.wait(OPEN_WAIT) or opener.rec is None:
            return
        from viz.recorder import Recorder, metadata

        recorder = Recorder(setup)
        recorder.log_static(opener.rec, metadata(setup, run_id, None))
        recorder.flush(opener.rec)
        recorder.log_result(opener.rec, {"complete": False, "problem": problem, "clock": None,
                                         "t_end": None, "stopped": None, "observations": 0,
                                         "expected": None, "rows": 0, "reports": {}})
        opener.rec.flush()
        opener.rec.disconnect()  # writes the footer
        mark("finalised", "logger")
    finally:
        for s, h in old.items():
            signal.signal(s, h)

"""Fault injection over a run's whole life (issue 20): a signal to the launcher (SIGTERM,
SIGINT, SIGKILL) or to one of the run's processes (SIGKILL, SIGSTOP to the plant, the
controller, a sensor, the logger, the router), at instants spread over start-up, the run
and the teardown. Whatever the case:

- the launcher exits with the documented status: 143 / 130 for SIGTERM / SIGINT, killed
  for SIGKILL; 1 when one of its processes was lost, or 0 if the fault came too late to
  matter, and then the summary is the undisturbed run's;
- no process of the run is left;
- the recording verifies (``rerun rrd verify``), unless the logger itself was SIGKILLed,
  which no program can finalise after (``inspect`` still reads such a file);
- whenever a partial summary was printed, ``inspect`` gives the same transmissions.

The instants come from a seeded generator, stratified by phase: three in start-up (from
the launcher's start to the end of the first superstep), three in the run (to the end of
supervision), two in the teardown (to the launcher's exit), each drawn uniformly in its
own slice of the phase. A phase's length is that of an undisturbed run of the same command
(measured first, on this machine, now), and a fault in the run or the teardown is timed
from the faulted run's own mark of that phase's start (``DECTRIG_TIMINGS``): a virtual
2 s run is a few tenths of a second of a 2 s launch, so instants uniform over the whole
wall time fell in start-up almost every time, and the run's own marks keep the phases
apart whatever the start-up's jitter. The default runs a handful of representative cases;
``DECTRIG_SLOW=1`` runs the whole matrix (13 faults x 8 instants, many minutes).

Timing: nothing here can fail by chance. An instant only decides *which* phase a fault
lands in, and every phase has its documented outcome, checked as such; the waits are
bounds on a process's exit (tens of seconds against the ~1 s they take), not
measurements.
"""

from __future__ import annotations

import json
import os
import random
import secrets
import signal
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import pytest
from support import ROOT

from dectrig_net.net.timings import ENV as TIMINGS_ENV
from dectrig_net.net.timings import read as read_timings

RERUN = Path(sys.executable).parent / "rerun"
SLOW = os.environ.get("DECTRIG_SLOW") == "1"
SEED = 20  # the number: the instants are the same in every session
PHASES = {"start-up": 3, "run": 3, "teardown": 2}  # instants per phase, 8 in all
# The launcher's mark that opens each phase (net/launcher.py; the launch's start opens the first)
PHASE_MARK = {"run": "first_step", "teardown": "supervised"}
LEASE = "2"  # s: a stopped (hung) process is detected this long after it stops answering
DURATION = "2"  # plant seconds (virtual time): start-up, run and teardown all take ~1 s

LAUNCHER_FAULTS = [("launcher", signal.SIGTERM), ("launcher", signal.SIGINT),
                   ("launcher", signal.SIGKILL)]
ROLES = ["plant", "controller", "sensor/2", "logger", "router"]
ROLE_FAULTS = [(r, s) for r in ROLES for s in (signal.SIGKILL, signal.SIGSTOP)]
FAULTS = LAUNCHER_FAULTS + ROLE_FAULTS


def _instants() -> list[tuple[str, float]]:
    """(phase, fraction of that phase's length), from a seeded generator: in each phase,
    one drawn uniformly in each of its equal slices."""
    rng = random.Random(SEED)
    return [(phase, (k + rng.uniform(0.0, 1.0)) / count)
            for phase, count in PHASES.items() for k in range(count)]


def _cases() -> list[Any]:
    instants = _instants()
    cases = [pytest.param(target, sig, phase, f, id=f"{target}-{sig.name}-{phase}-{f:.2f}")
             for target, sig in FAULTS for phase, f in instants]
    if SLOW:
        return cases
    # Representative by default: each a different way to end (a signal to the launcher
    # mid-run and during start-up, a killed sensor mid-run, a hung logger in start-up).
    pick = {("launcher", signal.SIGTERM, *instants[4]), ("launcher", signal.SIGINT, *instants[1]),
            ("sensor/2", signal.SIGKILL, *instants[5]), ("logger", signal.SIGSTOP, *instants[2])}
    return [c for c in cases if tuple(c.values) in pick]


def _cmdline(pid: int) -> list[str]:
    try:
        return Path(f"/proc/{pid}/cmdline").read_bytes().decode(errors="replace").split("\0")
    except OSError:
        return []


def _state(pid: int) -> str | None:
    try:
        return Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except (OSError, IndexError):
        return None


def run_processes(run_id: str) -> dict[str, int]:
    """role -> pid of the live processes whose command line names the run (not the
    launcher, which is given the run id too)."""
    found = {}
    for entry in os.listdir("/proc"):
        if not entry.isdigit() or int(entry) == os.getpid():
            continue
        cmd = " ".join(_cmdline(int(entry))).split()
        if run_id not in cmd or "dectrig_net" not in cmd or _state(int(entry)) in (None, "Z"):
            continue
        name = cmd[cmd.index("dectrig_net") + 1]
        if name == "run":
            continue
        if name == "sensor":
            name = f"sensor/{cmd[cmd.index('--index') + 1]}"
        found[name] = int(entry)
    return found


@dataclass
class Outcome:
    rc: int
    summary: dict[str, Any] | None
    stderr: str
    landed: str  # where the fault fell: "before <target> started", "sent", "after the end"
    wall: float  # launcher start to exit (s)


def launch(record: Path, run_id: str, timings: Path) -> subprocess.Popen[bytes]:
    """The run, its processes marking their phases in ``timings``."""
    return subprocess.Popen(
        [sys.executable, "-m", "dectrig_net", "run", "batch-reactor", "--duration", DURATION,
         "--lease", LEASE, "--record", str(record), "--json", "--quiet", "--run-id", run_id],
        stdin=subprocess.DEVNULL, stdout=subprocess.PIPE, stderr=subprocess.PIPE, cwd=ROOT,
        env={**os.environ, TIMINGS_ENV: str(timings)},
        start_new_session=True)  # a terminal's signals are for pytest, not the run


def launcher_mark(timings: Path, event: str) -> float | None:
    """When the launcher marked ``event`` (monotonic, as this process's clock), if it has."""
    if not timings.exists():
        return None
    for m in read_timings(str(timings)):
        if m["who"] == "launcher" and m["event"] == event:
            return float(m["t"])  # type: ignore[arg-type]
    return None


def finish(proc: subprocess.Popen[bytes], seen: dict[str, int], t0: float,
           landed: str) -> Outcome:
    try:
        out, err = proc.communicate(timeout=90)  # a bound: such runs end within seconds
    except subprocess.TimeoutExpired:
        os.killpg(proc.pid, signal.SIGKILL)
        out, err = proc.communicate()
    wall = time.monotonic() - t0
    text = out.decode().strip()
    summary = json.loads(text.splitlines()[-1]) if text else None
    return Outcome(proc.returncode, summary, err.decode(errors="replace"), landed, wall)


def faulted(target: str, sig: signal.Signals, phase: str, at: float,
            record: Path) -> tuple[Outcome, str, dict[str, int]]:
    """The run with ``sig`` sent to ``target`` ``at`` s after ``phase`` began (the launcher's
    start, or its mark of that phase)."""
    run_id = f"matrix-{secrets.token_hex(4)}"
    timings = record.with_suffix(".timings")
    t0 = time.monotonic()
    proc = launch(record, run_id, timings)
    seen: dict[str, int] = {}
    landed = "sent"
    anchor: float | None = t0 if phase == "start-up" else None
    while True:  # remember every process of the run (a bounded poll, 10 ms)
        seen.update(run_processes(run_id))
        if anchor is None:
            anchor = launcher_mark(timings, PHASE_MARK[phase])
            if anchor is None and (proc.poll() is not None or time.monotonic() > t0 + 60):
                landed = f"after the end (no {PHASE_MARK[phase]} mark)"
                return finish(proc, seen, t0, landed), run_id, seen
        if anchor is not None and time.monotonic() >= anchor + at:
            break
        time.sleep(0.01)
    if target == "launcher":
        if _state(proc.pid) in (None, "Z"):
            landed = "after the end"
        else:
            os.kill(proc.pid, sig)
    else:
        while target not in seen and proc.poll() is None and time.monotonic() < t0 + 60:
            time.sleep(0.01)  # not started yet: the fault lands as soon as it is
            seen.update(run_processes(run_id))
        if target not in seen:
            landed = "after the end"
        else:
            try:
                os.kill(seen[target], sig)
            except ProcessLookupError:
                landed = "after the end"
    try:
        return finish(proc, seen, t0, landed), run_id, seen
    finally:
        for pid in seen.values():  # clean-up only (by pid, never by name)
            if _state(pid) in ("T", "t"):
                os.kill(pid, signal.SIGKILL)


def _outcome(out: Outcome) -> str:
    """One line for the matrix's table: what the run made of the fault."""
    if out.landed.startswith("after the end"):
        return f"{out.landed}: rc {out.rc}"
    if out.summary is None:
        return f"rc {out.rc}, no summary (stopped before the run started, or it failed)"
    stopped = out.summary.get("stopped")
    if stopped:
        return f"rc {out.rc}, partial summary to t = {stopped['time']:.4f} s"
    return f"rc {out.rc}, complete summary (the fault came as the run was ending)"


def transmissions(summary: dict[str, Any]) -> dict[int, int]:
    return {int(s["index"]): int(s["transmissions"]) for s in summary["sensors"]}


def inspected(record: Path) -> tuple[int, dict[str, Any] | None, str]:
    proc = subprocess.run([sys.executable, "-m", "dectrig_net", "inspect", str(record), "--json"],
                          capture_output=True, text=True, timeout=120, cwd=ROOT)
    return proc.returncode, json.loads(proc.stdout) if proc.returncode == 0 else None, proc.stderr


@dataclass
class Undisturbed:
    out: Outcome
    phases: dict[str, float]  # phase -> its length (s)


@pytest.fixture(scope="module")
def undisturbed() -> Undisturbed:
    """An undisturbed run of the same command: its phases' lengths spread the instants, its
    summary is what a fault that came too late must leave."""
    with tempfile.TemporaryDirectory(prefix="dectrig-matrix-") as tmp:
        timings = Path(tmp) / "ref.timings"
        t0 = time.monotonic()
        proc = launch(Path(tmp) / "ref.rrd", f"matrix-{secrets.token_hex(4)}", timings)
        out = finish(proc, {}, t0, "none")
        assert out.rc == 0 and out.summary is not None, out.stderr
        first, supervised = (launcher_mark(timings, PHASE_MARK[p]) for p in ("run", "teardown"))
    assert first is not None and supervised is not None, "the launcher marked no phases"
    return Undisturbed(out, {"start-up": first - t0, "run": supervised - first,
                             "teardown": t0 + out.wall - supervised})


@pytest.mark.timeout(240)
# every case reads the `undisturbed` run: one worker (--dist loadgroup) makes it once
@pytest.mark.xdist_group("fault-matrix")
@pytest.mark.parametrize("target, sig, phase, fraction", _cases())
def test_a_fault_at_any_instant_ends_as_documented(
    target: str, sig: signal.Signals, phase: str, fraction: float, undisturbed: Undisturbed,
    tmp_path: Path
) -> None:
    record = tmp_path / "run.rrd"
    at = fraction * undisturbed.phases[phase]
    out, run_id, _seen = faulted(target, sig, phase, at, record)
    where = (f"{target} {sig.name} {at:.3f} s into {phase} ({out.landed}): rc {out.rc}\n"
             f"{out.stderr}")
    print(f"\nMATRIX {target:<10} {sig.name:<8} {phase:<8} +{at:5.3f} s  {_outcome(out)}")
    assert "Traceback" not in out.stderr, where
    # the documented exit status
    if target == "launcher" and out.rc != 0:
        assert out.rc == {signal.SIGTERM: 143, signal.SIGINT: 130, signal.SIGKILL: -9}[sig], where
    elif out.rc == 0:
        # too late to matter: the launcher was leaving (its last Python instruction done,
        # os._exit under way), or the role had done its part, or a SIGSTOP the run outlived.
        # Then the result is the undisturbed run's.
        assert out.summary is not None and not out.summary.get("stopped"), where
        assert transmissions(out.summary) == transmissions(undisturbed.out.summary), where
    else:
        assert out.rc == 1 and "error:" in out.stderr, where
    # no process left: a SIGKILLed launcher's children see it gone (the router its pid,
    # the roles and the logger the supervisor's token, within the lease)
    deadline = time.monotonic() + 30.0
    while (left := run_processes(run_id)) and time.monotonic() < deadline:
        time.sleep(0.05)
    assert not left, f"left behind: {left}; {where}"
    # the recording
    logger_killed = target == "logger" and sig == signal.SIGKILL and out.landed == "sent"
    if not record.exists():
        # only if the run never started: the logger had not been forked yet, or was stopped
        # before it had set up its sinks (still importing), or was SIGKILLed
        assert out.summary is None or logger_killed, where
        return
    if not logger_killed:
        verify = subprocess.run([str(RERUN), "rrd", "verify", str(record)], capture_output=True,
                                text=True, timeout=120)
        assert verify.returncode == 0, f"{verify.stderr}\n{where}"
    rc, summary, err = inspected(record)
    partial = out.summary is not None and out.summary.get("stopped")
    if partial:
        assert rc == 0 and summary is not None, f"{err}\n{where}"
        # Every sensor that reported: the same count. A lost sensor sends no report (the
        # summary has the count its last heartbeat gave, in "lost"); the recording has the
        # transmissions whose telemetry left it before it died. Neither bounds the other.
        lost = {int(r.split("/")[1]) for r in out.summary.get("lost", {})}
        got, want = transmissions(summary), transmissions(out.summary)
        assert {i: n for i, n in got.items() if i not in lost} == {
            i: n for i, n in want.items() if i not in lost}, where
    else:
        # nothing printed: the file holds what was recorded, or nothing if the run had not
        # started ("no V rows"), and says so in one line
        assert rc == 0 or ("error:" in err and "Traceback" not in err), f"{err}\n{where}"

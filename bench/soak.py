"""Soak benchmark (not a test): a long run and each process's memory.

Runs ``batch-reactor`` (default) on the networked testbed -- a router and one OS
process per role, this process being the launcher and supervisor -- and samples
``VmRSS`` of every process from ``/proc/<pid>/status``. Memory must be flat after the
first minute: no process keeps a growing history (a sensor's transmission instants,
which its final report carries, are the run's results: 64 bytes each, printed).

Virtual time (default) samples every ``--every`` plant seconds. ``--clock realtime
--record F`` is the soak of the issue: the logger records to F, RSS is sampled at one
wall minute and at the end, and the recording's size, the time ``dectrig inspect F``
takes and its transmissions (against the run's summary) are printed, with the
transmissions of ``simulate`` for the same setup (real time differs from it by the
wall clock's jitter, virtual time not at all).

    .venv/bin/python bench/soak.py                 # 600 s plant time, virtual
    .venv/bin/python bench/soak.py --duration 20   # a quick check
    .venv/bin/python bench/soak.py --clock realtime --duration 600 --record /tmp/soak.rrd

``--probe NAME`` (repeatable; bench-only, see ``bench/logger_probe.py``) looks inside the
logger: ``stats`` (glibc's, pyarrow's and CPython's shares of its memory, rerun's and
pyarrow's mimalloc arenas apart), ``noop-rerun`` (rerun's calls made no-ops), ``trim``
(``malloc_trim`` every ``--every`` s), ``tracemalloc``, ``capture`` (the telemetry saved for
``bench/logger_replay.py``), ``as-built`` / ``purge-only`` (the logger's allocator settings,
``viz.preload.bound_memory``, left out / only mimalloc's). Other allocator settings go in the
environment of this command (``MALLOC_ARENA_MAX=2 ...``): the roles and the logger are
forked from it.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import logger_probe  # bench/, beside this script

from dectrig_net.net.launcher import Launch
from dectrig_net.scenario import load_scenario
from dectrig_net.sim.engine import simulate
from dectrig_net.sim.prepare import prepare

ROOT = Path(__file__).resolve().parents[1]
FIRST_MINUTE = 60.0  # wall seconds (real time): memory must be flat from here on


def rss_kib(pid: int) -> int | None:
    """Resident set size in KiB, or None once the process is gone."""
    try:
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            if line.startswith("VmRSS:"):
                return int(line.split()[1])
    except (FileNotFoundError, ProcessLookupError):
        return None
    return None


def rss_parts(pid: int) -> dict[str, int] | None:
    """Resident KiB by kind of mapping (``/proc/<pid>/smaps``): ``heap`` (the brk heap: the
    main malloc arena and CPython's small objects), ``anon`` (anonymous mappings: other
    threads' malloc arenas, large allocations, CPython's arenas, Rust's allocations) and
    ``file`` (code and data of the libraries); None once the process is gone."""
    parts = {"heap": 0, "anon": 0, "file": 0}
    kind = "anon"
    try:
        text = Path(f"/proc/{pid}/smaps").read_text()
    except (FileNotFoundError, ProcessLookupError, PermissionError):
        return None
    for line in text.splitlines():
        head = line.split(maxsplit=5)
        if len(head) >= 5 and "-" in head[0] and not head[0].endswith(":"):
            path = head[5] if len(head) == 6 else ""
            kind = "heap" if path == "[heap]" else "anon" if not path or path.startswith(
                "[") else "file"
        elif line.startswith("Rss:"):
            parts[kind] += int(line.split()[1])
    return parts


def slope(points: list[tuple[float, int | None]]) -> float | None:
    """Least-squares slope (KiB per wall second) of RSS against time, or None (too few)."""
    pts = [(t, float(v)) for t, v in points if v is not None]
    if len(pts) < 3:
        return None
    mt = sum(t for t, _ in pts) / len(pts)
    mv = sum(v for _, v in pts) / len(pts)
    den = sum((t - mt) ** 2 for t, _ in pts)
    return sum((t - mt) * (v - mv) for t, v in pts) / den if den > 0 else None


def transmissions(summary: dict[str, Any]) -> dict[int, int]:
    return {int(s["index"]): int(s["transmissions"]) for s in summary["sensors"]}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenario", default="batch-reactor")
    ap.add_argument("--duration", type=float, default=600.0, help="plant seconds")
    ap.add_argument("--every", type=float, default=60.0,
                    help="seconds between samples (plant s in virtual time, wall s in real)")
    ap.add_argument("--clock", choices=["virtual", "realtime"], default="virtual")
    ap.add_argument("--record", type=Path, default=None, help="with the logger, to this file")
    ap.add_argument("--json", type=Path, default=None, help="also write the samples here")
    ap.add_argument("--smaps", action="store_true",
                    help="also sample each process's RSS by kind of mapping (heap/anon/file)")
    ap.add_argument("--probe", action="append", default=[], choices=logger_probe.PROBES,
                    help="bench-only probes inside the logger (repeatable)")
    args = ap.parse_args(argv)
    probe_out: Path | None = None
    if args.probe:
        probe_out = Path(tempfile.mkstemp(prefix="soak-probe-", suffix=".jsonl")[1])
        logger_probe.install(set(args.probe), probe_out, args.every)

    setup = prepare(load_scenario(args.scenario), duration=args.duration)
    pids: dict[str, int] = {"launcher": os.getpid()}
    samples: list[dict[str, Any]] = []  # {"t": plant time, "wall": s, "rss": {name: KiB}}
    wall0 = time.monotonic()
    realtime = args.clock == "realtime"
    # the first sample once under way; in real time every ``--every`` wall seconds from the
    # start, so that the first minute's rise shows too (growth is counted from the sample
    # at FIRST_MINUTE on)
    next_at = [args.every if realtime else 1.0]

    def sample(t: float) -> None:
        rss = {name: rss_kib(pid) for name, pid in pids.items()}
        samples.append({"t": t, "wall": time.monotonic() - wall0, "rss": rss})
        if args.smaps:
            samples[-1]["parts"] = {name: rss_parts(pid) for name, pid in pids.items()}

    def started(children: dict[str, int]) -> None:
        pids.update(children)

    def progress(t: float, _tx: int, _lag: float | None) -> None:
        # Called by the supervisor's loop (at most every 0.2 s wall): cheap enough.
        now = time.monotonic() - wall0 if realtime else t
        if now >= next_at[0]:
            sample(t)
            next_at[0] = (int(now / args.every) + 1) * args.every
        elif t >= args.duration - 1.0 and samples and samples[-1]["t"] < args.duration - 1.0:
            sample(t)  # the last sample close to the end, while every process still runs

    logger_args = None if args.record is None else ["--record", str(args.record)]
    launch = Launch(setup, clock=args.clock, progress=progress, on_started=started,
                    logger_args=logger_args)
    summary = launch.run()
    wall = time.monotonic() - wall0
    if len(samples) < 2:
        print("too few samples (run too short?)", file=sys.stderr)
        return 1
    base = samples[0]
    if realtime:  # the first sample at or after the first minute
        base = next((s for s in samples if s["wall"] >= FIRST_MINUTE), samples[0])
    first, last = base, samples[-1]
    later = [s for s in samples if s["wall"] >= first["wall"]]
    print(f"{args.scenario}, {args.clock}: {args.duration:g} s plant time in {wall:.1f} s wall, "
          f"{sum(s['transmissions'] for s in summary['sensors'])} transmissions; "
          f"load {os.getloadavg()[0]:.2f} at the end")
    print(f"{'process':<12} {'RSS first':>10} {'RSS end':>10} {'growth':>8} {'slope':>9}   (KiB, "
          f"KiB/min; first at wall {first['wall']:.0f} s, t={first['t']:.1f} s; end at wall "
          f"{last['wall']:.0f} s, t={last['t']:.1f} s; slope: least squares over the "
          f"{len(later)} samples from the first)")
    for name in pids:
        a, b = first["rss"].get(name), last["rss"].get(name)
        growth = "-" if a is None or b is None else f"{b - a:+d}"
        rate = slope([(s["wall"], s["rss"].get(name)) for s in later])
        print(f"{name:<12} {a if a is not None else '-':>10} {b if b is not None else '-':>10} "
              f"{growth:>8} {'-' if rate is None else f'{60 * rate:+.0f}':>9}")
    # A sensor keeps its transmission instants and values for its report (two Python
    # floats in two lists: 64 bytes each): that part of the growth is the results.
    for e in summary["sensors"]:
        print(f"sensor/{e['index']}: {e['transmissions']} transmissions, "
              f"results held {64 * e['transmissions'] // 1024} KiB")
    t0 = time.perf_counter()
    reference = simulate(setup)
    print(f"simulate (same setup, {time.perf_counter() - t0:.1f} s): "
          f"{sum(transmissions(reference).values())} transmissions; run "
          f"{transmissions(summary)} against simulate {transmissions(reference)}")
    if args.record is not None and not {"noop-rerun", "no-footer"} & set(args.probe):
        t0 = time.perf_counter()
        proc = subprocess.run([sys.executable, "-m", "dectrig_net", "inspect", str(args.record),
                               "--json"], capture_output=True, text=True, cwd=ROOT, timeout=600)
        took = time.perf_counter() - t0
        same = proc.returncode == 0 and transmissions(json.loads(proc.stdout)) == transmissions(
            summary)
        print(f"recording {args.record}: {args.record.stat().st_size / 1e6:.1f} MB; inspect "
              f"{took:.1f} s (load {os.getloadavg()[0]:.2f}), exit {proc.returncode}, "
              f"transmissions {'equal' if same else 'DIFFERENT'} to the run's summary")
    if args.smaps:
        print("RSS by mapping, first -> end (KiB): heap / anon / file")
        for name in pids:
            a, b = first.get("parts", {}).get(name), last.get("parts", {}).get(name)
            if a and b:
                print(f"{name:<12} " + "   ".join(
                    f"{k} {a[k]} -> {b[k]} ({b[k] - a[k]:+d})" for k in ("heap", "anon", "file")))
    if probe_out is not None:
        print("\n".join(logger_probe.report(probe_out, FIRST_MINUTE if realtime else 0.0)))
        print(f"(the probe's samples: {probe_out})")
    if args.json is not None:
        args.json.write_text(json.dumps({"pids": pids, "samples": samples, "wall": wall}))
    return 0


if __name__ == "__main__":
    sys.exit(main())

"""Bench-only probes inside the logger process of a soak (``bench/soak.py --probe ...``).

Not a product option: :func:`install` wraps ``viz.logger.run_logger`` in the launcher's
process before the run starts; the launcher forks the logger, whose child then runs the
wrapper. Each probe changes one thing or only looks:

- ``stats`` (always on with a probe): a thread that writes, every ``every`` wall seconds, one
  JSON line to ``out``: RSS, glibc's heap (``mallinfo2``: bytes in use and free but kept, in
  the main and the other arenas, and in ``mmap``-ed blocks), pyarrow's pool (its bytes in use),
  CPython's traced heap when ``tracemalloc`` runs, and the count of objects the collector
  tracks. What grows among them is where the RSS goes; what grows in none of them is native
  memory outside glibc (rerun's and zenoh's own allocators, mimalloc in ``rerun_bindings``).
- ``noop-rerun``: every ``RecordingStream.log`` and ``send_columns`` returns at once (the
  columns are still built, the sinks still opened): rerun's share of the growth against the
  rest in one run.
- ``no-footer``: the file sink made with ``write_footer=False`` (the file then does not
  verify): the footer's share (rerun keeps its manifest in memory until the file is closed).
- ``sync-flush``: every batch of ``send_columns`` is followed by the stream's blocking
  ``flush``, so that rerun's batcher and file writer are done with it (and have freed it)
  before the main thread logs again: allocation and release in rerun's allocator never
  overlap across threads.
- ``trim``: ``malloc_trim(0)`` every ``every`` seconds: if that gives the memory back it was
  free memory glibc kept (fragmentation), not memory in use.
- ``tracemalloc``: CPython's allocations traced, the top growing lines written at the end.
- ``as-built``: the logger's allocator settings left out (``viz.preload.bound_memory`` does
  nothing: rerun's mimalloc purges late, glibc's thresholds move), to measure them against;
  ``purge-only``: only mimalloc's zero purge delay, glibc as built.
- ``capture``: every telemetry message the logger records is appended, pickled, to
  ``out`` with the suffix ``.telemetry.pkl`` (with its wall instant), for
  ``bench/logger_replay.py``: the same rows fed to the recorder without zenoh or the run.
"""

from __future__ import annotations

import ctypes
import gc
import json
import threading
import time
from collections import Counter
from pathlib import Path
from typing import Any

PROBES = ("stats", "noop-rerun", "no-footer", "sync-flush", "trim", "tracemalloc", "capture",
          "as-built", "purge-only")


class MallInfo2(ctypes.Structure):
    """glibc's ``struct mallinfo2`` (all ``size_t``)."""

    _fields_ = [(name, ctypes.c_size_t) for name in (
        "arena", "ordblks", "smblks", "hblks", "hblkhd", "usmblks", "fsmblks", "uordblks",
        "fordblks", "keepcost")]


def _libc() -> Any:
    libc = ctypes.CDLL("libc.so.6")
    libc.mallinfo2.restype = MallInfo2
    libc.malloc_trim.argtypes = [ctypes.c_size_t]
    return libc


def _rss_kib() -> int:
    for line in Path("/proc/self/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1])
    return -1


def anon_parts(smaps: str = "/proc/self/smaps", min_mib: int = 512) -> dict[str, int]:
    """Resident KiB of each anonymous mapping of at least ``min_mib`` MiB (by start address:
    the allocators' arenas, one per mimalloc: rerun_bindings' and pyarrow's), and of all the
    other anonymous mappings together (``"rest"``: glibc's thread arenas, CPython's object
    arenas, large blocks, thread stacks)."""
    out: dict[str, int] = {"rest": 0}
    key: str | None = None
    for line in Path(smaps).read_text().splitlines():
        head = line.split()
        if len(head) >= 5 and "-" in head[0] and not head[0].endswith(":"):
            a, b = (int(x, 16) for x in head[0].split("-"))
            anon = len(head) == 5 or head[5].startswith("[anon")
            key = None if not anon else head[0].split("-")[0] if b - a >= min_mib << 20 else (
                "rest")
        elif key is not None and line.startswith("Rss:"):
            out[key] = out.get(key, 0) + int(head[1])
    return out


def _sample(libc: Any, t0: float) -> dict[str, Any]:
    import tracemalloc

    mi = libc.mallinfo2()
    row: dict[str, Any] = {
        "wall": time.monotonic() - t0,
        "rss": _rss_kib(),
        # KiB: in use from the arenas (uordblks) and mmap-ed blocks (hblkhd); free but kept
        "glibc_used": (mi.uordblks + mi.hblkhd) // 1024,
        "glibc_free": mi.fordblks // 1024,
        "gc_objects": len(gc.get_objects()),
        "anon": anon_parts(),
    }
    try:
        import pyarrow as pa

        row["arrow"] = pa.total_allocated_bytes() // 1024
    except ImportError:
        pass
    if tracemalloc.is_tracing():
        row["traced"] = tracemalloc.get_traced_memory()[0] // 1024
    return row


def _types() -> Counter[str]:
    """How many objects of each type the cyclic collector tracks (frozen ones excluded)."""
    return Counter(type(o).__qualname__ for o in gc.get_objects())


def install(probes: set[str], out: Path, every: float) -> None:
    """Wrap the logger's entry point so that its process runs ``probes`` (see the module)."""
    import viz.logger as logger_module
    import viz.preload

    if {"as-built", "purge-only"} & probes:
        import os

        def purge_only() -> None:
            for key, value in viz.preload.MIMALLOC_ENV.items():
                os.environ.setdefault(key, value)

        # looked up when the forked logger calls it (dectrig_net.net.processes)
        viz.preload.bound_memory = (  # type: ignore[assignment]
            purge_only if "purge-only" in probes else lambda: None)
    original = logger_module.run_logger

    def wrapped(*args: Any, **kwargs: Any) -> int:
        libc = _libc()
        t0 = time.monotonic()
        if "tracemalloc" in probes:
            import tracemalloc

            tracemalloc.start(8)
        if "noop-rerun" in probes:
            import rerun as rr

            def nothing(*_a: Any, **_k: Any) -> None:
                return None

            rr.RecordingStream.log = nothing  # type: ignore[method-assign]
            rr.RecordingStream.send_columns = nothing  # type: ignore[method-assign]
        if "no-footer" in probes:
            import rerun as rr

            file_sink = rr.FileSink

            def without_footer(path: Any, **_k: Any) -> Any:
                return file_sink(path, write_footer=False)

            rr.FileSink = without_footer  # type: ignore[misc]
        if "sync-flush" in probes:
            import viz.recorder

            send = viz.recorder.Recorder.flush

            def flush_and_wait(self: Any, rec: Any) -> None:
                send(self, rec)
                rec.flush()

            viz.recorder.Recorder.flush = flush_and_wait  # type: ignore[method-assign]
        if "capture" in probes:
            import pickle

            import viz.logger

            record = viz.logger.LoggerNode._telemetry
            sink = out.with_suffix(".telemetry.pkl").open("ab")

            def capture(self: Any, o: dict[str, Any]) -> None:
                pickle.dump((time.monotonic() - t0, o), sink, protocol=pickle.HIGHEST_PROTOCOL)
                record(self, o)

            viz.logger.LoggerNode._telemetry = capture  # type: ignore[method-assign]
        snapshots: list[Any] = []
        types: list[Counter[str]] = []  # what the collector tracked after the first minute

        def watch() -> None:
            with out.open("a") as f:
                while True:
                    if "trim" in probes:
                        before = _rss_kib()
                        libc.malloc_trim(0)
                        row = _sample(libc, t0)
                        row["trimmed"] = before - row["rss"]
                    else:
                        row = _sample(libc, t0)
                    f.write(json.dumps(row) + "\n")
                    f.flush()
                    if row["wall"] > 60 and not types:
                        types.append(_types())
                    if "tracemalloc" in probes and len(snapshots) < 1 and row["wall"] > 60:
                        import tracemalloc

                        snapshots.append(tracemalloc.take_snapshot())
                    time.sleep(every)

        threading.Thread(target=watch, name="probe", daemon=True).start()
        try:
            return original(*args, **kwargs)
        finally:
            if types:
                grown = (_types() - types[0]).most_common(8)
                with out.open("a") as f:
                    f.write(json.dumps({"gc_types_grown": grown}) + "\n")
            if snapshots:
                import tracemalloc

                diff = tracemalloc.take_snapshot().compare_to(snapshots[0], "traceback")
                with out.open("a") as f:
                    top = [{"size_diff": d.size_diff, "count_diff": d.count_diff,
                            "where": [str(fr) for fr in d.traceback.format()[-6:]]}
                           for d in diff[:12]]
                    f.write(json.dumps({"tracemalloc_top": top}) + "\n")

    logger_module.run_logger = wrapped  # type: ignore[assignment]


def report(out: Path, since: float) -> list[str]:
    """Lines summarising the probe's samples from wall ``since`` on: each series' first and
    last value and its least-squares slope per minute (KiB)."""
    rows, top, grown = [], None, None
    for line in out.read_text().splitlines():
        o = json.loads(line)
        if "tracemalloc_top" in o:
            top = o["tracemalloc_top"]
        elif "gc_types_grown" in o:
            grown = o["gc_types_grown"]
        else:
            rows.append(o)
    later = [r for r in rows if r["wall"] >= since] or rows
    lines = [f"logger probe: {len(later)} samples from wall {later[0]['wall']:.0f} s to "
             f"{later[-1]['wall']:.0f} s (KiB; slope KiB/min, least squares)"]
    keys = ["rss", "glibc_used", "glibc_free", "arrow", "traced", "gc_objects", "trimmed"]
    for r in later:
        for k, v in r.pop("anon", {}).items():
            r[f"anon {k}"] = v
            if f"anon {k}" not in keys:
                keys.append(f"anon {k}")
    for key in keys:
        pts = [(r["wall"], r[key]) for r in later if key in r]
        if len(pts) < 2:
            continue
        n = len(pts)
        mt = sum(t for t, _ in pts) / n
        mv = sum(v for _, v in pts) / n
        den = sum((t - mt) ** 2 for t, _ in pts)
        k = sum((t - mt) * (v - mv) for t, v in pts) / den if den else 0.0
        lines.append(f"  {key:<17} {pts[0][1]:>9} -> {pts[-1][1]:>9}   slope {60 * k:+9.1f}")
    if grown:
        lines.append("  objects the collector tracks, grown since wall 60 s: " + ", ".join(
            f"{name} {n:+d}" for name, n in grown))
    if top:
        lines.append("  tracemalloc, the largest growths since wall 60 s:")
        for d in top[:8]:
            lines.append(f"    {d['size_diff'] / 1024:+8.1f} KiB {d['count_diff']:+7d} blocks  "
                         + " | ".join(w.strip() for w in d["where"][-2:]))
    return lines

"""The logger's recording pattern with plain rerun-sdk and no project code (not a test): does
rerun's own memory grow with it?

A file-only logger sends, every 20 s, one ``send_columns`` per entity: about 17,000 rows
of each of the plant's four entities (V, log10 V, dV/dt, the state's four components), a
few thousand of each sensor's (transmissions, their exact instants and values as
``AnyValues``, intervals, link latencies) and of x_s and the controller's link, then
waits. This does the same with random data (``--cycles`` flushes, ``--pause`` seconds
apart) into a ``FileSink`` (with the footer, as the logger; ``--no-footer`` without), and
prints the process's RSS and the resident part of rerun's allocator arena (the 1 GiB
anonymous mapping that appears when ``rerun_bindings`` is loaded: rerun's Rust code
allocates through its own mimalloc, not glibc) after the first fifth of the cycles and at
the end. The footer's manifest alone explains ~2 KB per chunk (``bench/logger_memory.py``).

    .venv/bin/python bench/rerun_plain_memory.py                    # 30 flushes, no pause
    .venv/bin/python bench/rerun_plain_memory.py --cycles 9 --pause 20
    .venv/bin/python bench/rerun_plain_memory.py --like open-thread --like cdf

``--like NAME`` (repeatable) adds one more thing the logger does, to find which one makes
rerun's memory grow:

- ``import-thread``: rerun imported on a thread of its own, the collector off meanwhile, then
  ``gc.freeze()`` (``viz.preload``);
- ``open-thread``: the recording stream made and its sinks set on a thread that then ends
  (``viz.logger.SinkOpener``), so rerun's allocations of that thread outlive it;
- ``static``: a static ``SeriesLines`` / ``SeriesPoints`` style per entity and a static
  text document with ``AnyValues`` (``Recorder.log_static``);
- ``blueprint``: a default blueprint of a dozen views given to ``set_sinks``;
- ``cdf``: per flush, seven ``rec.log`` calls of 2D line strips and points at a
  ``set_time`` instant, then ``reset_time`` (the D(T, t) panel, ``Recorder.log_cdf``).
"""

from __future__ import annotations

import argparse
import gc
import os
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np

LIKE = ("import-thread", "open-thread", "static", "blueprint", "cdf")


def rss_kib() -> int:
    """This process's resident set size (KiB)."""
    for line in Path("/proc/self/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1])
    raise RuntimeError("no VmRSS in /proc/self/status")


def big_anon_kib(min_mib: int = 512) -> dict[str, int]:
    """Resident KiB of each anonymous mapping of at least ``min_mib`` MiB, by address."""
    out: dict[str, int] = {}
    start: str | None = None
    for line in Path("/proc/self/smaps").read_text().splitlines():
        head = line.split()
        if len(head) >= 5 and "-" in head[0] and not head[0].endswith(":"):
            a, b = (int(x, 16) for x in head[0].split("-"))
            start = head[0].split("-")[0] if b - a >= min_mib << 20 and len(head) == 5 else None
        elif start is not None and line.startswith("Rss:"):
            out[start] = int(head[1])
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cycles", type=int, default=30)
    ap.add_argument("--pause", type=float, default=0.0, help="wall seconds between flushes")
    ap.add_argument("--no-footer", action="store_true")
    ap.add_argument("--like", action="append", default=[], choices=LIKE,
                    help="one more thing the logger does (repeatable; see the module)")
    args = ap.parse_args(argv)
    like = set(args.like)
    before = set(big_anon_kib())
    if "import-thread" in like:
        def load() -> None:
            gc.disable()
            import rerun.blueprint  # noqa: F401

        th = threading.Thread(target=load)
        th.start()
        th.join()
        gc.freeze()
        gc.enable()
    import rerun as rr
    import rerun.blueprint as rrb

    arenas = set(big_anon_kib()) - before  # reserved by rerun_bindings' allocator
    rng = np.random.default_rng(0)
    entities = ["/V", "/log10V", "/dV", "/state/x", "/state/x_s",
                "/network/controller_to_plant/latency"] + [
        f"/sensors/{i}/{k}" for i in range(1, 5) for k in ("tx", "tx_exact", "interval")] + [
        f"/network/sensor_to_controller/{i}/latency" for i in range(1, 5)]
    with tempfile.TemporaryDirectory(prefix="rerun-plain-") as tmp:
        path = Path(tmp) / "plain.rrd"

        def open_stream() -> rr.RecordingStream:
            rec = rr.RecordingStream("rerun-plain-memory", recording_id="plain")
            kwargs: dict[str, object] = {}
            if "blueprint" in like:
                kwargs["default_blueprint"] = rrb.Blueprint(rrb.Horizontal(
                    rrb.Vertical(*(rrb.TimeSeriesView(name=e, origin=e)
                                   for e in entities[:6])),
                    rrb.Vertical(rrb.Spatial2DView(name="cdf", origin="/cdf"),
                                 rrb.TextDocumentView(name="meta", origin="/run/meta"))))
            rec.set_sinks(rr.FileSink(str(path), write_footer=not args.no_footer),
                          **kwargs)  # type: ignore[arg-type]
            return rec

        if "open-thread" in like:
            box: list[rr.RecordingStream] = []
            th = threading.Thread(target=lambda: box.append(open_stream()))
            th.start()
            th.join()
            rec = box[0]
        else:
            rec = open_stream()
        if "static" in like:
            for e in entities:
                rec.log(e, rr.SeriesLines(names=e, colors=[(86, 180, 233)]), static=True)
            rec.log("/run/meta", rr.TextDocument("# meta\n" + "x" * 4000,
                                                 media_type="text/markdown"),
                    rr.AnyValues(meta_json="{}" * 2000), static=True)
        samples: list[tuple[int, int]] = []
        t = 0.0

        def send(entity: str, times: np.ndarray, cols: object) -> None:
            rec.send_columns(entity, indexes=[rr.TimeColumn("sim_time", duration=times)],
                             columns=cols)  # type: ignore[arg-type]

        for _ in range(args.cycles):
            n = 17_000
            times = t + np.arange(n) * 1e-3
            for entity in ("/V", "/log10V", "/dV"):
                send(entity, times, rr.Scalars.columns(scalars=rng.random(n)))
            send("/state/x", times, rr.Scalars.columns(scalars=rng.random((n, 4))))
            for i in range(1, 5):
                m = 1_600
                ti = np.sort(t + rng.random(m) * 17.0)
                send(f"/sensors/{i}/tx", ti, rr.Scalars.columns(scalars=np.full(m, float(i))))
                send(f"/sensors/{i}/tx_exact", ti,
                     rr.AnyValues.columns(exact_t=list(ti), value=list(rng.random(m))))
                send(f"/sensors/{i}/interval", ti, rr.Scalars.columns(scalars=rng.random(m)))
                send(f"/network/sensor_to_controller/{i}/latency", ti,
                     rr.Scalars.columns(scalars=rng.random(m)))
            m = 6_400
            ti = np.sort(t + rng.random(m) * 17.0)
            send("/state/x_s", ti, rr.Scalars.columns(scalars=rng.random((m, 4))))
            send("/network/controller_to_plant/latency", ti,
                 rr.Scalars.columns(scalars=rng.random(m)))
            if "cdf" in like:
                rec.set_time("sim_time", duration=t + 17.0)
                for i in range(1, 5):
                    rec.log(f"/cdf/{i}", rr.LineStrips2D([rng.random((400, 2))]))
                rec.log("/cdf/legend", rr.Points2D(rng.random((4, 2)),
                                                   labels=[f"sensor {i}" for i in range(4)]))
                rec.log("/cdf/axes", rr.LineStrips2D([rng.random((5, 2))]))
                rec.log("/cdf/ticks", rr.Points2D(rng.random((12, 2)),
                                                  labels=[f"{k}" for k in range(12)]))
                rec.reset_time()
            t += 17.0
            rec.flush()
            time.sleep(args.pause)
            arena = big_anon_kib()
            samples.append((rss_kib(), sum(arena.get(a, 0) for a in arenas)))
        size = path.stat().st_size
        rec.disconnect()
    k = max(1, len(samples) // 5) - 1
    (r0, a0), (r1, a1) = samples[k], samples[-1]
    print(f"plain rerun-sdk {rr.__version__}, {'no footer' if args.no_footer else 'footer'}, "
          f"like the logger: {', '.join(sorted(like)) or 'nothing more'}, "
          f"{args.cycles} flushes {args.pause:g} s apart, {size / 1e6:.1f} MB written; load "
          f"{os.getloadavg()[0]:.1f}")
    print(f"  from flush {k + 1} to {len(samples)}: RSS {r0} -> {r1} KiB ({r1 - r0:+d}), "
          f"rerun's arena {a0} -> {a1} KiB ({a1 - a0:+d}); "
          f"{(r1 - r0) / max(len(samples) - k - 1, 1):+.0f} KiB per flush")
    return 0


if __name__ == "__main__":
    sys.exit(main())

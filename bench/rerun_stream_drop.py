"""Does dropping a Rerun ``RecordingStream`` give its memory back? (plain rerun-sdk, not a
test)

A file sink keeps an entry per chunk for the footer's manifest until the file is closed,
so a stream's own state grows with what it wrote. This makes ``--rounds`` streams one
after the other, each writing ``--flushes`` batches of ``--chunks`` chunks (random scalars,
``--rows`` rows each) to a file of its own, then closed (``disconnect``) and dropped; it
prints the process's RSS and the resident part of rerun's allocator arena (see
``bench/rerun_plain_memory.py``) after each round. Flat rounds: what a stream held is
returned when it goes, so a logger that replaces its stream every few minutes keeps
rerun's state bounded; rising rounds: it is not.

    .venv/bin/python bench/rerun_stream_drop.py
    .venv/bin/python bench/rerun_stream_drop.py --rounds 8 --flushes 40
"""

from __future__ import annotations

import argparse
import gc
import os
import sys
import tempfile
from pathlib import Path

import numpy as np
from rerun_plain_memory import big_anon_kib, rss_kib  # bench/, beside this script


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rounds", type=int, default=6)
    ap.add_argument("--flushes", type=int, default=30)
    ap.add_argument("--chunks", type=int, default=35, help="send_columns calls per flush")
    ap.add_argument("--rows", type=int, default=2_000)
    args = ap.parse_args(argv)
    before = set(big_anon_kib())
    import rerun as rr

    arenas = set(big_anon_kib()) - before
    rng = np.random.default_rng(0)

    def arena() -> int:
        return sum(big_anon_kib().get(a, 0) for a in arenas)

    print(f"rerun-sdk {rr.__version__}: {args.rounds} streams, each {args.flushes} flushes of "
          f"{args.chunks} chunks of {args.rows} rows; load {os.getloadavg()[0]:.1f}")
    print(f"  start: RSS {rss_kib()} KiB, arena {arena()} KiB")
    with tempfile.TemporaryDirectory(prefix="rerun-drop-") as tmp:
        for r in range(args.rounds):
            path = Path(tmp) / f"round-{r}.rrd"
            rec = rr.RecordingStream("rerun-stream-drop", recording_id=f"round-{r}")
            rec.set_sinks(rr.FileSink(str(path)))
            t = 0.0
            for _ in range(args.flushes):
                times = t + np.arange(args.rows) * 1e-3
                for c in range(args.chunks):
                    rec.send_columns(f"/e/{c}",
                                     indexes=[rr.TimeColumn("sim_time", duration=times)],
                                     columns=rr.Scalars.columns(scalars=rng.random(args.rows)))
                t += args.rows * 1e-3
            rec.flush()
            full = arena()
            rec.disconnect()
            del rec
            gc.collect()
            size = path.stat().st_size
            path.unlink()
            print(f"  round {r + 1}: arena before closing {full} KiB; after dropping: RSS "
                  f"{rss_kib()} KiB, arena {arena()} KiB ({size / 1e6:.1f} MB written)")
    return 0


if __name__ == "__main__":
    sys.exit(main())

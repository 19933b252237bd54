"""A soak's telemetry replayed into the logger's recorder, without zenoh or the run (not a
test): does the logger's recording path alone make rerun's memory grow?

``bench/soak.py --probe capture`` saves every telemetry message the logger recorded, with
its wall instant. This feeds them, in order, to a :class:`viz.recorder.Recorder` writing to
a file through sinks opened as the logger opens them (``viz.sinks``, the default
blueprint, the static parts), flushing and redrawing the D(T, t) panel whenever
``--flush-every`` seconds of the capture's wall clock have passed (the file-only logger's
20 s), and prints the RSS and the resident part of rerun's allocator arena (see
``bench/rerun_plain_memory.py``) after each flush. ``--pause`` sleeps between flushes (the
soak's real time); ``--skip KIND`` leaves out the observations of one kind (plant, tx, xs,
latency, ...), ``--no-cdf`` the panel.

    .venv/bin/python bench/logger_replay.py /tmp/soak-probe-XXXX.telemetry.pkl
"""

from __future__ import annotations

import argparse
import os
import pickle
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

from logger_probe import anon_parts  # bench/, beside this script
from rerun_plain_memory import rss_kib


def load(path: Path) -> list[tuple[float, dict[str, Any]]]:
    """The captured ``(wall, message)`` pairs, in order."""
    out = []
    with path.open("rb") as f:
        while True:
            try:
                out.append(pickle.load(f))
            except EOFError:
                return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("capture", type=Path)
    ap.add_argument("--scenario", default="batch-reactor")
    ap.add_argument("--duration", type=float, default=200.0, help="the soak's")
    ap.add_argument("--flush-every", type=float, default=20.0, help="capture wall seconds")
    ap.add_argument("--pause", type=float, default=0.0, help="wall seconds between flushes")
    ap.add_argument("--skip", action="append", default=[], help="an observation kind")
    ap.add_argument("--no-cdf", action="store_true")
    ap.add_argument("--noop-rerun", action="store_true",
                    help="the stream's log and send_columns return at once (the rest the same)")
    args = ap.parse_args(argv)
    messages = load(args.capture)
    import rerun as rr

    if args.noop_rerun:
        def nothing(*_a: Any, **_k: Any) -> None:
            return None

        rr.RecordingStream.log = nothing  # type: ignore[method-assign]
        rr.RecordingStream.send_columns = nothing  # type: ignore[method-assign]
    from dectrig_net.scenario import load_scenario
    from dectrig_net.sim.prepare import prepare
    from viz.blueprint import default_blueprint
    from viz.recorder import Recorder, metadata
    from viz.sinks import new_recording, open_sinks

    setup = prepare(load_scenario(args.scenario), duration=args.duration)
    skip = set(args.skip)
    samples: list[tuple[int, dict[str, int]]] = []
    with tempfile.TemporaryDirectory(prefix="logger-replay-") as tmp:
        path = Path(tmp) / "replay.rrd"
        rec = new_recording("replay")
        open_sinks(rec, record=path, serve=False,
                   blueprint=default_blueprint(setup.n, bool(setup.scenario.controller.updates)))
        recorder = Recorder(setup)
        recorder.log_static(rec, metadata(setup, "replay", "realtime"))

        def flush() -> None:
            recorder.flush(rec)
            if not args.no_cdf:
                recorder.log_cdf(rec, recorder.t_max)
            time.sleep(args.pause)
            samples.append((rss_kib(), anon_parts()))

        malformed = 0
        last = messages[0][0] if messages else 0.0
        for wall, o in messages:
            for body in o.get("obs", []):
                if isinstance(body, dict) and body.get("kind") in skip:
                    continue
                try:
                    recorder.add(body)
                except (KeyError, TypeError, ValueError, IndexError):
                    malformed += 1  # as the logger counts them
            if wall - last >= args.flush_every:
                last = wall
                flush()
        flush()
        size = path.stat().st_size
        rec.disconnect()
    k = max(1, len(samples) // 5) - 1
    (r0, a0), (r1, a1) = samples[k], samples[-1]
    print(f"replay of {len(messages)} messages ({recorder.rows} rows), {len(samples)} flushes "
          f"{args.pause:g} s apart, skipped {sorted(skip) or 'nothing'}, "
          f"cdf {'off' if args.no_cdf else 'on'}{', rerun no-op' if args.noop_rerun else ''}, "
          f"{malformed} malformed, {size / 1e6:.1f} MB; load "
          f"{os.getloadavg()[0]:.1f}")
    print(f"  from flush {k + 1} to {len(samples)}: RSS {r0} -> {r1} KiB ({r1 - r0:+d}; "
          f"{(r1 - r0) / max(len(samples) - k - 1, 1):+.0f} KiB per flush); anonymous "
          "mappings (KiB; the arenas by address): " + ", ".join(
              f"{key} {a0.get(key, 0)} -> {v} ({v - a0.get(key, 0):+d})"
              for key, v in a1.items()))
    return 0


if __name__ == "__main__":
    sys.exit(main())

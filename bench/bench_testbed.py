"""Benchmark (issue 3, point 7): the networked testbed against zenoh's own latency.

In one invocation it

1. measures the zenoh one-way latency between two processes: a ping-pong over
   a ``dectrig router`` on 127.0.0.1, with the same client sessions and
   publisher options as the roles (``dectrig_net.transport.Bus``); one-way is
   half the round trip. It is measured before and after the runs, since the
   machine is shared and the latency drifts with its load;
2. runs ``dectrig run batch-reactor`` networked in virtual time (default 10 s)
   and prints wall time, plant seconds per wall second, coordination rounds and
   messages per sensor transmission, and ``wall / (transmissions x 3 x one-way)``:
   three hops per transmission (sensor -> controller -> plant -> sensors' new
   segments) is the causal minimum, so the ratio says how far the coordination
   is from it (target <= 3);
3. runs it in real time and prints p50 / p99 of the delay from each ideal
   trigger instant to the actual send, and of the actuation delay (a sensor's
   send to the plant applying the resulting input), as the roles measured them.

    .venv/bin/python bench/bench_testbed.py [--duration 10] [--rt-duration 5] [--pings 400]
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import time
from typing import Any

PING_KEY, PONG_KEY = "bench/ping", "bench/pong"


def cli(*args: str) -> list[str]:
    return [sys.executable, "-m", "dectrig_net", *args]


def pong(endpoint: str, run_id: str, count: int) -> None:
    """The far end of the ping-pong: echo every ping, until ``count`` of them or 60 s."""
    from dectrig_net.transport import Bus

    bus = Bus(endpoint, run_id)
    try:
        bus.subscribe(PING_KEY)
        bus.declare(PONG_KEY)
        bus.token("alive/pong")
        deadline = time.monotonic() + 60.0
        seen = 0
        while seen < count and time.monotonic() < deadline:
            msg = bus.get(0.5)
            if msg is not None:
                bus.declare(PONG_KEY).put(msg.payload)
                seen += 1
    finally:
        bus.close()


def one_way_latency(pings: int) -> dict[str, float]:
    """Median and p99 of half the round trip between this process and a pong process."""
    from dectrig_net.transport import Bus

    run_id = f"bench-ping-{os.getpid()}"
    router = subprocess.Popen(
        cli("router", "--listen", "tcp/127.0.0.1:0"), stdout=subprocess.PIPE, text=True
    )
    far = None
    bus = None
    warmup = 100  # the first round trips set up routes and caches
    try:
        assert router.stdout is not None
        endpoint = router.stdout.readline().strip()
        far = subprocess.Popen(
            [sys.executable, __file__, "--pong", endpoint, run_id, str(pings + warmup)]
        )
        bus = Bus(endpoint, run_id)
        bus.subscribe(PONG_KEY)
        pub = bus.declare(PING_KEY)
        deadline = time.monotonic() + 30.0
        while not pub.matching_status.matching:  # the pong's subscriber is known
            if time.monotonic() > deadline:
                raise RuntimeError("the pong process did not come up within 30 s")
            time.sleep(0.02)
        time.sleep(0.2)  # and its publisher's route back to us
        rtts: list[float] = []
        payload = b"x" * 64
        for k in range(pings + warmup):
            t0 = time.perf_counter()
            pub.put(payload)
            msg = bus.get(2.0)
            rtt = time.perf_counter() - t0
            if msg is None:
                raise RuntimeError(f"ping {k} got no answer within 2 s")
            if k >= warmup:
                rtts.append(rtt)
            time.sleep(0.001)  # not back to back: the runs' traffic is not either
        rtts.sort()
        return {
            "one_way_p50": statistics.median(rtts) / 2,
            "one_way_p99": rtts[int(0.99 * (len(rtts) - 1))] / 2,
            "samples": len(rtts),
        }
    finally:
        if bus is not None:
            bus.close()
        for p in (far, router):
            if p is not None:
                p.terminate()
                try:
                    p.wait(timeout=10)
                except subprocess.TimeoutExpired:
                    p.kill()
                    p.wait()


def networked(*args: str) -> tuple[dict[str, Any], float]:
    t0 = time.perf_counter()
    proc = subprocess.run(
        cli("run", "batch-reactor", *args, "--no-viz", "--json"),
        capture_output=True,
        text=True,
        timeout=600,
    )
    total = time.perf_counter() - t0
    if proc.returncode != 0:
        raise RuntimeError(f"dectrig run failed:\n{proc.stderr}")
    return json.loads(proc.stdout), total


def main() -> None:
    if len(sys.argv) == 5 and sys.argv[1] == "--pong":
        pong(sys.argv[2], sys.argv[3], int(sys.argv[4]))
        return
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--duration", type=float, default=10.0)
    ap.add_argument("--rt-duration", type=float, default=5.0)
    ap.add_argument("--speed", type=float, default=1.0)
    ap.add_argument("--pings", type=int, default=400)
    args = ap.parse_args()

    before = one_way_latency(args.pings)
    virt, total = networked("--duration", str(args.duration))
    after = one_way_latency(args.pings)
    one_way = 0.5 * (before["one_way_p50"] + after["one_way_p50"])

    tx = sum(s["transmissions"] for s in virt["sensors"])
    wall = float(virt["wall_time"])
    coord = virt["coordination"]
    print(f"zenoh one-way latency (ping-pong over a router, 64 B, {before['samples']} samples):")
    for name, m in (("before", before), ("after", after)):
        print(
            f"  {name:<6} p50 {1e6 * m['one_way_p50']:8.1f} us   "
            f"p99 {1e6 * m['one_way_p99']:8.1f} us"
        )
    print(f"\nvirtual time, batch-reactor, {args.duration} s of plant time:")
    print(f"  wall time of the run       {wall:8.2f} s  (with process start-up {total:.2f} s)")
    print(f"  plant s per wall s         {args.duration / wall:8.3f}")
    print(f"  sensor transmissions       {tx:8d}")
    print(f"  coordination rounds        {coord['rounds']:8d}  ({coord['rounds'] / tx:.2f} per tx)")
    print(
        f"  coordination messages      {coord['messages']:8d}  "
        f"({coord['messages'] / tx:.2f} per tx)"
    )
    print(
        f"  wall / (tx x 3 x one-way)  {wall / (tx * 3 * one_way):8.2f}  "
        f"(one-way {1e6 * one_way:.1f} us, mean of the two medians; target <= 3)"
    )
    # The latency drifts with the load of a shared machine: the ratio at either end.
    lo, hi = sorted((before["one_way_p50"], after["one_way_p50"]))
    print(
        f"  ... with the lower / higher median: {wall / (tx * 3 * lo):.2f} / "
        f"{wall / (tx * 3 * hi):.2f}"
    )

    rt, rt_total = networked(
        "--clock", "realtime", "--speed", str(args.speed), "--duration", str(args.rt_duration)
    )
    print(
        f"\nreal time, speed {args.speed}, {args.rt_duration} s "
        f"(wall with start-up {rt_total:.2f} s):"
    )
    print(f"  transmissions {sum(s['transmissions'] for s in rt['sensors'])}")
    delays = rt.get("delays", {})
    labels = {
        "send_delay": "ideal trigger instant -> send",
        "actuation_delay": "sensor send -> input applied",
    }
    for kind, label in labels.items():
        d = delays.get(kind)
        if d is None:
            print(f"  {label:<32} not reported")
            continue
        print(
            f"  {label:<32} p50 {1e3 * d['p50']:7.3f} ms   p99 {1e3 * d['p99']:7.3f} ms   "
            f"max {1e3 * d['max']:7.3f} ms   (n = {d['n']})"
        )
    for name, link in sorted(rt["links"].items()):
        if "transport_mean" in link:
            print(
                f"  transport {name:<26} mean {1e3 * link['transport_mean']:6.3f} ms"
                f"   max {1e3 * link['transport_max']:6.3f} ms"
            )


if __name__ == "__main__":
    main()

"""Benchmark (issue 2, point 7): ``simulate`` against the solve_ivp code a user would write.

Runs, in one process and side by side, ``dectrig_net.sim.engine.simulate`` on
batch-reactor for 10 s, once with the compiled crossing search (numba, loaded before the
timing: what a sweep or a long run gets), once on the lean loop with the sensors stepped
one by one (``lean.TOGETHER`` off: what stepping the sensors that the plant's new segment
reaches together, their searches in one compiled call, saves), once with the pure-Python
search (what the role processes of ``dectrig run`` and a short one-shot ``simulate``
run), once on the general superstep path (``path="general"``: the coordinator and
runners of the networked run, with the compiled search; ``simulate`` takes the lean loop
of ``sim/lean.py``), and ``bench/naive_reference.py`` (scipy solve_ivp with event
functions, DOP853, rtol 1e-12) on the same scenario, then compares the event instants.
Each is timed as the best of ``--repeat`` interleaved runs, since the machine is shared
and the minimum is the least disturbed measurement. It also prints the one-time cost of
loading the compiled search (numba's import and cache), which a process pays once: a
one-shot ``dectrig simulate`` of this scenario does not win it back, which is why
``simulate`` loads it only after ``engine.COMPILE_AFTER`` searches.

The load (``os.getloadavg``) is printed before and after: the machine is shared, and the
plain script's solve_ivp loses more to other users' load than ``simulate`` does, so
ratios measured under load overstate the quiet ones.

    .venv/bin/python bench/bench_simulate.py [--duration 10] [--repeat 7] [--profile 25]
        [--profile-path auto|lean|general]

Target (issue 9, item 2): simulate >= 10x faster than the naive code, instants agreeing
to 1e-9 s. It prints what it measures, whatever that is, with the cost per superstep
and per transmission; ``--profile N`` adds the top N entries of a profile of simulate.
"""

from __future__ import annotations  # noqa: I001 (dectrig_net before numpy, see below)

import argparse
import os
import sys
import time
from pathlib import Path
from typing import Any

# Before numpy: importing the package sets OpenBLAS to one thread, as it is in every
# `dectrig` command. Imported after numpy, BLAS spawned worker threads for the tiny
# matrices here and simulate's CPU time exceeded its wall time by 40 %.
import dectrig_net  # noqa: F401
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

from naive_reference import naive_decentralized

from dectrig_net.model import segments
from dectrig_net.scenario import load_scenario
from dectrig_net.sim import lean
from dectrig_net.sim.engine import simulate
from dectrig_net.sim.prepare import prepare


def timed(fn: Any) -> tuple[float, float, Any]:
    """Wall and CPU seconds of fn() (CPU time is less disturbed by other users' load)."""
    t0, c0 = time.perf_counter(), time.process_time()
    out = fn()
    return time.perf_counter() - t0, time.process_time() - c0, out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenario", default="batch-reactor")
    ap.add_argument("--duration", type=float, default=10.0)
    ap.add_argument("--repeat", type=int, default=7)
    ap.add_argument("--profile", type=int, default=0, metavar="N", help="print N profile rows")
    ap.add_argument("--profile-path", default="auto", choices=["auto", "lean", "general"],
                    help="the superstep loop profiled (auto: the lean one here)")
    args = ap.parse_args()
    load_before = os.getloadavg()

    setup = prepare(load_scenario(args.scenario), duration=args.duration)
    sys_, d, init = setup.system, setup.design, setup.scenario.initial
    x0 = np.array(init.x0, float)
    xs0 = np.array(init.xs0 if init.xs0 is not None else init.x0, float)

    # The compiled search's one-time cost in this process: numba's import and its cached
    # code (compiled into the cache first if this machine never ran it: then it is seconds).
    c0 = time.process_time()
    compiled = segments.use_compiled(True)
    simulate(prepare(load_scenario(args.scenario), duration=0.01))  # the first search loads
    load_cpu = time.process_time() - c0

    def sim_python() -> dict[str, Any]:
        segments.use_compiled(False)
        try:
            return simulate(setup)
        finally:
            segments.use_compiled(True)

    def sim_one_by_one() -> dict[str, Any]:
        lean.TOGETHER = False
        try:
            return simulate(setup)
        finally:
            lean.TOGETHER = True

    # Interleaved, so that all five see the same spells of load from other users.
    sims, pys, naives, sims_cpu, pys_cpu, naives_cpu = [], [], [], [], [], []
    gens, gens_cpu, ones, ones_cpu = [], [], [], []
    for _ in range(args.repeat):
        t, c, summary = timed(lambda: simulate(setup))
        sims.append(t)
        sims_cpu.append(c)
        t, c, summary_one = timed(sim_one_by_one)
        ones.append(t)
        ones_cpu.append(c)
        t, c, summary_gen = timed(lambda: simulate(setup, path="general"))
        gens.append(t)
        gens_cpu.append(c)
        t, c, summary_py = timed(sim_python)
        pys.append(t)
        pys_cpu.append(c)
        t, c, naive = timed(
            lambda: naive_decentralized(sys_.A, sys_.B, sys_.K, d.w, d.T, x0, xs0, args.duration)
        )
        naives.append(t)
        naives_cpu.append(c)
    t_sim, t_py, t_naive = min(sims), min(pys), min(naives)
    summary.pop("wall_time")
    summary_py.pop("wall_time")
    summary_gen.pop("wall_time")
    summary_one.pop("wall_time")
    same = summary == summary_py
    same_gen = summary == summary_gen
    same_one = summary == summary_one

    print(f"scenario {args.scenario}, {args.duration} s of plant time, best of {args.repeat}")
    t_gen, t_one = min(gens), min(ones)

    def median(xs: list[float]) -> float:
        return sorted(xs)[len(xs) // 2]

    print(f"{'':>8} {'simulate':>10} {'(1 by 1)':>10} {'(python)':>10} {'(general)':>10} "
          f"{'naive':>10}")
    print(f"{'best s':>8} {t_sim:>10.4f} {t_one:>10.4f} {t_py:>10.4f} {t_gen:>10.4f} "
          f"{t_naive:>10.4f}")
    print(
        f"{'median s':>8} {median(sims):>10.4f} {median(ones):>10.4f} {median(pys):>10.4f} "
        f"{median(gens):>10.4f} {median(naives):>10.4f}"
    )
    print(
        f"{'best cpu':>8} {min(sims_cpu):>10.4f} {min(ones_cpu):>10.4f} {min(pys_cpu):>10.4f} "
        f"{min(gens_cpu):>10.4f} {min(naives_cpu):>10.4f}"
    )
    print(
        f"simulate: the compiled search {'in force' if compiled else 'NOT available'}; "
        f"loading it cost {load_cpu:.3f} s of CPU once; the summary with the pure-Python "
        f"search is {'the same, bit for bit' if same else 'DIFFERENT'}; on the general "
        f"path {'the same, bit for bit' if same_gen else 'DIFFERENT'}; with the sensors "
        f"stepped one by one {'the same, bit for bit' if same_one else 'DIFFERENT'}"
    )
    worst = 0.0
    for e, ref in zip(summary["sensors"], naive, strict=True):
        ours = np.array(e["times"])
        theirs = np.array(ref)
        same = ours.size == theirs.size
        diff = float(np.max(np.abs(ours - theirs))) if same and ours.size else float("nan")
        worst = max(worst, diff) if same else float("inf")
        print(
            f"sensor {e['index']}: transmissions {ours.size:>5} vs {theirs.size:>5}, "
            f"max |dt| = {diff:.3e} s"
        )
    print(
        f"speed-up simulate / naive: {t_naive / t_sim:.2f}x wall, "
        f"{min(naives_cpu) / min(sims_cpu):.2f}x CPU (target >= 10x); with the pure-Python "
        f"search {t_naive / t_py:.2f}x wall, {min(naives_cpu) / min(pys_cpu):.2f}x CPU; on "
        f"the general path {t_naive / t_gen:.2f}x wall, {min(naives_cpu) / min(gens_cpu):.2f}x "
        f"CPU (the lean loop {t_gen / t_sim:.2f}x faster, CPU "
        f"{min(gens_cpu) / min(sims_cpu):.2f}x); the sensors stepped together "
        f"{t_one / t_sim:.2f}x faster than one by one (CPU {min(ones_cpu) / min(sims_cpu):.2f}x)"
    )
    # Each repeat's own ratio (the two timed seconds apart, so under the same spell of
    # load), the median over the repeats: steadier than the ratio of two bests when
    # the load comes and goes.
    paired = median([n / s for n, s in zip(naives, sims, strict=True)])
    paired_cpu = median([n / s for n, s in zip(naives_cpu, sims_cpu, strict=True)])
    paired_one = median([o / s for o, s in zip(ones_cpu, sims_cpu, strict=True)])
    print(f"paired (median over the repeats of each repeat's ratio): simulate / naive "
          f"{paired:.2f}x wall, {paired_cpu:.2f}x CPU; together / one by one {paired_one:.2f}x "
          "CPU")
    print(f"worst instant disagreement: {worst:.3e} s (target <= 1e-9 s)")
    rounds = summary["coordination"]["rounds"]
    tx = sum(e["transmissions"] for e in summary["sensors"])
    print(
        f"simulate: {rounds} supersteps, {tx} transmissions ({rounds / tx:.2f} supersteps each); "
        f"{1e6 * t_sim / rounds:.1f} us per superstep, {1e6 * t_sim / tx:.1f} us per "
        f"transmission (CPU {1e6 * min(sims_cpu) / tx:.1f})"
    )
    print(
        f"naive:    {1e6 * t_naive / tx:.1f} us per transmission "
        f"(CPU {1e6 * min(naives_cpu) / tx:.1f})"
    )
    load_after = os.getloadavg()
    print(f"load average (1, 5, 15 min) before: {load_before[0]:.2f} {load_before[1]:.2f} "
          f"{load_before[2]:.2f}; after: {load_after[0]:.2f} {load_after[1]:.2f} "
          f"{load_after[2]:.2f}")
    if args.profile:
        import cProfile
        import pstats

        prof = cProfile.Profile()
        prof.runcall(simulate, setup, path=args.profile_path)
        print(f"profile of one simulate (top {args.profile} by own time; the profiler inflates")
        print("call-heavy code, so read it for proportions):")
        pstats.Stats(prof, stream=sys.stdout).sort_stats("tottime").print_stats(args.profile)


if __name__ == "__main__":
    main()

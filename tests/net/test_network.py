"""The networked testbed as real OS processes over zenoh.

Every test here starts real processes (a router and one per role) through the
CLI, as users do. They are slow (each ``dectrig run`` costs about 6 s of
start-up on a 2-core machine), so durations are shortened where the point
does not need the full 10 s; each shortening says why it suffices. Networked
results are cached per argument list so that a run one test made can serve as
the "alone" reference of another (two runs at once, roles started by hand).

Always ``--no-viz``: the logger is not under test here.
"""

from __future__ import annotations

import contextlib
import json
import os
import signal
import subprocess
import textwrap
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from support import ROOT
from support.commands import assert_same_run, simulated
from support.launches import (
    INSTANT_TOL,
    ROLES4,
    assert_nothing_left,
    cli,
    command_of,
    networked,
    run_id_of,
    run_many_at_once,
    start_launcher,
    started,
    wait_for_children,
    watching,
)
from support.procfs import processes_mentioning

from dectrig_net.scenario import Loss

# Role processes of batch-reactor: the router plus plant, controller, 4 sensors.
BATCH_PROCS = 7

# --------------------------------------------------------------------------------------
# 1. Ideal network, virtual clock: run == simulate
# --------------------------------------------------------------------------------------

# batch-reactor runs its full 10 s. nonlinear is shortened to 3 s: its sensor 1 fires
# every ~4 ms, so 3 s already holds ~700 transmissions and ~3000 supersteps, plenty to
# expose any ordering or transport difference, and the full run would cost ~4x more
# wall time. nonlinear-updates runs its full 10 s so that all of its ~17 controller
# updates (parameter messages to the sensors) are compared too.
IDEAL = [("batch-reactor", None), ("nonlinear", 3.0), ("nonlinear-updates", None)]

# Runs that several tests read (support.launches.networked caches them per process): the
# tests that share one run go to the same pytest-xdist worker (scripts/test.sh runs with
# --dist loadgroup), so that the run is made once, not once per worker that needs it.
SHARED_RUNS = pytest.mark.xdist_group("network-shared-runs")


@pytest.mark.timeout(300)
@pytest.mark.parametrize(
    ("name", "duration"),
    [pytest.param(n, d, marks=[SHARED_RUNS] if n == "nonlinear" else []) for n, d in IDEAL],
    ids=[n for n, _ in IDEAL],
)
def test_ideal_virtual_run_equals_simulate(name: str, duration: float | None) -> None:
    args = (name,) if duration is None else (name, "--duration", str(duration))
    got = networked(*args)
    ref = simulated(name, duration)
    assert got["clock"] == "virtual"
    assert sum(s["transmissions"] for s in got["sensors"]) > 100
    assert_same_run(got, ref, tol=INSTANT_TOL)
    # Coordination traffic is counted apart from the sensors' transmissions.
    assert got["coordination"]["rounds"] == ref["coordination"]["rounds"]
    assert got["coordination"]["messages"] > 0
    # Every input reached the plant in a put of its own, and every message the clock
    # counted was one (those of its host's own role are function calls, not counted).
    inputs = got["links"]["controller_to_plant"]["delivered"]
    assert got["coordination"]["published"] >= inputs + got["coordination"]["messages"]
    # counted by key as well (wire.md, "Puts per transmission"): the same puts in all,
    # and one on net/plant per input
    by_key = got["coordination"]["published_by"]
    assert sum(by_key.values()) == got["coordination"]["published"]
    assert by_key["net/plant"] == inputs
    assert all(v == 0 for v in got["malformed"].values())


# --------------------------------------------------------------------------------------
# 2. Impaired links: reproducible, equal to simulate, drop rates as modelled
# --------------------------------------------------------------------------------------

SEED = 7
JITTER = '{ dist = "uniform", low = 0.0, high = 0.0005 }'
BERNOULLI_P = 0.05
GE = Loss(model="gilbert-elliott", p_gb=0.02, p_bg=0.25, loss_good=0.01, loss_bad=0.6)
GE_TOML = (
    f'{{ model = "gilbert-elliott", p_gb = {GE.p_gb}, p_bg = {GE.p_bg}, '
    f"loss_good = {GE.loss_good}, loss_bad = {GE.loss_bad} }}"
)
# 2 ms latency + uniform jitter on every link; a per-sensor entry replaces the shared
# link, so sensors 1 and 2 repeat latency and jitter next to their loss model.
IMPAIRED_SET = [
    "network.sensor_to_controller.latency=0.002",
    f"network.sensor_to_controller.jitter={JITTER}",
    "network.controller_to_plant.latency=0.002",
    f"network.controller_to_plant.jitter={JITTER}",
    "network.sensor_to_controller.per_sensor.1.latency=0.002",
    f"network.sensor_to_controller.per_sensor.1.jitter={JITTER}",
    f'network.sensor_to_controller.per_sensor.1.loss={{ model = "bernoulli", p = {BERNOULLI_P} }}',
    "network.sensor_to_controller.per_sensor.2.latency=0.002",
    f"network.sensor_to_controller.per_sensor.2.jitter={JITTER}",
    f"network.sensor_to_controller.per_sensor.2.loss={GE_TOML}",
]
# 3 s of batch-reactor: ~400 transmissions, a few dozen of them dropped, every link
# exercised with latency and jitter; enough for the determinism claim, which is
# all-or-nothing. The drop *rates* are checked on a much longer stream below.
IMPAIRED_ARGS = (
    "batch-reactor",
    "--duration",
    "3",
    "--seed",
    str(SEED),
    *(x for kv in IMPAIRED_SET for x in ("--set", kv)),
)


def impaired_simulated() -> dict[str, Any]:
    from dectrig_net.scenario import apply_overrides, load_scenario
    from dectrig_net.sim.engine import simulate
    from dectrig_net.sim.prepare import prepare

    scn = apply_overrides(load_scenario("batch-reactor"), IMPAIRED_SET)
    return simulate(prepare(scn, duration=3.0, seed=SEED))


@pytest.mark.timeout(300)
@SHARED_RUNS  # the first run is test_two_runs_at_once_equal_each_alone's reference
def test_impaired_runs_are_identical_and_equal_simulate() -> None:
    first = networked(*IMPAIRED_ARGS)
    second = subprocess.run(
        cli("run", *IMPAIRED_ARGS, "--no-viz", "--json"),
        capture_output=True,
        text=True,
        timeout=240,
    )
    assert second.returncode == 0, second.stderr
    again = json.loads(second.stdout)
    # Two runs: identical to the bit (everything but wall-clock measurements).
    strip = ("wall_time",)
    assert {k: v for k, v in first.items() if k not in strip} == {
        k: v for k, v in again.items() if k not in strip
    }
    ref = impaired_simulated()
    assert_same_run(first, ref, tol=INSTANT_TOL)
    links = first["links"]
    # The impairments really acted: losses on the two lossy sensors only, and latency.
    assert links["sensor_to_controller/1"]["dropped"] > 0
    assert links["sensor_to_controller/2"]["dropped"] > 0
    assert links["sensor_to_controller/3"]["dropped"] == 0
    for name in ("sensor_to_controller/3", "controller_to_plant"):
        assert 0.002 <= links[name]["mean_latency"] <= links[name]["max_latency"] <= 0.0025 + 1e-6


# zenoh's own settings (DECTRIG_ZENOH, on every process of the run) change how messages
# travel, never what the run computes. Through the router, all three; on the peer mesh,
# all but lowlatency, whose start-up there is unreliable (docs/design.md: 32 and 8 sensors,
# and once a 4-sensor run of this very test in a fresh-clone CI run, a sensor that never
# came up): a known limitation of zenoh's lowlatency transport, not what this checks.
SETTINGS = {"1": "no-shm,direct-callbacks", "0": "lowlatency,no-shm,direct-callbacks"}


@pytest.mark.timeout(300)
@pytest.mark.parametrize("direct", ["1", "0"], ids=["peer-mesh", "via-router"])
def test_runs_under_zenohs_own_settings_equal_simulate(
    direct: str, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setenv("DECTRIG_ZENOH", SETTINGS[direct])
    monkeypatch.setenv("DECTRIG_DIRECT", direct)
    run = networked.__wrapped__  # not the cache: these are runs under other settings

    def same(summary: dict[str, Any]) -> dict[str, Any]:
        """Everything but the wall clock and the coordination counts (no network in
        simulate): bit for bit."""
        return {k: v for k, v in summary.items() if k not in ("wall_time", "coordination")}

    ideal = run("batch-reactor", "--duration", "3")
    assert same(ideal) == same(simulated("batch-reactor", 3.0))
    impaired = run(*IMPAIRED_ARGS)
    assert same(impaired) == same(impaired_simulated())
    assert impaired["links"]["sensor_to_controller/1"]["dropped"] > 0


@pytest.mark.timeout(60)
def test_an_unknown_zenoh_setting_is_refused_before_any_process(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    monkeypatch.setenv("DECTRIG_ZENOH", "lowlatency,turbo")
    proc = subprocess.run(cli("run", "batch-reactor", "--no-viz"), capture_output=True,
                          text=True, timeout=60)
    assert proc.returncode == 2
    assert proc.stderr.count("\n") == 1
    assert proc.stderr.startswith(
        "error: DECTRIG_ZENOH='lowlatency,turbo': unknown setting 'turbo'")
    assert "router" not in proc.stdout + proc.stderr  # nothing was started


# Drop rates over a long stream are checked on the link model itself (the only code that
# decides a loss, in simulate and run alike; the test above shows the networked run takes
# exactly its decisions): tests/unit/kernel/test_links.py.


# --------------------------------------------------------------------------------------
# 3. Real-time clock
# --------------------------------------------------------------------------------------

# 3 plant seconds: the simulated V falls to ~5e-9 V(0) by then (checked below), far
# under the 1e-6 V(0) the point asks for, while a longer run would only add wall time.
RT_DURATION = 3.0


# The second speed shows a plant clock slower than the wall clock: 0.5 does so as well as
# the 0.25 it was, in 6 s of wall time instead of 12 (the same plant seconds, the same
# assertions; the lag is compared in plant seconds, lag x speed, either way).
@pytest.mark.alone  # real time / a wall-clock deadline: run alone
@pytest.mark.timeout(180)
@pytest.mark.parametrize("speed", [1.0, 0.5])
def test_realtime_batch_reactor(speed: float) -> None:
    ref = simulated("batch-reactor", RT_DURATION)
    assert ref["V_end"] < 1e-7 * ref["V0"]  # the duration leaves a wide margin
    # Why this cannot fail by chance: each sensor keeps its dwell time T_i by its own
    # clock, so the intervals are >= T_i however late a step comes; V's decay has a
    # margin of 200 over the bound (5e-9 against 1e-6); the counts are compared with
    # simulate's only when the run kept up (below), which a loaded machine can only skip.
    got = networked(
        "batch-reactor",
        "--clock",
        "realtime",
        "--speed",
        str(speed),
        "--duration",
        str(RT_DURATION),
    )
    assert got["clock"] == "realtime" and got["stopped"] is None
    for s in got["sensors"]:
        d = np.diff(s["times"])
        assert s["transmissions"] > 10
        assert np.all(d >= s["T"]), (s["index"], float(d.min()), s["T"])
    assert got["V_end"] < 1e-6 * got["V0"], got["V_end"] / got["V0"]
    # The transmissions match simulate's only if the run kept up with the wall clock:
    # a step that comes late (on a machine busy with other work) samples a trajectory
    # that has moved on. Kept up: its steps were late by much less than the shortest
    # dwell time T_i (11 ms), 99 % of them.
    lag = got["lag"]["p99"] * speed  # plant seconds
    print(f"speed {speed}: step lag p99 {lag * 1e3:.2f} ms (plant time)")
    if lag < 0.1 * min(s["T"] for s in got["sensors"]):
        total = sum(s["transmissions"] for s in got["sensors"])
        total_ref = sum(s["transmissions"] for s in ref["sensors"])
        assert abs(total - total_ref) <= 0.15 * total_ref, (total, total_ref)
        for s, r in zip(got["sensors"], ref["sensors"], strict=True):
            assert abs(s["transmissions"] - r["transmissions"]) <= 0.15 * r["transmissions"]
    # The measured middleware latency is reported per link.
    assert got["links"]["controller_to_plant"]["transport_mean"] > 0


@pytest.mark.alone  # real time / a wall-clock deadline: run alone
@pytest.mark.timeout(120)
def test_realtime_delays_respect_the_emulated_latencies() -> None:
    """Real time: an input takes effect no sooner than its transmission's sampling instant
    plus both links' emulated latencies, however fast the machine; every event counts.
    (How close to that bound the run comes depends on the machine: bench_testbed.py.)"""
    up, down = 0.004, 0.003  # sensor -> controller, controller -> plant (plant s = wall s)
    # Why this cannot fail by chance: every bound is one a late process can only move away
    # from (delays only grow with load; each input is applied once however late it is).
    got = networked(
        "batch-reactor", "--clock", "realtime", "--duration", "1",
        "--set", f"network.sensor_to_controller.latency={up}",
        "--set", f"network.controller_to_plant.latency={down}",
    )
    d = got["delays"]
    tx = sum(s["transmissions"] for s in got["sensors"])
    assert tx > 10
    # each transmission's input is applied once; the last may still be on its way
    assert tx - 2 <= d["actuation_delay"]["n"] <= tx
    assert d["actuation_delay"]["min"] >= up + down
    assert d["actuation_delay"]["min"] <= d["actuation_delay"]["p50"] <= d["actuation_delay"]["max"]
    assert d["send_delay"]["min"] >= 0.0 and d["send_delay"]["n"] <= tx
    # every send is either known in time or sensed late, never both
    split = [d[k]["n"] for k in ("send_delay_known", "sensed_late") if k in d]
    assert sum(split) == d["send_delay"]["n"]


# --------------------------------------------------------------------------------------
# 4. Processes: one per role, none left behind
# --------------------------------------------------------------------------------------


@pytest.mark.timeout(120)
def test_every_role_is_its_own_process_and_none_is_left() -> None:
    launcher = start_launcher("batch-reactor", "--duration", "2")
    kids = wait_for_children(launcher.pid, BATCH_PROCS)
    out, err = launcher.communicate(timeout=90)
    assert launcher.returncode == 0, err
    roles = sorted(command_of(c) for c in kids.values())
    assert roles == sorted(
        ["router", "plant", "controller", "sensor/1", "sensor/2", "sensor/3", "sensor/4"]
    )
    pids = list(kids)
    assert len(set(pids)) == BATCH_PROCS and launcher.pid not in pids
    assert json.loads(out)["sensors"][0]["transmissions"] > 0
    assert_nothing_left(pids, run_id_of(kids))


# A router that cannot listen: tests/net/test_robustness.py::
# test_a_router_that_cannot_listen_fails_cleanly (one line, exit 1, no role started).


BROKEN_FACTORY = textwrap.dedent(
    """
    import sys

    from dectrig_net.scenario.paper_systems import cubic_example


    def factory(**kwargs):
        # Only the process of sensor 2 fails: the launcher itself and the other roles
        # build the system normally.
        argv = sys.argv
        if "sensor" in argv and argv[argv.index("--index") + 1] == "2":
            raise RuntimeError("sensor 2 cannot start here")
        return cubic_example(**kwargs)
    """
)


@pytest.mark.timeout(120)
def test_role_that_cannot_start_fails_cleanly(tmp_path: Path) -> None:
    (tmp_path / "broken_role_factory.py").write_text(BROKEN_FACTORY)
    scenario = tmp_path / "s.toml"
    text = (ROOT / "dectrig_net/scenario/builtins/nonlinear.toml").read_text()
    scenario.write_text(
        text.replace("dectrig_net.examples:cubic_example", "broken_role_factory:factory")
    )
    env = {**os.environ, "PYTHONPATH": f"{tmp_path}{os.pathsep}{os.environ.get('PYTHONPATH', '')}"}
    # Roles forked from the launcher share its system and never build it again: only
    # roles started as fresh interpreters can fail this way.
    env["DECTRIG_SPAWN"] = "1"
    launcher = subprocess.Popen(
        cli("run", str(scenario), "--no-viz", "--json", "--duration", "1"),
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env=env,
    )
    kids = wait_for_children(launcher.pid, 4)  # router, plant, controller, sensor/1 at least
    run_id = run_id_of(kids)
    pids = list(kids)
    t0 = time.monotonic()
    _, err = launcher.communicate(timeout=60)
    assert launcher.returncode == 1, err
    assert "sensor/2" in err and "Traceback" not in err.split("error: run failed")[-1]
    # The promise: a clear error naming the missing role within 15 s (+ shutdown).
    # Why this cannot fail by chance: the role exits as soon as its factory raises, and
    # the supervisor asks the launcher every 0.5 s whether a waited-for process has gone
    # (Supervisor.wait_for_roles), so the error comes a fresh interpreter's start-up
    # after t0 (1-3 s), not the role wait (15 s + 1 s a process) later; 25 s leaves room
    # for that start-up on a machine shared with two other pytest workers.
    assert time.monotonic() - t0 < 15 + 10
    assert_nothing_left(pids, run_id)


# A role killed mid-run (the plant SIGKILLed once the run is under way: exit 1, the role
# named, no process left by pid or by run id): tests/net/test_robustness.py::
# test_a_crash_ends_every_process_and_names_the_role[plant], which waits for 300 supersteps
# instead of a fixed 8 s and checks the error line and every survivor's line as well (with
# the router's access control off, for its watching session; a loss is seen by the
# liveliness token either way).


@pytest.mark.alone  # real time / a wall-clock deadline: run alone
@pytest.mark.timeout(120)
def test_sigint_stops_the_run_within_5_s() -> None:
    # 60 plant seconds: still running at SIGINT. Mid-run is 300 superstep answers heard on
    # the run's router (roles up, the coordinator granting supersteps), not a fixed wait
    # (it was 7 s); the watch needs the router's access control off (support.launches.Run).
    with started("batch-reactor", "--no-viz", "--json", "--duration", "60",
                 names=ROLES4) as run:
        with watching(run) as w:
            w.wait_steps(300)
        run.scan()  # every process of the run, remembered before the signal
        launcher = run.proc
        assert launcher.poll() is None
        # Why 5 s cannot be missed by chance: after SIGINT the supervisor stops the clock
        # at the superstep in progress and collects one final report from each role
        # (virtual time: milliseconds), then the processes exit; nothing waits on a
        # timeout or the lease. The test runs alone (scripts/test.sh), so no other worker
        # takes the cores.
        t0 = time.monotonic()
        launcher.send_signal(signal.SIGINT)
        rc = run.wait(30)
        elapsed = time.monotonic() - t0
        assert elapsed < 5.0, f"launcher took {elapsed:.2f} s to exit after SIGINT"
        assert rc == 130, run.stderr()
        assert_nothing_left(list(run.seen), run.run_id())


# --------------------------------------------------------------------------------------
# 5. Two runs at once
# --------------------------------------------------------------------------------------

NONLINEAR_ARGS = ("nonlinear", "--duration", "3.0")


@pytest.mark.timeout(360)
@SHARED_RUNS
def test_two_runs_at_once_equal_each_alone() -> None:
    # Two different scenarios, so crosstalk would show as a difference; the "alone"
    # references are the impaired and nonlinear runs above (run again here if not cached).
    alone_a = networked(*IMPAIRED_ARGS)
    alone_b = networked(*NONLINEAR_ARGS)
    both_a, both_b = run_many_at_once(IMPAIRED_ARGS, NONLINEAR_ARGS)
    strip = ("wall_time",)
    for both, alone in ((both_a, alone_a), (both_b, alone_b)):
        assert {k: v for k, v in both.items() if k not in strip} == {
            k: v for k, v in alone.items() if k not in strip
        }


# --------------------------------------------------------------------------------------
# 6. Roles started by hand against a router
# --------------------------------------------------------------------------------------

# 2 s of batch-reactor (~260 transmissions): the point is the wiring of per-role
# commands, not the length of the run.
MANUAL_DURATION = "2"


@contextlib.contextmanager
def roles_by_hand(
    run_id: str, sensor_2_extra: tuple[str, ...] = ()
) -> Iterator[tuple[list[str], list[subprocess.Popen[str]]]]:
    """A router and every role started by hand; yields the common arguments and the
    processes (router first); stops whatever is left on the way out."""
    started: list[subprocess.Popen[str]] = []
    router = subprocess.Popen(
        cli("router", "--listen", "tcp/127.0.0.1:0"), stdout=subprocess.PIPE, text=True
    )
    started.append(router)
    try:
        assert router.stdout is not None
        endpoint = router.stdout.readline().strip()
        assert endpoint.startswith("tcp/127.0.0.1:"), endpoint
        common = ["batch-reactor", "--connect", endpoint, "--run-id", run_id]
        common += ["--duration", MANUAL_DURATION]
        roles = [cli("plant", *common), cli("controller", *common)]
        roles += [
            cli("sensor", *common, "--index", str(i), *(sensor_2_extra if i == 2 else ()))
            for i in range(1, 5)
        ]
        for argv in roles:
            started.append(subprocess.Popen(argv, stderr=subprocess.PIPE, text=True))
        yield common, started
    finally:
        for p in started:
            if p.poll() is None:
                p.send_signal(signal.SIGTERM)
        for p in started:
            try:
                p.wait(timeout=10)
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait()


@pytest.mark.timeout(180)
def test_roles_by_hand_equal_dectrig_run() -> None:
    # dectrig run's result is simulate's, bit for bit but for the wall clock and the
    # coordination counts (test_runs_under_zenohs_own_settings_equal_simulate,
    # test_ideal_virtual_run_equals_simulate): the roles by hand are compared with that
    # instead of with one more launcher run of their own.
    reference = simulated("batch-reactor", float(MANUAL_DURATION))
    run_id = f"by-hand-{os.getpid()}"
    with roles_by_hand(run_id) as (common, started):
        sup = subprocess.run(
            cli("supervise", *common, "--json"), capture_output=True, text=True, timeout=120
        )
        assert sup.returncode == 0, sup.stderr
        got = json.loads(sup.stdout)
        # The roles end by themselves when the supervisor finishes the run.
        for p in started[1:]:
            p.wait(timeout=20)
            assert p.returncode == 0
    strip = ("wall_time", "coordination")
    assert {k: v for k, v in got.items() if k not in strip} == {
        k: v for k, v in reference.items() if k not in strip
    }
    assert got["coordination"]["rounds"] == reference["coordination"]["rounds"]
    assert not processes_mentioning(run_id)


@pytest.mark.timeout(120)
def test_a_role_with_another_seed_is_refused_before_the_start() -> None:
    """Hosts load the scenario themselves: a mismatch must stop the run, not skew it."""
    run_id = f"mismatch-{os.getpid()}"
    with roles_by_hand(run_id, sensor_2_extra=("--seed", "99")) as (common, started):
        sup = subprocess.run(
            cli("supervise", *common, "--json"), capture_output=True, text=True, timeout=60
        )
        assert sup.returncode == 1 and sup.stdout == "", sup
        error = sup.stderr.strip().splitlines()
        assert len(error) == 1 and "sensor/2" in error[0], sup.stderr
        assert "different scenario" in error[0] and "Traceback" not in sup.stderr
        # The roles are told (abort) or see the supervisor go, and exit by themselves.
        for p in started[1:]:
            p.wait(timeout=20)
            assert p.returncode == 1
    assert not processes_mentioning(run_id)


# --------------------------------------------------------------------------------------
# Progress on a terminal; clean output for scripts
# --------------------------------------------------------------------------------------


def _run_on_terminal(*args: str) -> tuple[int, str, str]:
    """``dectrig run ARGS --no-viz`` with stderr on a pseudo-terminal (as in a shell)
    and stdout on a pipe (as in ``| tee``); returns (exit code, stdout, terminal text)."""
    import pty

    master, slave = pty.openpty()
    proc = subprocess.Popen(
        cli("run", *args, "--no-viz"), stdout=subprocess.PIPE, stderr=slave, text=True
    )
    os.close(slave)
    chunks: list[bytes] = []
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline:
        try:
            data = os.read(master, 65536)
        except OSError:  # EIO: every writer of the terminal has gone
            break
        if not data:
            break
        chunks.append(data)
    os.close(master)
    out, _ = proc.communicate(timeout=30)
    return proc.returncode, out, b"".join(chunks).decode(errors="replace")


@pytest.mark.timeout(180)
def test_progress_on_a_terminal_and_none_with_quiet_or_json() -> None:
    rc, out, term = _run_on_terminal("batch-reactor", "--duration", "2")
    assert rc == 0, term
    shown = [line for line in term.replace("\r", "\n").splitlines() if "plant time" in line]
    # it moves while the run goes on. The line is redrawn at most every 0.2 s, so this
    # needs the run to last over 0.2 s of wall time: 2 plant seconds take about 0.9 s on
    # an idle 2-core machine (10 take 4.4 s, docs/benchmarks.md), and load only makes
    # them longer.
    assert len(shown) >= 2, term
    assert "sensor" in out and "plant time" not in out  # the table on stdout, clean
    for flag in ("--quiet", "--json"):
        rc, out, term = _run_on_terminal("batch-reactor", "--duration", "1", flag)
        assert rc == 0 and "plant time" not in term, (flag, term)
    assert json.loads(out)["duration"] == 1.0  # --json: stdout is exactly the JSON


@pytest.mark.timeout(240)
def test_forked_and_spawned_roles_give_the_same_run(tmp_path: Path) -> None:
    """The launcher forks its roles (they share its Setup) unless DECTRIG_SPAWN=1 makes
    each a fresh interpreter that loads the scenario itself: the runs are the same, bit for
    bit, and equal simulate."""
    from dectrig_net.net.timings import ENV, read

    runs = {}
    for spawn in ("0", "1"):
        marks = tmp_path / f"marks-{spawn}.jsonl"
        env = {**os.environ, "DECTRIG_SPAWN": spawn, ENV: str(marks)}
        proc = subprocess.run(
            cli("run", "batch-reactor", "--duration", "1", "--no-viz", "--json"),
            capture_output=True, text=True, timeout=180, env=env,
        )
        assert proc.returncode == 0, proc.stderr
        # A fresh interpreter marks "main" before anything else; a forked child never runs it.
        started = {str(m["who"]) for m in read(str(marks)) if m["event"] == "main"}
        assert ({"sensor", "plant", "controller", "router"} <= started) == (spawn == "1"), started
        runs[spawn] = json.loads(proc.stdout)
    forked, spawned = runs["0"], runs["1"]
    assert [s["times"] for s in forked["sensors"]] == [s["times"] for s in spawned["sensors"]]
    assert forked["V_end"] == spawned["V_end"]
    assert_same_run(forked, simulated("batch-reactor", 1.0), tol=INSTANT_TOL)


@pytest.mark.timeout(300)
def test_rt_priority_puts_the_roles_and_only_them_under_sched_fifo() -> None:
    """``--rt-priority``: every role (and so its zenoh threads) runs under SCHED_FIFO, the
    router does not, and the run is still ``simulate`` bit for bit. Where this machine
    does not permit SCHED_FIFO, the run is refused before anything starts."""
    from dectrig_net.net.sched import SchedError, check_rt_priority

    try:
        check_rt_priority(1)
    except SchedError:
        res = subprocess.run(cli("run", "batch-reactor", "--rt-priority", "1", "--no-viz"),
                             capture_output=True, text=True, timeout=60)
        assert res.returncode == 2
        assert "--rt-priority 1: not permitted" in res.stderr
        return
    launcher = start_launcher("batch-reactor", "--rt-priority", "1")
    policies: dict[str, int] = {}
    try:
        kids = wait_for_children(launcher.pid, BATCH_PROCS)
        deadline = time.monotonic() + 20.0
        while time.monotonic() < deadline:
            # a role sets its policy as it starts: poll until every one has, or it ended
            with contextlib.suppress(ProcessLookupError):
                policies = {command_of(c): os.sched_getscheduler(p) for p, c in kids.items()}
            if all(v == os.SCHED_FIFO for k, v in policies.items() if k != "router"):
                break
            time.sleep(0.02)
        out, err = launcher.communicate(timeout=240)
    finally:
        if launcher.poll() is None:
            launcher.kill()
            launcher.wait()
    assert launcher.returncode == 0, err
    assert policies.pop("router") == os.SCHED_OTHER
    assert sorted(policies) == ["controller", "plant", *(f"sensor/{i}" for i in range(1, 5))]
    assert set(policies.values()) == {os.SCHED_FIFO}, policies
    got = json.loads(out)
    assert got["rt_priority"] == 1
    assert_same_run(got, simulated("batch-reactor", None), tol=INSTANT_TOL)
    assert_nothing_left(list(kids), run_id_of(kids))

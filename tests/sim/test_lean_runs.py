"""Whole runs of the built-ins through the lean superstep loop and through the general
path (the networked run's coordinator and runners, the reference), bit for bit: ideal
and impaired links, parameter updates, 4 and 32 sensors. Random short scenarios:
``tests/unit/sim/test_lean.py``."""

from __future__ import annotations

import pytest

from dectrig_net.model import segments
from dectrig_net.scenario import apply_overrides, load_scenario
from dectrig_net.sim import engine
from dectrig_net.sim.engine import simulate
from dectrig_net.sim.prepare import prepare

IMPAIRED = ['network.sensor_to_controller.loss={model="bernoulli",p=0.2}',
            'network.sensor_to_controller.jitter={dist="uniform",low=0.0,high=0.001}',
            "network.controller_to_plant.latency=0.0005"]


# (scenario, overrides, plant seconds): ideal and impaired links, updates, 4 and 32 sensors
RUNS = [
    ("batch-reactor", [], 10.0),
    ("batch-reactor", IMPAIRED, 10.0),
    ("nonlinear", [], 2.0),
    ("nonlinear-updates", ['network.controller_to_sensors.loss={model="bernoulli",p=0.3}'], 2.0),
    ("oscillators", [], 5.0),
    ("oscillators", ["system.count=16", *IMPAIRED], 0.5),  # 32 sensors
]


@pytest.mark.timeout(300)
@pytest.mark.parametrize("name, sets, duration", RUNS)
def test_lean_equals_general_on_whole_built_in_runs(
    name: str, sets: list[str], duration: float
) -> None:
    setup = prepare(apply_overrides(load_scenario(name), sets), duration=duration)
    ref = simulate(setup, path="general")
    got = simulate(setup, path="lean")
    ref.pop("wall_time")
    got.pop("wall_time")
    assert got == ref
    assert sum(s["transmissions"] for s in got["sensors"]) > 50


@pytest.mark.timeout(300)
# the same runs but the 4-oscillator one (its cases as they were before RUNS was shared)
@pytest.mark.parametrize("name, sets, duration", [r for r in RUNS if r != ("oscillators", [], 5.0)])
def test_the_compiled_lean_loop_equals_the_pure_python_general_path(
    name: str, sets: list[str], duration: float, monkeypatch: pytest.MonkeyPatch
) -> None:
    """What ``simulate`` runs in a long run or a sweep (the compiled search, the sensors the
    plant's new segment reaches stepped together, their searches in one compiled call)
    against the reference the role processes of ``dectrig run`` share (the pure-Python
    search, one sensor at a time, the coordinator and runners): bit for bit."""
    pytest.importorskip("numba")
    setup = prepare(apply_overrides(load_scenario(name), sets), duration=duration)
    monkeypatch.delenv("DECTRIG_COMPILED", raising=False)
    before = segments._compiled is not None
    try:
        segments.use_compiled(False)
        # never switched on mid-run, however many searches this process has made
        monkeypatch.setattr(engine, "COMPILE_AFTER", 10**15)
        ref = simulate(setup, path="general")
        assert segments._compiled is None
        assert segments.use_compiled(True)
        got = simulate(setup, path="lean")
    finally:
        segments.use_compiled(before)
    ref.pop("wall_time")
    got.pop("wall_time")
    assert got == ref
    assert sum(s["transmissions"] for s in got["sensors"]) > 50

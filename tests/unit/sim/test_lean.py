"""The lean superstep loop of ``simulate`` (``dectrig_net.sim.lean``) against the general
path (the coordinator and runners the networked run uses), bit for bit.

The general path is the reference: ``run`` is tested equal to it elsewhere
(``tests/net/test_network.py``, ``tests/net/test_scale.py``, ``tests/unit/net/test_memnet.py``).
Here random scenarios (systems, trigger laws, impaired links, sensor counts, seeds, halts)
run both ways and must give the same summary, ``coordination.rounds`` included, and an
observer must see the same observations in the same order. A shared medium is the one
thing the lean loop does not cover: ``simulate`` must take the general path there.
"""

from __future__ import annotations

import math
from typing import Any

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import sensors.logic as sensors_logic
from dectrig_net.kernel.protocol import Out
from dectrig_net.model import segments
from dectrig_net.scenario import apply_overrides, load_scenario
from dectrig_net.sim import engine, lean
from dectrig_net.sim.engine import simulate
from dectrig_net.sim.prepare import prepare

LAWS = ["decentralized", "centralized", "no-dwell", "periodic", "petc", "send-on-delta",
        "mixed", "dynamic", "mazo-tabuada"]
FAMILIES = ["sensor_to_controller", "controller_to_plant", "controller_to_sensors"]


def both(setup: Any) -> tuple[dict[str, Any], dict[str, Any]]:
    """The summaries of the general and the lean path (``wall_time`` dropped)."""
    ref = simulate(setup, path="general")
    got = simulate(setup, path="lean")
    ref.pop("wall_time")
    got.pop("wall_time")
    return ref, got


@st.composite
def link_override(draw: st.DrawFn, family: str) -> list[str]:
    """Overrides of one ``[network.<family>]`` table: latency, jitter, loss, or none."""
    out = []
    if draw(st.booleans()):
        out.append(f"network.{family}.latency={draw(st.sampled_from([0.0, 1e-4, 0.002]))}")
    if draw(st.booleans()):
        high = draw(st.sampled_from([1e-4, 0.003]))
        out.append(f'network.{family}.jitter={{dist="uniform",low=0.0,high={high}}}')
    loss = draw(st.sampled_from(["none", "bernoulli", "gilbert"]))
    if loss == "bernoulli":
        p = draw(st.sampled_from([0.1, 0.5]))
        out.append(f'network.{family}.loss={{model="bernoulli",p={p}}}')
    elif loss == "gilbert":
        out.append(f'network.{family}.loss={{model="gilbert-elliott",p_gb=0.1,p_bg=0.3,'
                   'loss_good=0.05,loss_bad=0.7}')
    return out


@st.composite
def scenarios(draw: st.DrawFn) -> tuple[str, list[str], int]:
    """A built-in, overrides of its law, links, sensor count and guards, and a seed."""
    name = draw(st.sampled_from(["batch-reactor", "oscillators", "nonlinear-updates"]))
    sets = [f'run.trigger="{draw(st.sampled_from(LAWS))}"']
    if name == "oscillators":
        sets.append(f"system.count={draw(st.integers(1, 3))}")  # 2 to 6 sensors
    for family in FAMILIES:
        if draw(st.booleans()):
            sets += draw(link_override(family))
    if draw(st.booleans()):
        sets.append(f"run.max_silence={draw(st.sampled_from([0.01, 0.05]))}")
    if draw(st.booleans()):  # the accumulation guard trips: a halt mid-run
        sets += ["run.accumulation_events=3", "run.accumulation_window=0.05"]
    return name, sets, draw(st.integers(0, 2**16))


@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(scenarios())
def test_lean_equals_general_on_random_scenarios(case: tuple[str, list[str], int]) -> None:
    name, sets, seed = case
    setup = prepare(apply_overrides(load_scenario(name), sets), seed=seed,
                    duration=0.1 if name == "nonlinear-updates" else 0.3)
    assert lean.covers(setup)
    ref, got = both(setup)
    assert got == ref
    assert got["coordination"]["rounds"] > 0


def test_a_halt_ends_both_paths_at_the_same_superstep() -> None:
    # no dwell and a guard of 3 transmissions in 50 ms: it trips early in the run
    setup = prepare(apply_overrides(load_scenario("batch-reactor"), [
        'run.trigger="no-dwell"', "run.accumulation_events=3", "run.accumulation_window=0.05",
    ]), duration=2.0)
    ref, got = both(setup)
    assert ref["stopped"] is not None and ref["stopped"]["time"] < 2.0
    assert got == ref


@pytest.mark.parametrize("sets", [
    [],
    ['network.sensor_to_controller.loss={model="bernoulli",p=0.3}',
     "network.controller_to_plant.latency=0.001"],
])
def test_an_observer_sees_the_same_observations_in_the_same_order(sets: list[str]) -> None:
    setup = prepare(apply_overrides(load_scenario("batch-reactor"), sets), duration=0.5)
    seen: dict[str, list[tuple[str, list[Any]]]] = {"general": [], "lean": []}

    def observer(path: str) -> Any:
        def keep(role: str, outs: list[Out]) -> None:
            # telemetry bodies hold the segment itself: compare its floats
            seen[path].append((role, [_plain(o.body) for o in outs]))
        return keep

    ref = simulate(setup, observer("general"), path="general")
    got = simulate(setup, observer("lean"), path="lean")
    ref.pop("wall_time")
    got.pop("wall_time")
    assert got == ref
    assert seen["lean"] == seen["general"]
    kinds = {b.get("kind") for _, bodies in seen["lean"] for b in bodies}
    assert {"tx", "xs"} <= kinds
    if sets:
        assert {"latency", "drop"} <= kinds


def _plain(body: dict[str, Any]) -> Any:
    """A body with segments and arrays as nested lists of floats (comparable with ==)."""
    out: dict[str, Any] = {}
    for k, v in body.items():
        if hasattr(v, "coeffs"):
            v = (v.t0, v.h, v.comps, v.coeffs.tolist())
        elif hasattr(v, "tolist"):
            v = v.tolist()
        out[k] = v
    return out


def test_a_shared_medium_takes_the_general_path() -> None:
    setup = prepare(apply_overrides(load_scenario("batch-reactor"), [
        'network.medium={access="fifo",bitrate=125000.0}']), duration=0.3)
    assert not lean.covers(setup)
    with pytest.raises(ValueError, match="shared medium"):
        simulate(setup, path="lean")
    auto = simulate(setup)
    ref = simulate(setup, path="general")
    auto.pop("wall_time")
    ref.pop("wall_time")
    assert auto == ref and "medium" in auto
    ideal = prepare(load_scenario("batch-reactor"), duration=0.1)
    assert lean.covers(ideal)


def test_an_unknown_path_is_refused() -> None:
    with pytest.raises(ValueError, match="path must be"):
        simulate(prepare(load_scenario("batch-reactor"), duration=0.01), path="fast")


def test_the_first_superstep_is_at_zero_and_every_role_takes_part() -> None:
    """The lean loop's start, as the coordinator's: every role due at -inf, so t = 0.0
    (not -inf, not -0.0) and all of them step; a duration of 0 has that superstep alone."""
    setup = prepare(load_scenario("batch-reactor"), duration=0.0)
    ref, got = both(setup)
    assert got == ref
    assert got["coordination"]["rounds"] >= 1
    assert all(math.copysign(1.0, t) > 0 for s in got["sensors"] for t in s["times"])


@settings(max_examples=20, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(scenarios())
def test_the_sensors_stepped_together_are_the_pure_python_reference(
    case: tuple[str, list[str], int],
) -> None:
    """With the compiled search in force the lean loop steps the sensors that the plant's
    new segment reaches all at once, their level searches in one compiled call
    (``sensors.logic.step_together``); the reference is the general path with the
    pure-Python search the role processes run. The same summary, bit for bit."""
    name, sets, seed = case
    _compiled_together_is_the_reference(prepare(
        apply_overrides(load_scenario(name), sets), seed=seed,
        duration=0.1 if name == "nonlinear-updates" else 0.3))


@pytest.mark.parametrize("law", LAWS)
def test_every_law_stepped_together_is_the_pure_python_reference(law: str) -> None:
    """Each law once (the random scenarios may miss one): the level laws are batched, the
    others (``Dynamic`` and ``Mixed`` too, subclasses of the paper's law with conditions of
    their own) search alone; either way the reference's summary, bit for bit."""
    sets = [f'run.trigger="{law}"']
    if law == "mixed":
        sets.append("trigger.epsilon=[1e-4, 1e-4, 1e-4, 1e-4]")
    setup = prepare(apply_overrides(load_scenario("batch-reactor"), sets), duration=0.5)
    batches = _compiled_together_is_the_reference(setup)
    assert (batches > 0) == (law in ("decentralized", "no-dwell"))


def _compiled_together_is_the_reference(setup: Any) -> int:
    """Assert that the lean loop with the compiled search gives the summary of the general
    path with the pure-Python search; returns how many batched searches it made."""
    pytest.importorskip("numba")
    batches = 0
    real = sensors_logic.level_crossings

    def counted(*args: Any) -> Any:
        nonlocal batches
        batches += 1
        return real(*args)

    before, after = segments._compiled is not None, engine.COMPILE_AFTER
    try:
        segments.use_compiled(False)
        engine.COMPILE_AFTER = 10**15  # never switched on mid-run, whatever ran before
        ref = simulate(setup, path="general")
        assert segments._compiled is None
        assert segments.use_compiled(True)
        sensors_logic.level_crossings = counted  # type: ignore[assignment]
        got = simulate(setup, path="lean")
    finally:
        sensors_logic.level_crossings = real  # type: ignore[assignment]
        engine.COMPILE_AFTER = after
        segments.use_compiled(before)
    ref.pop("wall_time")
    got.pop("wall_time")
    assert got == ref
    return batches

"""Building the roles of a scenario, identically in every process.

Every process (and the in-memory simulator) loads the same scenario and
computes the same design, so each role starts from bit-identical parameters
without any start-up exchange. Link names are fixed here and seed the links'
random streams.
"""

from __future__ import annotations

import hashlib
from dataclasses import dataclass, replace

import numpy as np

from controller.logic import ControllerLogic
from dectrig_net.design import Design, check_update_scheme, compute_design
from dectrig_net.links import Link
from dectrig_net.protocol import RoleRunner
from dectrig_net.scenario import Scenario, build_system, to_toml
from dectrig_net.systems import ControlSystem
from plant.logic import PlantLogic
from sensors.logic import SensorLogic


def sensor_name(i: int) -> str:
    return f"sensor/{i}"


def role_names(n: int) -> list[str]:
    return ["plant", "controller", *(sensor_name(i) for i in range(1, n + 1))]


def s2c_link(i: int) -> str:
    return f"sensor_to_controller/{i}"


def c2s_link(i: int) -> str:
    return f"controller_to_sensors/{i}"


C2P_LINK = "controller_to_plant"


@dataclass(frozen=True)
class Setup:
    """A scenario made ready to run: its system and design (the same everywhere)."""

    scenario: Scenario
    system: ControlSystem
    design: Design
    seed: int

    @property
    def n(self) -> int:
        return self.system.n

    @property
    def duration(self) -> float:
        return self.scenario.run.duration

    @property
    def period(self) -> float:
        return self.scenario.run.period or float(np.min(self.design.T))

    @property
    def fingerprint(self) -> str:
        """What every process of a run must agree on: the resolved scenario and the seed.
        Processes started by hand on several hosts each load the scenario themselves."""
        text = f"{to_toml(self.scenario)}\nseed = {self.seed}\n"
        return hashlib.sha256(text.encode()).hexdigest()[:16]

    def sensor_T(self) -> np.ndarray:
        return np.zeros(self.n) if self.scenario.run.trigger == "no-dwell" else self.design.T


def prepare(scenario: Scenario, *, seed: int | None = None, duration: float | None = None) -> Setup:
    if duration is not None:
        scenario = replace(scenario, run=replace(scenario.run, duration=duration))
    system = build_system(scenario)
    c = scenario.design.c
    design = compute_design(system, c)
    if scenario.controller.updates:
        check_update_scheme(system, c)
    return Setup(scenario, system, design, scenario.run.seed if seed is None else seed)


def make_runner(setup: Setup, name: str) -> RoleRunner:
    scn, sys_, d = setup.scenario, setup.system, setup.design
    net = scn.network
    xs0 = np.array(scn.initial.xs0 if scn.initial.xs0 is not None else scn.initial.x0)
    if name == "plant":
        role = PlantLogic(
            sys_,
            x0=np.array(scn.initial.x0, dtype=float),
            xs0=xs0,
            segment=scn.run.segment,
            full_state_sensing=scn.run.trigger == "centralized",
        )
        return RoleRunner(role, {})
    if name == "controller":
        role = ControllerLogic(
            sys_,
            xs0=xs0,
            w=d.w,
            T=d.T,
            c=d.c,
            updates=scn.controller.updates,
            dwell=scn.controller.dwell,
            rho=scn.controller.rho,
        )
        links = {"plant": Link(C2P_LINK, net.controller_to_plant, setup.seed)}
        for i in range(1, setup.n + 1):
            links[sensor_name(i)] = Link(c2s_link(i), net.controller_to_sensors, setup.seed)
        return RoleRunner(role, links)
    if name.startswith("sensor/"):
        i = int(name.split("/", 1)[1])
        if not 1 <= i <= setup.n:
            raise ValueError(f"sensor index {i} out of range 1..{setup.n}")
        role = SensorLogic(
            i,
            trigger=scn.run.trigger,
            w=float(d.w[i - 1]),
            T=float(setup.sensor_T()[i - 1]),
            held=float(xs0[i - 1]),
            period=setup.period,
            max_silence=scn.run.max_silence,
            accumulation_events=scn.run.accumulation_events,
            accumulation_window=scn.run.accumulation_window,
        )
        link = Link(s2c_link(i), net.sensor_link(i), setup.seed)
        return RoleRunner(role, {"controller": link})
    raise ValueError(f"unknown role {name!r}")

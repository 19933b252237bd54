"""Scenarios: what to run. Dataclasses (the resolved form) and TOML loading.

A scenario is fully resolved after loading: every default is filled in, so
``dectrig show`` can print it back as TOML that loads to the same object
(:func:`to_toml`, :func:`load_scenario`).

The file format (unknown keys anywhere are an error)::

    name = "my-system"          # optional, default: the file's stem
    description = "..."         # optional
    [system]
    kind = "lti"                # or "python", or a family: "oscillators"
    A = [[...], ...]            # n x n   (lti)
    B = [[...], ...]            # n x m   (lti)
    K = [[...], ...]            # m x n   (lti); u = K (x + x_e)
    factory = "module:function" # (python) factory(Q=..., theta=..., sigma=..., **params)
    [system.params]             # (python) keyword arguments: numbers, strings, bools, arrays
    count = 4                   # (oscillators) and stiffness, damping, coupling, kp, kd:
                                # the family generates A, B, K (dectrig_net/families.py),
                                # and the defaults of design.theta (equal) and initial.x0
    [design]
    Q = [[...], ...]            # optional, default identity; symmetric positive definite
    theta = [...]               # n values in (0, 1), sum <= 1
    sigma = 0.95                # in (0, 1)
    c = 1.0                     # optional level of S(c), > 0
    [initial]
    x0 = [...]                  # n finite numbers (n <= 64 fixes the sensor count)
    xs0 = [...]                 # optional, default x0
    [run]                       # optional table; every key optional (RunSpec defaults)
    [controller]                # optional table; every key optional (ControllerSpec defaults)
    [network.sensor_to_controller]   # also controller_to_plant, controller_to_sensors
    latency = 0.0                    # >= 0, <= 10 s
    jitter = { dist = "uniform", low = 0.0, high = 0.001 }
    loss = { model = "bernoulli", p = 0.05 }
    [network.sensor_to_controller.per_sensor.2]   # sensor 2 (1-based): a whole link

A per-sensor entry REPLACES the shared sensor-to-controller link for that sensor
(keys it leaves out take the link defaults, not the shared link's values), exactly
as :meth:`NetworkSpec.sensor_link` returns it.

Errors are :class:`ScenarioError`; ``str()`` is one line naming the dotted key,
what was expected and what was found.
"""

from __future__ import annotations

import datetime as _dt
import difflib
import importlib
import importlib.resources
import keyword
import math
import os
import re
import tomllib
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Literal, cast

import numpy as np

from dectrig_net import families
from dectrig_net.families import FAMILY_KINDS, OSCILLATOR_DEFAULTS

if TYPE_CHECKING:  # systems imports nothing from here, but keep the load path light
    from dectrig_net.systems import ControlSystem

TriggerKind = Literal["decentralized", "centralized", "periodic", "no-dwell"]
TRIGGERS: tuple[str, ...] = ("decentralized", "centralized", "periodic", "no-dwell")


class ScenarioError(ValueError):
    """A scenario that cannot be used. ``str()`` is one line naming the key."""

    def __init__(self, key: str, message: str) -> None:
        # Enforce the one-line promise whatever the caller passes (messages often quote
        # exception text or user strings).
        self.key = _one_line(key)
        self.message = _one_line(message)
        super().__init__(f"{self.key}: {self.message}" if self.key else self.message)


def _one_line(text: str) -> str:
    """``text`` with every line break (as ``str.splitlines`` sees them) folded to a space."""
    return " ".join(part.strip() for part in str(text).splitlines() if part.strip())


@dataclass(frozen=True)
class Jitter:
    """Extra delay added to a link's constant latency, in seconds.

    ``uniform``: U(low, high).  ``normal``: N(mean, std) truncated to
    [low, high] (by rejection, so the shape inside the bounds is exact); in a scenario
    ``low`` defaults to 0 and ``high`` to ``mean + NORMAL_HIGH_STDS * std`` (so the
    default is N(mean, std) truncated at 0 only).
    """

    dist: Literal["uniform", "normal"]
    low: float = 0.0
    high: float = 0.0
    mean: float = 0.0
    std: float = 0.0


@dataclass(frozen=True)
class Loss:
    """Message loss.

    ``bernoulli``: each message lost independently with probability ``p``.
    ``gilbert-elliott``: two-state Markov chain stepped once per message;
    ``p_gb`` good->bad and ``p_bg`` bad->good transition probabilities,
    ``loss_good`` / ``loss_bad`` loss probabilities in each state; starts good.
    """

    model: Literal["bernoulli", "gilbert-elliott"]
    p: float = 0.0
    p_gb: float = 0.0
    p_bg: float = 1.0
    loss_good: float = 0.0
    loss_bad: float = 1.0


@dataclass(frozen=True)
class LinkSpec:
    latency: float = 0.0
    jitter: Jitter | None = None
    loss: Loss | None = None

    @property
    def ideal(self) -> bool:
        return self.latency == 0.0 and self.jitter is None and self.loss is None


@dataclass(frozen=True)
class NetworkSpec:
    sensor_to_controller: LinkSpec = field(default_factory=LinkSpec)
    # per-sensor overrides, keyed by 1-based sensor index
    sensor_to_controller_per_sensor: dict[int, LinkSpec] = field(default_factory=dict)
    controller_to_plant: LinkSpec = field(default_factory=LinkSpec)
    controller_to_sensors: LinkSpec = field(default_factory=LinkSpec)

    def sensor_link(self, index: int) -> LinkSpec:
        return self.sensor_to_controller_per_sensor.get(index, self.sensor_to_controller)


@dataclass(frozen=True)
class SystemSpec:
    kind: Literal["lti", "python", "oscillators"]
    A: list[list[float]] | None = None
    B: list[list[float]] | None = None
    K: list[list[float]] | None = None
    factory: str | None = None  # "module:function" for kind = "python"
    # kind = "python": the factory's keyword arguments; a family kind: its keys (count, ...)
    params: dict[str, object] = field(default_factory=dict)


@dataclass(frozen=True)
class DesignSpec:
    theta: list[float]
    sigma: float
    Q: list[list[float]] | None = None  # None -> identity
    c: float = 1.0  # level of S(c), the region of attraction (nonlinear systems)


@dataclass(frozen=True)
class InitialSpec:
    x0: list[float]
    xs0: list[float] | None = None  # None -> x0


@dataclass(frozen=True)
class RunSpec:
    duration: float = 10.0
    trigger: TriggerKind = "decentralized"
    period: float | None = None  # periodic trigger; None -> min_i T_i
    max_silence: float | None = None  # retransmit after this long silent; None -> off
    segment: float = 0.05  # sensing segment length (plant seconds)
    seed: int = 0
    # no-dwell accumulation guard: stop when a sensor sends more than
    # ``accumulation_events`` transmissions within ``accumulation_window`` s
    accumulation_events: int = 100
    accumulation_window: float = 1e-6


@dataclass(frozen=True)
class ControllerSpec:
    updates: bool = False
    dwell: float = 0.5  # the update trigger's dwell time (script T in eq. (18))
    rho: float = 0.5


@dataclass(frozen=True)
class Scenario:
    name: str
    system: SystemSpec
    design: DesignSpec
    initial: InitialSpec
    run: RunSpec = field(default_factory=RunSpec)
    controller: ControllerSpec = field(default_factory=ControllerSpec)
    network: NetworkSpec = field(default_factory=NetworkSpec)
    description: str = ""

    @property
    def n(self) -> int:
        return len(self.initial.x0)


# ======================================================================================
# Loading
# ======================================================================================

MAX_STATES = 64  # n (and m) at most this: huge inputs fail fast with a clear error
MAX_FILE_BYTES = 4 * 1024 * 1024
MAX_DURATION = 1e6  # plant seconds
MAX_LINK_DELAY = 10.0  # seconds, for latency and jitter bounds
MIN_JITTER_MASS = 0.01  # the truncated normal is sampled by rejection
# The default upper bound of a normal jitter, in standard deviations above the mean: the
# mass cut off there is below 1e-9, so by default only the truncation at 0 matters.
NORMAL_HIGH_STDS = 6.0
_MAX_PARAM_DEPTH = 4
_MAX_PARAM_ITEMS = 4096
_MAX_PARAMS = 64
_MAX_NAME = 200
_INT64_MAX = 2**63 - 1
_THETA_SUM_TOL = 1e-9
_SYM_TOL = 1e-12  # relative; the same tolerance as dectrig_net.design.validated_Q

SYSTEM_KINDS: tuple[str, ...] = ("lti", "python", *FAMILY_KINDS)
JITTER_DISTS: tuple[str, ...] = ("uniform", "normal")
LOSS_MODELS: tuple[str, ...] = ("bernoulli", "gilbert-elliott")
LINKS: tuple[str, ...] = ("sensor_to_controller", "controller_to_plant", "controller_to_sensors")

_TOP_KEYS = ("name", "description", "system", "design", "initial", "run", "controller", "network")
_SYSTEM_KEYS = ("kind", "A", "B", "K", "factory", "params", *OSCILLATOR_DEFAULTS)
_DESIGN_KEYS = ("Q", "theta", "sigma", "c")
_INITIAL_KEYS = ("x0", "xs0")
_RUN_KEYS = (
    "duration",
    "trigger",
    "period",
    "max_silence",
    "segment",
    "seed",
    "accumulation_events",
    "accumulation_window",
)
_CONTROLLER_KEYS = ("updates", "dwell", "rho")
_LINK_KEYS = ("latency", "jitter", "loss")
_S2C_KEYS = (*_LINK_KEYS, "per_sensor")
_JITTER_KEYS: dict[str, tuple[str, ...]] = {
    "uniform": ("dist", "low", "high"),
    "normal": ("dist", "mean", "std", "low", "high"),
}
_LOSS_KEYS: dict[str, tuple[str, ...]] = {
    "bernoulli": ("model", "p"),
    "gilbert-elliott": ("model", "p_gb", "p_bg", "loss_good", "loss_bad"),
}
_RESERVED_PARAMS = ("Q", "theta", "sigma")

_BARE_KEY = re.compile(r"[A-Za-z0-9_-]+")


def builtin_names() -> list[str]:
    """Names of the built-in scenarios (the TOML files in ``dectrig_net/builtins``)."""
    folder = importlib.resources.files("dectrig_net").joinpath("builtins")
    return sorted(
        entry.name.removesuffix(".toml")
        for entry in folder.iterdir()
        if entry.name.endswith(".toml") and entry.is_file()
    )


def builtin_text(name: str) -> str:
    """The TOML text of a built-in scenario, comments included."""
    if name not in builtin_names():
        raise ScenarioError("", f"no built-in scenario {name!r} (built-ins: {_builtin_list()})")
    resource = importlib.resources.files("dectrig_net").joinpath("builtins", f"{name}.toml")
    return resource.read_text(encoding="utf-8")


def describe_builtins() -> list[tuple[str, str]]:
    """``(name, one-line description)`` of every built-in scenario."""
    return [(name, _one_line(load_scenario(name).description)) for name in builtin_names()]


def load_scenario(ref: str | os.PathLike[str]) -> Scenario:
    """Load a scenario: a built-in name (:func:`builtin_names`) or a path to a TOML file.

    Built-in names win over files of the same name in the working directory (write
    ``./batch-reactor`` for such a file). Raises :class:`ScenarioError` on any problem.
    """
    if isinstance(ref, str) and ref in builtin_names():
        return loads_scenario(builtin_text(ref), source=f"<built-in {ref}>", default_name=ref)
    path = Path(ref)
    shown = _show_path(path)
    try:
        with path.open("rb") as handle:
            data = handle.read(MAX_FILE_BYTES + 1)
    except FileNotFoundError:
        raise ScenarioError(
            "",
            f"cannot read scenario file {shown}: it is neither a built-in scenario "
            f"({_builtin_list()}) nor a readable file (no such file)",
        ) from None
    except OSError as exc:
        reason = exc.strerror or str(exc) or type(exc).__name__
        raise ScenarioError("", f"cannot read scenario file {shown}: {reason}") from None
    except ValueError as exc:  # e.g. a NUL character in the path
        raise ScenarioError("", f"cannot read scenario file {shown}: {exc}") from None
    if len(data) > MAX_FILE_BYTES:
        raise ScenarioError(
            "", f"cannot read scenario file {shown}: larger than {MAX_FILE_BYTES} bytes"
        )
    try:
        text = data.decode("utf-8-sig")
    except UnicodeDecodeError as exc:
        raise ScenarioError(
            shown,
            f"invalid TOML: not UTF-8 (byte 0x{data[exc.start]:02x} at offset {exc.start})",
        ) from None
    stem = path.stem
    return loads_scenario(text, source=shown, default_name=stem if _valid_name(stem) else None)


def loads_scenario(
    text: str, *, source: str = "<string>", default_name: str | None = None
) -> Scenario:
    """Load a scenario from TOML text. ``source`` names it in TOML syntax errors;
    ``default_name`` is the name when the document has none (else ``"scenario"``)."""
    try:
        document = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ScenarioError(source, f"invalid TOML: {exc}") from None
    except RecursionError:
        raise ScenarioError(source, "invalid TOML: nested too deeply") from None
    except (ValueError, TypeError, OverflowError, MemoryError) as exc:
        # tomllib lets a few errors through, e.g. an integer longer than Python's
        # int-from-string digit limit raises a plain ValueError.
        raise ScenarioError(source, f"invalid TOML: {type(exc).__name__}: {exc}") from None
    return scenario_from_dict(document, default_name=default_name)


def scenario_from_dict(
    document: Mapping[str, object], *, default_name: str | None = None
) -> Scenario:
    """Validate and resolve a parsed TOML document (a dict as :mod:`tomllib` returns it)."""
    top = _table(document, "", _TOP_KEYS)

    if "name" in top:
        name = top["name"]
        if not isinstance(name, str) or not _valid_name(name):
            raise ScenarioError(
                "name",
                f"expected a non-empty one-line string of at most {_MAX_NAME} printable "
                f"characters, got {_describe(name)}",
            )
    else:
        name = default_name if default_name is not None and _valid_name(default_name) else None
        name = name or "scenario"
    description = top.get("description", "")
    if not isinstance(description, str):
        raise ScenarioError("description", f"expected a string, got {_describe(description)}")

    for section in ("system", "design", "initial"):
        if section not in top:
            raise ScenarioError(section, f"missing required table [{section}]")

    initial_t = _table(top["initial"], "initial", _INITIAL_KEYS)
    family = _family(top["system"])
    if family is None:
        x0 = _state_vector(
            _required(initial_t, "x0", "initial", "a list of numbers"), "initial.x0"
        )
        n = len(x0)
        system = _system(top["system"], n)
        design = _design(top["design"], n)
    else:  # the family fixes n and the defaults of x0 and theta
        system = family
        count = cast(int, family.params["count"])
        n = 2 * count
        x0 = _vector(initial_t.get("x0", families.oscillator_x0(count)), "initial.x0", n)
        design = _design(top["design"], n, default_theta=families.equal_theta(n))
    xs0 = _vector(initial_t.get("xs0", x0), "initial.xs0", n)
    run = _run(top.get("run", {}))
    controller = _controller(top.get("controller", {}))
    network = _network(top.get("network", {}), n)
    return Scenario(
        name=name,
        system=system,
        design=design,
        initial=InitialSpec(x0=x0, xs0=xs0),
        run=run,
        controller=controller,
        network=network,
        description=description,
    )


# --------------------------------------------------------------------------------------
# sections
# --------------------------------------------------------------------------------------


def _family(value: object) -> SystemSpec | None:
    """The system of a family kind (``oscillators``), generated; None for lti/python."""
    table = _table(value, "system", _SYSTEM_KEYS)
    kind = _choice(
        _required(table, "kind", "system", "one of lti, python"), "system.kind", SYSTEM_KINDS
    )
    if kind not in FAMILY_KINDS:
        for key in OSCILLATOR_DEFAULTS:
            if key in table:
                raise ScenarioError(
                    f"system.{key}", f'not allowed with kind = "{kind}" (only with a family kind)'
                )
        return None
    for key in ("A", "B", "K", "factory", "params"):
        if key in table:
            raise ScenarioError(
                f"system.{key}", f'not allowed with kind = "{kind}" (the family generates it)'
            )
    d = OSCILLATOR_DEFAULTS
    count = _integer(
        table.get("count", d["count"]), "system.count", ge=1, le=families.MAX_COUNT
    )
    params: dict[str, object] = {"count": count}
    params["stiffness"] = _finite(table.get("stiffness", d["stiffness"]), "system.stiffness")
    for key in ("damping", "coupling"):
        params[key] = _real(table.get(key, d[key]), f"system.{key}", ge=0.0)
    for key in ("kp", "kd"):
        params[key] = _finite(table.get(key, d[key]), f"system.{key}")
    floats = cast(dict[str, float], params)
    A, B, K = families.oscillator_chain(
        count, *(floats[k] for k in ("stiffness", "damping", "coupling", "kp", "kd"))
    )
    return SystemSpec(kind="oscillators", A=A, B=B, K=K, params=params)


def _system(value: object, n: int) -> SystemSpec:
    table = _table(value, "system", _SYSTEM_KEYS)
    kind = _choice(
        _required(table, "kind", "system", "one of lti, python"), "system.kind", SYSTEM_KINDS
    )
    if kind == "lti":
        for key in ("factory", "params"):
            if key in table:
                raise ScenarioError(
                    f"system.{key}",
                    'not allowed with kind = "lti" (only with kind = "python")',
                )
        A_rows, r, c = _matrix_rows(
            _required(table, "A", "system", "an n x n matrix"), "system.A", "a square n x n matrix"
        )
        if r != c:
            raise ScenarioError(
                "system.A", f"expected a square n x n matrix of numbers, got a {r}x{c}"
            )
        if r != n:
            raise ScenarioError(
                "system.A", f"expected a {n} x {n} matrix ({_n_note(n)}), got a {r}x{c}"
            )
        A = _matrix_values(A_rows, "system.A")
        K_rows, m, c = _matrix_rows(
            _required(table, "K", "system", "an m x n matrix"), "system.K", "an m x n matrix"
        )
        if c != n:
            raise ScenarioError(
                "system.K",
                f"expected an m x {n} matrix, {n} columns ({_n_note(n)}), got a {m}x{c}",
            )
        K = _matrix_values(K_rows, "system.K")
        B_rows, r, c = _matrix_rows(
            _required(table, "B", "system", "an n x m matrix"), "system.B", "an n x m matrix"
        )
        if (r, c) != (n, m):
            raise ScenarioError(
                "system.B",
                f"expected a {n} x {m} matrix ({_n_note(n)}; m = {m}, the rows of system.K), "
                f"got a {r}x{c}",
            )
        B = _matrix_values(B_rows, "system.B")
        return SystemSpec(kind="lti", A=A, B=B, K=K)

    for key in ("A", "B", "K"):
        if key in table:
            raise ScenarioError(
                f"system.{key}",
                'not allowed with kind = "python" (the factory defines the system)',
            )
    factory = _required(table, "factory", "system", 'a string "module:function"')
    if not isinstance(factory, str) or not _valid_factory(factory):
        raise ScenarioError(
            "system.factory",
            'expected "module:function" (a dotted module path, a colon, a function name), '
            f"got {_describe(factory)}",
        )
    params = _params(table.get("params", {}), "system.params")
    return SystemSpec(kind="python", factory=factory, params=params)


def _design(value: object, n: int, default_theta: list[float] | None = None) -> DesignSpec:
    table = _table(value, "design", _DESIGN_KEYS)
    if "Q" in table:
        Q = _square(table["Q"], "design.Q", n)
        _check_spd(Q, "design.Q")
    else:
        Q = [[1.0 if i == j else 0.0 for j in range(n)] for i in range(n)]
    raw_theta = table.get("theta", default_theta)
    if raw_theta is None:
        raw_theta = _required(table, "theta", "design", f"{n} values in (0, 1)")
    theta = _vector(raw_theta, "design.theta", n)
    for i, t in enumerate(theta):
        if not 0.0 < t < 1.0:
            raise ScenarioError(f"design.theta[{i}]", f"expected a number in (0, 1), got {t!r}")
    total = math.fsum(theta)
    if total > 1.0 + _THETA_SUM_TOL:
        raise ScenarioError(
            "design.theta", f"expected values summing to at most 1, got sum {total!r}"
        )
    sigma = _real(
        _required(table, "sigma", "design", "a number in (0, 1)"), "design.sigma", gt=0.0, lt=1.0
    )
    c = _real(table.get("c", 1.0), "design.c", gt=0.0)
    return DesignSpec(theta=theta, sigma=sigma, Q=Q, c=c)


def _run(value: object) -> RunSpec:
    table = _table(value, "run", _RUN_KEYS)
    d = RunSpec()
    duration = _real(table.get("duration", d.duration), "run.duration", gt=0.0, le=MAX_DURATION)
    trigger = _choice(table.get("trigger", d.trigger), "run.trigger", TRIGGERS)
    period = _optional_positive(table.get("period", d.period), "run.period")
    max_silence = _optional_positive(table.get("max_silence", d.max_silence), "run.max_silence")
    segment = _real(table.get("segment", d.segment), "run.segment", gt=0.0, le=1.0)
    seed = _integer(table.get("seed", d.seed), "run.seed", ge=0)
    events = _integer(
        table.get("accumulation_events", d.accumulation_events), "run.accumulation_events", ge=2
    )
    window = _real(
        table.get("accumulation_window", d.accumulation_window),
        "run.accumulation_window",
        gt=0.0,
    )
    return RunSpec(
        duration=duration,
        trigger=cast(TriggerKind, trigger),
        period=period,
        max_silence=max_silence,
        segment=segment,
        seed=seed,
        accumulation_events=events,
        accumulation_window=window,
    )


def _controller(value: object) -> ControllerSpec:
    table = _table(value, "controller", _CONTROLLER_KEYS)
    d = ControllerSpec()
    updates = table.get("updates", d.updates)
    if not isinstance(updates, bool):
        raise ScenarioError(
            "controller.updates", f"expected true or false, got {_describe(updates)}"
        )
    dwell = _real(table.get("dwell", d.dwell), "controller.dwell", gt=0.0)
    rho = _real(table.get("rho", d.rho), "controller.rho", gt=0.0, lt=1.0)
    return ControllerSpec(updates=updates, dwell=dwell, rho=rho)


def _network(value: object, n: int) -> NetworkSpec:
    table = _table(value, "network", LINKS)
    s2c_table = _table(
        table.get("sensor_to_controller", {}), "network.sensor_to_controller", _S2C_KEYS
    )
    s2c = _link(s2c_table, "network.sensor_to_controller")
    per_sensor: dict[int, LinkSpec] = {}
    if "per_sensor" in s2c_table:
        path = "network.sensor_to_controller.per_sensor"
        overrides = s2c_table["per_sensor"]
        if not isinstance(overrides, Mapping):
            raise ScenarioError(
                path,
                f"expected a table keyed by sensor index (1 to {n}), got {_describe(overrides)}",
            )
        _check_keys(overrides, path)
        for key, link in overrides.items():
            key_path = _join(path, key)
            if not (len(key) <= 3 and re.fullmatch(r"[1-9][0-9]*", key) and int(key) <= n):
                raise ScenarioError(
                    key_path,
                    f"expected a sensor index from 1 to {n} (1-based; n = {n} sensors), "
                    f"got {key!r}",
                )
            per_sensor[int(key)] = _link(_table(link, key_path, _LINK_KEYS), key_path)
    c2p = _link(
        _table(table.get("controller_to_plant", {}), "network.controller_to_plant", _LINK_KEYS),
        "network.controller_to_plant",
    )
    c2s = _link(
        _table(table.get("controller_to_sensors", {}), "network.controller_to_sensors", _LINK_KEYS),
        "network.controller_to_sensors",
    )
    return NetworkSpec(
        sensor_to_controller=s2c,
        sensor_to_controller_per_sensor=dict(sorted(per_sensor.items())),
        controller_to_plant=c2p,
        controller_to_sensors=c2s,
    )


def _link(table: Mapping[str, object], path: str) -> LinkSpec:
    latency = _real(table.get("latency", 0.0), f"{path}.latency", ge=0.0, le=MAX_LINK_DELAY)
    jitter = _jitter(table["jitter"], f"{path}.jitter") if "jitter" in table else None
    loss = _loss(table["loss"], f"{path}.loss") if "loss" in table else None
    return LinkSpec(latency=latency, jitter=jitter, loss=loss)


def _jitter(value: object, path: str) -> Jitter:
    if not isinstance(value, Mapping):
        raise ScenarioError(
            path,
            'expected a table like { dist = "uniform", low = 0.0, high = 0.001 }, '
            f"got {_describe(value)}",
        )
    dist = _choice(
        _required(value, "dist", path, "uniform or normal"), f"{path}.dist", JITTER_DISTS
    )
    _table(value, path, _JITTER_KEYS[dist], context=f'dist = "{dist}"')
    low = _real(value.get("low", 0.0), f"{path}.low", ge=0.0, le=MAX_LINK_DELAY)
    if dist == "uniform":
        high_value = _required(value, "high", path, "a number of seconds")
        high = _real(high_value, f"{path}.high", ge=0.0, le=MAX_LINK_DELAY)
        if high < low:
            raise ScenarioError(f"{path}.high", f"expected a number >= low ({low!r}), got {high!r}")
        return Jitter(dist="uniform", low=low, high=high)
    mean = _real(
        _required(value, "mean", path, "a number of seconds"),
        f"{path}.mean",
        ge=-MAX_LINK_DELAY,
        le=MAX_LINK_DELAY,
    )
    std = _real(
        _required(value, "std", path, "a number > 0"), f"{path}.std", gt=0.0, le=MAX_LINK_DELAY
    )
    if "high" in value:
        high = _real(value["high"], f"{path}.high", ge=0.0, le=MAX_LINK_DELAY)
    else:
        high = min(mean + NORMAL_HIGH_STDS * std, MAX_LINK_DELAY)
    if not high > low:
        raise ScenarioError(f"{path}.high", f"expected a number > low ({low!r}), got {high!r}")
    mass = _normal_cdf((high - mean) / std) - _normal_cdf((low - mean) / std)
    if not mass >= MIN_JITTER_MASS:
        raise ScenarioError(
            path,
            f"expected [low, high] to hold at least {MIN_JITTER_MASS} of the probability of "
            f"N(mean, std) (it is sampled by rejection), got {mass:.3g}",
        )
    return Jitter(dist="normal", low=low, high=high, mean=mean, std=std)


def _loss(value: object, path: str) -> Loss:
    if not isinstance(value, Mapping):
        raise ScenarioError(
            path,
            f'expected a table like {{ model = "bernoulli", p = 0.05 }}, got {_describe(value)}',
        )
    model = _choice(
        _required(value, "model", path, "bernoulli or gilbert-elliott"),
        f"{path}.model",
        LOSS_MODELS,
    )
    _table(value, path, _LOSS_KEYS[model], context=f'model = "{model}"')
    if model == "bernoulli":
        p = _real(_required(value, "p", path, "a number in [0, 1)"), f"{path}.p", ge=0.0, lt=1.0)
        return Loss(model="bernoulli", p=p)
    p_gb = _real(
        _required(value, "p_gb", path, "a number in [0, 1]"), f"{path}.p_gb", ge=0.0, le=1.0
    )
    p_bg = _real(
        _required(value, "p_bg", path, "a number in (0, 1]"), f"{path}.p_bg", gt=0.0, le=1.0
    )
    loss_good = _real(value.get("loss_good", 0.0), f"{path}.loss_good", ge=0.0, le=1.0)
    loss_bad = _real(value.get("loss_bad", 1.0), f"{path}.loss_bad", ge=0.0, le=1.0)
    if loss_good == 1.0 and (p_gb == 0.0 or loss_bad == 1.0):
        raise ScenarioError(
            f"{path}.loss_good",
            "expected a link that delivers some messages, got one that loses every message "
            f"(loss_good = 1 with p_gb = {p_gb!r}, loss_bad = {loss_bad!r})",
        )
    return Loss(
        model="gilbert-elliott", p_gb=p_gb, p_bg=p_bg, loss_good=loss_good, loss_bad=loss_bad
    )


def _params(value: object, path: str) -> dict[str, object]:
    if not isinstance(value, Mapping):
        raise ScenarioError(path, f"expected a table of keyword arguments, got {_describe(value)}")
    _check_keys(value, path)
    if len(value) > _MAX_PARAMS:
        raise ScenarioError(path, f"expected at most {_MAX_PARAMS} parameters, got {len(value)}")
    params: dict[str, object] = {}
    for key, item in value.items():
        key_path = _join(path, key)
        if not key.isidentifier() or keyword.iskeyword(key):
            raise ScenarioError(key_path, "expected a Python identifier as the parameter name")
        if key in _RESERVED_PARAMS:
            raise ScenarioError(
                key_path, "not allowed: the factory gets Q, theta and sigma from [design]"
            )
        params[key] = _param_value(item, key_path, 0)
    return params


def _param_value(value: object, path: str, depth: int) -> object:
    if isinstance(value, bool | str):
        return value
    if isinstance(value, int):
        if not -_INT64_MAX - 1 <= value <= _INT64_MAX:
            raise ScenarioError(path, f"expected a 64-bit integer, got {_describe(value)}")
        return value
    if isinstance(value, float):
        return _finite(value, path)
    if isinstance(value, list):
        if depth >= _MAX_PARAM_DEPTH:
            raise ScenarioError(path, f"expected arrays nested at most {_MAX_PARAM_DEPTH} deep")
        if len(value) > _MAX_PARAM_ITEMS:
            raise ScenarioError(
                path, f"expected an array of at most {_MAX_PARAM_ITEMS} items, got {len(value)}"
            )
        return [_param_value(v, f"{path}[{i}]", depth + 1) for i, v in enumerate(value)]
    raise ScenarioError(
        path, f"expected a number, string, boolean or array, got {_describe(value)}"
    )


# --------------------------------------------------------------------------------------
# value checks
# --------------------------------------------------------------------------------------


def _table(
    value: object, path: str, allowed: Sequence[str], *, context: str = ""
) -> dict[str, object]:
    """``value`` as a table whose keys are all in ``allowed``."""
    if not isinstance(value, Mapping):
        raise ScenarioError(path, f"expected a table, got {_describe(value)}")
    _check_keys(value, path)
    for key in value:
        if key not in allowed:
            where = f" with {context}" if context else ""
            hint = ""
            if len(key) <= 64:
                close = difflib.get_close_matches(key, allowed, n=1)
                hint = f"; did you mean {close[0]!r}?" if close else ""
            raise ScenarioError(
                _join(path, key), f"unknown key{where} (allowed: {', '.join(allowed)}){hint}"
            )
    return dict(value)


def _check_keys(table: Mapping[object, object], path: str) -> None:
    for key in table:
        if not isinstance(key, str):
            raise ScenarioError(
                path, f"expected a table with string keys, got key {_describe(key)}"
            )


def _required(table: Mapping[str, object], key: str, path: str, expected: str) -> object:
    if key not in table:
        raise ScenarioError(_join(path, key), f"missing required key (expected {expected})")
    return table[key]


def _finite(value: object, path: str, range_text: str = "") -> float:
    """A finite float from an int or float (booleans are not numbers)."""
    expected = f"expected a finite number{' ' + range_text if range_text else ''}"
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise ScenarioError(path, f"{expected}, got {_describe(value)}")
    try:
        x = float(value)
    except OverflowError:
        raise ScenarioError(path, f"{expected}, got {_describe(value)}") from None
    if not math.isfinite(x):
        raise ScenarioError(path, f"{expected}, got {_describe(value)}")
    return x


def _real(
    value: object,
    path: str,
    *,
    gt: float | None = None,
    ge: float | None = None,
    lt: float | None = None,
    le: float | None = None,
) -> float:
    text = _range_text(gt, ge, lt, le)
    x = _finite(value, path, text)
    ok = (
        (gt is None or x > gt)
        and (ge is None or x >= ge)
        and (lt is None or x < lt)
        and (le is None or x <= le)
    )
    if not ok:
        raise ScenarioError(path, f"expected a number {text}, got {_describe(value)}")
    return x


def _optional_positive(value: object, path: str) -> float | None:
    return None if value is None else _real(value, path, gt=0.0)


def _range_text(gt: float | None, ge: float | None, lt: float | None, le: float | None) -> str:
    lo, lo_open = (gt, True) if gt is not None else (ge, False)
    hi, hi_open = (lt, True) if lt is not None else (le, False)
    if lo is not None and hi is not None:
        return f"in {'(' if lo_open else '['}{_num(lo)}, {_num(hi)}{')' if hi_open else ']'}"
    if lo is not None:
        return f"{'>' if lo_open else '>='} {_num(lo)}"
    if hi is not None:
        return f"{'<' if hi_open else '<='} {_num(hi)}"
    return ""


def _num(x: float) -> str:
    return str(int(x)) if x == int(x) and abs(x) < 1e7 else repr(x)


def _integer(value: object, path: str, *, ge: int, le: int = _INT64_MAX) -> int:
    expected = (
        f"expected an integer >= {ge}"
        if le == _INT64_MAX
        else f"expected an integer in [{ge}, {le}]"
    )
    if isinstance(value, bool) or not isinstance(value, int) or not ge <= value <= le:
        raise ScenarioError(path, f"{expected}, got {_describe(value)}")
    return value


def _choice(value: object, path: str, choices: Sequence[str]) -> str:
    if not isinstance(value, str) or value not in choices:
        raise ScenarioError(path, f"expected one of {', '.join(choices)}, got {_describe(value)}")
    return value


def _state_vector(value: object, path: str) -> list[float]:
    if not isinstance(value, list) or not 1 <= len(value) <= MAX_STATES:
        raise ScenarioError(
            path,
            f"expected a list of 1 to {MAX_STATES} numbers (one per state, n = its length), "
            f"got {_describe(value)}",
        )
    return [_finite(v, f"{path}[{i}]") for i, v in enumerate(value)]


def _vector(value: object, path: str, n: int) -> list[float]:
    if not isinstance(value, list):
        raise ScenarioError(path, f"expected {n} values (one per state), got {_describe(value)}")
    if len(value) != n:
        raise ScenarioError(path, f"expected {n} values (one per state), got {len(value)}")
    return [_finite(v, f"{path}[{i}]") for i, v in enumerate(value)]


def _matrix_rows(value: object, path: str, what: str) -> tuple[list[list[object]], int, int]:
    """Check that ``value`` is a rectangular list of lists (at most 64 x 64); its shape."""
    expected = f"expected {what} of numbers"
    if not isinstance(value, list) or not value:
        raise ScenarioError(path, f"{expected}, got {_describe(value)}")
    if len(value) > MAX_STATES:
        raise ScenarioError(
            path, f"{expected} with at most {MAX_STATES} rows, got {len(value)} rows"
        )
    if not any(isinstance(row, list) for row in value):
        raise ScenarioError(
            path, f"{expected} (a list of rows), got a flat list of {len(value)} values"
        )
    for i, row in enumerate(value):
        if not isinstance(row, list):
            raise ScenarioError(
                f"{path}[{i}]", f"expected a matrix row (a list of numbers), got {_describe(row)}"
            )
        if len(row) > MAX_STATES:
            raise ScenarioError(
                f"{path}[{i}]", f"expected at most {MAX_STATES} values, got {len(row)}"
            )
    lengths = [len(row) for row in value]
    if len(set(lengths)) > 1:
        raise ScenarioError(
            path, f"{expected}, got rows of unequal lengths ({', '.join(map(str, lengths))})"
        )
    return cast("list[list[object]]", value), len(value), lengths[0]


def _matrix_values(rows: list[list[object]], path: str) -> list[list[float]]:
    return [
        [_finite(v, f"{path}[{i}][{j}]") for j, v in enumerate(row)] for i, row in enumerate(rows)
    ]


def _square(value: object, path: str, n: int) -> list[list[float]]:
    rows, r, c = _matrix_rows(value, path, "a square n x n matrix")
    if r != c:
        raise ScenarioError(path, f"expected a square n x n matrix of numbers, got a {r}x{c}")
    if r != n:
        raise ScenarioError(path, f"expected a {n} x {n} matrix ({_n_note(n)}), got a {r}x{c}")
    return _matrix_values(rows, path)


def _check_spd(matrix: list[list[float]], path: str) -> None:
    Q = np.array(matrix, dtype=float)
    scale = max(1.0, float(np.max(np.abs(Q))))
    with np.errstate(all="ignore"):
        asym = np.abs(Q - Q.T)
    if not np.all(asym <= _SYM_TOL * scale):
        i, j = (int(k) for k in np.unravel_index(int(np.argmax(asym)), asym.shape))
        raise ScenarioError(
            path,
            f"expected a symmetric matrix, got {path}[{i}][{j}] = {matrix[i][j]!r} but "
            f"{path}[{j}][{i}] = {matrix[j][i]!r}",
        )
    try:
        with np.errstate(all="ignore"):
            smallest = float(np.linalg.eigvalsh(0.5 * (Q + Q.T))[0])
    except (np.linalg.LinAlgError, ValueError):
        smallest = math.nan
    if not math.isfinite(smallest):
        raise ScenarioError(
            path,
            "expected a positive definite matrix, got one whose eigenvalues cannot be "
            "computed (entries too large)",
        )
    if smallest <= 0.0:
        raise ScenarioError(
            path, f"expected a positive definite matrix, got smallest eigenvalue {smallest:.6g}"
        )


def _n_note(n: int) -> str:
    return f"n = {n}, the length of initial.x0"


def _normal_cdf(z: float) -> float:
    return 0.5 * math.erfc(-z / math.sqrt(2.0))


_FACTORY = re.compile(r"[^\W\d]\w*(?:\.[^\W\d]\w*)*:[^\W\d]\w*")


def _valid_factory(text: str) -> bool:
    if not _FACTORY.fullmatch(text):
        return False
    module, function = text.split(":")
    parts = [*module.split("."), function]
    return all(p.isidentifier() and not keyword.iskeyword(p) for p in parts)


def _valid_name(name: str) -> bool:
    return 0 < len(name) <= _MAX_NAME and name.isprintable() and name.strip() == name


def _describe(value: object) -> str:
    """A short one-line description of a found value (never recursive)."""
    if isinstance(value, bool):
        return f"a boolean ({'true' if value else 'false'})"
    if isinstance(value, int):
        if value.bit_length() > 64:
            return f"an integer of {value.bit_length()} bits"
        return str(value)
    if isinstance(value, float):
        return repr(value)
    if isinstance(value, str):
        return repr(value) if len(value) <= 40 else f"{value[:40]!r}... ({len(value)} characters)"
    if isinstance(value, list):
        if not value:
            return "an empty list"
        return f"a list of {len(value)} item{'' if len(value) == 1 else 's'}"
    if isinstance(value, Mapping):
        return "a table"
    if isinstance(value, _dt.date | _dt.time):
        return "a date/time value"
    return f"a {type(value).__name__}"


def _join(path: str, key: str) -> str:
    text = key if _BARE_KEY.fullmatch(key) else _toml_string(key)
    return f"{path}.{text}" if path else text


def _show_path(path: Path) -> str:
    text = str(path)
    return text if text.isprintable() else repr(text)


def _builtin_list() -> str:
    return ", ".join(builtin_names())


def apply_overrides(scenario: Scenario, overrides: Sequence[str]) -> Scenario:
    """``scenario`` with ``KEY=VALUE`` overrides applied (``dectrig --set``), revalidated.

    ``KEY`` is a dotted key of the file format (``run.duration``,
    ``network.sensor_to_controller.per_sensor.2.latency``); missing tables are created.
    ``VALUE`` is a TOML value (``0.002``, ``[1, 2]``, ``"periodic"``,
    ``{ dist = "uniform", high = 0.001 }``); text that is not valid TOML is taken as
    a string, so ``run.trigger=periodic`` works unquoted. The result is loaded like a
    file, so a bad override fails with the usual one-line :class:`ScenarioError`.
    """
    document: dict[str, object] = tomllib.loads(to_toml(scenario))
    if scenario.system.kind in FAMILY_KINDS:
        _drop_family_defaults(document, scenario)
    for item in overrides:
        key, sep, raw = item.partition("=")
        key, raw = key.strip(), raw.strip()
        parts = key.split(".")
        if not sep or not key or not all(parts):
            raise ScenarioError(
                "--set", f"expected KEY=VALUE with a dotted KEY (e.g. run.duration=5), got {item!r}"
            )
        value = _override_value(raw)
        node: dict[str, object] = document
        for depth, part in enumerate(parts[:-1]):
            child = node.setdefault(part, {})
            if not isinstance(child, dict):
                raise ScenarioError(
                    ".".join(parts[: depth + 1]),
                    f"cannot set {key}: {'.'.join(parts[: depth + 1])} is not a table",
                )
            node = child
        node[parts[-1]] = value
    return scenario_from_dict(document, default_name=scenario.name)


def _drop_family_defaults(document: dict[str, object], scenario: Scenario) -> None:
    """Remove the values a family generated (x0, theta, identity Q, xs0 = x0) from the
    written document, so that ``--set system.count=32`` regenerates them for the new n;
    values the scenario set differently stay (and must then fit the new n)."""
    count = cast(int, scenario.system.params["count"])
    n = scenario.n
    design = cast(dict[str, object], document["design"])
    initial = cast(dict[str, object], document["initial"])
    if scenario.design.theta == families.equal_theta(n):
        design.pop("theta", None)
    if scenario.design.Q in (None, np.eye(n).tolist()):
        design.pop("Q", None)
    if scenario.initial.xs0 in (None, scenario.initial.x0):
        initial.pop("xs0", None)
    if scenario.initial.x0 == families.oscillator_x0(count):
        initial.pop("x0", None)


def _override_value(raw: str) -> object:
    try:
        return tomllib.loads(f"value = {raw}")["value"]
    except (tomllib.TOMLDecodeError, RecursionError, ValueError):
        return raw


# ======================================================================================
# Writing
# ======================================================================================


def to_toml(scenario: Scenario) -> str:
    """The fully resolved scenario as TOML: every default written out, so that
    ``loads_scenario(to_toml(s)) == s`` for any loaded ``s``. Optional keys whose value
    is None (``run.period``, ``run.max_silence``, absent jitter/loss) are left out;
    ``design.Q`` and ``initial.xs0`` are written resolved (identity, x0)."""
    s = scenario
    n = s.n
    out: list[str] = [
        "# dectrig-net scenario, fully resolved (every default written out).",
        f"name = {_toml_string(s.name)}",
        f"description = {_toml_string(s.description)}",
        "",
        "[system]",
        f"kind = {_toml_string(s.system.kind)}",
    ]
    if s.system.kind == "lti":
        for key in ("A", "B", "K"):
            out.append(f"{key} = {_toml_matrix(getattr(s.system, key))}")
    elif s.system.kind in FAMILY_KINDS:
        out += [f"{_toml_key(k)} = {_toml_value(v)}" for k, v in s.system.params.items()]
        out.append("# A, B, K are generated from these keys: `dectrig design` shows the design")
    else:
        out.append(f"factory = {_toml_string(s.system.factory or '')}")
        out += ["", "[system.params]"]
        out += [f"{_toml_key(k)} = {_toml_value(v)}" for k, v in s.system.params.items()]
    Q = s.design.Q
    if Q is None:
        Q = [[1.0 if i == j else 0.0 for j in range(n)] for i in range(n)]
    out += [
        "",
        "[design]",
        f"Q = {_toml_matrix(Q)}",
        f"theta = {_toml_floats(s.design.theta)}",
        f"sigma = {_toml_float(s.design.sigma)}",
        f"c = {_toml_float(s.design.c)}",
        "",
        "[initial]",
        f"x0 = {_toml_floats(s.initial.x0)}",
        f"xs0 = {_toml_floats(s.initial.x0 if s.initial.xs0 is None else s.initial.xs0)}",
        "",
        "[run]",
        f"duration = {_toml_float(s.run.duration)}",
        f"trigger = {_toml_string(s.run.trigger)}",
    ]
    if s.run.period is not None:
        out.append(f"period = {_toml_float(s.run.period)}")
    if s.run.max_silence is not None:
        out.append(f"max_silence = {_toml_float(s.run.max_silence)}")
    out += [
        f"segment = {_toml_float(s.run.segment)}",
        f"seed = {int(s.run.seed)}",
        f"accumulation_events = {int(s.run.accumulation_events)}",
        f"accumulation_window = {_toml_float(s.run.accumulation_window)}",
        "",
        "[controller]",
        f"updates = {'true' if s.controller.updates else 'false'}",
        f"dwell = {_toml_float(s.controller.dwell)}",
        f"rho = {_toml_float(s.controller.rho)}",
    ]
    net = s.network
    out += _toml_link("network.sensor_to_controller", net.sensor_to_controller)
    for index, link in sorted(net.sensor_to_controller_per_sensor.items()):
        out += _toml_link(f"network.sensor_to_controller.per_sensor.{int(index)}", link)
    out += _toml_link("network.controller_to_plant", net.controller_to_plant)
    out += _toml_link("network.controller_to_sensors", net.controller_to_sensors)
    return "\n".join(out) + "\n"


def _toml_link(header: str, link: LinkSpec) -> list[str]:
    lines = ["", f"[{header}]", f"latency = {_toml_float(link.latency)}"]
    j = link.jitter
    if j is not None:
        if j.dist == "uniform":
            fields = {"low": j.low, "high": j.high}
        else:
            fields = {"mean": j.mean, "std": j.std, "low": j.low, "high": j.high}
        lines.append(f"jitter = {_toml_inline(('dist', j.dist), fields)}")
    loss = link.loss
    if loss is not None:
        if loss.model == "bernoulli":
            fields = {"p": loss.p}
        else:
            fields = {
                "p_gb": loss.p_gb,
                "p_bg": loss.p_bg,
                "loss_good": loss.loss_good,
                "loss_bad": loss.loss_bad,
            }
        lines.append(f"loss = {_toml_inline(('model', loss.model), fields)}")
    return lines


def _toml_inline(tag: tuple[str, str], fields: Mapping[str, float]) -> str:
    items = [f"{tag[0]} = {_toml_string(tag[1])}"]
    items += [f"{k} = {_toml_float(v)}" for k, v in fields.items()]
    return "{ " + ", ".join(items) + " }"


def _toml_float(x: float) -> str:
    # repr() round-trips exactly; it is valid TOML for finite values ("1e-06" included)
    # and for inf/nan, which the loader then rejects with a clear message.
    return repr(float(x))


def _toml_floats(values: Sequence[float]) -> str:
    return "[" + ", ".join(_toml_float(v) for v in values) + "]"


def _toml_matrix(rows: Sequence[Sequence[float]] | None) -> str:
    if not rows:
        return "[]"
    return "[\n" + "".join(f"  {_toml_floats(row)},\n" for row in rows) + "]"


def _toml_value(value: object) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, int):
        return str(value)
    if isinstance(value, float):
        return _toml_float(value)
    if isinstance(value, str):
        return _toml_string(value)
    if isinstance(value, list | tuple):
        return "[" + ", ".join(_toml_value(v) for v in value) + "]"
    raise TypeError(f"cannot write {type(value).__name__} as a TOML scenario parameter")


def _toml_key(key: str) -> str:
    return key if _BARE_KEY.fullmatch(key) else _toml_string(key)


_ESCAPES = {
    '"': '\\"',
    "\\": "\\\\",
    "\b": "\\b",
    "\t": "\\t",
    "\n": "\\n",
    "\f": "\\f",
    "\r": "\\r",
}


def _toml_string(text: str) -> str:
    """A TOML basic string, always on one line (every non-printable character escaped)."""
    out = ['"']
    for ch in text:
        if ch in _ESCAPES:
            out.append(_ESCAPES[ch])
        elif ch.isprintable():
            out.append(ch)
        elif ord(ch) <= 0xFFFF:
            out.append(f"\\u{ord(ch):04X}")
        else:
            out.append(f"\\U{ord(ch):08X}")
    out.append('"')
    return "".join(out)


# ======================================================================================
# Building the system
# ======================================================================================


def build_system(scenario: Scenario) -> ControlSystem:
    """The scenario's :class:`~dectrig_net.systems.ControlSystem`.

    ``lti``: ``LinearSystem(A, B, K, Q=..., theta=..., sigma=...)``. ``python``: the
    factory ``module:function`` imported now and called as
    ``factory(Q=..., theta=..., sigma=..., **params)`` (Q, theta as float arrays).
    Failures raise :class:`ScenarioError` (design problems keep their own
    :class:`~dectrig_net.design.DesignError`, itself a ScenarioError).
    """
    from dectrig_net.systems import ControlSystem, LinearSystem  # design imports this module

    n = scenario.n
    spec = scenario.system
    Q = np.eye(n) if scenario.design.Q is None else np.array(scenario.design.Q, dtype=float)
    theta = np.array(scenario.design.theta, dtype=float)
    sigma = float(scenario.design.sigma)
    if spec.kind in ("lti", *FAMILY_KINDS):
        if spec.A is None or spec.B is None or spec.K is None:
            raise ScenarioError("system", 'kind = "lti" needs A, B and K')
        A = np.array(spec.A, dtype=float)
        B = np.array(spec.B, dtype=float)
        K = np.array(spec.K, dtype=float)
        return LinearSystem(A, B, K, Q=Q, theta=theta, sigma=sigma)

    factory = _import_factory(spec.factory or "")
    try:
        system = factory(Q=Q, theta=theta, sigma=sigma, **spec.params)
    except ScenarioError:
        raise
    except Exception as exc:
        raise ScenarioError(
            "system.factory", f"{spec.factory} raised {type(exc).__name__}: {exc}"
        ) from exc
    if not isinstance(system, ControlSystem):
        raise ScenarioError(
            "system.factory",
            f"expected {spec.factory} to return a ControlSystem, got {type(system).__name__}",
        )
    if system.n != n:
        raise ScenarioError(
            "initial.x0",
            f"expected {system.n} values ({spec.factory} builds a system with n = {system.n}), "
            f"got {n}",
        )
    return system


def _import_factory(ref: str) -> Callable[..., object]:
    if not _valid_factory(ref):
        raise ScenarioError("system.factory", f'expected "module:function", got {_describe(ref)}')
    module_name, function_name = ref.split(":")
    try:
        module = importlib.import_module(module_name)
    except Exception as exc:
        raise ScenarioError(
            "system.factory",
            f"cannot import module {module_name!r} (for {ref!r}): {type(exc).__name__}: {exc}",
        ) from exc
    function = getattr(module, function_name, None)
    if function is None:
        raise ScenarioError(
            "system.factory",
            f"cannot import {ref!r}: module {module_name!r} has no attribute {function_name!r}",
        )
    if not callable(function):
        raise ScenarioError(
            "system.factory", f"cannot import {ref!r}: {function_name!r} is not callable"
        )
    return cast("Callable[..., object]", function)

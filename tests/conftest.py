"""Shared helpers: running the CLI as a real process, and cached simulations."""

from __future__ import annotations

import functools
import json
import subprocess
import sys
from typing import Any

from dectrig_net.engine import simulate
from dectrig_net.roles import prepare
from dectrig_net.scenario import load_scenario


def dectrig(
    *args: str, timeout: float = 120.0, check: bool = False
) -> subprocess.CompletedProcess[str]:
    """Run ``dectrig ARGS`` as its own process (the way users do)."""
    proc = subprocess.run(
        [sys.executable, "-m", "dectrig_net", *args],
        capture_output=True,
        text=True,
        timeout=timeout,
    )
    if check and proc.returncode != 0:
        raise AssertionError(f"dectrig {' '.join(args)} failed ({proc.returncode}):\n{proc.stderr}")
    return proc


def dectrig_json(*args: str, timeout: float = 180.0) -> dict[str, Any]:
    return json.loads(dectrig(*args, "--json", timeout=timeout, check=True).stdout)


@functools.cache
def simulated(name: str, duration: float | None = None, seed: int | None = None) -> dict[str, Any]:
    return simulate(prepare(load_scenario(name), duration=duration, seed=seed))

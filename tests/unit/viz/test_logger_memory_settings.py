"""The logger process's allocator setting (``viz.preload.bound_memory``): rerun's own
mimalloc reads the zero purge delay when it loads after the call (and not without it), and
a value the user set is kept.

Each case runs in a fresh interpreter: mimalloc reads its options once, when
``rerun_bindings`` loads."""

from __future__ import annotations

import os
import re
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[3]

# mimalloc prints each option it read when MIMALLOC_VERBOSE is set (to stderr)
SHOW_OPTIONS = """
from viz import preload
if {bound}:
    preload.bound_memory()
import rerun_bindings
"""


def run(code: str, env: dict[str, str]) -> subprocess.CompletedProcess[str]:
    base = {k: v for k, v in os.environ.items() if not k.startswith("MIMALLOC_")}
    return subprocess.run([sys.executable, "-c", code], cwd=ROOT, env={**base, **env},
                          capture_output=True, text=True, timeout=120, check=True)


def purge_delay(bound: bool, preset: str | None) -> int:
    """The purge delay (ms) rerun's mimalloc reports having read."""
    env = {"MIMALLOC_VERBOSE": "1"}
    if preset is not None:
        env["MIMALLOC_PURGE_DELAY"] = preset
    proc = run(SHOW_OPTIONS.format(bound=bound), env)
    found = re.findall(r"option 'purge_delay': (-?\d+)", proc.stderr)
    assert len(found) == 1, proc.stderr[-2000:]  # one mimalloc loaded: rerun's
    return int(found[0])


def test_rerun_allocator_reads_the_zero_purge_delay() -> None:
    assert purge_delay(bound=True, preset=None) == 0


def test_without_the_setting_rerun_purges_late() -> None:
    """The build's default (1000 ms in rerun-sdk 0.47): what the setting changes."""
    assert purge_delay(bound=False, preset=None) > 0


def test_a_purge_delay_the_user_set_is_kept() -> None:
    assert purge_delay(bound=True, preset="7") == 7

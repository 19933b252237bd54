"""The logger process's allocator settings (``viz.preload.bound_memory``): rerun's own
mimalloc reads the zero purge delay when it loads after the call (and not without it), a
value the user set is kept, and glibc's mmap threshold stays fixed after a large block is
freed (glibc's dynamic threshold would have risen to that block's size).

Each case runs in a fresh interpreter: mimalloc reads its options once, when
``rerun_bindings`` loads, and glibc's thresholds are the process's."""

from __future__ import annotations

import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[3]

# mimalloc prints each option it read when MIMALLOC_VERBOSE is set (to stderr)
SHOW_OPTIONS = """
from viz import preload
if {bound}:
    preload.bound_memory()
import rerun_bindings
"""

# malloc a 4 MiB block (mapped), free it (glibc's dynamic threshold then rises to 4 MiB),
# then hold a 256 KiB block: mapped by itself only if the threshold stayed at 128 KiB.
MAPPED_AFTER_FREE = """
import ctypes
from viz import preload
if {bound}:
    preload.bound_memory()

class MallInfo2(ctypes.Structure):
    _fields_ = [(n, ctypes.c_size_t) for n in ("arena", "ordblks", "smblks", "hblks",
                "hblkhd", "usmblks", "fsmblks", "uordblks", "fordblks", "keepcost")]

libc = ctypes.CDLL("libc.so.6")
libc.malloc.restype = ctypes.c_void_p
libc.malloc.argtypes = [ctypes.c_size_t]
libc.free.argtypes = [ctypes.c_void_p]
libc.mallinfo2.restype = MallInfo2
libc.free(libc.malloc(4 << 20))
before = libc.mallinfo2().hblks
block = libc.malloc(256 << 10)
print(libc.mallinfo2().hblks - before)
libc.free(block)
"""


def run(code: str, env: dict[str, str]) -> subprocess.CompletedProcess[str]:
    base = {k: v for k, v in os.environ.items() if not k.startswith(("MIMALLOC_", "MALLOC_"))}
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


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="glibc's mallopt")
@pytest.mark.parametrize(("bound", "mapped"), [(True, 1), (False, 0)])
def test_glibc_mmap_threshold_stays_fixed(bound: bool, mapped: int) -> None:
    proc = run(MAPPED_AFTER_FREE.format(bound=bound), {})
    assert int(proc.stdout.strip()) == mapped

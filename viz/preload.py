"""Rerun's import, on a thread of its own, started as early as the logger process can.

Importing rerun makes some 70,000 objects (its generated classes): 0.3-0.5 s of CPU, seconds
on a loaded machine. The logger starts it first thing (before its own imports of numpy and
zenoh, see ``dectrig_net.net.processes.EarlyLogger``) and opens its sinks once it is done
(``viz.logger.SinkOpener``), while its main thread connects to zenoh and answers the
supervisor. Only the standard library here, so that starting it costs nothing.

The thread runs at nice ``NICE`` (nice is per thread on Linux, and a thread inherits the
nice of the thread that creates it, so the main thread, which creates the sinks and with
them rerun's batcher and file-writer threads, stays at the process's own priority).
Beside a virtual-time run, whose roles are its wall time on a small machine, the import
then takes what they leave (measured in three A/B rounds under load 1-4, whole command with
/ without the logger: 1.06, 1.08, 1.13 at nice 10 against 1.14, 1.12, 1.11 at 0; within the
noise); not more: on a machine saturated by others it would wait long for its share.

:func:`bound_memory` sets the logger process's allocators so that memory freed is given
back at once; :func:`start` calls it, before rerun's native module loads.
"""

from __future__ import annotations

import contextlib
import gc
import os
import sys
import threading

NICE = 10

# Rerun's native code allocates through its own mimalloc (linked into ``rerun_bindings``),
# which gives freed pages back to the system only after a delay (1 s in rerun-sdk 0.47's
# build) and only when a thread of the process allocates or frees again after it; rerun's
# batcher and file writer threads sleep between the file-only logger's flushes (20 s
# apart). What each flush freed stayed resident and rerun's arena grew with the run: from
# 16.3 MiB at 60 s to 27.4 MiB at 511 s of a 10-minute real-time soak. With a zero delay
# it held 4.3 MiB at 60 s and 6.1 MiB at 572 s (the rise: the footer's manifest, ~2 KB a
# chunk), and replaying a soak's telemetry into the recorder with 3 s pauses between
# flushes grew it +0.4 to +0.7 MiB in 8 flushes against +3.5 to +7.7 MiB as built
# (bench/logger_replay.py; docs/benchmarks.md, issue 20). Read by mimalloc as it loads,
# so set before rerun is imported; a value the user set is kept.
MIMALLOC_ENV = {"MIMALLOC_PURGE_DELAY": "0"}
# glibc's ``mallopt`` parameters (malloc.h): fixed thresholds instead of glibc's dynamic
# ones. After a large block is freed glibc raises its mmap threshold to that block's size
# and its trim threshold to twice it (up to 32 / 64 MiB): the logger's per-flush arrays
# (the plant's rows, 130-550 KiB each) then came from the heap, and how much of the heap's
# freed top stayed resident depended on the instant: in 10-minute soaks without fixed
# thresholds the logger's heap went up and down between 20 and 30 MiB with the flushes
# (samples 30 s apart), with them it rose smoothly from 19.4 to 22.4 MiB. Fixed, blocks
# of 128 KiB and more are mapped and unmapped by themselves, and a free top above 128 KiB
# is given back.
M_TRIM_THRESHOLD = -1
M_MMAP_THRESHOLD = -3
GLIBC_THRESHOLD = 128 * 1024


class _Preload:
    def __init__(self) -> None:
        self.done = threading.Event()
        self.error: str | None = None
        self._lock = threading.Lock()
        self._started = False

    def start(self) -> None:
        with self._lock:
            if self._started:
                return
            self._started = True
        # Every way into rerun in the logger process starts here, so the allocators are
        # set here, once, before rerun's native module loads.
        bound_memory()
        threading.Thread(target=self._import, name="import-rerun", daemon=True).start()

    def _import(self) -> None:
        if sys.platform == "linux":
            with contextlib.suppress(OSError):
                os.setpriority(os.PRIO_PROCESS, threading.get_native_id(), NICE)
        # The cyclic collector went through rerun's new objects again and again: 10-30 % of
        # the import's CPU. Off meanwhile; the sinks' opener freezes them out of the
        # collections to come and turns it back on (viz.logger.SinkOpener).
        gc.disable()
        try:
            import viz.blueprint
            import viz.recorder  # noqa: F401
        except Exception as exc:  # rerun is broken
            self.error = str(exc) or type(exc).__name__
        finally:
            self.done.set()


_PRELOAD = _Preload()


def bound_memory() -> None:
    """Make the logger process's allocators give freed memory back at once (see
    ``MIMALLOC_ENV`` and ``GLIBC_THRESHOLD``): call first thing in the logger process,
    before rerun is imported (its mimalloc reads the environment as it loads). Harmless
    where glibc is not the C library (nothing is changed then)."""
    for key, value in MIMALLOC_ENV.items():
        os.environ.setdefault(key, value)
    if sys.platform != "linux":
        return
    import ctypes

    try:
        libc = ctypes.CDLL("libc.so.6")
        mallopt = libc.mallopt
    except (OSError, AttributeError):  # not glibc (musl has no mallopt)
        return
    mallopt.argtypes = [ctypes.c_int, ctypes.c_int]
    mallopt.restype = ctypes.c_int
    mallopt(M_MMAP_THRESHOLD, GLIBC_THRESHOLD)
    mallopt(M_TRIM_THRESHOLD, GLIBC_THRESHOLD)


def start() -> None:
    """Start importing rerun (and the recorder, the blueprint) on a niced thread; once."""
    _PRELOAD.start()


def wait() -> str | None:
    """Start it if not started, wait until it is done: None, or why rerun cannot be
    imported."""
    _PRELOAD.start()
    _PRELOAD.done.wait()
    return _PRELOAD.error

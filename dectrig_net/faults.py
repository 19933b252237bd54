"""How a networked run fails: its errors, its timeouts, and signals turned into exits."""

from __future__ import annotations

import signal
from typing import Any

# zenoh's own transport lease: a process that stops answering (hung, SIGSTOP) is dropped
# by its peers after this long, which removes its liveliness token.
DEFAULT_LEASE = 10.0
START_TIMEOUT = 60.0  # a role waits this long for the supervisor's start
LOGGER_WAIT = 60.0  # the logger may still be writing when the roles are done


class RunAborted(RuntimeError):
    pass


class RoleLost(RunAborted):
    """A role's liveliness token vanished (crash, kill, hang past the lease)."""

    def __init__(self, role: str, t: float, message: str) -> None:
        super().__init__(message)
        self.role = role
        self.t = t


def step_timeout(lease: float) -> float:
    """Waiting for an answer is a fault only well after zenoh's lease would have shown a
    hung peer: the timeout is a backstop, the lease is the detector."""
    return max(3.0 * lease, 5.0)


def role_wait(processes: int) -> float:
    """How long the supervisor waits for every process of a run to come up: Python
    processes importing numpy and zenoh on a small machine take long, and many of them
    share its cores, so the wait grows with their number."""
    return 15.0 + 1.0 * processes


def install_signal_handlers() -> None:
    """SIGTERM/SIGINT become SystemExit so ``finally`` closes the zenoh session."""

    def handler(signum: int, _frame: Any) -> None:
        raise SystemExit(128 + signum)

    signal.signal(signal.SIGTERM, handler)
    signal.signal(signal.SIGINT, handler)

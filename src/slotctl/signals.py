"""SIGTERM as Ctrl-C: a cluster's time limit or `kill` ends a command the way Ctrl-C does (work saved, exit 143)."""

from __future__ import annotations

import signal
import threading
from contextlib import contextmanager


class Terminated(KeyboardInterrupt):
    """Raised in the main thread on SIGTERM: a KeyboardInterrupt, so every Ctrl-C path (the checkpoint at the
    current step, the finished episodes) runs for it too; the CLI then exits 143 (128 + SIGTERM)."""


def _raise_terminated(signum, frame) -> None:
    raise Terminated


@contextmanager
def terminate_as_interrupt():
    """Within the block, SIGTERM raises Terminated in the main thread (elsewhere nothing changes)."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    old = signal.signal(signal.SIGTERM, _raise_terminated)
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, old)


def interrupt_for(signum: int) -> KeyboardInterrupt:
    """The exception a signal stands for: Terminated for SIGTERM, KeyboardInterrupt for SIGINT."""
    return Terminated() if signum == signal.SIGTERM else KeyboardInterrupt()

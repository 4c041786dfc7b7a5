"""SIGINT and SIGTERM end a command, but never in the middle of a write that must stay whole.

Python raises the exception of a signal handler between any two bytecodes. Raised inside a bag
write, it can leave a message in the file that the writer has not counted, and the finalized bag
then contradicts its own metadata. The command's handler (:func:`request_exit`) therefore raises
at once outside :func:`atomic` sections (or :func:`enter` ... :func:`leave`, for hot paths) and,
inside one, when the outermost section ends.
"""
from __future__ import annotations

import signal
from contextlib import contextmanager

_depth = 0
_pending: BaseException | None = None


def request_exit(signum, frame) -> None:
    """Signal handler: KeyboardInterrupt for SIGINT, SystemExit(128 + signum) otherwise."""
    global _pending
    exc = KeyboardInterrupt() if signum == signal.SIGINT else SystemExit(128 + signum)
    if _depth:
        _pending = _pending or exc
        return
    raise exc


def install() -> None:
    """Make :func:`request_exit` the handler of SIGINT and SIGTERM (main thread only)."""
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, request_exit)


def enter() -> None:
    """Begin a section that a signal does not cut (pair with :func:`leave` in ``finally``)."""
    global _depth
    _depth += 1


def leave() -> None:
    """End the section; a signal that arrived in it now raises its exit."""
    global _depth, _pending
    _depth -= 1
    if not _depth and _pending is not None:
        exc, _pending = _pending, None
        raise exc


@contextmanager
def atomic():
    """:func:`enter` ... :func:`leave` as a ``with`` block."""
    enter()
    try:
        yield
    finally:
        leave()

"""Deferred interrupts: Ctrl-C (SIGINT) or SIGTERM during a run stops it at the next safe point.

A KeyboardInterrupt raised in the middle of an XLA compile or of an HDF5 write can crash the
process (segmentation fault, "pure virtual method called") or leave a damaged file. Inside
:func:`deferred` the signals only record the request; the run raises :class:`Interrupted`
where stopping is safe (after a compile, after a chunk is on disk), marks its file
"interrupted" and leaves it resumable.
"""

from __future__ import annotations

import contextlib
import os
import signal
import threading

SIGNALS = (signal.SIGINT, signal.SIGTERM)


class Interrupted(KeyboardInterrupt):
    """A deferred SIGINT or SIGTERM, raised at a safe point; ``signum`` is the signal."""

    def __init__(self, signum: int):
        super().__init__(signal.Signals(signum).name)
        self.signum = signum


class Deferral:
    """Records SIGINT/SIGTERM; :meth:`check` raises :class:`Interrupted` once one arrived."""

    def __init__(self):
        self.signum: int | None = None
        # what the first signal's message says the command waits for
        self.message = (
            "stopping at the next safe point (after the current compile or chunk); the run "
            "file stays resumable"
        )

    def handler(self, signum, _frame):
        again = self.signum is not None
        self.signum = self.signum or signum
        # os.write: a signal handler must not re-enter a buffered stream being written.
        os.write(
            2,
            (
                b"\njdem: still stopping: a compile or chunk cannot be cut safely; wait for it "
                b"(kill -9 would leave the file at its last chunk, still resumable)\n"
                if again
                else f"\njdem: interrupt: {self.message}\n".encode()
            ),
        )

    def check(self):
        """Raise Interrupted if a signal arrived since the block began."""
        if self.signum is not None:
            raise Interrupted(self.signum)


@contextlib.contextmanager
def deferred():
    """Within the block SIGINT and SIGTERM only set a flag (see :class:`Deferral`).

    Nested blocks share the outer block's flag. Outside the main thread (where Python cannot
    install signal handlers) the block defers nothing and the signals keep their handlers; a
    signal the process ignores (``nohup``, a background job) stays ignored.
    """
    current = signal.getsignal(signal.SIGINT)
    outer = getattr(current, "__self__", None)
    if isinstance(outer, Deferral):
        yield outer
        return
    deferral = Deferral()
    if threading.current_thread() is not threading.main_thread():
        yield deferral
        return
    previous = {
        s: signal.signal(s, deferral.handler)
        for s in SIGNALS
        if signal.getsignal(s) is not signal.SIG_IGN
    }
    try:
        yield deferral
    finally:
        for s, handler in previous.items():
            signal.signal(s, signal.SIG_DFL if handler is None else handler)

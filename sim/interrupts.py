"""Interruptions: SIGINT and SIGTERM as one exception, and renders that wind down on SIGINT.

An interrupted run is an interruption, not a result. :class:`Interrupted` (a
``KeyboardInterrupt``) carries the signal; ``finally`` blocks and temp-file clean-ups run
as for Ctrl-C. :func:`handle_signals` makes SIGTERM behave like SIGINT for a command line
(by default SIGTERM kills Python without unwinding, leaving temp files behind).
:func:`deferred_signals` holds SIGINT and SIGTERM back during a few renames that must not
be cut in two (an output set moved into place).
:func:`watch_sigint` guards a native call that catches SIGINT itself and returns early with
a partial result (Mitsuba "winds down" and returns a partly black image): if SIGINT arrived
during the call, the result is dropped and :class:`Interrupted` raised.

Signal handlers can only be set in the main thread; elsewhere both context managers do
nothing and the caller's own handling stands.
"""

from __future__ import annotations

import signal
import threading
from contextlib import contextmanager
from typing import Iterator

__all__ = ["Interrupted", "HANDLED_SIGNALS", "handle_signals", "watch_sigint", "deferred_signals"]

#: The signals :func:`handle_signals` turns into :class:`Interrupted`.
HANDLED_SIGNALS = (signal.SIGINT, signal.SIGTERM)


class Interrupted(KeyboardInterrupt):
    """The run was stopped by a signal; nothing it was computing is a result.

    Attributes
    ----------
    signum : int
        The signal (``signal.SIGINT`` or ``signal.SIGTERM``).
    exit_code : int
        The shell's convention, 128 + signum: 130 for SIGINT, 143 for SIGTERM.
    """

    def __init__(self, signum: int = signal.SIGINT, what: str = ""):
        self.signum = int(signum)
        self.what = what
        super().__init__(f"{signal.Signals(self.signum).name}{': ' + what if what else ''}")

    @property
    def exit_code(self) -> int:
        return 128 + self.signum

    @property
    def signal_name(self) -> str:
        return signal.Signals(self.signum).name


@contextmanager
def _handled_by(handler, signals, *, ignore_after: bool = False) -> Iterator[dict | None]:
    """Within the block ``handler`` handles ``signals``; yields the handlers it replaced.

    After the block they are put back, or, with ``ignore_after`` and a block that ended
    normally, set to ignore. Outside the main thread (where handlers cannot be set) it
    changes nothing and yields None.
    """
    if threading.current_thread() is not threading.main_thread():
        yield None
        return
    previous = {s: signal.signal(s, handler) for s in signals}
    ignore = False
    try:
        yield previous
        ignore = ignore_after
    finally:
        for s, old in previous.items():
            signal.signal(s, signal.SIG_IGN if ignore else old)


@contextmanager
def handle_signals(signals=HANDLED_SIGNALS, *, ignore_after: bool = False) -> Iterator[None]:
    """Within the block, each of ``signals`` raises :class:`Interrupted` (handlers restored after).

    ``ignore_after``: once the block has ended normally, ignore the signals instead (a
    command line that has written its outputs and only exits; otherwise a late Ctrl-C
    prints a traceback from the interpreter's exit handlers).
    """

    def raise_interrupted(signum, _frame):
        raise Interrupted(signum)

    with _handled_by(raise_interrupted, signals, ignore_after=ignore_after):
        yield


@contextmanager
def watch_sigint(what: str = "") -> Iterator[None]:
    """Raise :class:`Interrupted` after the block if SIGINT arrived during it.

    For a native call that catches SIGINT, winds down and returns a partial result: the
    Python handler runs only once the call has returned, so the block's result is still
    unused when this raises. The handler in place before is called too (Python's default
    raises ``KeyboardInterrupt`` at once); one that returns (a handler that ignores SIGINT)
    does not keep the partial result from being dropped.
    """
    caught: list[int] = []
    before = signal.getsignal(signal.SIGINT)

    def record(signum, frame):
        caught.append(signum)
        if callable(before):
            before(signum, frame)

    with _handled_by(record, (signal.SIGINT,)):
        yield
    if caught:
        raise Interrupted(caught[0], what)


@contextmanager
def deferred_signals(signals=HANDLED_SIGNALS) -> Iterator[None]:
    """SIGINT and SIGTERM that arrive within the block are handled when it ends.

    Done with Python-level handlers, not a signal mask: a process-directed signal may be
    delivered to any thread (embree's, tqdm's), and Python runs its handlers in the main
    thread whatever the main thread's mask says.
    """
    pending: list[int] = []
    with _handled_by(lambda signum, _frame: pending.append(signum), signals) as previous:
        yield
    for s in dict.fromkeys(pending):
        handler = previous[s]
        if callable(handler):
            handler(s, None)
        elif handler == signal.SIG_DFL:
            signal.raise_signal(s)

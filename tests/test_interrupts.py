"""sim.interrupts: SIGTERM like SIGINT, signals held over a commit, the exit codes."""

from __future__ import annotations

import os
import signal

import pytest

from sim.interrupts import Interrupted, deferred_signals, handle_signals, watch_sigint


@pytest.mark.parametrize("signum,code", [(signal.SIGINT, 130), (signal.SIGTERM, 143)])
def test_handle_signals_raises_interrupted_with_the_shell_exit_code(signum, code):
    before = signal.getsignal(signum)
    with pytest.raises(Interrupted) as exc:
        with handle_signals():
            os.kill(os.getpid(), signum)
            for _ in range(1000):  # the handler runs at the next bytecodes
                pass
    assert exc.value.signum == signum and exc.value.exit_code == code
    assert isinstance(exc.value, KeyboardInterrupt)  # finally blocks and temp-file clean-ups run as for Ctrl-C
    assert signal.getsignal(signum) is before


def test_handle_signals_can_ignore_signals_after_a_finished_block():
    before = signal.getsignal(signal.SIGTERM)
    try:
        with handle_signals(ignore_after=True):
            pass
        assert signal.getsignal(signal.SIGTERM) == signal.SIG_IGN
    finally:
        signal.signal(signal.SIGTERM, before)


def test_deferred_signals_hold_a_signal_until_the_block_ends():
    done = []
    with pytest.raises(Interrupted):
        with handle_signals():
            with deferred_signals():
                os.kill(os.getpid(), signal.SIGTERM)
                for _ in range(1000):
                    pass
                done.append("the whole block")
    assert done == ["the whole block"]


def test_watch_sigint_drops_a_result_even_when_the_handler_swallows_sigint():
    previous = signal.signal(signal.SIGINT, lambda s, f: None)
    try:
        with pytest.raises(Interrupted, match="render was cut"):
            with watch_sigint("render was cut"):
                os.kill(os.getpid(), signal.SIGINT)
                for _ in range(1000):
                    pass
        with watch_sigint():  # no signal: nothing raised
            pass
    finally:
        signal.signal(signal.SIGINT, previous)

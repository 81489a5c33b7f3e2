"""The app's two ways of taking Ctrl-C and SIGTERM (learner.app.stop_signals), on real signals sent to
this process: deferred to the end of a step, or raised as an interrupt that names the signal."""
import os
import signal
import time

import pytest

from learner.app.stop_signals import StopSignal, deferred_stop_signals, signals_as_interrupt


def _send(signum):
    os.kill(os.getpid(), signum)
    time.sleep(0.05)  # Python runs the handler at its next bytecode check


def test_a_deferred_signal_is_recorded_and_a_second_one_stops_at_once():
    before = signal.getsignal(signal.SIGTERM)
    with deferred_stop_signals() as stop_signal:
        assert stop_signal() is None
        _send(signal.SIGTERM)
        assert stop_signal() == signal.SIGTERM  # recorded; the block goes on
        with pytest.raises(SystemExit) as second:
            _send(signal.SIGTERM)
    assert second.value.code == 128 + signal.SIGTERM
    assert signal.getsignal(signal.SIGTERM) is before


@pytest.mark.parametrize("signum", [signal.SIGTERM, signal.SIGINT])
def test_a_signal_in_an_interrupt_block_leaves_it_as_stop_signal_naming_it(signum):
    before = signal.getsignal(signum)
    seen = []
    with pytest.raises(StopSignal) as caught:
        with signals_as_interrupt((signal.SIGINT, signal.SIGTERM)) as received:
            try:
                _send(signum)
            except KeyboardInterrupt:  # where the block's own handler asks its tasks to stop
                seen.append(received())
                raise
    assert seen == [signum] and caught.value.signum == signum and str(caught.value) == signal.Signals(signum).name
    assert signal.getsignal(signum) is before


def test_an_interrupt_block_left_normally_or_by_another_interrupt_is_unchanged():
    with signals_as_interrupt((signal.SIGTERM,)) as received:
        pass
    assert received() is None
    with pytest.raises(KeyboardInterrupt) as caught:
        with signals_as_interrupt((signal.SIGTERM,)):
            raise KeyboardInterrupt  # not a signal this block takes
    assert type(caught.value) is KeyboardInterrupt

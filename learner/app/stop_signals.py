"""How the app's long commands take Ctrl-C and SIGTERM: the trainer defers them to the end of its step; the
commands that wait on Ray tasks take them as a KeyboardInterrupt that says which signal came."""
from __future__ import annotations

import contextlib
import signal
import threading
from typing import Callable, Iterator, Sequence

STOP_SIGNALS = (signal.SIGINT, signal.SIGTERM)


class StopSignal(KeyboardInterrupt):
    """A stop signal met in a ``signals_as_interrupt`` block, taken like Ctrl-C; ``signum`` says which came."""

    def __init__(self, signum: int):
        super().__init__(signal.Signals(signum).name)
        self.signum = signum


@contextlib.contextmanager
def deferred_stop_signals() -> Iterator[Callable[[], int | None]]:
    """Within the block, SIGINT (Ctrl-C) and SIGTERM (schedulers, ``timeout``, Kubernetes) only record the
    signal's number, read with the yielded function (None before one came); a second one stops at once.
    Outside the main thread, where handlers cannot be set, nothing changes."""
    requested: list[int] = []
    if threading.current_thread() is not threading.main_thread():
        yield lambda: None
        return

    def handler(signum, frame):
        if requested:  # a second signal: stop now
            if signum == signal.SIGINT:
                raise KeyboardInterrupt
            raise SystemExit(128 + signum)
        requested.append(signum)
        print(f"{signal.Signals(signum).name}: finishing this step and writing a checkpoint (again to abort)",
              flush=True)

    with _handlers(STOP_SIGNALS, handler):
        yield lambda: requested[0] if requested else None


@contextlib.contextmanager
def signals_as_interrupt(signals: Sequence[int] = STOP_SIGNALS) -> Iterator[Callable[[], int | None]]:
    """Within the block each of ``signals`` raises KeyboardInterrupt where the main thread is (a Ray wait
    included), so the block's own handler can ask its Ray tasks to checkpoint; the yielded function gives
    the first signal that came (None before one). An interrupt leaving the block leaves as ``StopSignal``
    when a signal caused it. Outside the main thread, where handlers cannot be set, nothing changes."""
    if threading.current_thread() is not threading.main_thread():
        yield lambda: None
        return
    received: list[int] = []

    def handler(signum, frame):
        received.append(signum)
        raise KeyboardInterrupt  # raised inside a Ray wait, a subclass would come out as a plain one

    try:
        with _handlers(signals, handler):
            yield lambda: received[0] if received else None
    except KeyboardInterrupt as exc:
        if received and not isinstance(exc, StopSignal):
            raise StopSignal(received[0]) from None
        raise


@contextlib.contextmanager
def _handlers(signals: Sequence[int], handler) -> Iterator[None]:
    previous = {s: signal.signal(s, handler) for s in signals}
    try:
        yield
    finally:
        for s, h in previous.items():
            signal.signal(s, h)

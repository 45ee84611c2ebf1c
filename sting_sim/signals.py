"""Ctrl-C around Drake: a KeyboardInterrupt raised inside a pydrake Python callback (a
LeafSystem's output or update) is turned by pybind11 into another exception (TypeError,
RuntimeError), so Ctrl-C must never be raised there. Code that runs Drake holds it back with
`sigint_deferred()` and checks the flag: a Simulator's monitor after every step
(sting_sim.run.advance, which then raises KeyboardInterrupt outside Drake), a study between runs."""

import contextlib
import signal
import threading


class _Deferral:
    """The SIGINT handler while Ctrl-C is held back: it only sets `stop`."""

    def __init__(self, stop: threading.Event):
        self.stop = stop

    def __call__(self, signum, frame) -> None:
        self.stop.set()


@contextlib.contextmanager
def sigint_deferred():
    """While inside, Ctrl-C only sets the yielded threading.Event (to be checked between runs, or
    by a Simulator monitor) instead of raising KeyboardInterrupt wherever Python happens to be.
    Nested inside another, it yields that one's Event, so a Ctrl-C seen by either is seen by both.
    Off the main thread, where no signal arrives, and where Ctrl-C is ignored (a study's worker
    processes), it changes nothing and yields an Event that is never set."""
    previous = signal.getsignal(signal.SIGINT) if threading.current_thread() is threading.main_thread() else None
    if previous is None or previous is signal.SIG_IGN:
        yield threading.Event()
        return
    stop = previous.stop if isinstance(previous, _Deferral) else threading.Event()
    signal.signal(signal.SIGINT, _Deferral(stop))
    try:
        yield stop
    finally:
        signal.signal(signal.SIGINT, previous)

"""Ctrl-C around Drake: a KeyboardInterrupt raised inside a pydrake Python callback (a
LeafSystem's output or update) is turned by pybind11 into another exception (TypeError,
RuntimeError), so Ctrl-C must never be raised there. Code that runs Drake holds it back with
`sigint_deferred()` and checks the flag when the run is over."""

import contextlib
import signal
import threading


@contextlib.contextmanager
def sigint_deferred():
    """While inside, Ctrl-C only sets the yielded threading.Event (to be checked between runs)
    instead of raising KeyboardInterrupt wherever Python happens to be. Off the main thread, where
    no signal arrives, a no-op."""
    stop = threading.Event()
    if threading.current_thread() is not threading.main_thread():
        yield stop
        return
    previous = signal.signal(signal.SIGINT, lambda signum, frame: stop.set())
    try:
        yield stop
    finally:
        signal.signal(signal.SIGINT, previous)

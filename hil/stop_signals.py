"""SIGINT and SIGTERM while a run or a campaign stops: the first one stops it, the rest
wait until the stop is complete."""
from __future__ import annotations

import signal
import threading


class StopSignals:
    """SIGINT and SIGTERM during a run (main thread only). The first one stops the run
    like Ctrl-C (KeyboardInterrupt). From then on, and from the moment the loop ends
    however it ends, further signals are only counted: the stop sequence (zero torque,
    the drivers' stop actions, the log finished, the ports closed) cannot be cut short.
    They are obeyed when it is complete: an exit function registered first on the
    run's stack restores the handlers and, if a signal came during a stop that was
    not itself an interrupt, raises KeyboardInterrupt then.

    Both signals are taken over even where the process inherited them ignored (a
    command started with ``&`` from a script ignores SIGINT): a run or a campaign
    that cannot be stopped is worse than one a stray Ctrl-C stops safely."""

    SIGNALS = (signal.SIGINT, signal.SIGTERM)

    def __init__(self):
        self.stopping = False
        self.deferred = 0
        self._old = None

    def arm(self) -> None:
        if threading.current_thread() is threading.main_thread():
            self._old = {s: signal.signal(s, self._handler) for s in self.SIGNALS}

    def _handler(self, signum, frame):
        if self.stopping:
            self.deferred += 1
            return
        self.stopping = True
        raise KeyboardInterrupt

    def __enter__(self) -> StopSignals:
        return self

    def __exit__(self, exc_type, exc, tb) -> bool:
        if self._old is not None:
            for s, old in self._old.items():
                signal.signal(s, old)
        if self.deferred and exc_type is None:
            raise KeyboardInterrupt
        return False

"""The simulated arm in its own process, behind a pseudo-terminal that looks like
a USB-CAN adapter (SLCAN) with the arm's drivers behind it.

The host opens the pty's slave end with python-can's ``slcan`` interface; the
child serves the plant in real time on the master end (:mod:`sim_plant.slcan_device`),
with its own interpreter, so the loop shares no lock with the physics. World
events (a payload grasped) come back on a queue.
"""
from __future__ import annotations

import gc
import multiprocessing as mp
import os
import queue
from collections.abc import Callable

import can

from sim_plant.server import PlantServer
from sim_plant.slcan_device import SlcanDeviceBus


def serve_on_pty(build: Callable[[can.BusABC], PlantServer], master_fd: int, stop, events=None) -> None:
    """Serve the plant built by ``build(bus)`` on the pty master until ``stop`` is set."""
    # A full garbage collection would stall the plant for milliseconds, long enough for
    # the loop to see stale feedback; the per-frame objects are freed by reference counting.
    gc.collect()
    gc.freeze()
    gc.disable()
    bus = SlcanDeviceBus(master_fd)
    plant = build(bus)
    if events is not None:
        plant.on_event = lambda t, kind, message: events.put((t, kind, message))
    try:
        plant.serve_realtime(stop)
    finally:
        bus.shutdown()


class PlantProcess:
    """Starts the child at once; :attr:`port` is the adapter's serial port for the host."""

    def __init__(self, build: Callable[[can.BusABC], PlantServer]):
        master, self._slave = os.openpty()
        self.port = os.ttyname(self._slave)
        ctx = mp.get_context("fork")  # the builder is a closure: inherit it, do not pickle it
        self.events = ctx.Queue()
        self.stop = ctx.Event()
        self.process = ctx.Process(target=serve_on_pty, args=(build, master, self.stop, self.events),
                                   name="sim-plant", daemon=True)
        self.process.start()
        os.close(master)

    def drain_events(self, timeout: float) -> list[tuple[float, str, str]]:
        """Events the plant reported, waiting up to ``timeout`` [s] for the first."""
        out = []
        try:
            out.append(self.events.get(timeout=timeout))
            while True:
                out.append(self.events.get_nowait())
        except queue.Empty:
            return out

    def close(self) -> None:
        self.stop.set()
        self.process.join(2.0)
        if self.process.is_alive():
            self.process.terminate()
            self.process.join(1.0)
        os.close(self._slave)

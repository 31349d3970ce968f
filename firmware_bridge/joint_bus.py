"""All drivers on one bus behind one non-blocking I/O path.

Commands go out as one frame per driver per tick; replies are routed by
arbitration ID to the driver that parses them. Nothing here waits on a single
motor: :meth:`JointBus.poll` drains whatever has arrived and returns.
"""
from __future__ import annotations

from collections.abc import Sequence

import can

from firmware_bridge.protocols.base import Feedback, MotorDriver


class JointBus:
    """Motor drivers and sensor nodes (anything with ``reply_ids`` and ``parse``) on one bus."""

    def __init__(self, bus: can.BusABC, drivers: Sequence[MotorDriver], sensors: Sequence = ()):
        self.bus = bus
        self.drivers = list(drivers)
        self.sensors = list(sensors)
        self._devices = [*self.drivers, *self.sensors]
        self._routes: dict[int, list[int]] = {}
        for i, d in enumerate(self._devices):
            for rid in d.reply_ids:
                self._routes.setdefault(rid, []).append(i)
        #: frames that no driver on this bus accepted (unknown ID or malformed)
        self.unexpected_frames = 0

    def send(self, msgs: Sequence[can.Message]) -> None:
        for msg in msgs:
            self.bus.send(msg)

    def enable(self) -> None:
        self.send([m for d in self.drivers for m in d.enable()])

    def disable(self) -> None:
        self.send([m for d in self.drivers for m in d.disable()])

    def command(self, torques_nm: Sequence[float]) -> None:
        """One torque frame per driver, in driver order [N·m]."""
        for d, tau in zip(self.drivers, torques_nm):
            self.bus.send(d.command(float(tau)))

    def request_sensors(self) -> None:
        """Ask every sensor for one reading."""
        for s in self.sensors:
            self.bus.send(s.request())

    def poll(self) -> list:
        """The newest reply of each driver, then of each sensor, that arrived since
        the last poll (``None`` where nothing did)."""
        latest: list = [None] * len(self._devices)
        while (msg := self.bus.recv(0.0)) is not None:
            for i in self._routes.get(msg.arbitration_id, ()):
                reply = self._devices[i].parse(msg)
                if reply is not None:
                    latest[i] = reply
                    break
            else:
                self.unexpected_frames += 1
        return latest

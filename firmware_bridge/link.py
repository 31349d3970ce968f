"""The host's I/O path to the joints behind one bus or board.

The runtime talks to every bus through this interface, so the loop does not
know whether its joints sit on CAN drivers or on a serial board, simulated or
real. One link owns one port; nothing here ever waits on a single motor.
"""
from __future__ import annotations

from abc import ABC, abstractmethod
from collections.abc import Sequence

from firmware_bridge.protocols.base import Feedback


class BusFault(Exception):
    """The bus stopped carrying frames (bus-off, adapter gone, send queue full for
    several ticks); ``str()`` names the bus and the cause in one line."""


class JointLink(ABC):
    """Joints ``0 .. n_joints - 1`` and sensors ``0 .. n_sensors - 1`` of one bus, in config order."""

    name: str
    n_joints: int
    n_sensors: int = 0
    #: frames that no device on this link accepted (unknown ID, malformed, bad CRC)
    unexpected_frames: int = 0

    def connect(self, wait) -> None:
        """Whatever must happen once before :meth:`enable` (a serial board's version
        handshake); ``wait(seconds)`` passes time (the clock's). Raises on failure."""

    @abstractmethod
    def enable(self, joints: Sequence[int] | None = None) -> None:
        """Send what puts the drivers of ``joints`` (default: all) in torque mode (returns at
        once; answers come in :meth:`poll`). It may be sent again to a driver whose answer
        was lost: it must command no torque and be harmless to a driver already enabled."""

    @abstractmethod
    def disable(self) -> None:
        """Send what takes every driver out of torque mode."""

    @abstractmethod
    def set_zero(self, joints: Sequence[int] | None = None) -> None:
        """Send what makes the present position of ``joints`` (default: all) their zero."""

    @abstractmethod
    def command(self, torques_nm: Sequence[float]) -> None:
        """Send one torque per joint [N·m]. A send that fails is reported by
        :meth:`take_events`; raises :class:`BusFault` when sends keep failing."""

    def request_sensors(self) -> None:
        """Ask every sensor for one reading."""

    @abstractmethod
    def poll(self) -> tuple[list[Feedback | None], list]:
        """The newest feedback of each joint and reading of each sensor that arrived
        since the last poll (``None`` where nothing did). Never blocks."""

    @abstractmethod
    def fault(self, joint: int, fb: Feedback) -> str | None:
        """The fault ``fb`` reports for ``joint``, or None."""

    def brake(self, kd_nm_s_rad: dict[int, float]) -> list[int]:
        """Make each joint ``k`` of ``kd_nm_s_rad`` damp itself in its driver (tau = -kd q');
        send again to keep it up (it feeds the drivers' watchdogs). Returns the joints
        whose drivers cannot (their stop is zero torque). Never raises."""
        return list(kd_nm_s_rad)

    @abstractmethod
    def stop(self) -> list[Exception]:
        """Zero torque, then out of torque mode, on every driver; each one is tried
        even if another fails. Returns the failures."""

    def take_events(self) -> list[tuple[str, str]]:
        """(kind, message) of what happened on the bus since the last call (bus errors)."""
        return []

    def counters(self) -> dict[str, int]:
        """Counts worth reporting at the end of a run (unexpected frames, send errors)."""
        return {"unexpected_frames": self.unexpected_frames}

    def record_frames(self) -> list | None:
        """From now on, put every CAN frame this link sends and receives into the list
        returned (:func:`firmware_bridge.joint_bus.frame_record` tuples; the caller empties
        it). None: the link carries no CAN frames (a serial board)."""
        return None

    def close(self) -> None:
        """Release the port (after :meth:`stop`). May raise the transport's errors."""

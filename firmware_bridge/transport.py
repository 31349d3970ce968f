"""Opening python-can buses with one-line errors."""
from __future__ import annotations

import can


class BusOpenError(Exception):
    """The bus could not be opened; ``str()`` names the interface, channel and cause."""


def open_can_bus(interface: str, channel: str | int, bitrate: int, **kwargs) -> can.BusABC:
    """Open a python-can bus (any of python-can's interface names).

    ``"slcan"`` opens ``slcan_buffered`` (:mod:`firmware_bridge.slcan_bus`): python-can's
    slcan with a reader that takes every waiting byte per system call, not one."""
    try:
        if interface in ("virtual", "inproc"):
            # Own frames are not echoed back, as on a real adapter by default.
            return can.Bus(interface=interface, channel=channel, receive_own_messages=False, **kwargs)
        if interface in ("slcan", "slcan_buffered"):
            interface = "slcan_buffered"
            # A non-blocking serial port: with python-can's default 1 ms port timeout every
            # poll of an empty adapter would block the loop for a millisecond.
            kwargs.setdefault("timeout", 0)
        return can.Bus(interface=interface, channel=channel, bitrate=bitrate, **kwargs)
    except (can.CanError, OSError, ValueError, ImportError) as e:
        cause = str(e).strip().splitlines()[0] if str(e).strip() else type(e).__name__
        raise BusOpenError(f"cannot open CAN bus {interface}:{channel}: {cause}") from None

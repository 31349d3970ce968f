"""``slcan_buffered``: python-can's ``slcan`` interface with a reader that takes every
waiting byte per read.

python-can's :class:`~can.interfaces.slcan.slcanBus` reads its serial port one byte
per ``read(1)`` (a ``select`` and a ``read`` system call each): about 27 calls for a
standard 8-byte frame. This subclass reads ``in_waiting`` bytes (at least one) per
call, splits the CR/BEL-terminated lines, keeps a partial line for the next read and
queues the other complete lines. :meth:`SlcanBufferedBus.send_many` writes several
frames in one system call (a tick's commands: one USB transfer to a real adapter,
one wake-up of whoever reads the other end). No write waits for the port to drain:
python-can flushes after every line, and pyserial's ``flush`` is ``tcdrain``, which
on a USB adapter (``cdc_acm`` for a CANable, ``usb-serial``) sleeps until the USB
transfer has completed, with no timeout. That puts a USB round trip into every
tick's write, and an adapter that stops completing transfers without unplugging
would hold the loop there for good, past every stale-feedback check. The kernel
keeps the bytes in order either way, and closing the port drains it (the tty's own
``closing_wait``). The port is opened in low-latency mode where its driver has one
(:func:`firmware_bridge.transport.request_low_latency`: an FTDI-based adapter such as
Lawicel's CANUSB). Everything else (opening, bitrates, parsing, each frame's SLCAN
line, the port's and ``recv``'s timeouts) is python-can's. Registered with
python-can as the ``slcan_buffered`` interface (``pyproject.toml``);
:func:`firmware_bridge.transport.open_can_bus` opens it for ``interface = "slcan"``.
"""
from __future__ import annotations

import re
from collections import deque
from collections.abc import Sequence
from typing import Any

import can
import serial
from can.exceptions import error_check
from can.interfaces.slcan import slcanBus

from firmware_bridge.transport import request_low_latency

# Split after every terminator: [line, line, ..., partial] (the partial may be empty).
_AFTER_TERMINATOR = re.compile(rb"(?<=[\r\a])")


class SlcanBufferedBus(slcanBus):
    """:class:`can.interfaces.slcan.slcanBus` reading all waiting bytes per system call.

    ``recv(timeout)`` keeps python-can's semantics (``0``: do not wait; the port's
    own ``timeout``, python-can's default 1 ms, bounds each read). One difference:
    an answer line (CR, BEL, ``z``) that python-can would return as "no frame" is
    skipped when more lines have already been read, so ``recv(0)`` returns the frame
    behind it instead of ``None``; nothing is waited for to do so.
    """

    def __init__(self, channel: str, *args: Any, **kwargs: Any) -> None:
        self._lines: deque[str] = deque()  # complete lines read but not yet returned
        self._batch: list[bytes] | None = None  # send_many's lines while it formats them
        super().__init__(channel, *args, **kwargs)
        request_low_latency(self.serialPortOrig)

    def send_many(self, msgs: Sequence[can.Message], timeout: float | None = None) -> None:
        """Send ``msgs`` in order, as ``send`` would each, in one write:
        all of them or, on a write that fails or finds no room within ``timeout``,
        :class:`can.CanOperationError` (as ``send``) with none known to have gone out whole."""
        self._batch = []
        try:
            for msg in msgs:
                self.send(msg, timeout)  # python-can's own line for each frame, held by _write
            data = b"".join(self._batch)
        finally:
            self._batch = None
        self._write_port(data)

    def _write(self, string: str) -> None:  # python-can's, without its flush (see the module)
        line = string.encode() + self.LINE_TERMINATOR
        if self._batch is None:
            self._write_port(line)
        else:
            self._batch.append(line)

    def _write_port(self, data: bytes) -> None:
        with error_check("Could not write to serial device"):
            self.serialPortOrig.write(data)

    def _read(self, timeout: float | None) -> str | None:
        lines = self._lines
        if lines:
            return lines.popleft()
        port = self.serialPortOrig
        with error_check("Could not read from serial device"):  # an unplugged adapter fails the ioctl too
            if timeout == 0 and not port.in_waiting:  # recv(0) on nothing: one ioctl, no read
                return None
            deadline = serial.Timeout(timeout)
            while True:
                chunk = port.read(max(1, port.in_waiting))
                if chunk:
                    buffer = self._buffer
                    buffer += chunk
                    if b"\r" in chunk or b"\a" in chunk:
                        *complete, rest = _AFTER_TERMINATOR.split(buffer)
                        del buffer[:len(buffer) - len(rest)]
                        lines.extend(line.decode("latin-1") for line in complete)
                        return lines.popleft()
                if deadline.expired():
                    return None

    def _recv_internal(self, timeout: float | None):
        msg, filtered = super()._recv_internal(timeout)
        while msg is None and self._lines:  # an answer line, with more already read behind it
            msg, filtered = super()._recv_internal(0.0)
        return msg, filtered

    def flush(self) -> None:
        self._lines.clear()
        super().flush()

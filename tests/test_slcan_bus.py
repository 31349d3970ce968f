"""firmware_bridge.slcan_bus: python-can's slcan reading every waiting byte per call, on real ptys."""
import contextlib
import os
import select
import threading
import time

import can
import serial
import numpy as np
import pytest
from can.interfaces.slcan import slcanBus

from firmware_bridge.slcan_bus import SlcanBufferedBus
from firmware_bridge.transport import open_can_bus


def _stream() -> bytes:
    """SLCAN lines as an adapter sends them: data frames of every dlc, standard and
    extended, remote frames, and OK (CR), error (BEL) and transmit (z) answers between."""
    lines = [b"\r", b"\a"]
    for dlc in range(9):
        data = bytes(range(0xA0, 0xA0 + dlc)).hex().upper().encode()
        lines += [b"t%03X%d%s\r" % (0x100 + dlc, dlc, data), b"\r",
                  b"T%08X%d%s\r" % (0x1ABCDE00 + dlc, dlc, data), b"\a",
                  b"r%03X%d\r" % (0x7F0 + dlc % 8, dlc), b"R%08X%d\r" % (0x10000 + dlc, dlc)]
    lines += [b"z\r", b"t0000\r", b"\a", b"\r", b"T1FFFFFFF80011223344556677\r"]
    return b"".join(lines)


STREAM = _stream()
N_LINES = STREAM.count(b"\r") + STREAM.count(b"\a")


def _key(msg: can.Message):
    return msg.arbitration_id, msg.is_extended_id, msg.is_remote_frame, msg.dlc, bytes(msg.data)


class Pty:
    """A pty pair with an SLCAN host bus of ``cls`` on the slave end; we play the adapter on the master."""

    def __init__(self, cls):
        self.master, self.slave = os.openpty()
        self.bus = cls(os.ttyname(self.slave), bitrate=1_000_000, timeout=0, sleep_after_open=0)
        self.port = self.bus.serialPortOrig
        time.sleep(0.02)
        assert b"S8\r" in os.read(self.master, 4096)  # the host set the bitrate (and opened)

    def write(self, data: bytes) -> None:
        """Write as the adapter and wait until the host's port has it all (the pty delivers asynchronously)."""
        waiting = self.port.in_waiting
        os.write(self.master, data)
        deadline = time.monotonic() + 10.0
        while self.port.in_waiting < waiting + len(data):
            assert time.monotonic() < deadline, "the pty did not deliver"
            time.sleep(0.0002)

    def drain(self) -> list:
        """Every frame recv(0) gives until it says there is none."""
        out = []
        while (msg := self.bus.recv(0.0)) is not None:
            out.append(_key(msg))
        return out

    def close(self) -> None:
        self.bus.shutdown()
        os.close(self.master)
        os.close(self.slave)


@pytest.fixture
def buffered():
    pty = Pty(SlcanBufferedBus)
    yield pty
    pty.close()


@pytest.fixture(scope="module")
def reference():
    """The stream as python-can's own slcanBus decodes it, all written at once."""
    pty = Pty(slcanBus)
    try:
        pty.write(STREAM)
        # python-can returns None for each answer line, so poll once per line, not until None
        frames = [_key(m) for _ in range(N_LINES + 3) if (m := pty.bus.recv(0.0)) is not None]
        assert pty.port.in_waiting == 0 and pty.bus.recv(0.0) is None
    finally:
        pty.close()
    assert len(frames) == 4 * 9 + 2
    return frames


def test_the_whole_stream_at_once_decodes_as_python_can_does(buffered, reference):
    buffered.write(STREAM)
    assert buffered.drain() == reference
    assert buffered.bus.recv(0.0) is None and not buffered.bus._buffer


def test_split_at_every_byte_boundary_decodes_the_same(buffered, reference):
    for k in range(1, len(STREAM)):
        got = []
        for chunk in (STREAM[:k], STREAM[k:]):
            buffered.write(chunk)
            got += buffered.drain()
        assert got == reference, f"split at byte {k}"
        assert not buffered.bus._buffer and not buffered.bus._lines


def test_byte_by_byte_and_random_chunks_decode_the_same(buffered, reference):
    chunkings = [np.arange(1, len(STREAM))]
    rng = np.random.default_rng(7)
    chunkings += [np.sort(rng.choice(np.arange(1, len(STREAM)), size=n, replace=False)) for n in (5, 20, 80)]
    for cuts in chunkings:
        bounds = [0, *cuts.tolist(), len(STREAM)]
        got = []
        for a, b in zip(bounds, bounds[1:]):
            buffered.write(STREAM[a:b])
            got += buffered.drain()
        assert got == reference


def test_a_burst_is_read_in_one_system_call(buffered):
    calls = []
    read = buffered.port.read
    buffered.port.read = lambda size=1: calls.append(size) or read(size)
    burst = b"t0118011A2B3C4D5E6F70\rt0128012A2B3C4D5E6F70\r" * 5
    buffered.write(burst)
    assert len(buffered.drain()) == 10
    assert calls == [len(burst)]  # the burst; the empty poll that ends the drain reads nothing


def test_partial_line_waits_for_its_end_and_timeouts_hold(buffered):
    bus = buffered.bus
    assert bus.recv(0.0) is None
    t0 = time.monotonic()
    assert bus.recv(0.1) is None and time.monotonic() - t0 >= 0.1 - 1e-3  # a lower bound only
    buffered.write(b"t12320A")
    assert bus.recv(0.0) is None and bytes(bus._buffer) == b"t12320A"
    buffered.write(b"0B\r")
    msg = bus.recv(0.0)
    assert _key(msg) == (0x123, False, False, 2, b"\x0a\x0b") and bus.recv(0.0) is None


def test_blocking_recv_gets_a_frame_written_later(buffered):
    got = []
    reader = threading.Thread(target=lambda: got.append(buffered.bus.recv(10.0)))
    reader.start()
    time.sleep(0.05)
    os.write(buffered.master, b"T123456783010203\r")
    reader.join(10.0)
    assert not reader.is_alive() and _key(got[0]) == (0x12345678, True, False, 3, b"\x01\x02\x03")


def test_lines_read_ahead_keep_their_order_around_get_version(buffered):
    buffered.write(b"t1011AA\rt1021BB\rV1013\rt1031CC\r")
    assert buffered.bus.get_version(1.0) == (10, 13)
    assert [k[0] for k in buffered.drain()] == [0x101, 0x102, 0x103]


def test_open_can_bus_opens_slcan_as_the_buffered_reader():
    assert "slcan_buffered" in can.VALID_INTERFACES
    master, slave = os.openpty()
    try:
        bus = open_can_bus("slcan", os.ttyname(slave), 1_000_000, sleep_after_open=0)
        try:
            assert isinstance(bus, SlcanBufferedBus) and bus.serialPortOrig.timeout == 0
            time.sleep(0.05)
            assert b"S8\r" in os.read(master, 4096)
            bus.send(can.Message(arbitration_id=0x7, data=b"\x01", is_extended_id=False))
            time.sleep(0.05)
            assert os.read(master, 4096) == b"t007101\r"
        finally:
            bus.shutdown()
    finally:
        os.close(master)
        os.close(slave)


FRAMES = [can.Message(arbitration_id=0x001, data=b"\x7f\xff\x80\x00\x00\x00\x07\xff", is_extended_id=False),
          can.Message(arbitration_id=0x1ABCDE02, data=b"\x01\x02", is_extended_id=True),
          can.Message(arbitration_id=0x003, dlc=4, is_remote_frame=True, is_extended_id=False)]


def _read_master(master: int, n: int) -> bytes:
    """``n`` bytes the host wrote (failing, not hanging, if they do not come)."""
    out = b""
    deadline = time.monotonic() + 10.0
    while len(out) < n:
        assert time.monotonic() < deadline, f"the pty delivered {out!r}, not {n} bytes"
        if select.select([master], [], [], 0.1)[0]:
            out += os.read(master, 4096)
    return out


def test_send_many_writes_python_cans_lines_in_one_system_call(buffered):
    expected = b"t00187FFF8000000007FF\rT1ABCDE0220102\rr0034\r"
    one_by_one = Pty(slcanBus)
    try:
        for msg in FRAMES:
            one_by_one.bus.send(msg)
        assert _read_master(one_by_one.master, len(expected)) == expected  # python-can's own lines
    finally:
        one_by_one.close()
    writes = []
    write = buffered.port.write
    buffered.port.write = lambda data: writes.append(bytes(data)) or write(data)
    buffered.bus.send_many(FRAMES, 0.005)
    assert writes == [expected]
    assert _read_master(buffered.master, len(expected)) == expected
    buffered.bus.send(FRAMES[0])  # a single send after a batch is python-can's own again
    assert writes[-1] == b"t00187FFF8000000007FF\r"


def test_send_many_that_cannot_write_raises_and_the_joint_bus_counts_every_frame(buffered):
    from firmware_bridge.joint_bus import JointBus

    def refuse(data):
        raise serial.SerialTimeoutException("Write timeout")

    write, buffered.port.write = buffered.port.write, refuse
    try:
        with pytest.raises(can.CanOperationError, match="Could not write to serial device"):
            buffered.bus.send_many(FRAMES, 0.005)
        link = JointBus(buffered.bus, [])
        assert link._send(FRAMES) is False and link.send_errors == 3
        assert link.take_events() == [("bus_error", "bus can0: send of frames 0x1, 0x1abcde02, 0x3 failed: "
                                                    "Could not write to serial device")]  # python-can's words
    finally:
        buffered.port.write = write
    buffered.bus.send_many(FRAMES[:2])  # the next tick's batch goes out whole
    assert _read_master(buffered.master, 37).endswith(b"t00187FFF8000000007FF\rT1ABCDE0220102\r")


def test_an_adapter_gone_is_a_bus_fault_naming_the_bus():
    """The adapter's end closes (unplugged; behind the plant process, the process died): the
    port's in_waiting ioctl fails with EIO before any read. That is python-can's error, and
    the joint bus's one-line fault naming the bus, not a bare OSError."""
    from firmware_bridge.joint_bus import BusFault, JointBus
    pty = Pty(SlcanBufferedBus)
    try:
        os.close(pty.master)
        with pytest.raises(can.CanOperationError, match="Could not read from serial device"):
            pty.bus.recv(0.0)
        with pytest.raises(BusFault, match=r"^bus can0: Could not read from serial device.*\(adapter unplugged or "
                                           r"interface down\)$"):
            JointBus(pty.bus, []).poll()
    finally:
        with contextlib.suppress(can.CanError):  # its closing line cannot be written either
            pty.bus.shutdown()
        pty.port.close()
        os.close(pty.slave)


def test_no_write_waits_for_the_port_to_drain(buffered):
    """pyserial's flush is tcdrain: on a USB adapter it sleeps until the transfer completes,
    with no timeout. python-can's slcanBus drains after every line; ours never does, so an
    adapter that stops completing transfers cannot hold the loop in a send."""
    drains = []
    reference = Pty(slcanBus)
    try:
        reference.port.flush = lambda: drains.append("python-can")
        reference.bus.send(FRAMES[0])
        assert drains == ["python-can"]  # what this interface takes away
    finally:
        reference.close()

    def wedged():
        raise AssertionError("the host waited for the adapter to drain")

    buffered.port.flush = wedged
    buffered.bus.send(FRAMES[0])
    buffered.bus.send_many(FRAMES, 0.005)
    expected = b"t00187FFF8000000007FF\r" + b"t00187FFF8000000007FF\rT1ABCDE0220102\rr0034\r"
    assert _read_master(buffered.master, len(expected)) == expected  # every line out, in order


def test_both_serial_links_ask_for_low_latency_and_a_port_that_refuses_still_runs(monkeypatch):
    """An FTDI adapter holds what it receives for 16 ms unless asked for low latency. A pty
    has no such flag and refuses it (the real ioctl, not a stand-in): the link opens anyway."""
    from firmware_bridge.serial_board import SerialBoardLink
    from firmware_bridge.transport import request_low_latency

    asked = []
    real = serial.Serial.set_low_latency_mode

    def recorded(port, on):
        asked.append((port.port, on))
        return real(port, on)

    monkeypatch.setattr(serial.Serial, "set_low_latency_mode", recorded)
    pty = Pty(SlcanBufferedBus)
    master, slave = os.openpty()
    board = SerialBoardLink(os.ttyname(slave), 1_000_000, 2)
    try:
        assert asked == [(pty.port.port, True), (os.ttyname(slave), True)]
        assert request_low_latency(pty.port) is False  # ENOTTY from the pty driver
        pty.bus.send(FRAMES[0])
        assert _read_master(pty.master, 22) == b"t00187FFF8000000007FF\r"
    finally:
        board.close()
        pty.close()
        os.close(master)
        os.close(slave)

"""All drivers and sensors on one CAN bus behind one non-blocking I/O path.

Commands go out as one frame per driver per tick; replies are routed by
arbitration ID to the device that parses them. Nothing here waits on a single
motor: :meth:`JointBus.poll` drains whatever has arrived and returns.

Bus errors: an error frame the interface reports and a send that python-can
refuses (full transmit queue, bus-off, adapter unplugged) become ``bus_error``
events. A frame lost now and then is survivable (every driver keeps its last
command until its own watchdog fires); :data:`MAX_FAILED_TICKS` ticks in a row
with a failed send are not, and raise :class:`BusFault`, which stops the run
safely. Recovery from bus-off is the adapter's (SocketCAN: ``ip link set can0
type can restart-ms 100``); check the wiring and termination before running again.
"""
from __future__ import annotations

import time
from collections.abc import Sequence

import can

from firmware_bridge.link import BusFault, JointLink
from firmware_bridge.protocols.base import NO_STATE, MotorDriver

MAX_FAILED_TICKS = 3
#: how long a send may wait for room (a full transmit queue, a peer that stopped reading): past it
#: the frame is a failed send, never a hung loop. Not 0: pyserial's non-blocking write would cut an
#: SLCAN line short; not under a few ms: pyserial fails a write that was merely preempted that long.
SEND_TIMEOUT_S = 0.005


def frame_record(msg: can.Message, is_rx: bool, timestamp_s: float) -> tuple:
    """A copy of a frame as the log records it: (is_rx, timestamp [s, the interface's for
    a received frame, the host's clock for a sent one], arbitration ID, is_extended_id,
    is_remote_frame, is_error_frame, is_fd, data). A copy: codecs may reuse their frames."""
    return (is_rx, timestamp_s, msg.arbitration_id, msg.is_extended_id, msg.is_remote_frame, msg.is_error_frame,
            msg.is_fd, bytes(msg.data))


class JointBus(JointLink):
    """Motor drivers and sensor nodes (anything with ``reply_ids`` and ``parse``) on one bus."""

    def __init__(self, bus: can.BusABC, drivers: Sequence[MotorDriver], sensors: Sequence = (), name: str = "can0",
                 owns_bus: bool = False):
        self.bus = bus
        self.owns_bus = owns_bus  # close() shuts the python-can bus down
        self.name = name
        self.drivers = list(drivers)
        self.sensors = list(sensors)
        self.n_joints, self.n_sensors = len(self.drivers), len(self.sensors)
        self._devices = [*self.drivers, *self.sensors]
        self._routes: dict[int, list[int]] = {}
        for i, d in enumerate(self._devices):
            for rid in d.reply_ids:
                self._routes.setdefault(rid, []).append(i)
        self.unexpected_frames = 0
        self.error_frames = 0
        self.send_errors = 0
        self._failed_ticks = 0
        self._events: list[tuple[str, str]] = []
        self._frames: list = [None] * self.n_joints  # command()'s, refilled every tick
        #: when frames are logged: every frame sent and received, as :func:`frame_record` tuples
        self.recorder: list | None = None
        # An interface that writes several frames in one system call (slcan_buffered's send_many).
        self._send_many = getattr(bus, "send_many", None)

    def _send(self, msgs: Sequence[can.Message]) -> bool:
        """Send every frame; False (and an event) if any was refused or found no room in time."""
        if self._send_many is not None and len(msgs) > 1:
            try:
                self._send_many(msgs, SEND_TIMEOUT_S)
            except can.CanError as e:
                self.send_errors += len(msgs)
                ids = ", ".join(f"{m.arbitration_id:#x}" for m in msgs)
                self._event(f"send of frames {ids} failed: {str(e).strip() or type(e).__name__}")
                return False
            if self.recorder is not None:
                t = time.time()
                self.recorder.extend(frame_record(m, False, t) for m in msgs)
            return True
        ok = True
        for msg in msgs:
            try:
                self._put(msg)
            except can.CanError as e:
                self.send_errors += 1
                ok = False
                self._event(f"send of frame {msg.arbitration_id:#x} failed: {str(e).strip() or type(e).__name__}")
        return ok

    def _event(self, message: str) -> None:
        # Bounded: a bus spewing errors between two reads must not grow memory; the counters keep the total.
        if len(self._events) < 100:
            self._events.append(("bus_error", f"bus {self.name}: {message}"))

    def enable(self, joints: Sequence[int] | None = None) -> None:
        """Resending is safe on every protocol here: MIT's and Damiao's enter-motor-mode frame
        is idempotent (an enabled driver stays enabled, its command reset to zero torque, and
        answers again). ODrive's sequence clears errors (as the first one did), re-selects
        torque control, sets the input torque to 0 and requests CLOSED_LOOP_CONTROL again
        (on the open 0.5 firmware an axis already there leaves and re-enters closed loop with
        its setpoints reset); it commands no torque. An ODrive's answers are its cyclic
        messages, not replies, so a resend cannot bring one back: it is merely harmless."""
        chosen = self.drivers if joints is None else [self.drivers[k] for k in joints]
        self._check(self._send([m for d in chosen for m in d.enable()]))

    def disable(self) -> None:
        self._check(self._send([m for d in self.drivers for m in d.disable()]))

    def set_zero(self, joints: Sequence[int] | None = None) -> None:
        chosen = self.drivers if joints is None else [self.drivers[k] for k in joints]
        self._check(self._send([m for d in chosen for m in d.set_zero()]))

    def command(self, torques_nm: Sequence[float]) -> None:
        frames = self._frames  # one per driver, every frame built before the first is sent
        if len(torques_nm) != len(frames):
            frames = [d.command(float(tau)) for d, tau in zip(self.drivers, torques_nm)]
        else:
            for i, (d, tau) in enumerate(zip(self.drivers, torques_nm)):
                frames[i] = d.command(float(tau))
        self._check(self._send(frames))

    def request_sensors(self) -> None:
        # A failed request is a bus_error event; the tick's command sends alone decide whether
        # the bus is failing (a request must neither reset nor double that count).
        if self.sensors:
            self._send([s.request() for s in self.sensors])

    def _check(self, ok: bool) -> None:
        self._failed_ticks = 0 if ok else self._failed_ticks + 1
        if self._failed_ticks >= MAX_FAILED_TICKS:
            detail = self._events[-1][1] if self._events else f"bus {self.name}: no detail"
            raise BusFault(f"sends failed on {self._failed_ticks} ticks in a row ({detail})")

    def poll(self) -> tuple[list, list]:
        latest: list = [None] * len(self._devices)
        while (msg := self._recv()) is not None:
            if msg.is_error_frame:
                self.error_frames += 1
                self._event(f"error frame {msg.arbitration_id:#x} data {bytes(msg.data).hex() or '-'}")
                continue
            for i in self._routes.get(msg.arbitration_id, ()):
                reply = self._devices[i].parse(msg)
                if reply is not None:
                    if reply is not NO_STATE:
                        latest[i] = reply
                    break
            else:
                self.unexpected_frames += 1
        n = self.n_joints
        return (latest, []) if n == len(latest) else (latest[:n], latest[n:])

    def _put(self, msg: can.Message) -> None:
        """One frame out, waiting at most SEND_TIMEOUT_S for room (raises can.CanError)."""
        self.bus.send(msg, SEND_TIMEOUT_S)
        if self.recorder is not None:
            self.recorder.append(frame_record(msg, False, time.time()))

    def _recv(self) -> can.Message | None:
        try:
            msg = self.bus.recv(0.0)
        except can.CanError as e:  # the interface itself failed: an unplugged adapter, a dead port
            raise BusFault(f"bus {self.name}: {str(e).strip() or type(e).__name__} "
                           f"(adapter unplugged or interface down)") from None
        if msg is not None and self.recorder is not None:
            self.recorder.append(frame_record(msg, True, msg.timestamp))
        return msg

    def fault(self, joint: int, fb) -> str | None:
        return self.drivers[joint].fault(fb)

    def brake(self, kd_nm_s_rad: dict[int, float]) -> list[int]:
        cannot = []
        for k, kd in kd_nm_s_rad.items():
            frames = self.drivers[k].damping(kd)
            if frames is None:
                cannot.append(k)
                continue
            for msg in frames:
                try:
                    self._put(msg)
                except can.CanError:
                    self.send_errors += 1
        return cannot

    def stop(self) -> list[Exception]:
        errors = []
        for d in self.drivers:
            for msg in (*d.zero_torque(), *d.disable()):
                try:
                    self._put(msg)
                except Exception as e:  # keep stopping the others
                    errors.append(e)
        return errors

    def take_events(self) -> list[tuple[str, str]]:
        events, self._events = self._events, []
        return events

    def counters(self) -> dict[str, int]:
        return {"unexpected_frames": self.unexpected_frames, "error_frames": self.error_frames,
                "send_errors": self.send_errors}

    def record_frames(self) -> list:
        if self.recorder is None:
            self.recorder = []
        return self.recorder

    def close(self) -> None:
        if self.owns_bus:
            self.bus.shutdown()

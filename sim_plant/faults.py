"""Fault injection: what goes wrong on a bench, done by the simulated plant.

Configured as ``[[faults]]`` entries (``kind``, ``joint``, ``start_s``,
``duration_s`` and the kind's own value). The plant applies them to what its
drivers send and do, so the host sees exactly what it would see on real
hardware — nothing in the runtime is told a fault was injected:

``drop_replies`` (``rate``: the fraction dropped, 1 = all), ``delay_replies``
(``delay_s``), ``corrupt_frames`` (``mode``: ``length`` a truncated frame,
``id`` the reply on a wrong arbitration ID, ``garbage`` random payload bytes —
on a serial board random bytes on the wire), ``stuck_encoder`` (the reported
position freezes, velocity reads 0), ``encoder_jump`` (``jump_rad`` added to the
reported position), ``driver_fault`` (``code``: the driver's own error code; it
drops torque), ``bus_off`` (the joint's bus goes silent; behind the plant
process, the adapter is unplugged), ``plant_crash`` (the plant stops; the plant
process dies). ``slow_controller`` (``extra_s`` added to each controller update)
is the host's fault and applied by the runner.
"""
from __future__ import annotations

import math
import os
from dataclasses import dataclass

import can
import numpy as np

FAULT_KINDS = ("drop_replies", "delay_replies", "corrupt_frames", "stuck_encoder", "encoder_jump", "driver_fault",
               "bus_off", "plant_crash", "slow_controller")
CORRUPT_MODES = ("length", "id", "garbage")
#: each kind's own keys (beyond kind, joint, start_s, duration_s)
KIND_KEYS = {"drop_replies": ("rate",), "delay_replies": ("delay_s",), "corrupt_frames": ("mode",),
             "encoder_jump": ("jump_rad",), "driver_fault": ("code",), "slow_controller": ("extra_s",)}


@dataclass(frozen=True, slots=True)
class Fault:
    kind: str
    joint: int | None  # index in joint order; None: every joint (bus_off: every bus)
    start_s: float
    duration_s: float = math.inf
    rate: float = 1.0  # drop_replies
    delay_s: float = 0.0  # delay_replies
    mode: str = "garbage"  # corrupt_frames
    jump_rad: float = 0.0  # encoder_jump
    code: int = 0  # driver_fault (0: the driver's generic fault)
    extra_s: float = 0.0  # slow_controller

    @classmethod
    def parse(cls, t, joint_names: list[str], simulated: bool) -> Fault:
        """Validate one ``[[faults]]`` entry (a :class:`hil.table.Table`); every kind but
        ``slow_controller`` needs a simulated plant to inject it."""
        kind = t.string("kind", choices=FAULT_KINDS)
        if kind != "slow_controller" and not simulated:
            raise t.error("kind", f"{kind!r} is injected by the simulated plant; this plant is real "
                                  f"([plant] simulated = false)")
        joint = t.string("joint", None, choices=joint_names)
        values = {"rate": lambda: t.number("rate", 1.0, min=0.0, max=1.0),
                  "delay_s": lambda: t.number("delay_s", min=0.0, strict_min=True),
                  "mode": lambda: t.string("mode", "garbage", choices=CORRUPT_MODES),
                  "jump_rad": lambda: t.number("jump_rad"),
                  "code": lambda: t.integer("code", 0, min=0, max=0xFFFFFFFF),
                  "extra_s": lambda: t.number("extra_s", min=0.0, strict_min=True)}
        duration = t.number("duration_s", None, min=0.0, strict_min=True)
        start = t.number("start_s", min=0.0)
        t.context = kind  # the kind's own keys (the config reference lists them under it)
        fault = cls(kind, None if joint is None else joint_names.index(joint), start,
                    math.inf if duration is None else duration, **{key: values[key]() for key in KIND_KEYS.get(kind, ())})
        t.done()
        return fault

    def active(self, t: float) -> bool:
        return self.start_s <= t < self.start_s + self.duration_s

    def on(self, joint: int) -> bool:
        return self.joint is None or self.joint == joint


class FaultInjector:
    """The plant's faults, applied at plant time ``t``; seeded, so runs repeat."""

    def __init__(self, faults: list[Fault], seed: int = 0):
        self.faults = [f for f in faults if f.kind != "slow_controller"]
        self.rng = np.random.default_rng(seed)
        self._stuck: dict[int, tuple[float, float]] = {}  # joint -> (q, qd) reported while stuck
        self._started: set[int] = set()

    def __bool__(self) -> bool:
        return bool(self.faults)

    def _active(self, kind: str, t: float, joint: int | None = None):
        return [f for f in self.faults if f.kind == kind and f.active(t) and (joint is None or f.on(joint))]

    def starting(self, t: float) -> list[Fault]:
        """Faults that begin at or before ``t`` and have not been announced yet (once each)."""
        out = [f for i, f in enumerate(self.faults) if i not in self._started and f.start_s <= t]
        self._started.update(i for i, f in enumerate(self.faults) if f.start_s <= t)
        return out

    def reported_state(self, t: float, joint: int, q: float, qd: float) -> tuple[float, float]:
        """What the joint's encoder reports for the true (q, qd)."""
        if self._active("stuck_encoder", t, joint):
            q, qd = self._stuck.setdefault(joint, (q, 0.0))
        else:
            self._stuck.pop(joint, None)
        for f in self._active("encoder_jump", t, joint):
            q += f.jump_rad
        return q, qd

    def reply(self, t: float, joint: int, msg: can.Message) -> tuple[float, can.Message] | None:
        """(delay [s], frame) to send for a driver's reply, or None if it is lost."""
        if any(self.rng.random() < f.rate for f in self._active("drop_replies", t, joint)):
            return None
        for f in self._active("corrupt_frames", t, joint):
            msg = corrupt_can(msg, f.mode, self.rng)
        return max((f.delay_s for f in self._active("delay_replies", t, joint)), default=0.0), msg

    def board_reply(self, t: float, joints: list[int], frame: bytes) -> tuple[float, bytes] | None:
        """As :meth:`reply`, for a serial board's frame carrying ``joints``."""
        if any(self.rng.random() < f.rate for j in joints for f in self._active("drop_replies", t, j)):
            return None
        for f in {f for j in joints for f in self._active("corrupt_frames", t, j)}:
            frame = corrupt_serial(frame, f.mode, self.rng)
        return max((f.delay_s for j in joints for f in self._active("delay_replies", t, j)), default=0.0), frame

    def bus_silent(self, t: float, joints_on_bus: list[int]) -> bool:
        return any(f.joint is None or f.joint in joints_on_bus for f in self._active("bus_off", t))

    def crashed(self, t: float) -> bool:
        return bool(self._active("plant_crash", t))


def corrupt_can(msg: can.Message, mode: str, rng: np.random.Generator) -> can.Message:
    data = bytes(msg.data)
    if mode == "length":
        data = data[:3]
    elif mode == "id":
        return can.Message(arbitration_id=(msg.arbitration_id + 0x55) & 0x7FF, data=data, is_extended_id=False)
    else:  # garbage: random bytes, but never naming the driver (byte 0) as a well-formed reply would
        data = bytes([data[0] ^ 0xFF]) + rng.integers(0, 256, len(data) - 1, dtype=np.uint8).tobytes() if data else data
    return can.Message(arbitration_id=msg.arbitration_id, data=data, is_extended_id=False)


def corrupt_serial(frame: bytes, mode: str, rng: np.random.Generator) -> bytes:
    if mode == "length":
        return frame[:len(frame) // 2] + b"\x00"  # a frame cut short: its CRC fails
    if mode == "id":  # a bit flipped in the frame's payload: its CRC fails
        i = int(rng.integers(1, len(frame) - 1))
        flipped = frame[i] ^ 0x10
        return frame[:i] + bytes([flipped or 0x01]) + frame[i + 1:]
    return rng.integers(1, 256, len(frame) - 1, dtype=np.uint8).tobytes() + b"\x00"  # noise on the line


def crash_process() -> None:
    """The plant process dies at once, as a crashed simulator would (no cleanup)."""
    os._exit(70)

"""MCAP log of every tick: JSON messages with JSON-Schema schemas (Foxglove opens it as is).

Channels, one message per tick unless noted (arrays are in joint order)::

    /joint_state  position_rad, velocity_rad_s, torque_nm, age_ticks, force_n (sensors)
    /reference    position_rad, velocity_rad_s, acceleration_rad_s2 (joint space),
                  position_m, velocity_m_s, acceleration_m_s2 (task space), force_n,
                  rate_n_s, rate2_n_s2 (force) or target, rate, rate2 = [s m, f N] (hybrid)
    /command      requested_nm, torque_nm, clamped
    /controller   the controller's internals (names depend on the law)
    /timing       tick, scheduled_s, start_s, lateness_us, read_us, control_us,
                  write_us, compute_us, log_us (of the previous tick), overrun
    /events       t_s, kind, message  (when something happens)

Every message has ``t_s`` (run time). Log time is the run's start (Unix epoch)
plus t_s. The resolved config is the metadata record ``hil.config``. Every
1000 ticks the same signals are also written as one columnar attachment
(:mod:`hil.columns`), which analysis reads 10-100x faster than the messages.

The file is flushed (and fsynced) every ``flush_interval_s`` of wall time, so a
killed process loses at most that much. :class:`McapLog` writes in the caller's
thread; a run normally writes through :class:`hil.log_writer.RingLog`, which
feeds the same class in a writer process of its own.
"""
from __future__ import annotations

import os
import time
from pathlib import Path

import numpy as np
import orjson
from mcap.writer import CompressionType, Writer

from hil.columns import BLOCK_TICKS, ColumnBuffer
from hil.columns import MEDIA_TYPE as COLUMNS_MEDIA_TYPE
from hil.columns import NAME as COLUMNS_NAME

PER_TICK_TOPICS = ("/joint_state", "/reference", "/command", "/controller", "/timing")
#: /reference field names (value, rate, acceleration) for each space a trajectory can be in
REFERENCE_KEYS = {
    "joint": ("position_rad", "velocity_rad_s", "acceleration_rad_s2"),
    "task": ("position_m", "velocity_m_s", "acceleration_m_s2"),
    "force": ("force_n", "rate_n_s", "rate2_n_s2"),
    "hybrid": ("target", "rate", "rate2"),  # [s_d m, f_d N] and their derivatives
}
_NUM = {"type": "number"}
_NUMS = {"type": "array", "items": _NUM}
_BOOLS = {"type": "array", "items": {"type": "boolean"}}
_SIGNAL = {"type": ["number", "array"], "items": _NUM}  # a controller internal: scalar or vector
_OPT = orjson.OPT_SERIALIZE_NUMPY


def _schema(title: str, props: dict) -> bytes:
    props = {"t_s": _NUM, **props}
    return orjson.dumps({"title": title, "type": "object", "properties": props, "required": list(props)})


def channel_schemas(controller_internals: tuple[str, ...], reference_space: str = "joint") -> dict[str, tuple[str, bytes]]:
    """topic -> (schema name, JSON Schema) of every channel the log writes (hil.live streams the same)."""
    ref_keys = REFERENCE_KEYS[reference_space]
    specs = {
        "/joint_state": ("hil.JointState", {"position_rad": _NUMS, "velocity_rad_s": _NUMS,
                                            "torque_nm": _NUMS, "age_ticks": _NUMS, "force_n": _NUMS}),
        "/reference": (f"hil.Reference.{reference_space}", {k: _NUMS for k in ref_keys}),
        "/command": ("hil.Command", {"requested_nm": _NUMS, "torque_nm": _NUMS, "clamped": _BOOLS}),
        "/controller": ("hil.ControllerInternals", {name: _SIGNAL for name in controller_internals}),
        "/timing": ("hil.Timing", {k: _NUM for k in ("tick", "scheduled_s", "start_s", "lateness_us", "read_us",
                                                       "control_us", "write_us", "compute_us", "log_us")}
                    | {"overrun": {"type": "boolean"}}),
        "/events": ("hil.Event", {"kind": {"type": "string"}, "message": {"type": "string"}}),
    }
    return {topic: (name, _schema(name, props)) for topic, (name, props) in specs.items()}


def tick_payloads(t_s: float, k: int, state, ref, requested, cmd, internals: dict, timing: dict,
                  internal_names: tuple[str, ...], ref_keys: tuple[str, str, str]):
    """(topic, message) of one tick, in PER_TICK_TOPICS order."""
    p, v, a = ref_keys
    return (("/joint_state", {"t_s": t_s, "position_rad": state.q, "velocity_rad_s": state.qd,
                              "torque_nm": state.tau_meas, "age_ticks": state.age_ticks, "force_n": state.force_n}),
            ("/reference", {"t_s": t_s, p: ref.q_d, v: ref.qd_d, a: ref.qdd_d}),
            ("/command", {"t_s": t_s, "requested_nm": requested, "torque_nm": cmd.tau_nm, "clamped": cmd.clamped}),
            ("/controller", {"t_s": t_s, **{n: internals[n] for n in internal_names}}),
            ("/timing", {"t_s": t_s, "tick": k, **timing}))


def event_payload(t_s: float, kind: str, message: str) -> dict:
    return {"t_s": t_s, "kind": kind, "message": message}


def encode(payload: dict) -> bytes:
    """A message as written: JSON (numpy arrays as lists)."""
    return orjson.dumps(payload, option=_OPT)


class McapLog:
    """Writes the log in the caller's thread. ``start_ns`` (Unix epoch ns of t = 0)
    defaults to now. Raises OSError naming the file if it cannot be written."""

    def __init__(self, path: Path, config: dict, joint_names: list[str], controller_internals: tuple[str, ...],
                 flush_interval_s: float = 0.5, reference_space: str = "joint", start_ns: int | None = None):
        self.path = Path(path)
        try:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            self._file = open(self.path, "wb")
        except OSError as e:
            raise OSError(f"cannot write the log {self.path}: {e.strerror or e}") from None
        self._w = Writer(self._file, compression=CompressionType.ZSTD)
        self._w.start(profile="", library="hil")
        self.start_ns = time.time_ns() if start_ns is None else start_ns
        self.flush_interval_s = flush_interval_s
        self._last_flush = time.monotonic()
        self.internals = controller_internals
        self._ref_keys = REFERENCE_KEYS[reference_space]
        self._ch = {}
        for topic, (name, schema) in channel_schemas(controller_internals, reference_space).items():
            sid = self._w.register_schema(name=name, encoding="jsonschema", data=schema)
            self._ch[topic] = self._w.register_channel(topic=topic, message_encoding="json", schema_id=sid,
                                                       metadata={"joints": ",".join(joint_names)})
        self._w.add_metadata("hil.config", {"json": orjson.dumps(config).decode(),
                                            "joints": ",".join(joint_names)})
        self.ticks_written = 0
        self._columns = ColumnBuffer()
        self.dropped_ticks = 0  # never: this writer blocks the caller instead
        self.events: list[tuple[float, str, str]] = []

    def tick(self, t_s: float, k: int, state, ref, requested, cmd, internals: dict, timing: dict) -> None:
        for topic, payload in tick_payloads(t_s, k, state, ref, requested, cmd, internals, timing,
                                            self.internals, self._ref_keys):
            self._add(topic, t_s, payload)
            self._columns.add(topic, payload)
        self._columns.end_tick()
        if self._columns.ticks >= BLOCK_TICKS:
            self._write_block(t_s)
        self.ticks_written += 1
        self._maybe_flush()

    def event(self, t_s: float, kind: str, message: str) -> None:
        self.events.append((t_s, kind, message))
        self._add("/events", t_s, event_payload(t_s, kind, message))
        self._maybe_flush()

    def metadata(self, name: str, data: dict[str, str]) -> None:
        """A metadata record (written before the first tick)."""
        self._w.add_metadata(name, data)

    def _add(self, topic: str, t_s: float, payload: dict) -> None:
        t_ns = self.start_ns + int(round(t_s * 1e9))
        self._w.add_message(self._ch[topic], log_time=t_ns, publish_time=t_ns, data=encode(payload))

    def _maybe_flush(self) -> None:
        now = time.monotonic()
        if now - self._last_flush >= self.flush_interval_s:
            self._w.flush()
            os.fsync(self._file.fileno())
            self._last_flush = now

    def _write_block(self, t_s: float) -> None:
        data = self._columns.take()
        if data is not None:
            t_ns = self.start_ns + int(round(t_s * 1e9))
            self._w.add_attachment(t_ns, t_ns, f"{COLUMNS_NAME}/{self.ticks_written:012d}", COLUMNS_MEDIA_TYPE, data)

    def close(self) -> None:
        """Finish the file (the last columnar block, summary and index) and close it."""
        try:
            self._write_block(self.events[-1][0] if self.events else 0.0)
            self._w.finish()
        finally:
            self._file.close()

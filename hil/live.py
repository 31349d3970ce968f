"""Live view: the log's channels streamed to the Foxglove app while a run goes on.

:class:`LiveView` serves the same topics as :class:`hil.log.McapLog`, with the same
JSON messages and JSON Schemas (it builds them with the log's own functions), over the
Foxglove WebSocket protocol (the ``foxglove`` package of ``foxglove-sdk``;
``pip install '.[live]'``). In the app: Open connection -> Foxglove WebSocket ->
``ws://127.0.0.1:8765``, then Layouts -> Import ``configs/foxglove/hil_layout.json``.

It only publishes: the server advertises no capability (no client publishing, no
services, no parameters), so nothing connected to it can command the arm. It binds to
127.0.0.1 unless told otherwise.

It never slows the loop. :meth:`LiveView.tick` keeps at most ``rate_hz`` ticks per
second of wall time (default 50; a 1 kHz loop needs no 1 kHz plot), and only appends
a kept tick to a bounded queue: no encoding, no I/O, no lock, no thread wake-up. A
background thread polls the queue every ``poll_s`` (5 ms), encodes and publishes, and
only when some client subscribes. In a run the view lives in the log's writer
process (:mod:`hil.log_writer`), not the loop's. When the queue is full (the thread or the client
does not keep up) the tick is dropped and counted in :attr:`LiveView.dropped_ticks`
(events in :attr:`LiveView.dropped_events`); the SDK itself keeps at most
``backlog`` messages per client and drops the oldest. The MCAP log stays the record:
what the live view drops is still in the file.
"""
from __future__ import annotations

import collections
import logging
import threading
import time

from hil.errors import InputError
from hil.log import (EVENTS_SCHEMA, REFERENCE_KEYS, TICK_TOPIC, encode, event_payload, tick_message, tick_payloads,
                     tick_schema)

INSTALL_HINT = "pip install '.[live]'"


class LiveViewError(InputError, OSError):
    """The live view could not start (its package missing, its port taken); ``str()`` is
    one line. ``hil`` exits 2, as for a log path it cannot write."""


class _SdkLogSink(logging.Handler):
    """Keeps the SDK's log records (a client that failed its handshake, one that went away)
    off stderr: the last few are in :attr:`LiveView.sdk_messages`."""

    def __init__(self, keep: int = 50):
        super().__init__(logging.WARNING)
        self.records: collections.deque[str] = collections.deque(maxlen=keep)

    def emit(self, record: logging.LogRecord) -> None:
        self.records.append(f"{record.levelname.lower()}: {record.getMessage()}")


_sdk_sink = _SdkLogSink()


def _quiet_sdk_logging() -> None:
    log = logging.getLogger("foxglove")  # the SDK logs through Python logging under this name
    if _sdk_sink not in log.handlers:
        log.addHandler(_sdk_sink)
    log.propagate = False  # else Python's last-resort handler prints every warning to stderr


def _import_foxglove():
    try:
        import foxglove
    except ImportError as e:
        raise LiveViewError(f"the live view needs foxglove-sdk, which is not installed ({e}): "
                            f"{INSTALL_HINT}") from None
    return foxglove


class LiveView:
    """Streams the log's channels to the Foxglove app; see the module doc.

    ``tick`` and ``event`` take exactly what :meth:`hil.log.McapLog.tick` and
    :meth:`hil.log.McapLog.event` take. ``start_ns`` (Unix epoch ns of t = 0) defaults
    to now; pass the log's ``start_ns`` to give the messages the log's times.
    ``rate_hz=None`` keeps every tick (for tests; a GUI needs no more than 50-100 Hz).
    ``port=0`` picks a free port (see :attr:`port`).
    """

    def __init__(self, joint_names: list[str], internals_names: tuple[str, ...], reference_space: str = "joint",
                 host: str = "127.0.0.1", port: int = 8765, *, rate_hz: float | None = 50.0,
                 max_queue: int = 64, backlog: int = 256, poll_s: float = 0.005, start_ns: int | None = None,
                 name: str = "hil"):
        if reference_space not in REFERENCE_KEYS:
            raise LiveViewError(f"live view: unknown reference space {reference_space!r}")
        if rate_hz is not None and not rate_hz > 0:
            raise LiveViewError(f"live view: rate_hz must be > 0 or None, got {rate_hz}")
        foxglove = _import_foxglove()
        _quiet_sdk_logging()
        self.host = host
        self.joint_names = list(joint_names)
        self.internals = tuple(internals_names)
        self._ref_keys = REFERENCE_KEYS[reference_space]
        self.start_ns = time.time_ns() if start_ns is None else start_ns
        self._period = None if rate_hz is None else 1.0 / rate_hz
        self._next_s = 0.0
        self._max_queue = max_queue
        self._queue: collections.deque = collections.deque()
        self._poll_s = poll_s
        self._closing = threading.Event()
        self._closed = False
        self.ticks_offered = 0  # every tick() call
        self.ticks_queued = 0  # kept by the rate limit and queued
        self.ticks_published = 0  # encoded and handed to the server (some channel had a subscriber)
        self.dropped_ticks = 0  # kept by the rate limit but the queue was full
        self.dropped_events = 0
        self.publisher_error: Exception | None = None

        self._foxglove = foxglove
        self._reference_space = reference_space
        self._ctx = foxglove.Context()  # our own: nothing else logged in this process reaches our clients
        self._ch = {"/events": self._channel("/events", *EVENTS_SCHEMA)}
        try:
            self._server = foxglove.start_server(name=name, host=host, port=port, capabilities=[],
                                                 context=self._ctx, message_backlog_size=backlog)
        except Exception as e:  # the SDK raises RuntimeError("FoxgloveError: Failed to bind port: ...")
            for ch in self._ch.values():
                ch.close()
            reason = str(e).removeprefix("FoxgloveError: ").splitlines()[0] if str(e) else type(e).__name__
            hint = "; is another run or live view using it? choose another port" if "in use" in reason else ""
            raise LiveViewError(f"cannot serve the live view on {host}:{port}: {reason}{hint}") from None
        self.port: int = self._server.port
        self._thread = threading.Thread(target=self._publish_forever, name="live-view", daemon=True)
        self._thread.start()

    def _channel(self, topic: str, schema_name: str, schema: bytes):
        return self._foxglove.Channel(topic, message_encoding="json", context=self._ctx,
                                      metadata={"joints": ",".join(self.joint_names)},
                                      schema=self._foxglove.Schema(name=schema_name, encoding="jsonschema",
                                                                   data=schema))

    @property
    def url(self) -> str:
        return f"ws://{self.host}:{self.port}"

    @property
    def sdk_messages(self) -> list[str]:
        """The SDK's recent warnings and errors (kept off stderr)."""
        return list(_sdk_sink.records)

    # -- producers (the loop; events may come from other threads) ---------
    def tick(self, t_s: float, k: int, state, ref, requested, cmd, internals: dict, timing: dict) -> None:
        """At most a clock read, a comparison and a deque append; never blocks."""
        self.ticks_offered += 1
        if self._period is not None:
            now = time.monotonic()
            if now < self._next_s:
                return
            self._next_s = now + self._period
        if len(self._queue) >= self._max_queue:
            self.dropped_ticks += 1
            return
        self._queue.append(("tick", t_s, k, state, ref, requested, cmd, internals, timing))
        self.ticks_queued += 1

    def event(self, t_s: float, kind: str, message: str) -> None:
        """Events are not rate-limited; dropped (and counted) only when the queue is full."""
        if len(self._queue) >= self._max_queue:
            self.dropped_events += 1
            return
        self._queue.append(("event", t_s, kind, message))

    # -- the publisher thread ------------------------------------------------
    def _publish(self, item) -> None:
        t_ns = self.start_ns + int(round(item[1] * 1e9))
        if item[0] == "event":
            ch = self._ch["/events"]
            if ch.has_sinks():
                ch.log(encode(event_payload(*item[1:])), log_time=t_ns)
            return
        _, t_s, k, state, ref, requested, cmd, internals, timing = item
        if TICK_TOPIC not in self._ch:  # advertised with the first tick, as the log writes it
            self._ch[TICK_TOPIC] = self._channel(TICK_TOPIC, *tick_schema(internals, self.internals,
                                                                          self._reference_space))
        ch = self._ch[TICK_TOPIC]
        if not ch.has_sinks():
            return
        parts = tick_payloads(t_s, k, state, ref, requested, cmd, internals, timing, self.internals, self._ref_keys)
        ch.log(encode(tick_message(t_s, parts)), log_time=t_ns)
        self.ticks_published += 1

    def _publish_forever(self) -> None:
        # Polls: the loop never signals the thread (a wake-up would be a lock and a syscall per tick).
        while not self._closing.wait(self._poll_s):
            self._drain()
        self._drain()

    def _drain(self) -> None:
        while self._queue:
            item = self._queue.popleft()
            try:
                self._publish(item)
            except Exception as e:  # a bad message must not kill the view: keep the first error
                if self.publisher_error is None:
                    self.publisher_error = e
            time.sleep(0)  # hand the GIL to the loop between items, should it be waiting for it

    def close(self) -> None:
        """Publish what is queued, stop the server (clients see it go), close the channels."""
        if self._closed:
            return
        self._closed = True
        self._closing.set()
        self._thread.join(timeout=2.0)
        self._server.stop()
        for ch in self._ch.values():
            ch.close()

    def __enter__(self) -> LiveView:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


class LiveTee:
    """A log that also feeds a live view: hand it wherever the :class:`hil.log.McapLog` goes.

    ``tick`` and ``event`` go to both (the log first); ``metadata``,
    ``dropped_ticks`` and ``write_error`` are the log's. Both are closed by their owner, not here.
    """

    def __init__(self, log, live: LiveView):
        self.log = log
        self.live = live

    def tick(self, t_s: float, k: int, state, ref, requested, cmd, internals: dict, timing: dict) -> None:
        self.log.tick(t_s, k, state, ref, requested, cmd, internals, timing)
        self.live.tick(t_s, k, state, ref, requested, cmd, internals, timing)

    def event(self, t_s: float, kind: str, message: str) -> None:
        self.log.event(t_s, kind, message)
        self.live.event(t_s, kind, message)

    def metadata(self, name: str, data: dict[str, str]) -> None:
        self.log.metadata(name, data)

    @property
    def dropped_ticks(self) -> int:
        return self.log.dropped_ticks

    @property
    def write_error(self) -> str | None:
        return self.log.write_error

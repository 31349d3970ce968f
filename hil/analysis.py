"""Reading logs back: arrays per signal, and the metrics of ``hil analyze``."""
from __future__ import annotations

import importlib
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import orjson
from mcap.reader import make_reader
from mcap.records import Channel, Message, Metadata
from mcap.stream_reader import StreamReader

from hil.columns import MEDIA_TYPE as COLUMNS_MEDIA_TYPE
from hil.columns import unpack
from hil.log import REFERENCE_KEYS, TICK_TOPIC
from hil.trajectories import TRAJECTORIES


class LogError(Exception):
    """The log cannot be read; ``str()`` names the file and the problem."""


@dataclass
class Log:
    """A log's per-tick signals as arrays (rows: ticks, columns: joints)."""

    path: Path
    config: dict
    joints: list[str]
    topics: dict[str, dict[str, np.ndarray]] = field(default_factory=dict)
    events: list[dict] = field(default_factory=list)
    recovered: bool = False  # the file was not closed; read up to its last complete chunk
    metadata: dict[str, dict[str, str]] = field(default_factory=dict)  # every metadata record, by name


def _seeking(f, topics, progress=None):
    """(metadata, (topic, data) pairs, columns or None) of a finished, indexed file.
    When the columnar blocks hold every tick, only /events is read as messages."""
    reader = make_reader(f)
    meta = {m.name: m.metadata for m in reader.iter_metadata()}
    try:
        columns = _columns(reader, topics, progress)
    except Exception:  # unreadable blocks in a finished file: the messages are the record
        columns = None
    wanted = ["/events"] if columns is not None else [TICK_TOPIC, *topics, "/events"]  # (old logs: per part)
    return meta, [(c.topic, m.data) for _, c, m in reader.iter_messages(topics=wanted)], columns


def _columns(reader, topics, progress=None) -> dict[str, dict[str, np.ndarray]] | None:
    """The wanted topics from the columnar blocks, if they cover every tick of the log."""
    summary = reader.get_summary()
    timing = [cid for cid, ch in summary.channels.items() if ch.topic in (TICK_TOPIC, "/timing")]
    ticks = sum(summary.statistics.channel_message_counts.get(cid, 0) for cid in timing) if summary.statistics else -1
    if not any(i.media_type == COLUMNS_MEDIA_TYPE for i in summary.attachment_indexes):
        return None
    parts: dict[str, dict[str, list]] = {t: {} for t in topics}
    seen = 0
    for attachment in reader.iter_attachments():
        if attachment.media_type != COLUMNS_MEDIA_TYPE:
            continue
        n, block = unpack(attachment.data, set(topics))
        seen += n
        if progress is not None:
            progress(seen, ticks)
        for topic, fields in block.items():
            for name, values in fields.items():
                parts[topic].setdefault(name, []).append(values)
    if seen != ticks:
        return None  # blocks missing (a log written before they existed, or cut short): use the messages
    try:
        out = {t: {k: np.concatenate(v) for k, v in fields.items()} for t, fields in parts.items()}
    except ValueError:  # a signal's shape differs between blocks
        return None
    if any(len(v) != ticks for fields in out.values() for v in fields.values()):
        return None  # a signal left out of some blocks: the messages hold it whole
    return out


def _streaming(f, topics):
    """The same from the start of a file whose end is missing (a killed run): every
    complete chunk is read, the torn one at the end is not."""
    meta, channels, messages = {}, {}, []
    wanted = {TICK_TOPIC, *topics, "/events"}
    try:
        for record in StreamReader(f, record_size_limit=1 << 30).records:
            if isinstance(record, Channel):
                channels[record.id] = record.topic
            elif isinstance(record, Metadata):
                meta[record.name] = record.metadata
            elif isinstance(record, Message) and channels.get(record.channel_id) in wanted:
                messages.append((channels[record.channel_id], record.data))
    except Exception:  # the torn end
        pass
    return meta, messages


def read_log(path: str | Path, topics=("/joint_state", "/reference", "/command", "/controller", "/timing"),
             progress=None) -> Log:
    """Load ``topics`` (and /events) into arrays. A log that was not closed (a killed
    run) is read up to its last complete chunk and marked ``recovered``.
    ``progress(ticks_read, ticks)`` is called as blocks are read. Raises :class:`LogError`."""
    path = Path(path)
    try:
        f = open(path, "rb")
    except OSError as e:
        raise LogError(f"{path}: cannot open log: {e.strerror}") from None
    recovered = False
    with f:
        try:
            if f.read(8) != b"\x89MCAP0\r\n":
                raise LogError(f"{path}: not an MCAP file")
            f.seek(0)
            try:
                meta, messages, columns = _seeking(f, topics, progress)
            except Exception:  # no summary or a torn footer: recover what was flushed
                f.seek(0)
                meta, messages = _streaming(f, topics)
                columns, recovered = None, True
        except LogError:
            raise
        except Exception as e:  # the mcap reader raises many types on foreign files
            raise LogError(f"{path}: not a readable MCAP log ({type(e).__name__}: {e})") from None
    if "hil.config" not in meta:
        raise LogError(f"{path}: not a hil log (no hil.config metadata)")
    rows: dict[str, dict[str, list]] = {t: {} for t in topics}
    events = []
    for topic, data in messages:
        msg = orjson.loads(data)
        if topic == "/events":
            events.append(msg)
            continue
        parts = ((t, msg[t[1:]]) for t in topics) if topic == TICK_TOPIC else ((topic, msg),)
        for part, fields in parts:
            cols = rows[part]
            if topic == TICK_TOPIC:
                cols.setdefault("t_s", []).append(msg["t_s"])
            for key, value in fields.items():
                cols.setdefault(key, []).append(value)
    config = orjson.loads(meta["hil.config"]["json"])
    log = Log(path, config, meta["hil.config"]["joints"].split(","), events=events, recovered=recovered,
              metadata=meta)
    if columns is not None:
        log.topics.update(columns)
    else:
        for topic, cols in rows.items():
            log.topics[topic] = {k: np.asarray(v) for k, v in cols.items()}
    return log


SETPOINT_START = {"step": ("initial_rad", "target_rad"), "min_jerk": ("start_rad", "target_rad"),
                  "line": ("start_m", "target_m")}
#: the controller internal holding what a non-joint reference is compared with, and its axes
TRACKED = {"task": ("x_m", (("x", "m"), ("y", "m"), ("z", "m"))), "force": ("f_n", (("f_n", "n"),)),
           "hybrid": ("tracked", (("s", "m"), ("f_n", "n")))}


def _force_tolerance(traj: dict, prefix: str = "") -> float:
    level = max(abs(traj.get(f"{prefix}target_n", 0.0)), abs(traj.get(f"{prefix}initial_n", 0.0)))
    return 0.02 * level if level > 0 else 0.1


def tick_table(log: Log) -> dict[str, np.ndarray]:
    """One column per signal, one row per tick: ``topic.field`` or ``topic.field[i]``
    for arrays (joints in config order), ``t_s`` first."""
    if "t_s" not in log.topics.get("/timing", {}):
        raise LogError(f"{log.path}: the log holds no ticks")
    columns: dict[str, np.ndarray] = {"t_s": log.topics["/timing"]["t_s"]}
    for topic, fields in log.topics.items():
        for name, values in fields.items():
            if name == "t_s":
                continue
            if values.ndim == 1:
                columns[f"{topic[1:]}.{name}"] = values
            else:
                for i in range(values.shape[1]):
                    columns[f"{topic[1:]}.{name}[{i}]"] = values[:, i]
    return columns


def to_dataframe(log: Log, library: str = "pandas"):
    """:func:`tick_table` as a pandas or polars DataFrame, for notebooks; raises
    ImportError naming the library when it is not installed."""
    if library not in ("pandas", "polars"):
        raise ValueError(f"library: 'pandas' or 'polars', got {library!r}")
    try:
        module = importlib.import_module(library)
    except ImportError:
        raise ImportError(f"to_dataframe(..., {library!r}) needs {library}: pip install {library}") from None
    return module.DataFrame(tick_table(log))


def default_tolerance(config: dict) -> float | list[float]:
    """2% of the largest set-point step; else 0.01 rad (joint space) or 0.002 m (task space);
    forces: 2% of the target force. Hybrid runs get one tolerance per axis [m, N]."""
    traj = config.get("trajectory", {})
    space = TRAJECTORIES[traj["kind"]].space
    if space == "force":
        return _force_tolerance(traj)
    if space == "hybrid":
        return [0.002, _force_tolerance(traj, "force_")]
    keys = SETPOINT_START.get(traj.get("kind"))
    fallback = 0.002 if space == "task" else 0.01
    if keys is None:
        return fallback
    step = np.max(np.abs(np.asarray(traj[keys[1]]) - np.asarray(traj[keys[0]])))
    return 0.02 * float(step) if step > 0 else fallback


def _error_metrics(name: str, t: np.ndarray, e: np.ndarray, tol: float, unit: str) -> dict:
    if e.size == 0:
        return {"name": name, f"rms_error_{unit}": None, f"max_error_{unit}": None, f"final_error_{unit}": None,
                "settling_time_s": None}
    return {"name": name, f"rms_error_{unit}": float(np.sqrt(np.mean(e**2))),
            f"max_error_{unit}": float(np.max(np.abs(e))), f"final_error_{unit}": float(e[-1]),
            "settling_time_s": settling_time(t, e, tol)}


def settling_time(t: np.ndarray, err: np.ndarray, tol: float) -> float | None:
    """Earliest time after which |err| stays within ``tol`` to the end; None if it never settles."""
    outside = np.flatnonzero(np.abs(err) > tol)
    if outside.size == 0:
        return float(t[0]) if t.size else None
    last = outside[-1]
    return None if last == t.size - 1 else float(t[last + 1])


def _pct(x: np.ndarray) -> dict:
    if x.size == 0:
        return {"p50": None, "p99": None, "max": None}
    return {"p50": float(np.percentile(x, 50)), "p99": float(np.percentile(x, 99)), "max": float(np.max(x))}


FLOOR_KEYS = ("ticks", "period_s", "p50_us", "p99_us", "max_us", "overrun_pct")


def timing_floor(log: Log) -> dict | None:
    """The machine floor measured right before a realtime run (metadata ``hil.timing_floor``:
    :func:`hil.clock.measure_floor`'s figures and ``duration_s``, as strings), as floats;
    None when the log has none (lockstep runs, older logs) or it cannot be read."""
    record = log.metadata.get("hil.timing_floor")
    if record is None:
        return None
    try:
        floor = {k: float(record[k]) for k in FLOOR_KEYS}
        if "duration_s" in record:
            floor["duration_s"] = float(record["duration_s"])
    except (KeyError, ValueError, TypeError):
        return None
    return floor


def parse_window(text: str | None) -> tuple[float, float]:
    """``START:END`` in seconds, either side may be empty."""
    if not text:
        return -np.inf, np.inf
    start, sep, end = text.partition(":")
    try:
        if not sep:
            raise ValueError
        lo = float(start) if start.strip() else -np.inf
        hi = float(end) if end.strip() else np.inf
    except ValueError:
        raise LogError(f"--window {text!r}: expected START:END in seconds (either may be empty)") from None
    if hi <= lo:
        raise LogError(f"--window {text!r}: END must be after START")
    return lo, hi


def analyze(path: str | Path, window: str | None = None, tol_rad: float | None = None, progress=None) -> dict:
    """Metrics of one log (the JSON of ``hil analyze --json``)."""
    parse_window(window)  # a bad --window is reported before the log is read
    return analyze_log(read_log(path, progress=progress), window, tol_rad)


def analyze_log(log: Log, window: str | None = None, tol_rad: float | None = None) -> dict:
    """:func:`analyze` of a log already read with :func:`read_log`."""
    lo, hi = parse_window(window)
    js, ref, cmd, tim = (log.topics[t] for t in ("/joint_state", "/reference", "/command", "/timing"))
    if "t_s" not in js:
        raise LogError(f"{log.path}: the log holds no ticks")
    t = js["t_s"]
    sel = (t >= lo) & (t <= hi)
    if not sel.any():
        raise LogError(f"{log.path}: --window {window}: no tick there (the log runs from {t[0]:g} to {t[-1]:g} s)")
    tol = default_tolerance(log.config) if tol_rad is None else tol_rad
    tau = cmd["torque_nm"][sel]
    ts = t[sel]
    ctrl = log.topics["/controller"]
    space = next(sp for sp, keys in REFERENCE_KEYS.items() if keys[0] in ref)
    joints, task_axes = [], None
    if space == "joint":
        err = js["position_rad"][sel] - ref["position_rad"][sel]
    else:  # compare what the controller tracks with the reference; q~ is not defined
        tracked, axes = TRACKED[space]
        err = ctrl[tracked][sel] - ref[REFERENCE_KEYS[space][0]][sel]
        tols = tol if isinstance(tol, list) else [tol] * err.shape[1]
        task_axes = [_error_metrics(name, ts, err[:, i], tols[i], unit) | {"tolerance": tols[i]}
                     for i, (name, unit) in enumerate(axes[:err.shape[1]])]
    for i, name in enumerate(log.joints):
        entry = _error_metrics(name, ts, err[:, i] if space == "joint" else np.zeros(0),
                               tol if space == "joint" else 0.0, "rad")
        entry["rms_torque_nm"] = float(np.sqrt(np.mean(tau[:, i] ** 2))) if ts.size else None
        joints.append(entry)
    tsel = (tim["t_s"] >= lo) & (tim["t_s"] <= hi)
    rate = float(log.config["loop"]["rate_hz"])
    lyapunov = None
    V = ctrl["V"] if "V" in ctrl else ctrl["V_motion"] + ctrl["V_force"] if "V_motion" in ctrl else None
    if V is not None and V[sel].size:  # the Lyapunov monitor: on a matched model V must not increase
        V, tv = V[sel], ts
        dV = np.diff(V)
        k = int(np.argmax(dV)) if dV.size else 0
        lyapunov = {"V_initial": float(V[0]), "V_final": float(V[-1]),
                    "max_increase": float(dV[k]) if dV.size else 0.0,
                    "max_increase_t_s": float(tv[k + 1]) if dV.size else None}
    return {
        "log": str(log.path),
        "recovered": log.recovered,
        "ticks": int(tsel.sum()),
        "rate_hz": rate,
        "duration_s": int(tsel.sum()) / rate,
        "clock": log.config["loop"]["clock"],
        "controller": log.config["controller"]["kind"],
        "space": space,
        "tolerance": tol,
        "tolerance_unit": {"joint": "rad", "task": "m", "force": "N", "hybrid": "m, N"}[space],
        "joints": joints,
        "task_axes": task_axes,
        "timing": {
            "lateness_us": _pct(tim["lateness_us"][tsel]),
            "compute_us": _pct(tim["compute_us"][tsel]),
            "overruns": int(np.sum(tim["overrun"][tsel])),
            "floor": timing_floor(log),  # the machine's own lateness before the run, or None
        },
        "lyapunov": lyapunov,
        "events": [{"t_s": e["t_s"], "kind": e["kind"], "message": e["message"]} for e in log.events],
    }

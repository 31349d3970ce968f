"""Figures of runs: ``hil analyze LOG --plot OUT`` and ``hil compare LOG LOG ... --plot OUT``.

matplotlib (the ``plot`` extra) is imported only when a figure is drawn, so ``hil run``
never pays for it; figures are drawn on matplotlib's Agg canvas (no display, no pyplot
state). A run's figures are groups of panels:

* ``tracking``: per joint (joint space) the reference and actual position, the error
  q - q_d and the torque with its limits dashed; per tracked axis (task, force, hybrid
  space) what the reference channel carries against what the controller tracks, and
  the error, with the torques in a ``torque`` group (and the x-y path for task space);
* ``estimates``: every ``*_hat`` internal, a_hat against the true parameters
  (``hil.true_parameters``, stepping at a payload) when the log has them;
* ``lyapunov``: V (or V_motion, V_force and their sum);
* ``timing``: histograms of the lateness and compute time, with the overrun count.

Events other than start/stop are vertical lines with their kind on every time axis.
``OUT`` ending in .png (.svg, .pdf) is one file with every group; any other path is a
folder holding one PNG per group.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import orjson

from hil.analysis import TRACKED, Log, LogError, parse_window
from hil.log import REFERENCE_KEYS

FILE_SUFFIXES = (".png", ".svg", ".pdf")
UNIT_TEXT = {"rad": "rad", "m": "m", "n": "N"}
HIDDEN_EVENTS = ("start", "stop", "stop_action")


class PlotError(LogError):
    """A figure cannot be drawn or written; ``str()`` says why (``hil`` exits 2)."""


def _matplotlib():
    """(Figure, FigureCanvasAgg), or a PlotError naming the extra to install."""
    try:
        from matplotlib.backends.backend_agg import FigureCanvasAgg
        from matplotlib.figure import Figure
    except ImportError:
        raise PlotError("--plot needs matplotlib (pip install 'hil-motor-runtime[plot]')") from None
    return Figure, FigureCanvasAgg


@dataclass
class Run:
    """What a figure draws of one log, restricted to a window of run time."""

    label: str
    controller: str
    space: str
    t: np.ndarray
    axes: list[tuple[str, str]]  # tracked axes: (name, unit key of UNIT_TEXT)
    reference: np.ndarray  # ticks x axes
    actual: np.ndarray  # ticks x axes
    joints: list[str]
    torque: np.ndarray  # ticks x joints, sent
    requested: np.ndarray  # ticks x joints, asked for by the controller
    limits: list[float | None]  # per joint [N·m]
    estimates: dict[str, tuple[np.ndarray, list[str]]] = field(default_factory=dict)  # name: (values, labels)
    truth: dict[str, np.ndarray] = field(default_factory=dict)  # name: true values, ticks x components
    lyapunov: dict[str, np.ndarray] = field(default_factory=dict)
    lateness_us: np.ndarray = field(default_factory=lambda: np.zeros(0))
    compute_us: np.ndarray = field(default_factory=lambda: np.zeros(0))
    overruns: int = 0
    period_us: float = 0.0
    events: list[dict] = field(default_factory=list)
    path_xy: tuple[np.ndarray, np.ndarray] | None = None  # (reference, actual) positions in the plane
    path_axes: list | None = None  # the two task axes of path_xy, as in ``axes``

    @property
    def error(self) -> np.ndarray:
        return self.actual - self.reference


def _2d(x: np.ndarray, n: int) -> np.ndarray:
    x = np.asarray(x, dtype=float)[:n]
    return x.reshape(n, -1)


def torque_limits(config: dict) -> list[float | None]:
    """Each joint's torque limit [N·m]: ``torque_limit``, else the motor's ``t_max``."""
    out = []
    for j in config.get("joints", []):
        lim = j.get("torque_limit")
        out.append(float(lim) if lim is not None else (float(j["t_max"]) if j.get("t_max") is not None else None))
    return out


def _true_parameters(log: Log, t: np.ndarray, count: int) -> tuple[list[str], np.ndarray] | None:
    """(names, ticks x count true values) of the first ``count`` parameters, stepping at the
    payload's attach and release, or None when the log has no (or too few) true parameters."""
    meta = log.metadata.get("hil.true_parameters")
    if not meta:
        return None
    try:
        names = orjson.loads(meta["names"])
        a = np.asarray(orjson.loads(meta["a"]), dtype=float)
        loaded = np.asarray(orjson.loads(meta["a_with_payload"]), dtype=float) if "a_with_payload" in meta else None
        at = float(meta.get("payload_at_s", "inf"))
        release = meta.get("payload_release_s", "None")
        release = np.inf if release in ("None", "", None) else float(release)
    except (KeyError, ValueError, TypeError):
        return None
    if count > a.size:
        return None
    values = np.tile(a[:count], (t.size, 1))
    if loaded is not None:
        values[(t >= at) & (t < release)] = loaded[:count]
    return names[:count], values


def run_signals(log: Log, window: str | None = None, label: str | None = None) -> Run:
    """The signals of ``log`` inside ``window`` (``START:END`` s) that the figures draw."""
    lo, hi = parse_window(window)
    js, ref, cmd, ctrl, tim = (log.topics.get(k, {}) for k in
                               ("/joint_state", "/reference", "/command", "/controller", "/timing"))
    if "t_s" not in js or "t_s" not in tim:
        raise LogError(f"{log.path}: the log holds no ticks")
    # a recovered log may end between two channels of its last tick
    n = min(len(v) for topic in (js, ref, cmd, ctrl, tim) for v in topic.values())
    t = js["t_s"][:n]
    sel = (t >= lo) & (t <= hi)
    if not sel.any():
        raise PlotError(f"{log.path}: no ticks to plot in --window {window}")
    space = next((sp for sp, keys in REFERENCE_KEYS.items() if keys[0] in ref), None)
    if space is None:
        raise LogError(f"{log.path}: the /reference channel holds no known reference")
    key = REFERENCE_KEYS[space][0]
    if space == "joint":
        axes = [(name, "rad") for name in log.joints]
        actual = _2d(js["position_rad"], n)
    else:
        tracked, names = TRACKED[space]
        actual = _2d(ctrl[tracked], n)
        axes = list(names[:actual.shape[1]])
    reference = _2d(ref[key], n)
    controller = log.config.get("controller", {}).get("kind", "?")
    run = Run(label or f"{controller} ({log.path.stem})", controller, space, t[sel], axes, reference[sel],
              actual[sel], list(log.joints), _2d(cmd["torque_nm"], n)[sel], _2d(cmd["requested_nm"], n)[sel],
              torque_limits(log.config))
    for name in sorted(k for k in ctrl if k.endswith("_hat")):
        values = _2d(ctrl[name], n)[sel]
        labels = [f"{name}[{i}]" for i in range(values.shape[1])] if values.shape[1] > 1 else [name]
        if name == "a_hat":
            truth = _true_parameters(log, run.t, values.shape[1])
            if truth is not None:
                labels = truth[0]
                run.truth[name] = truth[1]
        run.estimates[name] = (values, labels)
    if "V" in ctrl:
        run.lyapunov["V"] = np.asarray(ctrl["V"][:n], dtype=float)[sel]
    elif "V_motion" in ctrl and "V_force" in ctrl:
        vm, vf = (np.asarray(ctrl[k][:n], dtype=float)[sel] for k in ("V_motion", "V_force"))
        run.lyapunov = {"V_motion": vm, "V_force": vf, "V_motion + V_force": vm + vf}
    run.lateness_us = np.asarray(tim["lateness_us"][:n], dtype=float)[sel]
    run.compute_us = np.asarray(tim["compute_us"][:n], dtype=float)[sel]
    run.overruns = int(np.sum(tim["overrun"][:n][sel]))
    run.period_us = 1e6 / float(log.config["loop"]["rate_hz"])
    run.events = [e for e in log.events if e["kind"] not in HIDDEN_EVENTS and lo <= e["t_s"] <= hi]
    if space == "task" and reference.shape[1] >= 2:
        # a spatial task: the plane of the two axes the reference moves along most
        plane = np.sort(np.argsort(np.ptp(run.reference, axis=0))[-2:]) if len(run.reference) else np.arange(2)
        run.path_axes = [run.axes[i] for i in plane]
        run.path_xy = (run.reference[:, plane], run.actual[:, plane])
    return run


# -- drawing ------------------------------------------------------------------

def _mark_events(ax, events: list[dict], color="0.35") -> None:
    """A dotted vertical line (gid ``event:KIND``) and the kind, at each event's time."""
    trans = ax.get_xaxis_transform()
    for e in events:
        line = ax.axvline(e["t_s"], color=color, linestyle=":", linewidth=1.0, label="_event")
        line.set_gid(f"event:{e['kind']}")
        ax.text(e["t_s"], 0.98, f" {e['kind']}", transform=trans, rotation=90, va="top", ha="right",
                fontsize=7, color=color)


def _time_axis(ax, title: str, ylabel: str) -> None:
    ax.set_title(title, fontsize=9)
    ax.set_ylabel(ylabel)
    ax.set_xlabel("time [s]")
    ax.grid(True, alpha=0.3)


def _unit(unit: str) -> str:
    return UNIT_TEXT.get(unit, unit)


def _limit_lines(ax, limit: float | None) -> None:
    if limit is None:
        return
    ax.axhline(limit, color="tab:red", linestyle="--", linewidth=1.0, label=f"limit ±{limit:g} N·m")
    ax.axhline(-limit, color="tab:red", linestyle="--", linewidth=1.0, label="_limit")


def _draw_torque(ax, run: Run, j: int) -> None:
    ax.plot(run.t, run.torque[:, j], color="tab:green", linewidth=1.0, label="sent")
    if not np.allclose(run.requested[:, j], run.torque[:, j]):
        ax.plot(run.t, run.requested[:, j], color="tab:olive", linewidth=0.8, alpha=0.8, label="requested")
    _limit_lines(ax, run.limits[j] if j < len(run.limits) else None)
    _time_axis(ax, f"{run.joints[j]} torque", "torque [N·m]")
    _mark_events(ax, run.events)
    ax.legend(loc="upper right", fontsize=7)


def _value_name(unit: str) -> str:
    return "force" if unit == "n" else "position"


def _draw_tracking(fig, run: Run) -> None:
    rows = 3 if run.space == "joint" else 2
    grid = fig.subplots(rows, len(run.axes), squeeze=False, sharex=True)
    err = run.error
    what = "q − q_d" if run.space == "joint" else "tracked − reference"
    for i, (name, unit) in enumerate(run.axes):
        u = _unit(unit)
        kind = _value_name(unit)
        ax = grid[0][i]
        ax.plot(run.t, run.reference[:, i], color="black", linestyle="--", linewidth=1.0, label="reference")
        ax.plot(run.t, run.actual[:, i], color="tab:blue", linewidth=1.0, label="actual")
        _time_axis(ax, f"{name} {kind}", f"{kind} [{u}]")
        _mark_events(ax, run.events)
        ax.legend(loc="upper right", fontsize=7)
        ax = grid[1][i]
        ax.plot(run.t, err[:, i], color="tab:orange", linewidth=1.0, label=what)
        ax.axhline(0.0, color="0.5", linewidth=0.6, label="_zero")
        _time_axis(ax, f"{name} error", f"error [{u}]")
        _mark_events(ax, run.events)
        ax.legend(loc="upper right", fontsize=7)
        if rows == 3:
            _draw_torque(grid[2][i], run, i)


def _draw_torques(fig, run: Run) -> None:
    grid = fig.subplots(1, len(run.joints), squeeze=False, sharex=True)
    for j in range(len(run.joints)):
        _draw_torque(grid[0][j], run, j)


def _draw_path(fig, run: Run) -> None:
    ax = fig.subplots(1, 1)
    ref, act = run.path_xy
    ax.plot(ref[:, 0], ref[:, 1], color="black", linestyle="--", linewidth=1.0, label="reference")
    ax.plot(act[:, 0], act[:, 1], color="tab:blue", linewidth=1.0, label="actual")
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_title("path in the plane", fontsize=9)
    ax.set_xlabel(f"{run.path_axes[0][0]} [m]")
    ax.set_ylabel(f"{run.path_axes[1][0]} [m]")
    ax.grid(True, alpha=0.3)
    ax.legend(loc="upper right", fontsize=7)


def _draw_estimates(fig, run: Run) -> None:
    grid = fig.subplots(len(run.estimates), 1, squeeze=False, sharex=True)
    for ax, (name, (values, labels)) in zip(grid[:, 0], run.estimates.items()):
        colors = [f"C{k % 10}" for k in range(values.shape[1])]
        for k in range(values.shape[1]):
            ax.plot(run.t, values[:, k], color=colors[k], linewidth=1.0, label=labels[k])
        truth = run.truth.get(name)
        if truth is not None:
            for k in range(truth.shape[1]):
                ax.plot(run.t, truth[:, k], color=colors[k], linestyle="--", linewidth=0.9, label="_true")
            ax.plot([], [], color="0.3", linestyle="--", linewidth=0.9, label="true value")
        _time_axis(ax, f"parameter estimates {name}" + (" against the true values" if truth is not None else ""),
                   f"{name} [model units]")
        _mark_events(ax, run.events)
        ax.legend(loc="upper left", bbox_to_anchor=(1.01, 1.0), fontsize=7, ncol=1 + values.shape[1] // 12)


def _draw_lyapunov(fig, run: Run) -> None:
    ax = fig.subplots(1, 1)
    for k, (name, V) in enumerate(run.lyapunov.items()):
        ax.plot(run.t, V, color=f"C{k}", linewidth=1.0, label=name)
    _time_axis(ax, "Lyapunov function", "V [J]" if run.space in ("joint", "task") else "V")
    _mark_events(ax, run.events)
    ax.legend(loc="upper right", fontsize=7)


def _draw_timing(fig, run: Run) -> None:
    a, b = fig.subplots(1, 2, squeeze=True)
    a.hist(run.lateness_us, bins=60, color="tab:purple", log=True, label="ticks")
    a.set_title(f"tick lateness: {run.overruns} overruns in {run.t.size} ticks", fontsize=9)
    a.set_xlabel("lateness [µs]")
    a.set_ylabel("ticks")
    a.legend(loc="upper right", fontsize=7)
    b.hist(run.compute_us, bins=60, color="tab:gray", log=True, label="ticks")
    b.axvline(run.period_us, color="tab:red", linestyle="--", linewidth=1.0, label=f"period {run.period_us:g} µs")
    b.set_title("compute time per tick", fontsize=9)
    b.set_xlabel("compute time [µs]")
    b.set_ylabel("ticks")
    b.legend(loc="upper right", fontsize=7)


def run_groups(run: Run) -> list[tuple[str, object, int, int]]:
    """The figure groups of one run: (name, draw(fig, run), rows, columns)."""
    groups = [("tracking", _draw_tracking, 3 if run.space == "joint" else 2, len(run.axes))]
    if run.space != "joint":
        groups.append(("torque", _draw_torques, 1, len(run.joints)))
    if run.path_xy is not None:
        groups.append(("path", _draw_path, 2, 1))
    if run.estimates:
        groups.append(("estimates", _draw_estimates, len(run.estimates), 1))
    if run.lyapunov:
        groups.append(("lyapunov", _draw_lyapunov, 1, 1))
    groups.append(("timing", _draw_timing, 1, 2))
    return groups


def _compose(groups, title: str, only: str | None = None):
    """One Figure with every group as a subfigure (``only``: just that group, alone)."""
    Figure, FigureCanvasAgg = _matplotlib()
    if only is not None:
        groups = [g for g in groups if g[0] == only]
        if not groups:
            raise PlotError(f"no figure {only!r}")
    width = max(8.0, 4.2 * max(g[3] for g in groups) + 1.5)
    heights = [2.3 * g[2] + 0.6 for g in groups]
    fig = Figure(figsize=(width, sum(heights)), layout="constrained")
    FigureCanvasAgg(fig)
    fig.suptitle(title if only is None else f"{title}: {only}")
    subs = [fig] if len(groups) == 1 else fig.subfigures(len(groups), 1, height_ratios=heights)
    for sub, (name, draw, _, _) in zip(subs, groups):
        draw(sub)
    return fig


def _title(run: Run) -> str:
    span = f"{run.t[0]:.3g}-{run.t[-1]:.3g} s"
    return f"{run.label}, {run.space} space, {span}"


def run_figure(log: Log, window: str | None = None, only: str | None = None):
    """The matplotlib Figure of one log (``only``: one group, e.g. ``"timing"``)."""
    run = run_signals(log, window)
    return _compose([(n, lambda fig, d=d: d(fig, run), r, c) for n, d, r, c in run_groups(run)], _title(run), only)


# -- comparing runs -----------------------------------------------------------

def _same(a: np.ndarray, b: np.ndarray, ta: np.ndarray, tb: np.ndarray) -> bool:
    return a.shape == b.shape and np.array_equal(ta, tb) and np.allclose(a, b)


def _compare_draw(runs: list[Run], what: str):
    """Drawer of one row of the comparison: ``position``, ``error`` or ``torque``."""
    names = _compare_columns(runs, what)

    def draw(fig):
        grid = fig.subplots(1, len(names), squeeze=False, sharex=True)
        for col, (name, unit) in enumerate(names):
            ax = grid[0][col]
            drawn = []  # references already drawn: (t, values)
            for k, run in enumerate(runs):
                color = f"C{k % 10}"
                own = run.joints if what == "torque" else [a[0] for a in run.axes]
                if name not in own:
                    continue
                idx = own.index(name)
                if what == "position":
                    ref = run.reference[:, idx]
                    if not any(_same(ref, r, run.t, t) for t, r in drawn):
                        shared = not drawn
                        ax.plot(run.t, ref, color="black" if shared else color, linestyle="--", linewidth=1.0,
                                label="reference" if shared else f"reference ({run.label})")
                        drawn.append((run.t, ref))
                    ax.plot(run.t, run.actual[:, idx], color=color, linewidth=1.0, label=run.label)
                elif what == "error":
                    ax.plot(run.t, run.error[:, idx], color=color, linewidth=1.0, label=run.label)
                else:
                    ax.plot(run.t, run.torque[:, idx], color=color, linewidth=1.0, label=run.label)
                _mark_events(ax, run.events, color=color)
            if what == "torque":
                lims = {run.limits[run.joints.index(name)] for run in runs
                        if name in run.joints and run.joints.index(name) < len(run.limits)}
                for lim in sorted(x for x in lims if x is not None):
                    _limit_lines(ax, lim)
                _time_axis(ax, f"{name} torque", "torque [N·m]")
            else:
                u = _unit(unit)
                kind = _value_name(unit)
                if what == "position":
                    _time_axis(ax, f"{name} {kind}", f"{kind} [{u}]")
                else:
                    ax.axhline(0.0, color="0.5", linewidth=0.6, label="_zero")
                    _time_axis(ax, f"{name} error", f"error [{u}]")
            ax.legend(loc="upper right", fontsize=7)

    return draw, len(names)


def _compare_columns(runs: list[Run], what: str) -> list[tuple[str, str]]:
    """Joint (or tracked-axis) names in first-seen order across runs."""
    seen: list[tuple[str, str]] = []
    for run in runs:
        for a in ([(j, "nm") for j in run.joints] if what == "torque" else run.axes):
            if a[0] not in [s[0] for s in seen]:
                seen.append(a)
    return seen


def compare_figure(runs: list[Run], only: str | None = None):
    """The Figure of several runs on one time axis: position (or what the reference
    carries) with the reference, error and torque, one column per joint or axis."""
    spaces = sorted({r.space for r in runs})
    if len(spaces) > 1:
        raise PlotError(f"cannot plot runs in different reference spaces together ({', '.join(spaces)})")
    groups = []
    for what in ("position", "error", "torque"):
        draw, cols = _compare_draw(runs, what)
        groups.append((what, draw, 1, cols))
    title = " vs ".join(r.label for r in runs)
    return _compose(groups, title, only)


# -- writing ------------------------------------------------------------------

def destination(out: str | Path) -> tuple[Path, bool]:
    """(path, is_folder) for ``--plot OUT``; creates the folder (or the file's folder)."""
    p = Path(out)
    folder = p.suffix.lower() not in FILE_SUFFIXES
    if folder and p.suffix and not p.is_dir():
        raise PlotError(f"--plot {out}: expected a {', '.join(FILE_SUFFIXES)} file or a folder")
    if folder and p.exists() and not p.is_dir():
        raise PlotError(f"--plot {out}: exists and is not a folder")
    target = p if folder else p.parent
    try:
        target.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise PlotError(f"--plot {out}: cannot create the folder {target}: {e.strerror or e}") from None
    return p, folder


def prepare_output(out: str | Path) -> tuple[Path, bool]:
    """Check matplotlib and ``--plot OUT`` before any (slow) log is read: :func:`destination`."""
    _matplotlib()
    return destination(out)


def _save(fig, path: Path) -> Path:
    try:
        fig.savefig(path, dpi=100)
    except OSError as e:
        raise PlotError(f"--plot: cannot write {path}: {e.strerror or e}") from None
    return path


def _write(out, make, names: list[str], prefix: str) -> list[Path]:
    path, folder = prepare_output(out)
    if not folder:
        return [_save(make(None), path)]
    return [_save(make(name), path / f"{prefix}-{name}.png") for name in names]


def plot_run(log: Log, out: str | Path, window: str | None = None) -> list[Path]:
    """Write the figures of one log to ``out`` (a file, or a folder: one PNG per group)."""
    run = run_signals(log, window)
    groups = [(n, lambda fig, d=d: d(fig, run), r, c) for n, d, r, c in run_groups(run)]
    return _write(out, lambda only: _compose(groups, _title(run), only), [g[0] for g in groups], log.path.stem)


def plot_compare(runs: list[Run], out: str | Path) -> list[Path]:
    """Write the comparison of ``runs`` to ``out`` (a file, or a folder: one PNG per row)."""
    spaces = {r.space for r in runs}
    if len(spaces) > 1:
        raise PlotError(f"cannot plot runs in different reference spaces together ({', '.join(sorted(spaces))})")
    return _write(out, lambda only: compare_figure(runs, only), ["position", "error", "torque"], "compare")

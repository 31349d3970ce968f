"""``hil compare``: the metrics of several runs side by side (``analyze()``'s numbers)."""
from __future__ import annotations

import re
from pathlib import Path

from hil.analysis import Log, LogError, analyze_log, parse_window, read_log

#: the ``-<start time>[-i]`` that ``hil run`` (``claim_log_path``) adds to the config's name
START_TIME = re.compile(r"-\d{8}-\d{6}(-\d+)?$")


def run_label(log: Log, name: str | None = None) -> str:
    """``controller kind (name)``, the name by default the log's file stem."""
    return f"{log.config.get('controller', {}).get('kind', '?')} ({name or Path(log.path).stem})"


def run_labels(logs: list[Log]) -> list[str]:
    """Each log's :func:`run_label` with the name of its config, e.g. ``pid_mrac (fig11_pid_mrac)``
    for ``runs/fig11_pid_mrac-20261216-084216.mcap``: logs that share a config name keep their
    whole file stem, and a file given twice gets ``#2``."""
    names = [START_TIME.sub("", Path(log.path).stem) for log in logs]
    return _unique([run_label(log, name if names.count(name) == 1 else None) for log, name in zip(logs, names)])


def _unique(labels: list[str]) -> list[str]:
    out = []
    for label in labels:
        n, new = 1, label
        while new in out:
            n += 1
            new = f"{label} #{n}"
        out.append(new)
    return out


def row_of(label: str, m: dict) -> dict:
    """One run's row: analyze()'s ``joints`` and ``task_axes`` entries unchanged."""
    return {"label": label, "log": m["log"], "controller": m["controller"], "space": m["space"],
            "ticks": m["ticks"], "duration_s": m["duration_s"], "tolerance": m["tolerance"],
            "tolerance_unit": m["tolerance_unit"], "joints": m["joints"], "task_axes": m["task_axes"],
            "overruns": m["timing"]["overruns"], "recovered": m["recovered"]}


def load_runs(paths, window: str | None = None, tol: float | None = None) -> tuple[list[Log], list[dict]]:
    """Read every log once: (logs, rows) in the order given."""
    parse_window(window)  # a bad window before any (slow) read
    if tol is not None and not tol > 0:
        raise LogError(f"--tol: must be > 0, got {tol:g}")
    logs = [read_log(p) for p in paths]
    labels = run_labels(logs)
    return logs, [row_of(label, analyze_log(log, window, tol)) for label, log in zip(labels, logs)]


def compare(paths, window: str | None = None, tol: float | None = None) -> list[dict]:
    """The rows of ``hil compare --json``: one per log."""
    return load_runs(paths, window, tol)[1]


def _f(x, spec: str) -> str:
    width = int(spec.split(".")[0]) if spec[:1].isdigit() else 0
    return "-".rjust(width) if x is None else format(x, spec)


def format_table(rows: list[dict]) -> str:
    """One line per joint (or tracked axis) of each run."""
    width = max([len("run")] + [len(r["label"]) for r in rows]) + 2
    ctrl = max([len("controller")] + [len(r["controller"]) for r in rows]) + 2
    lines = [f"{'run':<{width}}{'controller':<{ctrl}}{'axis':<16}{'rms err':>10}{'max err':>10}{'final err':>11}"
             f"{'settle [s]':>11}  {'rms torque [N·m]':<24}{'overruns':>8}"]
    for r in rows:
        if r["task_axes"] is None:
            axes = [(a, "rad") for a in r["joints"]]
        else:
            axes = [(a, next(k for k in a if k.startswith("rms_error_"))[len("rms_error_"):]) for a in r["task_axes"]]
        for i in range(max(len(axes), len(r["joints"]))):
            first = i == 0
            head = f"{r['label'] if first else '':<{width}}{r['controller'] if first else '':<{ctrl}}"
            if i < len(axes):
                a, u = axes[i]
                err = (f"{a['name'] + ' [' + ('N' if u == 'n' else u) + ']':<16}{_f(a[f'rms_error_{u}'], '10.5f')}"
                       f"{_f(a[f'max_error_{u}'], '10.5f')}{_f(a[f'final_error_{u}'], '11.5f')}"
                       f"{_f(a['settling_time_s'], '11.3f')}")
            else:
                err = " " * 58
            j = r["joints"][i] if i < len(r["joints"]) else None
            tau = f"{j['name']} {_f(j['rms_torque_nm'], '.4f')}" if j else ""
            lines.append(f"{head}{err}  {tau:<24}{str(r['overruns']) if first else '':>8}")
    return "\n".join(lines)

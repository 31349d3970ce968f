"""Runs the paper scenarios (configs/paper/*.toml) and prints the settling-time table
of docs/controllers.md next to the paper's figures.

    python bench/paper_table.py
"""
from __future__ import annotations

import tempfile
from pathlib import Path

import numpy as np

from hil.analysis import analyze, read_log
from hil.config import load_config
from hil.runner import run

ROOT = Path(__file__).resolve().parents[1]
PAPER = {  # what the paper reports (section 3.2-3.3)
    "fig11_pid": "about 40 s", "fig11_mrac": "about 20 s", "fig11_pid_mrac": "about 10 s, overshoots first",
    "fig14_pid": "slowest", "fig14_mrac": "faster than PID", "fig14_pid_mrac": "fastest",
}


def main() -> None:
    print("| scenario | controller | paper | measured settling [s] (2% of the step) | overshoot [rad] | final error [rad] |")
    print("|---|---|---|---|---|---|")
    with tempfile.TemporaryDirectory() as tmp:
        for path in sorted((ROOT / "configs" / "paper").glob("*.toml")):
            cfg = load_config(path)
            log_path = run(cfg, Path(tmp) / f"{path.stem}.mcap").log_path
            m = analyze(log_path)
            q = read_log(log_path, topics=("/joint_state", "/reference")).topics
            over = np.max(q["/joint_state"]["position_rad"] - q["/reference"]["position_rad"], axis=0)
            settle = ", ".join("never" if j["settling_time_s"] is None else f"{j['settling_time_s']:.1f}"
                               for j in m["joints"])
            final = ", ".join(f"{j['final_error_rad']:+.4f}" for j in m["joints"])
            print(f"| `{path.name}` | {cfg.controller_kind} | {PAPER[path.stem]} | {settle} | "
                  f"{', '.join(f'{o:.3f}' for o in over)} | {final} |")


if __name__ == "__main__":
    main()

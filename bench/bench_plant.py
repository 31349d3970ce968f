"""Benchmark: the simulated plant's cost per lockstep tick, outside the loop.

    python bench/bench_plant.py                                  # two_link_sim.toml, arm6_pid_mrac.toml
    python bench/bench_plant.py configs/two_link_urdf.toml --ticks 5000

For each config it builds the plant as a run does (sim_plant.attach.build_plant, on
``inproc`` buses), puts its drivers in motor mode and times 3000 ticks twice:

* ``advance_to``: the integration alone, the drivers holding MIT kp/kd commands
  about the start pose (their torque depends on q and q' at every RK4 stage);
* ``step_to``: the whole lockstep service, with a host end sending one MIT command
  per joint per tick and draining the replies (receive, integrate, reply).

each with the plant's fast path (``PlantServer.fast_path``, the default) and
with the general numpy path it replaced. Figures are µs per tick: the fastest
100-tick chunk (what the machine can do) and the median chunk (what it did,
other processes included).
"""
from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import can
import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from firmware_bridge.protocols.mit import ENTER_MOTOR_MODE, MitCommand, pack_command  # noqa: E402
from hil.config import load_config  # noqa: E402
from sim_plant.attach import build_plant  # noqa: E402


def _plant(cfg, fast: bool, tag: str):
    dev = [can.Bus(interface="inproc", channel=f"{tag}-{k}") for k in range(len(cfg.buses))]
    host = [can.Bus(interface="inproc", channel=f"{tag}-{k}") for k in range(len(cfg.buses))]
    plant = build_plant(cfg, dev)
    plant.fast_path = fast
    return plant, dev, host


def _chunks(tick, ticks: int) -> list[float]:
    out = []
    for c in range(1, ticks + 1, 100):
        t0 = time.perf_counter()
        for k in range(c, min(c + 100, ticks + 1)):
            tick(k)
        out.append((time.perf_counter() - t0) / (min(c + 100, ticks + 1) - c) * 1e6)
    return out


def bench_advance(cfg, fast: bool, ticks: int) -> list[float]:
    plant, dev, host = _plant(cfg, fast, f"bench-plant-a-{fast}-{time.perf_counter_ns()}")
    for i, d in enumerate(plant.drivers):
        d.enabled, d.last_command_t, d.command_timeout_s = True, 0.0, 0.0
        d.cmd = MitCommand(float(plant.q[i]) + 0.2, 0.0, 20.0, 1.0, 0.3)
    dt = cfg.loop.period_s
    try:
        return _chunks(lambda k: plant.advance_to(k * dt), ticks)
    finally:
        for b in dev + host:
            b.shutdown()


def bench_step(cfg, fast: bool, ticks: int) -> list[float]:
    plant, dev, host = _plant(cfg, fast, f"bench-plant-s-{fast}-{time.perf_counter_ns()}")
    names = [b.name for b in cfg.buses]
    joints = [(names.index(j.bus), j.can_id, j.params.limits, float(plant.q[i])) for i, j in enumerate(cfg.joints)]
    for b, cid, _, _ in joints:
        host[b].send(can.Message(arbitration_id=cid, data=ENTER_MOTOR_MODE, is_extended_id=False))
    dt = cfg.loop.period_s
    plant.step_to(dt)
    spent = [0.0]

    def tick(k):
        for b, cid, lim, q0 in joints:
            host[b].send(can.Message(arbitration_id=cid, is_extended_id=False,
                                     data=pack_command(MitCommand(q0 + 0.2, 0.0, 20.0, 1.0, 0.3), lim)))
        t0 = time.perf_counter()
        plant.step_to((k + 1) * dt)
        spent[0] += time.perf_counter() - t0
        for h in host:
            while h.recv(0.0) is not None:
                pass

    out = []
    try:
        for c in range(1, ticks + 1, 100):
            spent[0] = 0.0
            n = min(c + 100, ticks + 1) - c
            for k in range(c, c + n):
                tick(k)
            out.append(spent[0] / n * 1e6)
        return out
    finally:
        for b in dev + host:
            b.shutdown()


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("configs", nargs="*", default=[str(ROOT / "configs" / "two_link_sim.toml"),
                                                  str(ROOT / "configs" / "arm6_pid_mrac.toml")])
    p.add_argument("--ticks", type=int, default=3000)
    args = p.parse_args()
    print("| config | what | path | best 100-tick chunk [us/tick] | median [us/tick] |")
    print("|---|---|---|---|---|")
    for path in args.configs:
        cfg = load_config(Path(path))
        for what, fn in (("advance_to", bench_advance), ("step_to", bench_step)):
            for fast in (True, False):
                ch = fn(cfg, fast, args.ticks)
                print(f"| `{Path(path).name}` | {what} | {'fast' if fast else 'numpy'} | {min(ch):.1f} | "
                      f"{np.median(ch):.1f} |", flush=True)


if __name__ == "__main__":
    main()

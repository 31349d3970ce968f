"""Benchmark: per-call cost of the URDF arm model (arm_model.urdf.UrdfArm).

    python bench/bench_urdf.py              # 20000 calls each
    python bench/bench_urdf.py --calls 5000

Times, one call at a time (time.perf_counter_ns around each call, states varying),
for configs/urdf/arm6.urdf (6 joints, 36 base parameters):

* regressor()          the adaptive laws' Y(q, q', q_r', q_r'') (with/without friction columns)
* SlotineLi.update()   the whole joint-space adaptive law of hil.controllers.slotine_li
                       (regressor, tau = Y a_hat - K_D S, V with H(q), a_hat step), built
                       as parse_config builds it: SlotineLi.parse on a [controller] table
                       and a ControllerContext(n, dt, torque_limits, model)
* MRAC.update(), PIDMRAC.update()  the hyperstability laws on the same arm, from
                       configs/arm6_mrac.toml / arm6_pid_mrac.toml (N_hat on the regressor
                       basis, 41 parameters; M_hat 21 entries)
* OperationalSpace.update()  the task-space law in its redundant form (3 task axes,
                       6 joints), from configs/arm6_operational_space.toml
* acceleration()       the plant's cost per RK4 stage (ABA plus friction)
* inertia_matrix()     (part of the law's V)

and, for scale, the closed-form TwoLink of configs/two_link_sim.toml. The issue's
target: the 6-DOF adaptive law under 100 us at p99. Figures depend on the machine;
an idle machine is needed for meaningful tails.
"""
from __future__ import annotations

import argparse
import gc
import math
import platform
import time
from pathlib import Path

import numpy as np

from arm_model import Link, TwoLink
from arm_model.urdf import UrdfArm
from hil.config import load_config
from hil.controllers import ControllerContext
from hil.controllers.slotine_li import SlotineLi
from hil.signals import JointState, Reference
from hil.table import Table

ROOT = Path(__file__).resolve().parents[1]
ARM6_JOINTS = ["base_yaw", "shoulder_pitch", "elbow_pitch", "wrist_roll", "wrist_pitch", "tool_roll"]


def timed(fn, args_list) -> np.ndarray:
    """Microseconds per call, one sample per call."""
    out = np.empty(len(args_list))
    for _ in range(200):  # warm-up
        fn(*args_list[0])
    gc.collect()
    gc.disable()
    try:
        clock = time.perf_counter_ns
        for k, args in enumerate(args_list):
            t0 = clock()
            fn(*args)
            out[k] = clock() - t0
    finally:
        gc.enable()
    return out / 1e3


def slotine_li(model, n: int, friction: bool) -> SlotineLi:
    names = model.parameter_names(friction)
    table = Table({"kind": "slotine_li", "lambda": [10.0] * n, "kd": [2.0] * n,
                   "gamma": [0.05] * len(names), "friction": friction}, "controller", "bench_urdf")
    limits = np.array([lim.effort_nm for lim in model.limits]) if hasattr(model, "limits") else np.full(n, 10.0)
    ctx = ControllerContext(n, 1e-3, limits, model)
    return SlotineLi(SlotineLi.parse(table, ctx), ctx)


def configured_law(name: str):
    """The controller of a shipped config, built as the runner builds it."""
    return load_config(ROOT / "configs" / f"{name}.toml").build_controller()


def cases(calls: int, seed: int = 1):
    rng = np.random.default_rng(seed)
    arm6 = UrdfArm.from_urdf(ROOT / "configs" / "urdf" / "arm6.urdf", ARM6_JOINTS, 9.81, task_axes="xyz")
    two = TwoLink([Link(1.0, 0.30, 0.15, 0.0, 0.0075, 0.05, 0.05),
                   Link(0.8, 0.25, 0.12, math.radians(5.0), 0.0042, 0.04, 0.04)], 9.81)
    for label, model in (("arm6 (UrdfArm, 6 joints)", arm6), ("two_link (TwoLink, closed form)", two)):
        n = model.n
        states = [tuple(rng.uniform(-2, 2, n) for _ in range(4)) for _ in range(calls)]
        yield label, "regressor()", timed(model.regressor, states)
        yield label, "regressor(friction=True)", timed(lambda q, v, r, a: model.regressor(q, v, r, a, True), states)
        for friction in (False, True):
            law = slotine_li(model, n, friction)
            zero = np.zeros(n)
            ticks = [(JointState(q, v, zero, zero.astype(int)), Reference(r, a, a)) for q, v, r, a in states]
            yield label, f"SlotineLi.update() friction={friction}", timed(law.update, ticks)
        if model is arm6:
            for config in ("arm6_mrac", "arm6_pid_mrac", "arm6_operational_space"):
                law = configured_law(config)
                if config.endswith("space"):  # near the config's posture, away from singularities
                    q0 = np.array([0.0, 0.5, 0.8, 0.0, 0.5, 0.0])
                    ticks = [(JointState(q0 + 0.2 * q / 2, 0.1 * v, zero, zero.astype(int)),
                              Reference(law.model.tip_position(q0 + 0.2 * r / 2), 0.05 * a[:3], 0.05 * a[3:]))
                             for q, v, r, a in states]
                else:
                    ticks = [(JointState(q, 0.1 * v, zero, zero.astype(int)), Reference(r, 0.1 * a, 0.1 * a))
                             for q, v, r, a in states]
                yield label, f"{type(law).__name__}.update() ({config}.toml)", timed(law.update, ticks)
        yield label, "acceleration()", timed(model.acceleration, [s[:3] for s in states])
        yield label, "inertia_matrix()", timed(model.inertia_matrix, [s[:1] for s in states])
        if model.task_dims:
            yield label, "jacobian()", timed(model.jacobian, [s[:1] for s in states])


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--calls", type=int, default=20000)
    args = ap.parse_args()
    print(f"{platform.python_implementation()} {platform.python_version()}, {platform.machine()}, "
          f"{args.calls} calls each\n")
    print("| model | call | p50 µs | p99 µs | p99.9 µs | max µs |")
    print("|---|---|---:|---:|---:|---:|")
    for label, call, us in cases(args.calls):
        p50, p99, p999 = np.percentile(us, [50, 99, 99.9])
        print(f"| {label} | {call} | {p50:.1f} | {p99:.1f} | {p999:.1f} | {us.max():.0f} |")


if __name__ == "__main__":
    main()

"""The paper's adaptive laws: Lyapunov monotonicity on a matched model, convergence, configs."""
import math

import numpy as np
import pytest

from hil.analysis import analyze, read_log
from hil.config import load_config
from hil.controllers import CONTROLLERS, ControllerContext
from hil.runner import run
from hil.signals import JointState
from hil.table import Table
from hil.trajectories import OneMinusCos
from sim_plant.dynamics import Link, OneLink, TwoLink

from conftest import CONFIGS


def _rk4(model, q, qd, tau, h):
    f = lambda q, qd: model.acceleration(q, qd, tau)
    k1q, k1v = qd, f(q, qd)
    k2q, k2v = qd + 0.5 * h * k1v, f(q + 0.5 * h * k1q, qd + 0.5 * h * k1v)
    k3q, k3v = qd + 0.5 * h * k2v, f(q + 0.5 * h * k2q, qd + 0.5 * h * k2v)
    k4q, k4v = qd + h * k3v, f(q + h * k3q, qd + h * k3v)
    return q + h / 6 * (k1q + 2 * k2q + 2 * k3q + k4q), qd + h / 6 * (k1v + 2 * k2v + 2 * k3v + k4v)


def _closed_loop_V(model, controller_keys, dt, T, traj):
    """Run the law on exact feedback (no bus, no quantisation) and return V per tick."""
    ctx = ControllerContext(model.n, dt, np.full(model.n, np.inf), model)
    cls = CONTROLLERS[controller_keys["kind"]]
    keys = {k: v for k, v in controller_keys.items() if k != "kind"}
    ctrl = cls(cls.parse(Table(keys, "controller", "test"), ctx), ctx)
    q, qd = traj.sample(0.0).q_d + 0.2, np.zeros(model.n)
    V = []
    for k in range(int(T / dt)):
        out = ctrl.update(JointState(q, qd, np.zeros(model.n), np.zeros(model.n)), traj.sample(k * dt))
        V.append(out.internals["V"])
        q, qd = _rk4(model, q, qd, out.tau, dt)
    return np.array(V)


def _assert_non_increasing_to_integration_tolerance(run_at):
    """V may rise within a tick only by discretisation (ZOH torque, Euler adaptation): any
    rise must be second order in dt, i.e. shrink about 4x when dt halves."""
    V1, V2 = run_at(2e-4), run_at(1e-4)
    assert V1[-1] < 0.5 * V1[0]  # it converges, so there is something to check
    rise1, rise2 = np.diff(V1).max(), np.diff(V2).max()
    if rise1 > 0:
        assert rise2 < rise1 / 3.0, (rise1, rise2)
        assert rise1 < 1e-5 * V1[0]
    return rise1, rise2


@pytest.mark.parametrize("gravity", [0.0, 9.81])
@pytest.mark.parametrize("friction", [False, True])
def test_slotine_li_V_is_non_increasing_on_a_matched_model(links, gravity, friction):
    viscous = 0.05 if friction else 0.0
    arm = TwoLink([Link(l.mass, l.length, l.com, l.com_angle_rad, l.inertia, viscous) for l in links], gravity)
    p = len(arm.parameter_names(friction))
    traj = OneMinusCos(np.array([-1.0, 0.3]), np.array([0.6, 0.8]), np.array([0.3, 0.5]))
    keys = {"kind": "slotine_li", "lambda": 5.0, "kd": [2.0, 1.0], "gamma": [0.05] * 4 + [5.0] * (p - 4),
            "a_hat0": 0.0, "friction": friction}
    _assert_non_increasing_to_integration_tolerance(lambda dt: _closed_loop_V(arm, keys, dt, 3.0, traj))


def test_one_link_slotine_li_matched_V(links):
    arm = OneLink([links[0]], 9.81)
    traj = OneMinusCos(np.array([-1.0]), np.array([0.7]), np.array([0.4]))
    keys = {"kind": "slotine_li", "lambda": 5.0, "kd": 1.0, "gamma": [0.05, 5.0, 5.0]}
    rise1, rise2 = _assert_non_increasing_to_integration_tolerance(lambda dt: _closed_loop_V(arm, keys, dt, 3.0, traj))
    assert rise1 > 0  # this case does rise within a tick, and the rise is O(dt^2)


def test_wrong_adaptation_sign_makes_V_grow(links):
    """The monitor can fail: with the adaptation law's sign flipped V grows."""
    from hil.controllers.slotine_li import SlotineLi, SlotineLiParams
    arm = TwoLink(links, 9.81)
    traj = OneMinusCos(np.array([-1.0, 0.3]), np.array([0.6, 0.8]), np.array([0.3, 0.5]))
    dt = 2e-4
    ctx = ControllerContext(2, dt, np.full(2, np.inf), arm)
    P = np.array([0.05] * 4 + [5.0] * 4)
    ctrl = SlotineLi(SlotineLiParams(np.full(2, 5.0), np.array([2.0, 1.0]), -P, np.zeros(8), False), ctx)
    q, qd, V = traj.sample(0).q_d + 0.2, np.zeros(2), []
    a = arm.parameters()
    for k in range(2000):
        out = ctrl.update(JointState(q, qd, np.zeros(2), np.zeros(2)), traj.sample(k * dt))
        S, a_tilde = out.internals["S"], out.internals["a_hat"] - a
        V.append(0.5 * S @ arm.inertia_matrix(q) @ S + 0.5 * a_tilde @ (a_tilde / P))  # eq. 15 with the true P
        q, qd = _rk4(arm, q, qd, out.tau, dt)
        if not np.isfinite(V[-1]) or V[-1] > 10 * V[0]:
            break  # diverged
    assert np.nanmax(np.diff(V)) > 1e-3 * V[0]


def test_slotine_li_through_the_bus_tracks_and_adapts_after_a_grasp(tmp_path):
    res = run(load_config(CONFIGS / "two_link_slotine_li.toml"), tmp_path / "sl.mcap")
    m = analyze(res.log_path)
    late = analyze(res.log_path, window="17:20")
    for j in late["joints"]:
        assert j["max_error_rad"] < 0.02  # tracking within 1.2° after the grasp
    assert m["lyapunov"]["V_final"] < m["lyapunov"]["V_initial"]
    first = analyze(res.log_path, window="0:3")
    before_grasp = analyze(res.log_path, window="7:10")
    for j0, j1 in zip(first["joints"], before_grasp["joints"]):
        assert j1["rms_error_rad"] < j0["rms_error_rad"]  # it learns: same motion, smaller error

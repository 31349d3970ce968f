"""The paper's adaptive laws: Lyapunov monotonicity on a matched model, convergence, configs."""
import math

import numpy as np
import pytest

from arm_model import Link, OneLink, TwoLink
from hil.analysis import analyze, read_log
from hil.config import load_config
from hil.controllers import CONTROLLERS, ControllerContext
from hil.runner import run
from hil.signals import JointState
from hil.table import Table
from hil.trajectories import OneMinusCos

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


def _assert_non_increasing_to_integration_tolerance(run_at, converged=0.5):
    """V may rise within a tick only by discretisation (ZOH torque, Euler adaptation): any
    rise must be second order in dt, i.e. shrink about 4x when dt halves."""
    V1, V2 = run_at(2e-4), run_at(1e-4)
    assert V1[-1] < converged * V1[0]  # it converges, so there is something to check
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
    from hil.controllers.adaptation import RobustAdaptation
    from hil.controllers.slotine_li import SlotineLi, SlotineLiParams
    arm = TwoLink(links, 9.81)
    traj = OneMinusCos(np.array([-1.0, 0.3]), np.array([0.6, 0.8]), np.array([0.3, 0.5]))
    dt = 2e-4
    ctx = ControllerContext(2, dt, np.full(2, np.inf), arm)
    P = np.array([0.05] * 4 + [5.0] * 4)
    off = RobustAdaptation(None, None, 0.0, 10.0, 0.0)
    ctrl = SlotineLi(SlotineLiParams(np.full(2, 5.0), np.array([2.0, 1.0]), -P, np.zeros(8), False, off), ctx)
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
    res = run(load_config(CONFIGS / "two_link_sim.toml"), tmp_path / "sl.mcap")
    m = analyze(res.log_path)
    late = analyze(res.log_path, window="17:20")
    for j in late["joints"]:
        assert j["max_error_rad"] < 0.02  # tracking within 1.2° after the grasp
    assert m["lyapunov"]["V_final"] < m["lyapunov"]["V_initial"]
    first = analyze(res.log_path, window="0:3")
    before_grasp = analyze(res.log_path, window="7:10")
    for j0, j1 in zip(first["joints"], before_grasp["joints"]):
        assert j1["rms_error_rad"] < j0["rms_error_rad"]  # it learns: same motion, smaller error


# -- hyperstability family -------------------------------------------------------------

PAPER = CONFIGS / "paper"


@pytest.mark.parametrize("config, overrides, message", [
    ("fig11_mrac.toml", ["controller.cv=0.01"], "need C_v F_v > C_p M: 0.01 x 20 = 0.2 is not above 1 x 1"),
    ("fig14_mrac.toml", ["controller.cv=0.1"], "not strictly positive real"),
    ("fig14_pid_mrac.toml", ["controller.fv=[20, 0.02]"], "not strictly positive real"),
])
def test_gains_that_break_spr_are_refused(config, overrides, message):
    from hil.config import ConfigError
    with pytest.raises(ConfigError) as err:
        load_config(PAPER / config, overrides)
    assert "controller.cv: gains make (C_v s + C_p)(M s^2 + F_v s + F_p)^-1 not strictly positive real" in str(err.value)
    assert message in str(err.value)


def test_spr_boundary_for_one_joint():
    from hil.controllers.mrac import spr_violation
    M = [np.array([[2.0]])]
    one = np.ones(1)
    assert spr_violation(one, 4.0 * one, 20 * one, 0.51 * one, M) is None  # C_v F_v = 2.04 > 2
    assert spr_violation(one, 4.0 * one, 20 * one, 0.49 * one, M) is not None


def _linear_model_response(gains, r, T, dt, x0=0.0, pid=False):
    """x'' = u with u = I-PD (MRAC) or PID (PID+MRAC) on r - x: the ideal closed loop."""
    kp, ki, kd = gains
    x, v, z, out = x0, 0.0, 0.0, []
    for _ in range(int(T / dt)):
        z += dt * (r - x)
        u = (kp * (r - x) + ki * z - kd * v) if pid else (ki * z - kp * x - kd * v)
        x, v = x + dt * v + 0.5 * dt * dt * u, v + dt * u
        out.append(x)
    return np.array(out)


@pytest.mark.parametrize("kind", ["mrac", "pid_mrac"])
def test_with_exact_estimates_the_arm_follows_the_linear_model(tmp_path, kind):
    """M_hat = M and N_hat = N from the start: e stays ~0 and x_p is the model's response.

    The driver's velocity range is narrowed to +-5 rad/s: the 12-bit velocity field reads
    -half a quantum at rest (-0.012 rad/s over +-50 rad/s), and the reference model
    x_m'' = u integrates that bias into e (seen: e = 0.076 rad after 8 s at +-50 rad/s)."""
    ideal = _linear_model_response((5.0, 1.0, 3.0), 1.0, 8.0, 1e-3, pid=kind == "pid_mrac")
    deviation = {}
    for start in ("exact", "zero"):
        over = ["loop.duration_s=8", f"controller.kind='{kind}'", "joints.0.v_max=5.0"]
        if start == "exact":
            over += ["controller.m_hat0=1.0", "controller.n_hat0=[9.81, 0.0]"]
        log = read_log(run(load_config(PAPER / "fig11_mrac.toml", over), tmp_path / f"{start}.mcap").log_path)
        q = log.topics["/joint_state"]["position_rad"][:, 0]
        deviation[start] = np.max(np.abs(q[1:] - ideal[:-1]))
        if start == "exact":
            assert np.max(np.abs(log.topics["/controller"]["e"])) < 0.01
    # within the settling tolerance (2% of the step) of the ideal closed loop ...
    assert deviation["exact"] < 0.02
    # ... which a run that must first learn M and N is not
    assert deviation["zero"] > 5 * deviation["exact"]


def test_paper_figure_11_mrac_and_pid_mrac(tmp_path):
    """Measured: MRAC settles in ~17 s without overshoot; PID+MRAC overshoots, then settles in ~10 s."""
    m = {}
    for kind in ("mrac", "pid_mrac"):
        path = run(load_config(PAPER / f"fig11_{kind}.toml", ["loop.duration_s=30"]), tmp_path / f"{kind}.mcap").log_path
        q = read_log(path).topics["/joint_state"]["position_rad"][:, 0]
        m[kind] = (analyze(path)["joints"][0]["settling_time_s"], q.max() - 1.0)
    assert 12.0 < m["mrac"][0] < 25.0 and m["mrac"][1] < 0.01
    assert 5.0 < m["pid_mrac"][0] < 15.0 and m["pid_mrac"][1] > 0.1
    assert m["pid_mrac"][0] < m["mrac"][0]


def test_the_regressor_basis_on_the_papers_two_joint_arm_settles_like_the_papers(tmp_path):
    """fig14_mrac.toml with N_hat on the model's regressor (the basis of arms with more joints)
    instead of eq. 51's lumped n12: measured settling 18.8 / 14.4 s (paper's basis) and
    18.7 / 14.0 s (regressor), final errors under 0.005 rad either way."""
    settle = {}
    for phi in ("paper", "regressor"):
        path = run(load_config(PAPER / "fig14_mrac.toml", ["loop.duration_s=25", f"controller.phi='{phi}'"]),
                   tmp_path / f"{phi}.mcap").log_path
        joints = analyze(path)["joints"]
        assert all(abs(j["final_error_rad"]) < 0.005 for j in joints), (phi, joints)
        settle[phi] = np.array([j["settling_time_s"] for j in joints])
        n_hat = read_log(path).topics["/controller"]["n_hat"]
        assert n_hat.shape[1] == (1 if phi == "paper" else 2)  # n12, or a3 and a4, the ones C(q, q') holds
    np.testing.assert_allclose(settle["regressor"], settle["paper"], rtol=0.1)


def test_paper_figure_11_pid_cannot_hold_this_plant(tmp_path):
    """K_p = 5 is below the gravity stiffness m g l sin(1 rad) = 8.25 N·m/rad at the target:
    linearised there, M s^3 + K_d s^2 + (K_p - m g l sin 1) s + K_i has a negative
    coefficient, so the set-point is unstable; the run never settles."""
    cfg = load_config(PAPER / "fig11_pid.toml", ["loop.duration_s=30"])
    link = cfg.plant.links[0]
    assert 5.0 - link.mass * 9.81 * link.com * math.sin(1.0) < 0
    m = analyze(run(cfg, tmp_path / "pid.mcap").log_path)
    assert m["joints"][0]["settling_time_s"] is None and m["joints"][0]["max_error_rad"] > 1.0


# -- operational space ----------------------------------------------------------------------

def test_operational_space_tracks_a_circle(tmp_path):
    res = run(load_config(CONFIGS / "two_link_operational_space.toml", ["loop.duration_s=8"]), tmp_path / "os.mcap")
    m = analyze(res.log_path, window="3:8")
    assert m["tolerance_unit"] == "m" and [a["name"] for a in m["task_axes"]] == ["x", "y"]
    for axis in m["task_axes"]:
        assert axis["max_error_m"] < 0.005  # within 5 mm on a 16 cm circle once adapted
    assert all(j["rms_error_rad"] is None for j in m["joints"])
    log = read_log(res.log_path)
    x = log.topics["/controller"]["x_m"]
    assert np.ptp(x[:, 0]) > 0.15 and np.ptp(x[:, 1]) > 0.15  # it really drew the circle


def test_operational_space_holds_at_a_singularity_without_nan(tmp_path):
    """A line out past the arm's reach stretches it straight: the law must hold, not divide by det J = 0."""
    over = ["loop.duration_s=4",
            "trajectory={kind='line', start_m=[0.28, -0.30], target_m=[0.45, -0.40], duration_s=1.5}",
            "controller.a_hat0=[0.1177, 0.0157, 0.0287, -0.0025, 3.826, 0.0, 0.938, -0.0821]"]
    res = run(load_config(CONFIGS / "two_link_operational_space.toml", over), tmp_path / "sing.mcap")
    m = analyze(res.log_path)
    kinds = [e["kind"] for e in m["events"]]
    assert "singularity" in kinds
    log = read_log(res.log_path)
    c, cmd = log.topics["/controller"], log.topics["/command"]
    assert np.all(np.isfinite(cmd["requested_nm"])) and np.all(np.isfinite(c["V"]))
    hold = c["holding"] > 0
    assert hold.any()
    first = np.argmax(hold)
    assert abs(c["det_J"][first]) < 0.05 * 0.30 * 0.25 + 1e-12
    # holding: the arm stays where the hold began instead of being driven further
    q = log.topics["/joint_state"]["position_rad"]
    assert hold[first:].all()  # the target stays out of reach: the hold is never left
    assert np.max(np.abs(q[-500:] - q[first])) < 0.05


def test_operational_space_V_is_non_increasing_on_a_matched_model(links):
    from hil.controllers.operational_space import OperationalSpace
    from hil.trajectories import Circle
    arm = TwoLink(links, 9.81)
    traj = Circle(np.array([0.20, -0.30]), 0.08, 0.25, 0.0)
    keys = {"lambda": 5.0, "kd": 20.0, "gamma": [0.05] * 4 + [5.0] * 4}

    def V_at(dt):
        ctx = ControllerContext(2, dt, np.full(2, np.inf), arm)
        ctrl = OperationalSpace(OperationalSpace.parse(Table(dict(keys), "controller", "t"), ctx), ctx)
        q, qd, V = np.array([-1.40, 1.40]), np.zeros(2), []
        for k in range(int(2.0 / dt)):
            out = ctrl.update(JointState(q, qd, np.zeros(2), np.zeros(2)), traj.sample(k * dt))
            assert not out.events
            V.append(out.internals["V"])
            q, qd = _rk4(arm, q, qd, out.tau, dt)
        return np.array(V)

    _assert_non_increasing_to_integration_tolerance(V_at, converged=0.95)


def _exact_run(model, keys, traj, dt, T, q0=None):
    ctx = ControllerContext(model.n, dt, np.full(model.n, np.inf), model)
    cls = CONTROLLERS["slotine_li"]
    ctrl = cls(cls.parse(Table(dict(keys), "controller", "test"), ctx), ctx)
    q = traj.sample(0.0).q_d.copy() if q0 is None else q0
    qd = traj.sample(0.0).qd_d.copy()
    err = []
    for k in range(int(T / dt)):
        ref = traj.sample(k * dt)
        out = ctrl.update(JointState(q, qd, np.zeros(model.n), np.zeros(model.n)), ref)
        err.append(q - ref.q_d)
        q, qd = _rk4(model, q, qd, out.tau, dt)
    return ctrl, np.array(err)


def test_estimates_converge_under_persistent_excitation(links):
    """Horizontal two-link, two incommensurate frequencies: a_hat -> a. (In the vertical plane the
    8 parameters converge far more slowly: a1 is still 27% off after 60 s on a similar motion.)"""
    from hil.trajectories import Sine
    arm = TwoLink(links, 0.0)
    traj = Sine(np.array([-1.0, 0.5]), np.array([0.9, 1.0]), np.array([0.37, 0.61]), np.array([0.0, 1.0]))
    gamma = [0.5, 0.2, 0.2, 0.2]
    a = arm.parameters()
    ctrl, err = _exact_run(arm, {"lambda": 5.0, "kd": 2.0, "gamma": gamma}, traj, 1e-3, 40.0)
    a_hat = ctrl.adaptation.a_hat
    assert np.linalg.norm(a_hat - a) < 0.01 * np.linalg.norm(a)  # from a_hat0 = 0 to within 1%
    assert np.max(np.abs(err[-2000:])) < 1e-3  # and the tracking error goes to zero with them


def test_tracking_error_goes_to_zero_on_a_matched_model(links):
    """Vertical two-link, a_hat0 = 0, a smooth trajectory: q~ -> 0 although a_hat need not converge."""
    arm = TwoLink(links, 9.81)
    traj = OneMinusCos(np.array([-1.0, 0.3]), np.array([0.6, 0.8]), np.array([0.3, 0.5]))
    keys = {"lambda": 5.0, "kd": [2.0, 1.0], "gamma": [0.05] * 4 + [5.0] * 4}
    _, err = _exact_run(arm, keys, traj, 1e-3, 30.0, q0=np.array([-0.8, 0.5]))
    windows = [np.max(np.abs(err[i:i + 3000])) for i in range(0, 30000, 3000)]
    assert all(b <= a for a, b in zip(windows, windows[1:]))  # every 3 s the worst error is smaller
    assert windows[-1] < 0.05 * windows[0]


def test_after_a_grasp_adaptive_recovers_and_same_gain_pd_does_not(tmp_path):
    """Same gains: PD K_P = K_D lambda, K_D = K_D, with gravity compensation from the
    (pre-grasp) model, against Slotine-Li whose estimates start at that model."""
    base = CONFIGS / "two_link_sim.toml"
    cfg = load_config(base)
    a = cfg.model.parameters()
    lam, kd = [10.0, 10.0], [4.0, 2.0]
    common = ["loop.duration_s=16", "plant.payload.mass=0.6", "plant.payload.at_s=4.0"]
    adaptive = run(load_config(base, common + [f"controller.a_hat0={a.tolist()}"]), tmp_path / "sl.mcap")
    pd = run(load_config(base, common + [
        f"controller={{kind='pd', kp=[{lam[0] * kd[0]}, {lam[1] * kd[1]}], kd={kd}, gravity_compensation=true}}"]),
        tmp_path / "pd.mcap")
    after = {name: analyze(r.log_path, window="4:6")["joints"] for name, r in (("sl", adaptive), ("pd", pd))}
    late = {name: analyze(r.log_path, window="13:16")["joints"] for name, r in (("sl", adaptive), ("pd", pd))}
    for j in range(2):
        assert late["sl"][j]["rms_error_rad"] < 0.5 * after["sl"][j]["rms_error_rad"]  # the adaptive one recovers
        assert late["pd"][j]["rms_error_rad"] > 0.8 * after["pd"][j]["rms_error_rad"]  # PD keeps its error
    assert late["sl"][0]["rms_error_rad"] < 0.3 * late["pd"][0]["rms_error_rad"]


def test_true_parameters_are_in_the_log(tmp_path):
    import orjson
    from mcap.reader import make_reader
    res = run(load_config(CONFIGS / "two_link_sim.toml", ["loop.duration_s=0.1"]), tmp_path / "t.mcap")
    with open(res.log_path, "rb") as f:
        meta = {m.name: m.metadata for m in make_reader(f).iter_metadata()}
    truth = meta["hil.true_parameters"]
    names = orjson.loads(truth["names"])
    assert names[:4] == ["a1", "a2", "a3", "a4"] and names[-2:] == ["D1", "D2"]
    cfg = load_config(CONFIGS / "two_link_sim.toml")
    assert np.allclose(orjson.loads(truth["a"]), cfg.model.parameters(True))
    assert np.allclose(orjson.loads(truth["a_with_payload"]), cfg.model.with_tip_mass(0.4).parameters(True))


def test_projection_and_sigma_modification(links):
    arm = TwoLink(links, 9.81)
    traj = OneMinusCos(np.array([-1.0, 0.3]), np.array([0.6, 0.8]), np.array([0.3, 0.5]))
    gamma = [0.05] * 4 + [5.0] * 4
    lo, hi = np.zeros(8) - 0.01, np.array([0.2, 0.05, 0.05, 0.01, 5.0, 0.5, 2.0, 0.2])
    ctrl, _ = _exact_run(arm, {"lambda": 5.0, "kd": [2.0, 1.0], "gamma": gamma, "a_min": lo.tolist(),
                               "a_max": hi.tolist()}, traj, 1e-3, 5.0)
    free, _ = _exact_run(arm, {"lambda": 5.0, "kd": [2.0, 1.0], "gamma": gamma}, traj, 1e-3, 5.0)
    assert np.all(ctrl.adaptation.a_hat >= lo) and np.all(ctrl.adaptation.a_hat <= hi)
    assert np.any(free.adaptation.a_hat < lo) or np.any(free.adaptation.a_hat > hi)  # the bounds did act
    leaky, _ = _exact_run(arm, {"lambda": 5.0, "kd": [2.0, 1.0], "gamma": gamma, "sigma": 5.0}, traj, 1e-3, 5.0)
    assert np.linalg.norm(leaky.adaptation.a_hat) < np.linalg.norm(free.adaptation.a_hat)  # pulled to a_hat0 = 0


def test_restart_boosts_adaptation_after_a_payload_event(links):
    from hil.controllers.adaptation import Adaptation, RobustAdaptation
    ad = Adaptation(np.ones(2), np.zeros(2), RobustAdaptation(None, None, 0.0, 10.0, 0.5), 0.01)
    ad.step(np.array([1.0, -1.0]))
    assert np.allclose(ad.a_hat, [-0.01, 0.01])
    ad.notify("payload_attach")
    for _ in range(50):  # 0.5 s at 10x the gain
        ad.step(np.array([1.0, -1.0]))
    assert np.allclose(ad.a_hat, [-0.01 - 50 * 0.1, 0.01 + 50 * 0.1])
    ad.step(np.array([1.0, -1.0]))  # back to the normal gain
    assert np.allclose(ad.a_hat, [-0.01 - 5.0 - 0.01, 0.01 + 5.0 + 0.01])

"""The controllers' and trajectories' leaner per-tick arithmetic (issue 12: x.dot(y) for x @ y,
products of constants taken once, M_hat by one gather) gives bit for bit what the code before
it gave: each law below is that code, run side by side with the controller's own update on
random feedback and references (signed zeros and q = q_d included), tick after tick. The laws
carry the hold on stale feedback (issue 13: no update from a reading that is old) written
plainly, and some ticks' feedback is stale."""
import copy

import numpy as np
import pytest

from hil.config import load_config
from hil.signals import JointState, Reference

from conftest import CONFIGS


# -- the laws as they were written before (the reference) -------------------------------------
def ref_adaptation_step(a, YtS):
    P = a.P * (a.robust.restart_gain if a.boost_ticks > 0 else 1.0)
    a.boost_ticks = max(0, a.boost_ticks - 1)
    a_dot = -P * (YtS + a.robust.sigma * (a.a_hat - a.a_hat0))
    a.a_hat = a.robust.project(a.a_hat + a.dt * a_dot)


def ref_slotine_li(c, state, ref):
    p, q, qd = c.p, state.q, state.qd
    q_tilde = q - ref.q_d
    q_tilde_dot = qd - ref.qd_d
    S = q_tilde_dot + p.lam * q_tilde
    q_r_dot = ref.qd_d - p.lam * q_tilde
    q_r_ddot = ref.qdd_d - p.lam * q_tilde_dot
    Y = c.model.regressor(q, qd, q_r_dot, q_r_ddot, p.friction)
    a_hat = c.adaptation.a_hat
    tau = Y @ a_hat - p.K_D * S
    a_tilde = a_hat - c.a
    V = 0.5 * S @ c.model.inertia_matrix(q) @ S + 0.5 * a_tilde @ (c.P_inv * a_tilde)
    stale = bool(np.any(state.age_ticks > 0))
    if not stale:
        ref_adaptation_step(c.adaptation, Y.T @ S)
    return tau, {"S": S, "a_hat": a_hat, "V": float(V), "frozen": float(stale)}


def ref_pd(c, state, ref):
    q_tilde = state.q - ref.q_d
    q_tilde_dot = state.qd - ref.qd_d
    g = c.model.gravity_torque(state.q) if c.model is not None else c._zero
    return -c.p.K_P * q_tilde - c.p.K_D * q_tilde_dot + g, {"tau_g": g}


def ref_pid(c, state, ref):
    p = c.p
    e = ref.q_d - state.q
    e_dot = ref.qd_d - state.qd
    candidate = np.clip(c.integral + e * c.dt, -c.integral_bound, c.integral_bound)
    tau = p.K_P * e + p.K_I * candidate + p.K_D * e_dot
    winding = (np.abs(tau) > c.limit) & (np.sign(e) == np.sign(tau))
    stale = state.age_ticks > 0
    c.integral = np.where(winding | stale, c.integral, candidate)
    tau_i = p.K_I * c.integral
    return p.K_P * e + tau_i + p.K_D * e_dot, {"integral_rad_s": c.integral, "tau_i": tau_i,
                                               "frozen": stale.astype(float)}


def ref_M_hat(c):
    M = np.zeros((c.n, c.n))
    M[c.iu] = c.m_hat
    return M + np.triu(M, 1).T


def ref_Phi(c, x_p, x_v):
    if c.p.phi == "regressor":
        return c.model.regressor(x_p, x_v, x_v, np.zeros(c.n), c.p.friction)[:, c.cols]
    cols = [c.model.gravity_regressor(x_p)[:, c.cols]]
    if c.n == 2:
        cols.append(np.array([[2.0 * x_v[0] * x_v[1] + x_v[1] ** 2], [-x_v[0] ** 2]]))
    return np.hstack(cols)


def ref_mrac(c, state, ref):
    p, x_p, x_v, dt = c.p, state.q, state.qd, c.dt
    if c.x_m is None:
        c.x_m, c.v_m = x_p.copy(), x_v.copy()
        c.z = c.bumpless_integral(x_p, x_v)
    stale = state.age_ticks > 0
    c.z = np.where(stale, c.z, c.z + dt * (ref.q_d - x_p))
    u = c.outer_loop(state, ref)
    e, e_dot = x_p - c.x_m, x_v - c.v_m
    y = p.C_p * e + p.C_v * e_dot
    Phi = ref_Phi(c, x_p, x_v)
    tau = ref_M_hat(c) @ u + Phi @ c.n_hat - p.F_p * e - p.F_v * e_dot
    out = {"x_m": c.x_m, "e": e, "y": y, "u": u, "m_hat": c.m_hat, "n_hat": c.n_hat, "frozen": stale.astype(float)}
    if not stale.any():
        yu = np.outer(y, u)
        c.m_hat = c.m_hat - dt * p.k_M * (yu + yu.T - np.diag(np.diag(yu)))[c.iu]
        c.n_hat = c.n_hat - dt * p.k_N * (Phi.T @ y)
    c.x_m = c.x_m + dt * c.v_m + 0.5 * dt * dt * u
    c.v_m = c.v_m + dt * u
    return tau, out


LAWS = {"slotine_li": ref_slotine_li, "pd": ref_pd, "pid": ref_pid, "mrac": ref_mrac, "pid_mrac": ref_mrac}


def _bits(x):
    x = np.asarray(x)
    return x.dtype.str, x.shape, x.tobytes()


def _draw(rng, n, around=None):
    x = rng.standard_normal(n) * rng.choice([1e-3, 1.0, 10.0])
    x[rng.random(n) < 0.15] = 0.0
    x[rng.random(n) < 0.15] = -0.0
    if around is not None:
        same = rng.random(n) < 0.2
        x[same] = around[same]  # q = q_d: a signed zero in q~
    return x


@pytest.mark.parametrize("config, extra", [
    ("two_link_sim.toml", []),
    ("two_link_sim.toml", ["controller.friction=true", "controller.gamma=0.05", "controller.sigma=0.1",
                           "controller.restart_s=0.05"]),
    ("two_link_pd.toml", []), ("paper/fig11_pid.toml", []), ("paper/fig11_mrac.toml", []),
    ("paper/fig11_pid_mrac.toml", []), ("arm6_mrac.toml", []), ("arm6_pid_mrac.toml", [])])
def test_controllers_match_their_laws_as_written_before(config, extra):
    cfg = load_config(CONFIGS / config, extra)
    mine = cfg.build_controller()
    theirs = copy.deepcopy(mine)
    law = LAWS[cfg.controller_kind]
    rng = np.random.default_rng(12)
    ages = np.random.default_rng(13)  # its own stream: the feedback drawn is what it was before
    n = len(cfg.joints)
    for k in range(300):
        q_d = _draw(rng, n)
        ref = Reference(q_d, _draw(rng, n), _draw(rng, n))
        age = ages.integers(0, 3, n) if ages.random() < 0.3 else np.zeros(n, dtype=np.int64)
        state = JointState(_draw(rng, n, q_d), _draw(rng, n, ref.qd_d), np.zeros(n), age)
        if k == 150:
            for c in (mine, theirs):
                c.notify("payload_attach")
        out = mine.update(state, ref)
        tau, internals = law(theirs, state, ref)
        assert _bits(out.tau) == _bits(tau), k
        assert out.internals.keys() == internals.keys()
        for name in internals:
            assert _bits(out.internals[name]) == _bits(internals[name]), (k, name)


@pytest.mark.parametrize("config", ["paper/fig11_mrac.toml", "arm6_mrac.toml"])
def test_m_hat_is_the_symmetric_matrix_as_before_even_for_signed_zeros_and_infinities(config):
    c = load_config(CONFIGS / config).build_controller()
    rng = np.random.default_rng(3)
    for _ in range(50):
        c.m_hat = rng.choice([0.0, -0.0, 1.5, -2.25, np.inf, -np.inf, np.nan], size=len(c.m_hat))
        assert _bits(c.M_hat()) == _bits(ref_M_hat(c))


@pytest.mark.parametrize("kind, keys", [
    ("one_minus_cos", "offset_rad=[0.1, -0.2], amplitude_rad=[0.6, 0.8], frequency_hz=[0.3, 0.5]"),
    ("sine", "offset_rad=[0.1, -0.2], amplitude_rad=[0.6, -0.8], frequency_hz=[0.3, 0.0], phase_rad=[0.0, 1.0]")])
def test_trajectories_sample_as_before(kind, keys):
    traj = load_config(CONFIGS / "two_link_sim.toml", [f"trajectory={{kind='{kind}', {keys}}}"]).trajectory
    A, w, offset = traj.A, traj.w, traj.offset
    for t in np.r_[0.0, -0.0, np.linspace(0.0, 30.0, 301), 1e6]:
        got = traj.sample(float(t))
        if kind == "one_minus_cos":
            wt = w * t
            want = (offset + A * (1.0 - np.cos(wt)), A * w * np.sin(wt), A * w**2 * np.cos(wt))
        else:
            arg = w * t + traj.phase
            want = (offset + A * np.sin(arg), A * w * np.cos(arg), -A * w**2 * np.sin(arg))
        assert [_bits(x) for x in (got.q_d, got.qd_d, got.qdd_d)] == [_bits(x) for x in want]

"""The safety layer's fast paths (issue 12) change nothing: on random limits and random
sequences of feedback and torques (near and on the limits, ties with clamp bounds, signed
zeros, NaN and Inf, stale and missed replies, encoder jumps, frozen readings, soft-limit
excursions) hil.safety gives every tick the verdict, message, torques, clamped flags,
events and internal state as the general path (the layer's code from before them, which
every tick with something off still takes); and a clean tick does take the fast paths."""
import copy
import dataclasses

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from hil.config import load_config
from hil.runner import safety_layer
from hil.safety import SafetyLayer, SafetyLimits
from hil.signals import JointState

from conftest import CONFIGS

INF = float("inf")
SPECIAL = [0.0, -0.0, INF, -INF, float("nan")]


def _bits(a):
    a = np.asarray(a)
    return a.dtype.str, a.shape, a.tobytes()


def _same_state(new: SafetyLayer, ref) -> None:
    for name in ("last", "_braking", "_since", "_frozen", "_tau_at_freeze", "overruns"):
        assert _bits(getattr(new, name)) == _bits(getattr(ref, name)), name
    assert (new._prev is None) == (ref._prev is None)
    if ref._prev is not None:
        assert [_bits(x) for x in new._prev] == [_bits(x) for x in ref._prev]
    assert new._any_braking == bool(ref._braking.any())


@st.composite
def limits(draw):
    n = draw(st.integers(1, 3))
    per = lambda *choices: np.array([draw(st.sampled_from(choices)) for _ in range(n)], dtype=float)  # noqa: E731
    spring = draw(st.booleans())
    return SafetyLimits(
        torque_nm=per(10.0, 2.0, 0.0),
        position_min_rad=per(-INF, -2.0), position_max_rad=per(INF, 2.0),
        soft_min_rad=per(-INF, -1.0), soft_max_rad=per(INF, 1.0),
        velocity_max_rad_s=per(INF, 5.0, 0.0),
        brake_damping_nm_s_rad=per(0.0, 1.0),
        max_stale_ticks=draw(st.sampled_from([1, 3, 50])),
        dt_s=draw(st.sampled_from([1e-3, 2e-3])),
        soft_start_s=draw(st.sampled_from([0.0, 0.0, 0.01])),
        torque_rate_limit_nm_s=draw(st.sampled_from([None, None, 2000.0, 0.0])),
        encoder_jump_rad=draw(st.sampled_from([INF, 0.25, 1e-3])),
        frozen_feedback_ticks=draw(st.sampled_from([0, 0, 1, 3])),
        encoder_jump_gap_s=draw(st.sampled_from([0.02, 0.0])),
        feedback_period_ticks=draw(st.sampled_from([None, np.full(n, 2)])),
        soft_k_position=per(0.0, 20.0) if spring else None,
        soft_k_velocity=per(0.0, 0.5) if spring else None)


def _value(draw, previous: float, bounds: list[float]) -> float:
    mode = draw(st.integers(0, 9))
    if mode <= 3:
        return previous  # unchanged: frozen feedback
    if mode <= 5:
        return previous + draw(st.floats(-0.01, 0.01))
    if mode == 6:
        return draw(st.sampled_from(bounds + SPECIAL))
    if mode == 7:
        return draw(st.sampled_from(bounds))  # exactly on a limit: a tie
    return draw(st.floats(-12.0, 12.0))


@settings(max_examples=400, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(lim=limits(), data=st.data())
def test_fast_paths_match_the_general_path(lim, data):
    n = len(lim.torque_nm)
    names = [f"j{i}" for i in range(n)]
    new, ref = SafetyLayer(names, lim), SafetyLayer(names, lim)
    ref._fast = False  # every tick through the general path
    q_bounds = [-2.0, 2.0, -1.0, 1.0, 1.0 - 0.02, -1.0 + 0.02]
    v_bounds = [5.0, -5.0, 0.0]
    tau_bounds = [10.0, -10.0, 2.0, -2.0, 0.0, -0.0, 2.0 + 1e-9]
    q, qd, tau = np.zeros(n), np.zeros(n), np.zeros(n)
    age = np.zeros(n, dtype=np.int64)
    t = 0.0
    for k in range(data.draw(st.integers(1, 25), label="ticks")):
        q = np.array([_value(data.draw, x, q_bounds) for x in q])
        qd = np.array([_value(data.draw, x, v_bounds) for x in qd])
        age = np.array([0 if data.draw(st.integers(0, 5)) else data.draw(st.integers(1, 60)) for _ in range(n)],
                       dtype=np.int64)
        faults = ("driver fault on joint j0: x",) if data.draw(st.integers(0, 30)) == 0 else ()
        state = JointState(q, qd, np.zeros(n), age, np.zeros(0), faults)
        assert new.check(state) == ref.check(state), k
        _same_state(new, ref)
        tau = np.array([_value(data.draw, x, tau_bounds) for x in tau])
        t = data.draw(st.sampled_from([t + lim.dt_s, t, round(t + 1.0)]))
        given_state = state if data.draw(st.integers(0, 5)) else None
        a, b = new.apply(tau, t, given_state), ref.apply(tau, t, given_state)
        assert _bits(a.tau_nm) == _bits(b.tau_nm), k
        assert _bits(a.clamped) == _bits(b.clamped), k
        assert a.non_finite == b.non_finite and a.events == b.events, k
        _same_state(new, ref)


def test_a_clean_tick_takes_the_fast_paths(monkeypatch):
    s = safety_layer(load_config(CONFIGS / "two_link_sim.toml"))
    assert s._fast
    q, qd = np.array([-1.5, 0.1]), np.array([0.2, -0.3])
    age = np.zeros(2, dtype=np.int64)
    assert s.check(JointState(q, qd, np.zeros(2), age)) is None  # the first reading: the full search
    s.apply(np.array([1.0, -1.0]), 0.0, JointState(q, qd, np.zeros(2), age))

    def full(*_):
        raise AssertionError("full path taken")
    for name in ("_find_problem", "_check_encoders", "_soft_bounds"):
        monkeypatch.setattr(s, name, full)
    for k in range(1, 5):
        q = q + qd * 1e-3
        state = JointState(q, qd, np.zeros(2), age)
        assert s.check(state) is None
        cmd = s.apply(np.array([1.0, -20.0]), k * 1e-3, state)
        assert cmd.tau_nm.tolist() == [1.0, -6.0] and cmd.clamped.tolist() == [False, True]


def test_the_arrays_handed_out_are_fresh_every_tick():
    """The logger keeps each tick's command arrays: the fast path must not reuse them."""
    s = SafetyLayer(["a", "b"], SafetyLimits.simple([5.0, 5.0], 50))
    first = s.apply(np.array([1.0, 2.0]), 1.0)
    kept = copy.deepcopy(first)
    second = s.apply(np.array([3.0, 9.0]), 1.0)
    assert first.tau_nm is not second.tau_nm and first.clamped is not second.clamped
    assert _bits(first.tau_nm) == _bits(kept.tau_nm) and _bits(first.clamped) == _bits(kept.clamped)


@pytest.mark.parametrize("odd", ["float32 limits", "a limit per joint missing"])
def test_limits_the_fast_paths_cannot_mirror_turn_them_off(odd):
    lim = SafetyLimits.simple([5.0, 5.0], 50)
    if odd == "float32 limits":  # numpy's float32 arithmetic is not the plain floats'
        lim = dataclasses.replace(lim, torque_nm=np.array([5.0, 5.0], dtype=np.float32))
    else:
        lim = dataclasses.replace(lim, velocity_max_rad_s=np.array([3.0]))
    assert not SafetyLayer(["a", "b"], lim)._fast

"""Adaptation on stale data (issue 13 item 10): a tick whose feedback is stale (a joint's reply
is missing, ``age_ticks > 0``) moves no estimate and no integrator, and says so in the
``frozen`` internal; the enable is resent to joints whose answer was lost at bring-up.

Lossy runs are deterministic: the simulated plant's fault injector is seeded (0), so a
lockstep run loses the same replies every time."""
import copy
import dataclasses
import functools

import numpy as np
import pytest

from firmware_bridge.link import JointLink
from firmware_bridge.protocols.base import Feedback
from hil.analysis import read_log
from hil.arm import ArmIO, DriverTimeout
from hil.config import load_config
from hil.controllers import CONTROLLERS
from hil.runner import run
from hil.signals import JointState

from conftest import CONFIGS

PAPER = CONFIGS / "paper"
MAIN = CONFIGS / "two_link_sim.toml"

# kind -> (config, overrides, the estimates and integrators the law keeps)
CASES = {
    "slotine_li": (MAIN, [], lambda c: {"a_hat": c.adaptation.a_hat}),
    "operational_space": (CONFIGS / "two_link_operational_space.toml", [], lambda c: {"a_hat": c.adaptation.a_hat}),
    # m_hat0 inside the projection [0, m_hat_max]: no update is clipped to no move
    "adaptive_force": (CONFIGS / "two_link_force.toml", ["controller.m_hat0=1.0"], lambda c: {"m_hat": c.law.m_hat}),
    "adaptive_hybrid": (CONFIGS / "two_link_hybrid.toml", ["controller.m_hat0=1.0"],
                        lambda c: {"a_hat": c.adaptation.a_hat, "m_hat": c.force_law.m_hat}),
    "mrac": (PAPER / "fig14_mrac.toml", [], lambda c: {"m_hat": c.m_hat, "n_hat": c.n_hat, "z": c.z}),
    "pid_mrac": (PAPER / "fig14_pid_mrac.toml", [], lambda c: {"m_hat": c.m_hat, "n_hat": c.n_hat, "z": c.z}),
    "pid": (PAPER / "fig14_pid.toml", [], lambda c: {"integral": c.integral}),
    "pd": (CONFIGS / "two_link_pd.toml", [], lambda c: {}),  # nothing to freeze
}
LEARNING = [k for k in CASES if k != "pd"]
PER_JOINT = ("mrac", "pid_mrac", "pid")  # integrals held joint by joint: ``frozen`` is one entry per joint
LYAPUNOV = ("slotine_li", "operational_space", "adaptive_force", "adaptive_hybrid")  # tau from a_hat before its step
NONE, BOTH, ELBOW = (), (0, 1), (1,)  # the joints whose replies a tick lacks
PLAN = [NONE] * 10 + [BOTH] * 10 + [NONE] * 10


def _bits(x) -> bytes:
    return np.asarray(x, dtype=float).tobytes()


def _run(kind: str, plan, seed: int = 5):
    """Feed the law of ``kind`` one tick per entry of ``plan`` (the joints whose replies are
    missing): a missing joint keeps its last reading and its age grows, as ArmIO hands it on;
    the others read new values near the config's start. Returns the law, each tick's state
    and output, and the estimates before the first tick and after each one."""
    path, over, estimates = CASES[kind]
    cfg = load_config(path, over)
    c = cfg.build_controller()
    rng = np.random.default_rng(seed)
    n, dt = len(cfg.joints), cfg.loop.period_s
    q0 = np.asarray(cfg.plant.q0_rad, dtype=float)
    q, qd, age = q0.copy(), np.zeros(n), np.zeros(n, dtype=np.int64)
    sensors = cfg.controller_context.force_sensors
    states, outs, snaps = [], [], [{k: np.copy(v) for k, v in estimates(c).items()}]
    for k, missing in enumerate(plan):
        fresh = np.ones(n, dtype=bool)
        fresh[list(missing)] = False
        q = np.where(fresh, q0 + 0.02 * rng.standard_normal(n), q)
        qd = np.where(fresh, 0.2 * rng.standard_normal(n), qd)
        age = np.where(fresh, 0, age + 1)
        # pressing on the surface (4..5 N along its normal), so the force laws adapt
        force = np.r_[(4.0 + rng.random()) * c.n, 0.0] if sensors else np.zeros(0)
        states.append(JointState(q.copy(), qd.copy(), np.zeros(n), age.copy(), force))
        outs.append(c.update(states[-1], cfg.trajectory.sample(k * dt)))
        snaps.append({k: np.copy(v) for k, v in estimates(c).items()})
    return c, states, outs, snaps


def _held(snaps, k) -> dict[str, bool]:
    """Per estimate: whether tick k left it as it was, to the bit."""
    return {name: _bits(snaps[k + 1][name]) == _bits(before) for name, before in snaps[k].items()}


def test_every_registered_law_is_covered():
    assert set(CASES) == set(CONTROLLERS)


@pytest.mark.parametrize("kind", LEARNING)
def test_no_estimate_moves_on_stale_ticks_and_every_one_moves_again_on_fresh_ones(kind):
    _, states, outs, snaps = _run(kind, PLAN)
    n = len(states[0].q)
    for k, missing in enumerate(PLAN):
        held, frozen = _held(snaps, k), outs[k].internals["frozen"]
        if missing:
            assert all(held.values()), (k, held)
            want = np.ones(n) if kind in PER_JOINT else 1.0
        else:
            # every estimate learns from a measured tick (but the first: MRAC's reference model
            # starts on the plant there, e = 0)
            assert k == 0 or not any(held.values()), (k, held)
            want = np.zeros(n) if kind in PER_JOINT else 0.0
        assert np.shape(frozen) == np.shape(want) and _bits(frozen) == _bits(want), (k, frozen)


@pytest.mark.parametrize("kind", PER_JOINT)
def test_per_joint_integrals_hold_only_on_the_stale_joint(kind):
    """The elbow stale, the shoulder fresh: the shoulder's integral runs on, the elbow's is held;
    the MRAC adaptation (eq. 55-57 couple the joints) is held whole, while its reference model
    x_m'' = u keeps running."""
    plan = [NONE] * 10 + [ELBOW] * 10 + [NONE] * 10
    _, _, outs, snaps = _run(kind, plan)
    integral = "integral" if kind == "pid" else "z"
    for k in range(10, 20):
        before, after = snaps[k][integral], snaps[k + 1][integral]
        assert after[0] != before[0] and _bits(after[1]) == _bits(before[1]), k
        if kind != "pid":
            assert _bits(snaps[k + 1]["m_hat"]) == _bits(snaps[k]["m_hat"])
            assert _bits(snaps[k + 1]["n_hat"]) == _bits(snaps[k]["n_hat"])
            assert _bits(outs[k + 1].internals["x_m"]) != _bits(outs[k].internals["x_m"])
        assert _bits(outs[k].internals["frozen"]) == _bits([0.0, 1.0])
    assert not any(_held(snaps, 20).values())  # both fresh again: everything moves


@pytest.mark.parametrize("kind", LYAPUNOV)
def test_a_stale_tick_commands_what_the_same_reading_would_if_fresh(kind):
    """The torque still comes from the last known state: only the update is skipped (these laws
    compute tau from the estimate before its step)."""
    c, states, _, _ = _run(kind, [NONE] * 10)
    stale = dataclasses.replace(states[-1], age_ticks=np.full(len(states[-1].q), 3))
    cfg = load_config(*CASES[kind][:2])
    ref = cfg.trajectory.sample(0.01)
    twin = copy.deepcopy(c)
    held, learnt = c.update(stale, ref), twin.update(states[-1], ref)
    assert held.tau.tobytes() == learnt.tau.tobytes()
    estimates = CASES[kind][2]
    assert any(_bits(a) != _bits(b) for a, b in zip(estimates(c).values(), estimates(twin).values()))


@pytest.mark.parametrize("kind", list(CASES))
def test_internals_keep_one_type_and_shape_fresh_or_stale(kind):
    """The log's schema is fixed at the first tick: every internal keeps its type and shape."""
    _, _, outs, _ = _run(kind, PLAN[5:15])  # fresh first, as a run's first tick is
    assert ("frozen" in CONTROLLERS[kind].internals) == (kind != "pd")

    def form(v):
        return isinstance(v, np.ndarray), np.shape(v), np.asarray(v).dtype

    for out in outs:
        assert out.internals.keys() == set(CONTROLLERS[kind].internals)
        assert {k: form(v) for k, v in out.internals.items()} == {k: form(v) for k, v in outs[0].internals.items()}


# -- closed loop: the main job with replies lost --------------------------------------------------

def test_main_job_a_hat_stands_still_exactly_on_the_stale_ticks_of_its_log(tmp_path):
    """30 % of every joint's replies lost from 0.5 s, and the elbow silent for 15 ticks at 1.5 s
    (inside the 20-tick stale limit).
    The logged a_hat of tick k is the one tick k's torque used (before its step), so a stale
    tick k shows as a_hat(k + 1) == a_hat(k); frozen is 1 exactly on the stale ticks."""
    over = ["loop.duration_s=2.5", "faults=[{kind='drop_replies', rate=0.3, start_s=0.5}, "
                                   "{kind='drop_replies', joint='elbow', start_s=1.5, duration_s=0.015}]"]
    log = read_log(run(load_config(MAIN, over), tmp_path / "lossy.mcap").log_path)
    c, age = log.topics["/controller"], log.topics["/joint_state"]["age_ticks"]
    stale = (age > 0).any(axis=1)
    assert len(stale) == 2500 and 1000 < stale.sum() < 1200 and age[:, 1].max() >= 15
    np.testing.assert_array_equal(c["frozen"], stale.astype(float))
    a_hat = c["a_hat"]
    same = (a_hat[1:] == a_hat[:-1]).all(axis=1)  # tick k's step left a_hat as it was
    assert same[stale[:-1]].all()
    assert not same[~stale[:-1]].any()  # and every measured tick moved it


# -- bring-up on a lossy bus --------------------------------------------------------------------

class _Link(JointLink):
    """A link whose joint k answers the ``answers_at[k]``-th enable it is sent (never, at 0)."""

    name = "fake"

    def __init__(self, answers_at):
        self.n_joints = len(answers_at)
        self.answers_at, self.sent = list(answers_at), [0] * self.n_joints
        self.calls, self._due = [], [False] * self.n_joints

    def enable(self, joints=None):
        joints = list(range(self.n_joints)) if joints is None else list(joints)
        self.calls.append(joints)
        for k in joints:
            self.sent[k] += 1
            self._due[k] |= self.sent[k] == self.answers_at[k]

    def poll(self):
        replies = [Feedback(0.1, 0.0, 0.0) if due else None for due in self._due]
        self._due = [False] * self.n_joints
        return replies, []

    def disable(self): pass
    def set_zero(self, joints=None): pass
    def command(self, torques_nm): pass
    def fault(self, joint, fb): return None
    def stop(self): return []


class _Clock:
    t = 0.0

    def settle(self, duration_s):
        self.t += duration_s


def test_enable_is_resent_every_10_ms_to_the_silent_joints_only():
    quick, lossy = _Link([1, 1]), _Link([1, 4])  # the second link's second joint: three answers lost
    arm, clock = ArmIO([quick, lossy], [(0, 0), (0, 1), (1, 0), (1, 1)], ["a", "b", "c", "d"]), _Clock()
    arm.enable(clock)
    assert quick.calls == [[0, 1]]
    assert lossy.calls == [[0, 1], [1], [1], [1]]
    assert clock.t == pytest.approx(0.032)  # the third retry at 30 ms, answered at the next poll
    assert (arm.age == -1).all()  # the enable answers are tick 0's feedback


def test_a_joint_that_never_answers_is_refused_after_the_timeout_with_its_retries_spent():
    link = _Link([1, 0])
    with pytest.raises(DriverTimeout, match=r"^no answer within 0\.5 s from joint\(s\) b$"):
        ArmIO([link], [(0, 0), (0, 1)], ["a", "b"]).enable(_Clock())
    assert link.calls[1:] == [[1]] * 49  # every 10 ms of the 0.5 s


def test_the_main_job_starts_and_completes_with_30_percent_of_replies_lost_from_the_start(tmp_path, monkeypatch):
    over = ["loop.duration_s=1", "faults=[{kind='drop_replies', rate=0.3, start_s=0.0}]"]
    res = run(load_config(MAIN, over), tmp_path / "lossy.mcap")
    assert res.loop.ticks == 1000 and res.loop.stop_reason == "completed"
    # the first enable's answer from the elbow is lost: without the retry this start is refused
    monkeypatch.setattr(ArmIO, "enable", functools.partialmethod(ArmIO.enable, retry_s=1.0))
    with pytest.raises(DriverTimeout, match=r"^no answer within 0\.5 s from joint\(s\) elbow$"):
        run(load_config(MAIN, over), tmp_path / "no_retry.mcap")


def test_a_serial_board_whose_first_states_are_lost_starts(tmp_path):
    """One STATE carries both joints of the HSP board: ENABLE goes again (to both) until one arrives."""
    over = ["plant.process=false", "loop.clock='lockstep'", "loop.duration_s=0.5",
            "faults=[{kind='drop_replies', joint='elbow', rate=0.3, start_s=0.0}]"]
    res = run(load_config(CONFIGS / "two_link_serial_process.toml", over), tmp_path / "board.mcap")
    assert res.loop.ticks == 500 and res.loop.stop_reason == "completed"


def test_a_joint_that_never_answers_is_refused_with_the_same_message(tmp_path):
    over = ["faults=[{kind='drop_replies', joint='elbow', start_s=0.0}]"]
    with pytest.raises(DriverTimeout, match=r"^no answer within 0\.5 s from joint\(s\) elbow$"):
        run(load_config(MAIN, over), tmp_path / "silent.mcap")


def test_a_reading_as_old_as_its_drivers_feedback_period_is_not_stale():
    """An ODrive's cyclic 2 ms feedback at 1 kHz is one tick old every other tick: that is its
    newest reading, so the law adapts on it (halving the adaptation would silently halve Γ),
    and holds only once a reading is as old as the period (a lost message)."""
    cfg = load_config(MAIN)
    ctx = dataclasses.replace(cfg.controller_context, feedback_period_ticks=np.array([2, 1]))
    c = CONTROLLERS["slotine_li"](cfg.controller_params, ctx)
    ref = cfg.trajectory.sample(0.0)
    q = np.asarray(cfg.plant.q0_rad, dtype=float) + 0.05
    frozen = []
    for age in ([0, 0], [1, 0], [2, 0], [0, 1]):
        before = c.adaptation.a_hat.copy()
        out = c.update(JointState(q, np.full(2, 0.3), np.zeros(2), np.array(age), np.zeros(0)), ref)
        frozen.append(out.internals["frozen"])
        assert np.array_equal(c.adaptation.a_hat, before) == bool(out.internals["frozen"])
    assert frozen == [0.0, 0.0, 1.0, 1.0]  # shoulder (period 2) stale at age 2; elbow (period 1) at age 1


def test_the_config_gives_each_joint_its_feedback_period():
    odrive = CONFIGS / "hardware" / "odrive_s1_joint.toml"
    assert load_config(odrive, ["loop.rate_hz=1000", "joints.0.feedback_period_ms=2"]).controller_context.feedback_period_ticks.tolist() == [2]
    assert load_config(odrive).controller_context.feedback_period_ticks.tolist() == [1]  # 1 ms at 500 Hz: every tick
    assert load_config(MAIN).controller_context.feedback_period_ticks.tolist() == [1, 1]

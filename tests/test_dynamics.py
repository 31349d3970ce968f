"""Plant physics: energy, Lagrangian identities, payload, one-link period."""
import math

import can
import numpy as np
import pytest

from arm_model import Link, OneLink, TwoLink
from firmware_bridge.protocols.mit import MOTOR_MODELS
from sim_plant.drivers.mit import SimMitDriver
from sim_plant.environment import Payload
from sim_plant.server import PlantServer


def _server(model, q0, qd0=None, max_step_s=5e-4, **kw):
    """A plant whose drivers were never enabled: zero torque."""
    bus = can.Bus(interface="virtual", channel=f"dyn-{id(model)}")
    drivers = [SimMitDriver(i + 1, MOTOR_MODELS["AK70-10"]) for i in range(model.n)]
    return PlantServer(model, drivers, bus, np.array(q0), None if qd0 is None else np.array(qd0), max_step_s, **kw), bus


def test_unforced_frictionless_two_link_conserves_energy(links):
    arm = TwoLink(links, 9.81)
    plant, bus = _server(arm, [0.3, -0.8], [1.5, -2.0])
    e0 = arm.energy(plant.q, plant.qd)
    drift = []
    for k in range(1, 10001):  # 10 s in 1 ms ticks, 2 RK4 substeps each
        plant.advance_to(k * 1e-3)
        drift.append(arm.energy(plant.q, plant.qd) - e0)
    bus.shutdown()
    scale = abs(e0) + arm.kinetic_energy(np.array([0.3, -0.8]), np.array([1.5, -2.0]))
    assert np.max(np.abs(drift)) < 1e-6 * scale
    assert np.ptp(plant.q) > 0  # it did move


def test_friction_only_removes_energy(links):
    lossy = [Link(l.mass, l.length, l.com, l.com_angle_rad, l.inertia, 0.05, 0.03) for l in links]
    arm = TwoLink(lossy, 9.81)
    plant, bus = _server(arm, [0.3, -0.8], [1.5, -2.0])
    energy = [arm.energy(plant.q, plant.qd)]
    for k in range(1, 3001):
        plant.advance_to(k * 1e-3)
        energy.append(arm.energy(plant.q, plant.qd))
    bus.shutdown()
    assert np.all(np.diff(energy) <= 1e-9)
    assert energy[-1] < energy[0] - 0.1


def test_inertia_symmetric_positive_definite_and_skew_identity(links, rng):
    arm = TwoLink(links, 9.81)
    for _ in range(50):
        q, qd = rng.uniform(-3, 3, 2), rng.uniform(-5, 5, 2)
        H = arm.inertia_matrix(q)
        assert np.allclose(H, H.T) and np.all(np.linalg.eigvalsh(H) > 0)
        h = 1e-6  # dH/dt = sum_i dH/dq_i q_i'
        Hdot = sum((arm.inertia_matrix(q + h * e) - arm.inertia_matrix(q - h * e)) / (2 * h) * qd[i]
                   for i, e in enumerate(np.eye(2)))
        N = Hdot - 2 * arm.coriolis_matrix(q, qd)
        assert np.allclose(N, -N.T, atol=1e-7)


def test_gravity_is_the_gradient_of_potential(links, rng):
    arm = TwoLink(links, 9.81)
    for _ in range(20):
        q = rng.uniform(-3, 3, 2)
        grad = [(arm.potential_energy(q + 1e-6 * e) - arm.potential_energy(q - 1e-6 * e)) / 2e-6 for e in np.eye(2)]
        assert np.allclose(arm.gravity_torque(q), grad, atol=1e-7)


def test_closed_form_acceleration_matches_matrix_form(rng):
    links = [Link(1.0, 0.3, 0.15, 0.1, 0.0075, 0.05, 0.03), Link(0.8, 0.25, 0.12, -0.2, 0.0042, 0.04, 0.02)]
    arm = TwoLink(links, 9.81)
    for _ in range(20):
        q, qd, tau = rng.uniform(-3, 3, 2), rng.uniform(-2, 2, 2), rng.uniform(-5, 5, 2)
        general = np.linalg.solve(arm.inertia_matrix(q), tau - arm.coriolis_matrix(q, qd) @ qd
                                  - arm.friction_torque(qd) - arm.gravity_torque(q))
        assert np.allclose(arm.acceleration(q, qd, tau), general)


def test_tip_payload_combines_mass_centre_and_inertia():
    link = Link(0.8, 0.25, 0.12, math.radians(30), 0.004)
    both = link.with_tip_mass(0.5)
    assert both.mass == pytest.approx(1.3)
    com_old = 0.12 * np.array([math.cos(math.radians(30)), math.sin(math.radians(30))])
    com_new = both.com * np.array([math.cos(both.com_angle_rad), math.sin(both.com_angle_rad)])
    assert np.allclose(com_new, (0.8 * com_old + 0.5 * np.array([0.25, 0.0])) / 1.3)
    # inertia about the joint axis is additive
    assert both.inertia + both.mass * both.com**2 == pytest.approx(0.004 + 0.8 * 0.12**2 + 0.5 * 0.25**2)


def test_payload_attaches_at_its_time_and_reports_it(links):
    events = []
    plant, bus = _server(TwoLink(links, 9.81), [-1.0, 0.5], payload=Payload(0.5, 0.25),
                         on_event=lambda t, kind, msg: events.append((t, kind)))
    plant.advance_to(0.2)
    assert plant.model.links[1].mass == pytest.approx(0.8)
    plant.advance_to(0.3)
    bus.shutdown()
    assert plant.model.links[1].mass == pytest.approx(1.3)
    assert events == [(0.25, "payload_attach")]


def test_payload_due_at_zero_attaches_at_once(links):
    events = []
    plant, bus = _server(TwoLink(links, 9.81), [-1.0, 0.5], payload=Payload(0.5, 0.0),
                         on_event=lambda t, kind, msg: events.append((t, kind)))
    plant.advance_to(0.001)
    bus.shutdown()
    assert plant.model.links[1].mass == pytest.approx(1.3) and events == [(0.0, "payload_attach")]


def test_pendulum_small_oscillation_period():
    link = Link(0.5, 0.4, 0.3, 0.0, 0.002)
    arm = OneLink([link], 9.81)
    plant, bus = _server(arm, [-math.pi / 2 + 0.01], max_step_s=1e-4)
    crossings, prev = [], plant.q[0] + math.pi / 2
    for k in range(1, 30001):
        plant.advance_to(k * 1e-4)
        x = plant.q[0] + math.pi / 2
        if prev < 0 <= x:
            crossings.append(plant.t)
        prev = x
    bus.shutdown()
    period = np.mean(np.diff(crossings))
    expected = 2 * math.pi * math.sqrt((0.002 + 0.5 * 0.3**2) / (0.5 * 9.81 * 0.3))
    assert period == pytest.approx(expected, rel=1e-4)


def test_feedback_delay_reports_an_older_state(links):
    """With feedback_delay_s = one period the reply at tick k carries the state at t_{k-1}."""
    from firmware_bridge.protocols.mit import MitDriver
    period = 1e-3
    seen = {}
    for delay in (0.0, period):
        arm = TwoLink(links, 9.81)
        plant_bus = can.Bus(interface="virtual", channel=f"delay-{delay}")
        host_bus = can.Bus(interface="virtual", channel=f"delay-{delay}")
        lim = MOTOR_MODELS["AK70-10"]
        plant = PlantServer(arm, [SimMitDriver(1, lim), SimMitDriver(2, lim)], plant_bus,
                            np.array([0.0, 0.0]), feedback_delay_s=delay)
        host = [MitDriver(1, lim), MitDriver(2, lim)]
        q = []
        for k in range(1, 200):
            for d in host:
                host_bus.send(d.command(0.0))
            plant.step_to(k * period)
            q.append([host[0].parse(host_bus.recv(0)).position_rad, host[1].parse(host_bus.recv(0)).position_rad])
        plant_bus.shutdown(), host_bus.shutdown()
        seen[delay] = np.array(q)
    assert np.abs(seen[0.0][-1, 0]) > 0.1  # the arm fell: the test sees motion
    assert np.allclose(seen[period][1:], seen[0.0][:-1], atol=2 * 25 / 65535)
    assert not np.allclose(seen[period][1:], seen[0.0][1:], atol=2 * 25 / 65535)


@pytest.mark.parametrize("gravity", [0.0, 9.81])
@pytest.mark.parametrize("friction", [False, True])
def test_regressor_identity(links, rng, gravity, friction):
    """Y(q, q', q_r', q_r'') a = H q_r'' + C(q, q') q_r' + g(q) [+ D q_r'] at random states."""
    lossy = [Link(l.mass, l.length, l.com, l.com_angle_rad, l.inertia, 0.05 * (i + 1), 0.0)
             for i, l in enumerate(links)]
    for arm in (TwoLink(lossy, gravity), OneLink(lossy[:1], gravity), TwoLink(lossy, gravity).with_tip_mass(0.4)):
        a = arm.parameters(friction)
        assert len(a) == len(arm.parameter_names(friction))
        for _ in range(20):
            q, qd, vr, ar = (rng.uniform(-3, 3, arm.n) for _ in range(4))
            Y = arm.regressor(q, qd, vr, ar, friction)
            want = arm.inertia_matrix(q) @ ar + arm.coriolis_matrix(q, qd) @ vr + arm.gravity_torque(q)
            if friction:
                want = want + arm.viscous * vr
            assert np.allclose(Y @ a, want, atol=1e-12)


def test_two_link_parameters_follow_slotine_li(links):
    arm = TwoLink(links, 0.0)
    l1, l2 = links
    delta_e = -l2.com_angle_rad  # measured clockwise from the link axis
    me, lce, Ie = l2.mass, l2.com, l2.inertia
    assert np.allclose(arm.parameters(), [
        l1.inertia + l1.mass * l1.com**2 + Ie + me * lce**2 + me * l1.length**2,
        Ie + me * lce**2, me * l1.length * lce * math.cos(delta_e), me * l1.length * lce * math.sin(delta_e)])


def test_jacobian_matches_kinematics(links, rng):
    arm = TwoLink(links, 9.81)
    for _ in range(10):
        q, qd = rng.uniform(-3, 3, 2), rng.uniform(-2, 2, 2)
        J = arm.jacobian(q)
        h = 1e-6
        numeric = np.column_stack([(arm.tip_position(q + h * e) - arm.tip_position(q - h * e)) / (2 * h)
                                   for e in np.eye(2)])
        assert np.allclose(J, numeric, atol=1e-8)
        Jdot = (arm.jacobian(q + h * qd) - arm.jacobian(q - h * qd)) / (2 * h)
        assert np.allclose(arm.jacobian_dot(q, qd), Jdot, atol=1e-7)
        assert np.linalg.det(J) == pytest.approx(links[0].length * links[1].length * math.sin(q[1]))

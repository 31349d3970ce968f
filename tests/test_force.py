"""Contact, the force sensor node on the bus, and the adaptive force and hybrid laws."""
import numpy as np
import pytest

from firmware_bridge.protocols.force_sensor import ForceSensor, pack_reading, unpack_reading
from hil.analysis import analyze, read_log
from hil.config import ConfigError, load_config
from hil.controllers.adaptive_force import ForceLaw, ForceLawParams
from hil.runner import run
from sim_plant.environment import Wall

from conftest import CONFIGS


def test_force_sensor_frames():
    assert pack_reading([1.5, -2.25, 0.0], 100.0, 7).hex().upper() == "0096FF1F00000007"
    assert pack_reading([400.0, 0.0, 0.0], 100.0, 256).hex().upper() == "7FFF000000000100"  # clamped: overload
    r = unpack_reading(bytes.fromhex("0096FF1F00000007"), 100.0)
    assert np.allclose(r.force_n, [1.5, -2.25, 0.0]) and (r.status, r.sequence) == (0, 7)
    assert unpack_reading(bytes(7), 100.0) is None
    s = ForceSensor(0x10, 0x110)
    assert s.request().arbitration_id == 0x10 and len(s.request().data) == 0


def test_wall_pushes_never_pulls_and_rubs_against_sliding():
    w = Wall(np.array([0.4, 0.0]), np.array([2.0, 0.0]), 5000.0, 10.0, 0.2)  # normal is normalised
    assert np.allclose(w.force_on_tip(np.array([0.39, 0.0]), np.zeros(2)), 0.0)  # not touching
    assert np.allclose(w.force_on_tip(np.array([0.401, 0.0]), np.zeros(2)), [-5.0, 0.0])  # k_e * 1 mm
    assert np.allclose(w.force_on_tip(np.array([0.401, 0.0]), np.array([0.1, 0.0])), [-6.0, 0.0])  # + damping
    assert np.allclose(w.force_on_tip(np.array([0.401, 0.0]), np.array([-1.0, 0.0])), 0.0)  # leaving: no pull
    F = w.force_on_tip(np.array([0.401, 0.0]), np.array([0.0, 0.5]))
    assert F[1] == pytest.approx(-0.2 * 5.0, rel=1e-6)  # mu f_n against the sliding


def _plant_with_wall(wall, q0, qd0):
    import can
    from arm_model import Link, TwoLink
    from firmware_bridge.protocols.mit import MOTOR_MODELS
    from sim_plant.drivers.mit import SimMitDriver
    from sim_plant.sensors import SimForceSensor
    from sim_plant.server import PlantServer
    arm = TwoLink([Link(1.0, 0.30, 0.15, 0.0, 0.0075), Link(0.8, 0.25, 0.12, 0.08, 0.0042)], 0.0)
    bus = can.Bus(interface="virtual", channel=f"wall-{id(wall)}", receive_own_messages=False)
    lim = MOTOR_MODELS["AK70-10"]
    plant = PlantServer(arm, [SimMitDriver(1, lim), SimMitDriver(2, lim)], bus, np.array(q0), np.array(qd0),
                        1e-4, walls=[wall], sensors=[SimForceSensor(0x10, 0x110)])
    return arm, plant, bus


def test_bouncing_off_a_lossless_wall_conserves_energy():
    """Kinetic energy plus the wall's spring energy 1/2 k_e d^2 is conserved: J^T F is the
    generalised force of the wall's potential."""
    wall = Wall(np.array([0.40, 0.0]), np.array([1.0, 0.0]), 5000.0)
    arm, plant, bus = _plant_with_wall(wall, [-0.5467, 1.5147], [0.6, -0.8])

    def energy():
        d = max(0.0, float((arm.tip_position(plant.q) - wall.point_m) @ wall.normal))
        return arm.energy(plant.q, plant.qd) + 0.5 * wall.stiffness_n_m * d * d

    e0, touched, drift = energy(), False, 0.0
    for k in range(1, 5001):
        plant.advance_to(k * 1e-4)
        touched |= plant.contact_force(plant.q, plant.qd)[0] != 0.0
        drift = max(drift, abs(energy() - e0))
    bus.shutdown()
    assert touched
    assert drift < 1e-5 * e0


def test_sensor_node_reports_the_contact_force_on_the_bus():
    import can
    wall = Wall(np.array([0.40, 0.0]), np.array([1.0, 0.0]), 5000.0, 0.0, 0.3)
    arm, plant, bus = _plant_with_wall(wall, [-0.6, 1.4], [0.0, 0.3])
    host = can.Bus(interface="virtual", channel=f"wall-{id(wall)}")
    sensor = ForceSensor(0x10, 0x110)
    host.send(sensor.request())
    plant.step_to(0.0)  # answer now, do not move
    reading = sensor.parse(host.recv(0.1))
    expected = -plant.contact_force(plant.q, plant.qd)  # what the tool applies to the pad
    host.shutdown(), bus.shutdown()
    assert expected[0] > 50.0 and expected[1] != 0.0  # pressing, and rubbing along the pad
    assert np.allclose(reading.force_n[:2], expected, atol=0.005)


def _force_law_V(dt, T=2.0):
    """The 1-D law on its own model m x'' + k_e x = f (x > 0 in contact)."""
    m, k_e = 0.8, 5000.0
    law = ForceLaw(ForceLawParams(80.0, 0.05, 5.0, 0.4, k_e, 0.0, 5.0), dt)  # m_hat0 = m / 2
    x, v, V = 0.5e-3, 0.0, []  # pressing 2.5 N where 5 N are wanted
    w = 2 * np.pi * 0.5
    for k in range(int(T / dt)):
        t = k * dt
        f_d, fd_d, fdd_d = 5 + (1 - np.cos(w * t)), w * np.sin(w * t), w * w * np.cos(w * t)
        f, S, m_hat, Vk = law.update(k_e * x, k_e * v, f_d, fd_d, fdd_d, m)
        V.append(Vk)
        # exact step of m x'' = f - k_e x over dt (linear, f held)
        wn = np.sqrt(k_e / m)
        xe = f / k_e
        c, s = np.cos(wn * dt), np.sin(wn * dt)
        x, v = xe + (x - xe) * c + v / wn * s, -(x - xe) * wn * s + v * c
    return np.array(V)


def test_force_law_V_is_non_increasing_on_its_model():
    V1, V2 = _force_law_V(1e-4), _force_law_V(5e-5)
    assert V1[-1] < 0.5 * V1[0]
    r1, r2 = np.diff(V1).max(), np.diff(V2).max()
    assert r1 <= 0 or (r2 < r1 / 3 and r1 < 1e-4 * V1[0]), (r1, r2)


def test_adaptive_force_tracks_a_time_varying_force(tmp_path):
    res = run(load_config(CONFIGS / "two_link_force.toml", ["loop.duration_s=6"]), tmp_path / "f.mcap")
    m = analyze(res.log_path, window="3:")
    (f,) = m["task_axes"]
    assert f["name"] == "f_n" and f["max_error_n"] < 0.5  # within 0.5 N of a 5..9 N reference
    c = read_log(res.log_path).topics["/controller"]
    assert 0.0 < c["m_hat"][-1] <= 5.0  # adapted from 0, inside the projection
    ref = read_log(res.log_path).topics["/reference"]["force_n"][:, 0]
    assert np.ptp(ref[3000:]) > 3.9  # the reference really varies


def test_adaptive_hybrid_slides_while_pressing(tmp_path):
    res = run(load_config(CONFIGS / "two_link_hybrid.toml"), tmp_path / "h.mcap")
    m = analyze(res.log_path, window="3:")
    s, f = m["task_axes"]
    assert s["max_error_m"] < 0.01 and f["max_error_n"] < 1.0  # within 1 cm and 1 N while sliding
    x = read_log(res.log_path).topics["/controller"]["x_m"]
    assert np.ptp(x[3000:, 1]) > 0.08  # it slid ~10 cm along the pad
    assert "singularity" not in [e["kind"] for e in m["events"]]


def test_force_controllers_need_a_force_sensor():
    with pytest.raises(ConfigError, match=r"controller.kind: adaptive_force needs a force sensor"):
        load_config(CONFIGS / "two_link_force.toml", ["sensors=[]"])
    with pytest.raises(ConfigError, match=r"trajectory.kind: 'circle' is a task-space trajectory but controller"):
        load_config(CONFIGS / "two_link_force.toml",
                    ["trajectory={kind='circle', center_m=[0.3, 0], radius_m=0.05, frequency_hz=0.2}"])


@pytest.mark.parametrize("config", ["two_link_force.toml", "two_link_hybrid.toml"])
def test_the_logged_m_hat_is_the_one_the_tick_used(tmp_path, config):
    """As a_hat: tick k logs the estimate its force command used, before that tick's step, so
    m_hat(k + 1) - m_hat(k) is tick k's step (the hybrid law logged it after, one tick early)."""
    from hil.signals import JointState
    cfg = load_config(CONFIGS / config, ["controller.m_hat0=1.0"])
    c = cfg.build_controller()
    q = np.asarray(cfg.plant.q0_rad, dtype=float)
    law = c.law if hasattr(c, "law") else c.force_law
    moved = 0
    for k in range(50):
        before = law.m_hat
        force = np.array([4.0 + 0.01 * k, 0.0, 0.0])  # pressing on the surface, so the law adapts
        out = c.update(JointState(q, np.zeros(2), np.zeros(2), np.zeros(2, dtype=np.int64), force),
                       cfg.trajectory.sample(k * cfg.loop.period_s))
        assert out.internals["m_hat"] == before
        moved += law.m_hat != before
    assert moved > 0

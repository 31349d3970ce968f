"""UrdfArm (arm_model.urdf): Pinocchio dynamics of configs/urdf/*.urdf."""
import math
import tomllib
from pathlib import Path

import numpy as np
import pytest

pin = pytest.importorskip("pinocchio")

from arm_model import Link, TwoLink  # noqa: E402
from arm_model.urdf import UrdfArm  # noqa: E402

CONFIGS = Path(__file__).resolve().parents[1] / "configs"
URDF = CONFIGS / "urdf"
ARM6_JOINTS = ["base_yaw", "shoulder_pitch", "elbow_pitch", "wrist_roll", "wrist_pitch", "tool_roll"]
TWO_LINK_JOINTS = ["shoulder", "elbow"]


def _arm6(**kw):
    kw.setdefault("task_axes", "xyz")
    return UrdfArm.from_urdf(URDF / "arm6.urdf", ARM6_JOINTS, 9.81, **kw)


def _two_link_urdf(**kw):
    return UrdfArm.from_urdf(URDF / "two_link.urdf", TWO_LINK_JOINTS, 9.81, task_axes="xz", **kw)


def _config_links():
    """[[plant.links]] of configs/two_link_sim.toml, the arm two_link.urdf describes."""
    raw = tomllib.loads((CONFIGS / "two_link_sim.toml").read_text())
    return [Link(t["mass"], t["length"], t["com"], math.radians(t.get("com_angle_deg", 0.0)), t.get("inertia", 0.0),
                 t.get("viscous", 0.0), t.get("coulomb", 0.0)) for t in raw["plant"]["links"]]


def _state(rng, n, q_scale=math.pi, v_scale=2.0):
    return rng.uniform(-q_scale, q_scale, n), rng.uniform(-v_scale, v_scale, n)


def _full_regressor(arm, q, v, a):
    """Pinocchio's own joint-torque regressor (config order = Pinocchio order for these URDFs)."""
    return pin.computeJointTorqueRegressor(arm.pinocchio_model, arm.pinocchio_model.createData(), q, v, a)


def _arm7(**kw):
    """A 7-DOF chain (tests/vectors/arm7.urdf): the same code on a redundant arm of a third shape."""
    kw.setdefault("task_axes", "xyz")
    return UrdfArm.from_urdf(Path(__file__).parent / "vectors" / "arm7.urdf", [f"joint{i}" for i in range(1, 8)],
                             9.81, **kw)


ARMS = {"arm6": _arm6, "two_link": _two_link_urdf, "arm7": _arm7}


# -- (a) the regressor identity ------------------------------------------------
@pytest.mark.parametrize("which", ARMS)
@pytest.mark.parametrize("friction", [False, True])
def test_regressor_matches_pinocchio_dynamics(which, friction, rng):
    arm = ARMS[which]()
    model, data = arm.pinocchio_model, arm.pinocchio_model.createData()
    a = arm.parameters(friction)
    assert len(a) == len(arm.parameter_names(friction))
    worst = 0.0
    for _ in range(100):
        q, qd = _state(rng, arm.n)
        qr_d, qr_dd = rng.uniform(-2, 2, arm.n), rng.uniform(-5, 5, arm.n)
        Y = arm.regressor(q, qd, qr_d, qr_dd, friction)
        assert Y.shape == (arm.n, len(a))
        H = pin.crba(model, data, q)
        H = np.triu(H) + np.triu(H, 1).T
        expected = H @ qr_dd + pin.computeCoriolisMatrix(model, data, q, qd) @ qr_d \
            + pin.computeGeneralizedGravity(model, data, q) + (arm.viscous * qr_d if friction else 0.0)
        worst = max(worst, np.max(np.abs(Y @ a - expected)))
        # q_r = q: the inverse dynamics themselves
        Y_id = arm.regressor(q, qd, qd, qr_dd, friction)
        rnea = pin.rnea(model, data, q, qd, qr_dd) + (arm.viscous * qd if friction else 0.0)
        assert np.allclose(Y_id @ a, rnea, rtol=1e-10, atol=1e-11)
    assert worst < 1e-11


@pytest.mark.parametrize("which", ARMS)
def test_gravity_regressor_and_wrong_parameters_are_detected(which, rng):
    arm = ARMS[which]()
    a = arm.parameters()
    for _ in range(20):
        q, qd = _state(rng, arm.n)
        assert np.allclose(arm.gravity_regressor(q) @ a, arm.gravity_torque(q), atol=1e-12)
        assert np.allclose(arm.gravity_regressor(q), arm.regressor(q, 0 * q, 0 * q, 0 * q), atol=1e-14)
    # the identity is not vacuous: perturbing any one base parameter changes the torque somewhere
    Ys = [arm.regressor(*(rng.uniform(-2, 2, arm.n) for _ in range(4))) for _ in range(30)]
    for k in range(len(a)):
        assert max(np.max(np.abs(Y[:, k])) for Y in Ys) > 1e-3, arm.parameter_names()[k]


# -- (b) the Christoffel property ---------------------------------------------
@pytest.mark.parametrize("which", ARMS)
def test_inertia_spd_and_Hdot_minus_2C_skew(which, rng):
    arm = ARMS[which]()
    h = 1e-6
    worst = 0.0
    for _ in range(30):
        q, qd = _state(rng, arm.n)
        H = arm.inertia_matrix(q)
        assert np.array_equal(H, H.T) and np.all(np.linalg.eigvalsh(H) > 0)
        Hdot = (arm.inertia_matrix(q + h * qd) - arm.inertia_matrix(q - h * qd)) / (2 * h)  # dH/dt along q'
        N = Hdot - 2 * arm.coriolis_matrix(q, qd)
        # relative to |H| |q'|, the size of H' and C (a non-Christoffel C is off by that much)
        worst = max(worst, np.max(np.abs(N + N.T)) / (np.max(np.abs(H)) * np.max(np.abs(qd))))
        # and C q' is the velocity term of the inverse dynamics
        assert np.allclose(arm.coriolis_matrix(q, qd) @ qd + arm.gravity_torque(q),
                           pin.rnea(arm.pinocchio_model, arm.pinocchio_model.createData(), q, qd, 0 * qd))
    assert worst < 1e-7


@pytest.mark.parametrize("which", ARMS)
def test_gravity_is_the_gradient_of_potential(which, rng):
    arm = ARMS[which]()
    for _ in range(20):
        q, _ = _state(rng, arm.n)
        grad = [(arm.potential_energy(q + 1e-6 * e) - arm.potential_energy(q - 1e-6 * e)) / 2e-6 for e in np.eye(arm.n)]
        assert np.allclose(arm.gravity_torque(q), grad, atol=1e-8)


# -- (c) base parameters ---------------------------------------------------------
@pytest.mark.parametrize("which", ARMS)
def test_base_parameters_are_a_minimal_exact_reparametrisation(which):
    arm = ARMS[which]()
    rng = np.random.default_rng(7)  # states independent of the identification's
    Ws, pi = [], arm.full_parameters()
    P = arm.base_parameters.projection
    a = arm.parameters()
    assert np.allclose(P @ pi, a)
    for _ in range(80):
        q, v, acc = rng.uniform(-math.pi, math.pi, arm.n), rng.standard_normal(arm.n), rng.standard_normal(arm.n)
        W = _full_regressor(arm, q, v, acc)
        Ws.append(W)
        Y_base = arm.regressor(q, v, v, acc)
        assert np.allclose(Y_base @ a, W @ pi, rtol=1e-12, atol=1e-12)
        assert np.allclose(Y_base @ P, W, rtol=1e-10, atol=1e-12)  # holds for every pi, not only this arm's
    W = np.vstack(Ws)
    s = np.linalg.svd(W, compute_uv=False)
    rank = int(np.sum(s > 1e-9 * s[0]))
    assert rank == len(a) == np.linalg.matrix_rank(np.vstack([arm.regressor(*rng.standard_normal((4, arm.n)))
                                                              for _ in range(80)]))
    assert len(set(arm.parameter_names())) == len(a)
    # the selection is clear-cut: kept columns are far from the span of the others, dropped ones inside it
    assert arm.base_parameters.kept_min_residual > 1e-3 and arm.base_parameters.dropped_max_residual < 1e-12


def test_base_parameter_counts_and_names():
    arm6, two = _arm6(), _two_link_urdf()
    assert len(arm6.parameters()) == 36  # a general 6R arm with gravity
    # the planar 2R arm: 6 base parameters (TwoLink's 8 hold a3 = l1 a7 / g, a4 = l1 a8 / g twice)
    assert two.parameter_names() == ["upper_arm.mx+", "upper_arm.mz", "upper_arm.Iyy+",
                                     "forearm.mx", "forearm.mz", "forearm.Iyy"]
    assert two.parameter_names(True)[-2:] == ["D.shoulder", "D.elbow"]
    assert two.base_parameter_expressions()[0] == "upper_arm.mx + 0.3*forearm.m"


def test_payload_keeps_the_columns_and_changes_the_parameters(rng):
    arm = _arm6()
    loaded = arm.with_tip_mass(1.0)
    assert loaded.parameter_names(True) == arm.parameter_names(True)
    assert np.array_equal(loaded.base_parameters.columns, arm.base_parameters.columns)
    assert not np.allclose(loaded.parameters(), arm.parameters())
    assert np.isclose(loaded.full_parameters()[-10] - arm.full_parameters()[-10], 1.0)  # the flange carries 1 kg
    model, data = loaded.pinocchio_model, loaded.pinocchio_model.createData()
    for _ in range(30):
        q, qd = _state(rng, arm.n)
        qr_d, qr_dd = rng.uniform(-2, 2, arm.n), rng.uniform(-5, 5, arm.n)
        Y = arm.regressor(q, qd, qr_d, qr_dd)  # the bare arm's regressor serves the loaded arm
        assert np.allclose(Y, loaded.regressor(q, qd, qr_d, qr_dd))
        assert np.allclose(Y @ loaded.parameters(), loaded.inertia_matrix(q) @ qr_dd
                           + loaded.coriolis_matrix(q, qd) @ qr_d + loaded.gravity_torque(q), atol=1e-11)
        assert np.allclose(pin.rnea(model, data, q, qd, qr_dd), loaded.regressor(q, qd, qd, qr_dd) @ loaded.parameters())
    # a static check of the payload's weight: with the arm stretched out horizontally it adds m g reach
    q = np.array([0.0, math.pi / 2, 0, 0, 0, 0])
    reach = arm.tip_position(q)[0]
    assert np.isclose(loaded.gravity_torque(q)[1] - arm.gravity_torque(q)[1], -9.81 * reach)


# -- (d) the same arm as TwoLink ---------------------------------------------------
def test_two_link_urdf_is_two_link_sim(rng):
    links = _config_links()
    ref = TwoLink(links, 9.81, 0.01)
    arm = _two_link_urdf()  # damping/friction from the URDF's <dynamics>, which mirror the config
    assert np.array_equal(arm.viscous, ref.viscous) and np.array_equal(arm.coulomb, ref.coulomb)
    for ref_m, arm_m in ((ref, arm), (ref.with_tip_mass(0.4), arm.with_tip_mass(0.4))):
        worst = {}
        for _ in range(200):
            q, qd = _state(rng, 2, v_scale=3.0)
            tau = rng.uniform(-8, 8, 2)
            qr_d, qr_dd = rng.uniform(-2, 2, 2), rng.uniform(-5, 5, 2)
            pairs = {
                "H": (ref_m.inertia_matrix(q), arm_m.inertia_matrix(q)),
                "C": (ref_m.coriolis_matrix(q, qd), arm_m.coriolis_matrix(q, qd)),
                "g": (ref_m.gravity_torque(q), arm_m.gravity_torque(q)),
                "U": (ref_m.potential_energy(q), arm_m.potential_energy(q)),
                "x": (ref_m.tip_position(q), arm_m.tip_position(q)),
                "J": (ref_m.jacobian(q), arm_m.jacobian(q)),
                "Jdot": (ref_m.jacobian_dot(q, qd), arm_m.jacobian_dot(q, qd)),
                "qdd": (ref_m.acceleration(q, qd, tau), arm_m.acceleration(q, qd, tau)),
                "Ya": (ref_m.regressor(q, qd, qr_d, qr_dd, True) @ ref_m.parameters(True),
                       arm_m.regressor(q, qd, qr_d, qr_dd, True) @ arm_m.parameters(True)),
            }
            for k, (r, u) in pairs.items():
                worst[k] = max(worst.get(k, 0.0), float(np.max(np.abs(np.asarray(r) - u))))
        assert max(worst.values()) < 1e-10, worst
    assert [lim.effort_nm for lim in arm.limits] == [12.0, 6.0]


def test_explicit_friction_overrides_the_urdf_and_joint_order_is_the_configs(rng):
    arm = _two_link_urdf(viscous=[0.1, 0.2], coulomb=0.0)
    assert np.array_equal(arm.viscous, [0.1, 0.2]) and np.array_equal(arm.coulomb, [0.0, 0.0])
    swapped = UrdfArm.from_urdf(URDF / "two_link.urdf", ["elbow", "shoulder"], 9.81, viscous=[0.2, 0.1],
                                coulomb=0.0, task_axes="xz")
    p = [1, 0]
    assert [lim.name for lim in swapped.limits] == ["elbow", "shoulder"]
    for _ in range(20):
        q, qd = _state(rng, 2)
        tau, qr_d, qr_dd = rng.uniform(-5, 5, 2), rng.uniform(-2, 2, 2), rng.uniform(-5, 5, 2)
        assert np.allclose(swapped.inertia_matrix(q[p]), arm.inertia_matrix(q)[np.ix_(p, p)])
        assert np.allclose(swapped.coriolis_matrix(q[p], qd[p]), arm.coriolis_matrix(q, qd)[np.ix_(p, p)])
        assert np.allclose(swapped.acceleration(q[p], qd[p], tau[p]), arm.acceleration(q, qd, tau)[p])
        assert np.allclose(swapped.jacobian(q[p]), arm.jacobian(q)[:, p])
        assert np.allclose(swapped.jacobian_dot(q[p], qd[p]), arm.jacobian_dot(q, qd)[:, p])
        assert np.allclose(swapped.regressor(q[p], qd[p], qr_d[p], qr_dd[p], True) @ swapped.parameters(True),
                           (arm.regressor(q, qd, qr_d, qr_dd, True) @ arm.parameters(True))[p])


# -- task space -----------------------------------------------------------------------
def test_arm6_jacobian_and_its_derivative_match_finite_differences(rng):
    arm = _arm6()
    assert arm.task_dims == 3 and arm.tip_frame == "tool0"
    h = 1e-6
    for _ in range(20):
        q, qd = _state(rng, 6)
        J = arm.jacobian(q)
        J_fd = np.column_stack([(arm.tip_position(q + h * e) - arm.tip_position(q - h * e)) / (2 * h)
                                for e in np.eye(6)])
        assert np.allclose(J, J_fd, atol=1e-8)
        Jdot_fd = (arm.jacobian(q + h * qd) - arm.jacobian(q - h * qd)) / (2 * h)
        assert np.allclose(arm.jacobian_dot(q, qd), Jdot_fd, atol=1e-7)
    assert np.allclose(arm.tip_position(np.zeros(6)), [0.0, 0.0, 0.08 + 0.07 + 0.60])  # candle pose
    assert _arm6(task_axes="xz").jacobian(q).shape == (2, 6)
    assert _arm6(task_axes=()).task_dims == 0


def test_arm6_limits_from_the_urdf():
    lim = {x.name: x for x in _arm6().limits}
    assert list(lim) == ARM6_JOINTS
    assert lim["shoulder_pitch"].lower_rad == -2.0 and lim["shoulder_pitch"].upper_rad == 2.0
    assert lim["elbow_pitch"].effort_nm == 8.0 and lim["base_yaw"].velocity_rad_s == 3.0
    assert all(1.5 <= x.effort_nm <= 15.0 and 2.5 <= x.velocity_rad_s <= 4.0 for x in lim.values())


# -- (e) energy ---------------------------------------------------------------------------
def test_unforced_frictionless_arm6_conserves_energy():
    """Falling freely, the light wrist whips up to ~300 rad/s; the energy error is RK4's
    own: it shrinks as h^4 (halving h divides it by about 16) and is tiny at the finer step."""
    arm = _arm6(viscous=0.0, coulomb=0.0)
    zero, f = np.zeros(6), arm.acceleration
    drifts = []
    for h in (2.5e-4, 1.25e-4):
        q, qd = np.array([0.3, 0.9, -1.2, 0.5, 0.8, -0.4]), np.array([1.0, -0.8, 1.5, 2.0, -1.5, 2.5])
        e0 = arm.energy(q, qd)
        scale = arm.kinetic_energy(q, qd) + abs(arm.potential_energy(q))
        worst, path = 0.0, [q.copy()]
        for _ in range(int(round(1.5 / h))):
            k1q, k1v = qd, f(q, qd, zero)
            k2q, k2v = qd + 0.5 * h * k1v, f(q + 0.5 * h * k1q, qd + 0.5 * h * k1v, zero)
            k3q, k3v = qd + 0.5 * h * k2v, f(q + 0.5 * h * k2q, qd + 0.5 * h * k2v, zero)
            k4q, k4v = qd + h * k3v, f(q + h * k3q, qd + h * k3v, zero)
            q = q + h / 6 * (k1q + 2 * k2q + 2 * k3q + k4q)
            qd = qd + h / 6 * (k1v + 2 * k2v + 2 * k3v + k4v)
            worst = max(worst, abs(arm.energy(q, qd) - e0))
            path.append(q.copy())
        assert np.ptp(np.array(path), axis=0).min() > 0.1  # every joint moved
        drifts.append(worst / scale)
    assert drifts[0] / drifts[1] > 10, drifts  # fourth order: 16 in the limit
    assert drifts[1] < 1e-6, drifts


def test_friction_only_removes_energy():
    arm = _arm6()  # the URDF's damping and friction
    q, qd = np.array([0.3, 0.9, -1.2, 0.5, 0.8, -0.4]), np.array([1.0, -0.8, 1.5, 2.0, -1.5, 2.5])
    h, energy = 2.5e-4, [arm.energy(q, qd)]
    for _ in range(2000):
        k1q, k1v = qd, arm.acceleration(q, qd, np.zeros(6))
        k2q, k2v = qd + 0.5 * h * k1v, arm.acceleration(q + 0.5 * h * k1q, qd + 0.5 * h * k1v, np.zeros(6))
        k3q, k3v = qd + 0.5 * h * k2v, arm.acceleration(q + 0.5 * h * k2q, qd + 0.5 * h * k2v, np.zeros(6))
        k4q, k4v = qd + h * k3v, arm.acceleration(q + h * k3q, qd + h * k3v, np.zeros(6))
        q, qd = q + h / 6 * (k1q + 2 * k2q + 2 * k3q + k4q), qd + h / 6 * (k1v + 2 * k2v + 2 * k3v + k4v)
        energy.append(arm.energy(q, qd))
    assert np.all(np.diff(energy) <= 1e-9) and energy[-1] < energy[0] - 0.05


# -- (f) errors ---------------------------------------------------------------------------
def test_missing_urdf_file(tmp_path):
    path = tmp_path / "nope.urdf"
    with pytest.raises(ValueError, match=r"nope\.urdf: URDF file not found"):
        UrdfArm.from_urdf(path, ["a"])


def test_unreadable_urdf(tmp_path):
    path = tmp_path / "broken.urdf"
    path.write_text("<robot name='x'><link name='a'/><joint name='j' type='revolute'>")
    with pytest.raises(ValueError, match=r"broken\.urdf: cannot read the URDF") as e:
        UrdfArm.from_urdf(path, ["j"])
    assert "\n" not in str(e.value)


def test_joint_names_must_match_the_urdfs_actuated_joints():
    path = URDF / "arm6.urdf"
    with pytest.raises(ValueError, match=r"arm6\.urdf: joint 'wrist_yaw' is not an actuated joint of the URDF") as e:
        UrdfArm.from_urdf(path, ARM6_JOINTS[:5] + ["wrist_yaw"])
    assert "\n" not in str(e.value) and "tool_roll" in str(e.value)
    with pytest.raises(ValueError, match=r"arm6\.urdf: actuated joint 'tool_roll' of the URDF is not among"):
        UrdfArm.from_urdf(path, ARM6_JOINTS[:5])
    with pytest.raises(ValueError, match=r"joint 'tool0_joint' is not an actuated joint"):  # a fixed joint
        UrdfArm.from_urdf(path, ARM6_JOINTS[:5] + ["tool0_joint"])
    with pytest.raises(ValueError, match=r"joint 'elbow' is named twice"):
        UrdfArm.from_urdf(URDF / "two_link.urdf", ["elbow", "elbow"])


def test_tip_frame_and_axes_errors(tmp_path):
    with pytest.raises(ValueError, match=r"tip frame 'hand' is not a link or joint"):
        _arm6(tip_frame="hand")
    with pytest.raises(ValueError, match=r"task_axes must be distinct axes among x, y, z"):
        _arm6(task_axes="xw")
    bare = tmp_path / "bare.urdf"
    bare.write_text((URDF / "two_link.urdf").read_text().replace('"tip"', '"hand"'))
    arm = UrdfArm.from_urdf(bare, TWO_LINK_JOINTS)
    with pytest.raises(ValueError, match=r"no tip frame to attach a payload to"):
        arm.with_tip_mass(0.4)
    with pytest.raises(ValueError, match=r"task axes need a tip frame"):
        UrdfArm.from_urdf(bare, TWO_LINK_JOINTS, task_axes="xz")
    with pytest.raises(NotImplementedError):
        arm.jacobian(np.zeros(2))
    assert UrdfArm.from_urdf(bare, TWO_LINK_JOINTS, tip_frame="hand").with_tip_mass(0.4).payload_kg == 0.4

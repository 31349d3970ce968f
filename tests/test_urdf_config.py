"""URDF arms through the whole runtime: config, plant, safety limits, controllers, logs."""
import numpy as np
import pytest

from hil.analysis import analyze, read_log
from hil.config import ConfigError, load_config
from hil.runner import run, safety_layer

from conftest import CONFIGS

URDF_PD = CONFIGS / "two_link_urdf.toml"
ARM6 = CONFIGS / "arm6_sim.toml"
ARM6_LOCKSTEP = ["plant.process=false", "loop.clock=lockstep", "buses.0.interface=virtual", "buses.0.channel=u-arm",
                 "buses.1.interface=virtual", "buses.1.channel=u-wrist"]


def test_the_two_link_urdf_gives_the_closed_form_run(tmp_path):
    """two_link_urdf.toml is two_link_pd.toml with the arm from its URDF: the same log."""
    a = read_log(run(load_config(CONFIGS / "two_link_pd.toml", ["loop.duration_s=2"]), tmp_path / "c.mcap").log_path)
    b = read_log(run(load_config(URDF_PD, ["loop.duration_s=2"]), tmp_path / "u.mcap").log_path)
    np.testing.assert_allclose(b.topics["/joint_state"]["position_rad"], a.topics["/joint_state"]["position_rad"], atol=1e-9)
    np.testing.assert_allclose(b.topics["/command"]["torque_nm"], a.topics["/command"]["torque_nm"], atol=1e-9)


def test_slotine_li_on_the_urdf_arm_with_exact_estimates_matches_the_closed_form(tmp_path):
    """With gamma -> 0 and a_hat0 the true parameters, the law is the same computed
    torque in either parameterisation (6 base parameters vs the closed form's 8)."""
    runs = {}
    for name, path in (("closed", CONFIGS / "two_link_pd.toml"), ("urdf", URDF_PD)):
        cfg0 = load_config(path)
        a = cfg0.model.parameters().tolist()
        over = ["loop.duration_s=1.5", f"controller={{kind='slotine_li', lambda=[10.0, 10.0], kd=[4.0, 2.0], "
                f"gamma=1e-12, a_hat0={a}}}", "trajectory={kind='sine', amplitude_rad=[0.4, 0.5], "
                "frequency_hz=0.5, offset_rad=[-1.5708, 0.0]}"]
        runs[name] = read_log(run(load_config(path, over), tmp_path / f"{name}.mcap").log_path)
    assert runs["urdf"].topics["/controller"]["a_hat"].shape[1] == 6
    assert runs["closed"].topics["/controller"]["a_hat"].shape[1] == 8
    np.testing.assert_allclose(runs["urdf"].topics["/command"]["torque_nm"],
                               runs["closed"].topics["/command"]["torque_nm"], atol=1e-6)


def test_urdf_limits_feed_the_safety_layer():
    cfg = load_config(ARM6)
    s = safety_layer(cfg).lim
    assert s.position_min_rad.tolist() == [-3.05, -2.0, -2.5, -3.05, -2.0, -3.05]
    assert s.position_max_rad.tolist() == [3.05, 2.0, 2.5, 3.05, 2.0, 3.05]
    assert s.velocity_max_rad_s.tolist() == [3.0, 3.0, 3.0, 3.5, 3.5, 4.0]
    own = load_config(ARM6, ["joints.1.position_max_rad=1.2", "joints.1.velocity_max_rad_s=2.0"])
    assert safety_layer(own).lim.position_max_rad[1] == 1.2 and safety_layer(own).lim.velocity_max_rad_s[1] == 2.0
    with pytest.raises(ConfigError, match=r"joints\[2\]\.torque_limit: 9 N·m exceeds the effort limit 8 N·m of "
                                          r"joint 'elbow_pitch' in arm6\.urdf"):
        load_config(ARM6, ["joints.2.torque_limit=9.0"])


def _arm6_with_safety_controller(tmp_path, attrs: str):
    urdf = (CONFIGS / "urdf" / "arm6.urdf").read_text()
    elbow_limit = '<limit lower="-2.5" upper="2.5" velocity="3.0" effort="8.0"/>'
    assert urdf.count(elbow_limit) == 1
    (tmp_path / "arm6_sc.urdf").write_text(urdf.replace(elbow_limit, f"{elbow_limit}\n    <safety_controller {attrs}/>"))
    return [f"plant.urdf='{tmp_path / 'arm6_sc.urdf'}'"]


def test_the_urdfs_safety_controller_gives_the_soft_limits(tmp_path):
    """ROS's <safety_controller soft_lower_limit soft_upper_limit k_position k_velocity>: the
    soft limits and the spring-damper gains of ros_control's soft limits, unless the config sets its own."""
    over = _arm6_with_safety_controller(
        tmp_path, 'soft_lower_limit="-2.2" soft_upper_limit="2.1" k_position="20" k_velocity="1.5"')
    lim = safety_layer(load_config(ARM6, over)).lim
    assert (lim.soft_min_rad[2], lim.soft_max_rad[2]) == (-2.2, 2.1)
    assert (lim.soft_k_position[2], lim.soft_k_velocity[2]) == (20.0, 1.5)
    assert lim.soft_k_position[1] == 0.0 and lim.soft_max_rad[1] == lim.position_max_rad[1]  # the others: none
    own = safety_layer(load_config(ARM6, over + ["joints.2.soft_max_rad=1.9", "joints.2.soft_k_position=5.0",
                                                "joints.2.soft_k_velocity=0.5"])).lim
    assert (own.soft_min_rad[2], own.soft_max_rad[2]) == (-2.2, 1.9)
    assert (own.soft_k_position[2], own.soft_k_velocity[2]) == (5.0, 0.5)
    for attrs, problem in (('soft_lower_limit="low" k_velocity="1"', "needs numbers"),
                           ('k_position="20"', r"needs k_velocity \(the URDF specification requires it\)"),
                           ('k_position="-20" k_velocity="1"', "k_position and k_velocity must not be negative")):
        with pytest.raises(ConfigError, match=r"plant\.urdf: .*arm6_sc\.urdf: joint 'elbow_pitch': "
                                              r"<safety_controller>:? " + problem):
            load_config(ARM6, _arm6_with_safety_controller(tmp_path, attrs))
    # ROS URDFs often carry k_velocity = 40: too stiff for the elbow at 500 Hz, refused, saying where it came from
    with pytest.raises(ConfigError, match=r"joints\[2\]\.soft_k_velocity: 40 N·m·s/rad \(from arm6_sc\.urdf's "
                                          r"<safety_controller>\) is too stiff for 500 Hz: k_v dt = 0\.08 must stay "
                                          r"under half the joint's smallest inertia"):
        load_config(ARM6, _arm6_with_safety_controller(tmp_path, 'k_position="20" k_velocity="40"'))


def test_urdf_config_errors(tmp_path):
    with pytest.raises(ConfigError, match=r"plant\.urdf: .*nothing\.urdf: URDF file not found"):
        load_config(ARM6, ["plant.urdf='nothing.urdf'"])
    with pytest.raises(ConfigError, match=r"plant\.urdf: .*arm6\.urdf.*'wrist_yaw'"):
        load_config(ARM6, ["joints.5.name='wrist_yaw'"])
    with pytest.raises(ConfigError, match=r"plant\.links: unknown key"):
        load_config(ARM6, ["plant.links=[{mass=1.0, length=0.3, com=0.15}]"])


def test_arm6_tracks_and_recovers_from_its_payload(tmp_path):
    """The 6-DOF arm under Slotine-Li, lockstep in-process, 10 s with the 1 kg grasp at 5 s.
    Coulomb friction is not in the paper's law, so the light wrist keeps a few
    hundredths of a radian; the bounds below are what this config achieves."""
    res = run(load_config(ARM6, ARM6_LOCKSTEP), tmp_path / "arm6.mcap")
    assert res.loop.ticks == 5000
    m = analyze(res.log_path, window="6:10")  # after the grasp transient
    rms = {j["name"]: j["rms_error_rad"] for j in m["joints"]}
    assert max(rms["base_yaw"], rms["shoulder_pitch"], rms["elbow_pitch"]) < 0.02, rms  # measured 0.0105 (base)
    assert max(rms["wrist_roll"], rms["wrist_pitch"], rms["tool_roll"]) < 0.05, rms  # measured about 0.02-0.03
    log = read_log(res.log_path)
    assert [e["kind"] for e in log.events].count("payload_attach") == 1
    assert log.topics["/controller"]["a_hat"].shape[1] == 42  # 36 base + 6 viscous parameters


def test_operational_space_law_on_the_urdf_arm(tmp_path):
    """The task-space adaptive law (eq. 21-31) on two_link.urdf's x-z plane."""
    text = (CONFIGS / "two_link_operational_space.toml").read_text()
    text = text[:text.index("[[plant.links]]")] + text[text.index("[bus]"):]
    path = tmp_path / "os_urdf.toml"
    path.write_text(text.replace('model = "two_link"', f'model = "urdf"\nurdf = "{CONFIGS / "urdf" / "two_link.urdf"}"\n'
                                                       'task_axes = "xz"'))
    res = run(load_config(path, ["loop.duration_s=3", "controller.gamma=0.05", "controller.a_hat0=0.0"]),
              tmp_path / "os.mcap")
    m = analyze(res.log_path, window="1.5:3")
    assert m["space"] == "task" and all(a["rms_error_m"] < 0.01 for a in m["task_axes"]), m["task_axes"]


# -- MRAC and PID+MRAC on the 6-DOF arm ------------------------------------------------------

ARM6_MRAC, ARM6_PID_MRAC = CONFIGS / "arm6_mrac.toml", CONFIGS / "arm6_pid_mrac.toml"


def test_mrac_regressor_basis_is_N_exactly_at_the_nominal_parameters(rng):
    """N_hat = Phi(x_p, x_v) n_hat with n_hat0 = "model" is C(q, q') q' + g(q) + D q' (RNEA)."""
    import pinocchio as pin
    from hil.controllers.mrac import MRAC
    cfg = load_config(ARM6_MRAC)
    mrac, arm = cfg.build_controller(), cfg.model
    # 36 base + 6 viscous parameters, less the three inertias that enter H only as constants
    assert mrac.p.phi == "regressor" and len(mrac.n_hat) == 39
    assert not {"turret.Izz+", "upper_arm.Iyy+", "forearm.Iyy+"} & set(MRAC._phi_columns(arm, "regressor", True)[1])
    pm = arm.pinocchio_model
    for _ in range(5):
        q, v = rng.uniform(-1.5, 1.5, 6), rng.uniform(-2.0, 2.0, 6)
        N = pin.rnea(pm, pm.createData(), q, v, np.zeros(6)) + arm.viscous * v
        np.testing.assert_allclose(mrac.Phi(q, v) @ mrac.n_hat, N, rtol=1e-9, atol=1e-9)
    M_hat = mrac.M_hat()  # the workspace mean of H: symmetric positive definite
    assert np.array_equal(M_hat, M_hat.T) and np.linalg.eigvalsh(M_hat).min() > 0


def test_arm6_pid_mrac_tracks_and_its_adaptation_carries_the_payload(tmp_path):
    """Measured: rms 0.004-0.009 rad on shoulder and elbow, 0.014-0.025 on base and wrist
    (Coulomb friction is outside the law) after the 1 kg grasp; with the estimates frozen at
    the nominal model the same run leaves the arm's control after the grasp and is stopped."""
    res = run(load_config(ARM6_PID_MRAC), tmp_path / "pm.mcap")
    assert res.loop.ticks == 5000
    rms = {j["name"]: j["rms_error_rad"] for j in analyze(res.log_path, window="6:10")["joints"]}
    assert max(rms["shoulder_pitch"], rms["elbow_pitch"]) < 0.015, rms
    assert max(rms.values()) < 0.04, rms
    log = read_log(res.log_path)
    c = log.topics["/controller"]
    assert c["m_hat"].shape[1] == 21 and c["n_hat"].shape[1] == 39
    assert np.all(np.isfinite(log.topics["/command"]["torque_nm"]))
    frozen = ["controller.gamma_m=1e-12", "controller.gamma_n=1e-12"]
    from hil.safety import SafetyStop
    with pytest.raises(SafetyStop, match="beyond its velocity limit"):
        run(load_config(ARM6_PID_MRAC, frozen), tmp_path / "frozen.mcap")
    stops = [e["t_s"] for e in read_log(tmp_path / "frozen.mcap").events if e["kind"] == "safety_stop"]
    assert len(stops) == 1 and stops[0] > 5.0  # after the grasp, not before


def test_arm6_mrac_reaches_its_set_point_and_holds_the_payload(tmp_path):
    """The I-PD MRAC starts bumpless from q0 (not yanked toward q = 0) and settles;
    measured final errors 0.0002-0.014 rad 15 s after the grasp (the base is the slowest)."""
    res = run(load_config(ARM6_MRAC), tmp_path / "m.mcap")
    m = analyze(res.log_path)
    assert all(abs(j["final_error_rad"]) < 0.03 for j in m["joints"]), m["joints"]
    first = read_log(res.log_path).topics["/controller"]["u"][0]
    assert np.max(np.abs(first)) < 1.0  # rad/s²: K_I dt (r - x_p) only
    before = analyze(res.log_path, window="3:5")
    assert all(j["rms_error_rad"] < 0.015 for j in before["joints"]), before["joints"]


@pytest.mark.parametrize("overrides, message", [
    (["controller.phi='paper'"], r"controller\.phi: the paper's N basis \(eq\. 51\) is for one and two joints; "
                                  r"this arm has 6: use phi = \"regressor\""),
    (["controller.cp=20.0"], r"controller\.cv: gains make .* not strictly positive real: Re G\(jw\) is not positive "
                             r"definite at w = .* rad/s for M = "),
    (["controller.gamma_n=[0.1, 0.2]"], r"controller\.gamma_n: expected 39 values \(one per N parameter: "
                                        r"upper_arm\.mx, upper_arm\.mz\+, .*, D\.tool_roll\), got 2"),
    (["controller.m_hat0='cad'"], r"controller\.m_hat0: unknown value 'cad'; expected one of model"),
])
def test_arm6_mrac_config_errors(overrides, message):
    with pytest.raises(ConfigError, match=message):
        load_config(ARM6_MRAC, overrides)


def test_the_spr_check_covers_the_configured_payload():
    """C_p / C_v = 0.5 keeps F_v > (C_p / C_v) M for the bare arm but not with 1 kg at the tool."""
    cfg = load_config(ARM6_MRAC, ["controller.cp=0.5", "controller.payload_kg=0.0"])
    assert cfg.controller_params.C_p[0] == 0.5
    with pytest.raises(ConfigError, match=r"controller\.cv: gains make .* not strictly positive real"):
        load_config(ARM6_MRAC, ["controller.cp=0.5"])  # payload_kg defaults to [plant.payload] mass


def test_two_link_paper_basis_refuses_friction():
    with pytest.raises(ConfigError, match=r"controller\.friction: D x_v is carried by the regressor basis"):
        load_config(CONFIGS / "paper" / "fig14_mrac.toml", ["controller.friction=true"])


# -- the operational-space law on a redundant arm (6 joints, 3 task axes) -------------------

ARM6_OS = CONFIGS / "arm6_operational_space.toml"


def test_arm6_tool_traces_a_circle_in_space_and_carries_the_payload(tmp_path):
    """Measured: 1.5-3 mm rms on a 10 cm circle, before and after the 1 kg grasp."""
    res = run(load_config(ARM6_OS), tmp_path / "os6.mcap")
    for window in ("2:5", "6:10"):
        axes = analyze(res.log_path, window=window)["task_axes"]
        assert [a["name"] for a in axes] == ["x", "y", "z"]
        assert all(a["rms_error_m"] < 0.005 for a in axes), (window, axes)
    log = read_log(res.log_path)
    x, c = log.topics["/controller"]["x_m"], log.topics["/controller"]
    assert np.ptp(x[:, 0]) > 0.09 and np.ptp(x[:, 1]) > 0.09 and np.ptp(x[:, 2]) < 0.03  # a horizontal circle
    assert not c["holding"].any() and np.all(np.isfinite(log.topics["/command"]["torque_nm"]))
    assert c["a_hat"].shape[1] == 36


def test_redundancy_moves_the_self_motion_to_its_rest_posture_while_the_tool_holds_still(tmp_path):
    """tool_roll does not move tool0 (its Jacobian column is zero); the elbow can fold only as far
    as the shoulder and wrist can compensate: the posture goes to its rest within the null space."""
    cfg0 = load_config(ARM6_OS)
    q0 = np.array(cfg0.plant.q0_rad)
    x0 = cfg0.model.tip_position(q0)
    q_rest = q0 + np.array([0.0, 0.0, 0.15, 0.0, 0.0, 0.3])
    # without Coulomb friction: the law has no term for it, and the tool's 0.01 N·m against the
    # posture stiffness K_null lambda_null = 0.02 N·m/rad would leave a dead band of half a radian
    over = ["loop.duration_s=6", "plant.payload.at_s=100.0", "plant.coulomb=0.0", f"trajectory={{kind='point', target_m={x0.tolist()}}}",
            f"controller.q_rest_rad={q_rest.tolist()}"]
    log = read_log(run(load_config(ARM6_OS, over), tmp_path / "null.mcap").log_path)
    q = log.topics["/joint_state"]["position_rad"]
    x = log.topics["/controller"]["x_m"]
    assert abs(q[-1, 5] - q_rest[5]) < 0.02, q[-1]  # the pure null-space joint reached its rest
    # at rest q_r' = N nu = 0: the posture error has no null-space part left (the elbow's
    # share is what the tool's position allows), and the posture is nearer its rest than at the start
    J = cfg0.model.jacobian(q[-1])
    N = np.eye(6) - np.linalg.pinv(J) @ J
    assert np.linalg.norm(N @ (q[-1] - q_rest)) < 0.005, N @ (q[-1] - q_rest)
    assert np.linalg.norm(q[-1] - q_rest) < 0.5 * np.linalg.norm(q0 - q_rest)
    assert np.max(np.linalg.norm(x - x0, axis=1)) < 0.005  # while the tool stayed put


def _arm6_redundant_law(dt, **keys):
    from hil.controllers import ControllerContext
    from hil.controllers.operational_space import OperationalSpace
    from hil.table import Table
    from arm_model.urdf import UrdfArm
    arm = UrdfArm.from_urdf(CONFIGS / "urdf" / "arm6.urdf", load_config(ARM6_OS).joint_names, 9.81,
                            viscous=0.0, coulomb=0.0, task_axes="xyz")
    keys = {"lambda": 6.0, "kd": 20.0, "gamma": 0.001, "a_hat0": arm.parameters().tolist(),
            "null_kd": [1.5, 3.0, 1.5, 0.03, 0.05, 0.01], "null_lambda": 2.0} | keys
    ctx = ControllerContext(6, dt, np.full(6, np.inf), arm)
    return arm, OperationalSpace(OperationalSpace.parse(Table(keys, "controller", "t"), ctx), ctx)


def test_redundant_reference_acceleration_is_the_derivative_of_the_reference_velocity():
    """q_r'' (with J^+' and N') against a central difference of q_r' along a moving arm."""
    arm, law = _arm6_redundant_law(1e-3, q_rest_rad=[0.3, 0.2, 1.2, -0.4, 0.1, 0.5])
    q0, A, w = np.array([0.1, 0.5, 0.8, 0.2, 0.5, 0.1]), np.array([0.3, 0.2, 0.3, 0.5, 0.4, 0.6]), 1.7
    q, qd = (lambda t: q0 + A * np.sin(w * t)), (lambda t: A * w * np.cos(w * t))
    x_r_dot = lambda t: np.array([0.1 * np.cos(2 * t), 0.05 * np.sin(3 * t), -0.02 * t])
    x_r_ddot = lambda t: np.array([-0.2 * np.sin(2 * t), 0.15 * np.cos(3 * t), -0.02])

    def refs(t):
        J, J_dot = arm.jacobian(q(t)), arm.jacobian_dot(q(t), qd(t))
        return law._redundant_references(q(t), qd(t), J, J_dot, x_r_dot(t), x_r_ddot(t))

    h = 1e-5
    for t in (0.0, 0.4, 1.3):
        q_r_dot, q_r_ddot, N = refs(t)
        numeric = (refs(t + h)[0] - refs(t - h)[0]) / (2 * h)
        np.testing.assert_allclose(q_r_ddot, numeric, atol=1e-6 * max(1.0, np.abs(numeric).max()))
        J = arm.jacobian(q(t))
        np.testing.assert_allclose(J @ q_r_dot, x_r_dot(t), atol=1e-12)  # the task part is exact
        np.testing.assert_allclose(J @ N, 0.0, atol=1e-12)  # and the posture pull does not move the tip


def test_redundant_operational_space_V_is_non_increasing_on_a_matched_model():
    """V = 1/2 S_q^T H S_q + 1/2 a~^T P^-1 a~ with V' = -S^T K_D S - |N S_q|^2 (frictionless arm6)."""
    from test_adaptive import _assert_non_increasing_to_integration_tolerance, _rk4
    from hil.signals import JointState
    from hil.trajectories import Circle
    q_start = np.array([0.0, 0.5, 0.8, 0.0, 0.5, 0.0])
    a = _arm6_redundant_law(1e-3)[0].parameters()
    a_hat0, gamma = (0.9 * a).tolist(), np.maximum(2.0 * np.abs(a), 2e-5).tolist()

    def V_at(dt):
        # a rest posture off the start, so that the null-space pull (and its N') is exercised, and
        # a_hat0 10 % off, so that the adaptation's cancellation of S^T Y a~ is too
        arm, ctrl = _arm6_redundant_law(dt, q_rest_rad=[0.0, 0.45, 0.9, 0.1, 0.4, 0.3], a_hat0=a_hat0, gamma=gamma)
        traj = Circle(arm.tip_position(q_start) - [0.05, 0.0, 0.0], 0.05, 0.2, 0.0, (0, 1))
        q, qd, V = q_start.copy(), np.full(6, 0.2), []  # start off the reference: S_q != 0
        for k in range(int(0.6 / dt)):
            out = ctrl.update(JointState(q, qd, np.zeros(6), np.zeros(6)), traj.sample(k * dt))
            V.append(out.internals["V"])
            q, qd = _rk4(arm, q, qd, out.tau, dt)
        return np.array(V)

    _assert_non_increasing_to_integration_tolerance(V_at, converged=0.5)


@pytest.mark.parametrize("path, overrides, message", [
    (ARM6_OS, ["controller.null_kd=0.0"], r"controller\.null_kd: must be > 0"),
    (ARM6_OS, ["trajectory.plane='ab'"], r"trajectory\.plane: unknown value 'ab'; expected one of xy, xz, yz"),
    (CONFIGS / "two_link_operational_space.toml", ["controller.null_lambda=1.0"],
     r"controller\.null_lambda: only for a redundant arm \(more joints than task axes\); this one has 2 joints and 2"),
])
def test_redundant_operational_space_config_errors(path, overrides, message):
    with pytest.raises(ConfigError, match=message):
        load_config(path, overrides)


def test_operational_space_needs_the_null_space_damping_on_a_redundant_arm(tmp_path):
    text = ARM6_OS.read_text().replace("null_kd = ", "# null_kd = ")
    path = tmp_path / "no_null.toml"
    path.write_text(text.replace('urdf = "urdf/arm6.urdf"', f'urdf = "{CONFIGS / "urdf" / "arm6.urdf"}"'))
    with pytest.raises(ConfigError, match=r"controller\.null_kd: missing \(required\)"):
        load_config(path)


# -- a third shape: every adaptive law on a 7-DOF chain (tests/vectors/arm7.urdf) ----------

def _arm7_closed_loop(kind: str, keys: dict, T: float = 4.0, dt: float = 1e-3):
    """The law on exact feedback of the frictionless arm7 (no bus): tracking errors per tick."""
    from test_adaptive import _rk4
    from hil.controllers import CONTROLLERS, ControllerContext
    from hil.signals import JointState
    from hil.table import Table
    from hil.trajectories import Circle, OneMinusCos
    from arm_model.urdf import UrdfArm
    arm = UrdfArm.from_urdf(CONFIGS.parent / "tests" / "vectors" / "arm7.urdf", [f"joint{i}" for i in range(1, 8)],
                            9.81, viscous=0.0, coulomb=0.0, task_axes="xyz")
    q0 = np.array([0.0, 0.4, 0.0, -0.8, 0.0, 0.6, 0.0])
    ctx = ControllerContext(7, dt, np.full(7, np.inf), arm)
    cls = CONTROLLERS[kind]
    law = cls(cls.parse(Table({"kind": kind} | keys, "controller", "arm7"), ctx), ctx)
    if cls.space == "task":
        traj = Circle(arm.tip_position(q0) - [0.05, 0.0, 0.0], 0.05, 0.3, 0.0, (0, 1))
    else:
        traj = OneMinusCos(q0, np.full(7, 0.2), np.linspace(0.2, 0.4, 7))
    q, qd, err = q0.copy(), np.zeros(7), []
    for k in range(int(T / dt)):
        ref = traj.sample(k * dt)
        out = law.update(JointState(q, qd, np.zeros(7), np.zeros(7)), ref)
        assert np.all(np.isfinite(out.tau)) and not out.events
        if "e" in out.internals:  # MRAC: the plant against its reference model, e = x_p - x_m
            err.append(out.internals["e"])
        else:
            err.append((arm.tip_position(q) if cls.space == "task" else q) - ref.q_d)
        q, qd = _rk4(arm, q, qd, out.tau, dt)
    return arm, np.array(err)


def _arm7_keys(kind: str) -> dict:
    from arm_model.urdf import UrdfArm
    arm = UrdfArm.from_urdf(CONFIGS.parent / "tests" / "vectors" / "arm7.urdf", [f"joint{i}" for i in range(1, 8)],
                            9.81, viscous=0.0, coulomb=0.0)
    a = arm.parameters()
    gamma = np.maximum(2.0 * np.abs(a), 2e-5).tolist()
    if kind == "slotine_li":
        return {"lambda": 8.0, "kd": [3.0, 4.0, 1.5, 1.5, 0.2, 0.2, 0.05], "gamma": gamma, "a_hat0": (0.8 * a).tolist()}
    if kind == "operational_space":
        return {"lambda": 8.0, "kd": 30.0, "gamma": gamma, "a_hat0": (0.8 * a).tolist(),
                "null_kd": [3.0, 4.0, 1.5, 1.5, 0.2, 0.2, 0.05]}
    from hil.controllers.mrac import inertia_samples
    H_min = np.array(inertia_samples(arm)).diagonal(axis1=1, axis2=2).min(axis=0)
    F_v = 150.0 * H_min  # F_v dt / H_ii at most 0.15
    return {"kp": 100.0, "ki": 200.0, "kd": 20.0, "cp": 0.2, "cv": 1.0, "fv": F_v.tolist(),
            "fp": (25.0 * F_v).tolist(), "gamma_m": 0.01, "gamma_n": 0.01, "m_hat0": "model", "n_hat0": "model"}


@pytest.mark.parametrize("kind", ["slotine_li", "pid_mrac", "operational_space"])
def test_every_adaptive_law_tracks_on_a_seven_joint_arm(kind):
    """Started 20 % off the true parameters (Slotine-Li, operational space) or from the
    workspace-mean inertia (PID+MRAC): the tracking error (for PID+MRAC the model-following
    error x_p - x_m, what hyperstability promises) shrinks. Measured, worst of the first and
    the last second: Slotine-Li 0.011 -> 0.0005 rad, PID+MRAC 0.0053 -> 0.0030 rad,
    operational space 3.7 -> 0.16 mm."""
    _, err = _arm7_closed_loop(kind, _arm7_keys(kind))
    first, last = np.abs(err[:1000]).max(), np.abs(err[-1000:]).max()
    bound = 0.002 if kind == "operational_space" else 0.005  # m on the tool, rad per joint
    assert last < bound and last < first, (kind, first, last)


def test_redundant_arm_holds_when_asked_to_reach_past_its_length(tmp_path):
    """A line from the tool 0.5 m outward (the arm reaches 0.6 m from the shoulder): the law
    raises a singularity event and holds where it is, never reaching the velocity limits."""
    cfg0 = load_config(ARM6_OS)
    x0 = cfg0.model.tip_position(np.array(cfg0.plant.q0_rad))
    over = ["loop.duration_s=6", "plant.payload.at_s=100.0", "trajectory={kind='line', start_m=%s, target_m=%s, "
            "duration_s=4.0}" % (x0.tolist(), (x0 + [0.5, 0.0, 0.0]).tolist())]
    res = run(load_config(ARM6_OS, over), tmp_path / "reach.mcap")
    log = read_log(res.log_path)
    kinds = [e["kind"] for e in log.events]
    assert "singularity" in kinds and "safety_stop" not in kinds, kinds
    c, q = log.topics["/controller"], log.topics["/joint_state"]["position_rad"]
    hold = c["holding"] > 0
    first = int(np.argmax(hold))
    assert hold[first:].all()  # the target stays out of reach: the hold is never left
    assert c["det_J"][first] < cfg0.build_controller().det_enter
    assert np.all(np.isfinite(log.topics["/command"]["torque_nm"]))
    assert np.max(np.abs(q[-500:] - q[first])) < 0.1  # held near where the hold began

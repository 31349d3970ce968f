"""The arm and the events as Foxglove's own panels take them (hil.viz): frames that
compose to the model's own forward kinematics, levels for the Log panel, and a run's
/log, /tf and /scene as Foxglove Studio's parser reads them."""
import json
import math

import numpy as np
import pytest

from hil.viz import ArmScene, frame_positions, level_of, multiply, rotate
from conftest import CONFIGS
from js_clients import node, studio_base


def test_quaternion_helpers_rotate_as_rotation_matrices_do(rng):
    for _ in range(20):
        a, b = rng.standard_normal(4), rng.standard_normal(4)
        a, b = a / np.linalg.norm(a), b / np.linalg.norm(b)
        v = rng.standard_normal(3)
        np.testing.assert_allclose(rotate(multiply(a, b), v), rotate(a, rotate(b, v)), atol=1e-12)
        assert np.linalg.norm(rotate(a, v)) == pytest.approx(np.linalg.norm(v))


@pytest.mark.parametrize("config", ["two_link_sim.toml", "two_link_operational_space.toml", "arm6_operational_space.toml"])
def test_the_frames_compose_to_the_models_own_tip_position(config, rng):
    from hil.config import load_config
    model = load_config(CONFIGS / config).model
    lo, hi = model.position_range()
    for _ in range(10):
        q = rng.uniform(np.maximum(lo, -math.pi), np.minimum(hi, math.pi))
        frames = model.link_frames(q)
        assert frames[0][0] == "base"
        for _, _, _, quat in frames:
            assert np.linalg.norm(quat) == pytest.approx(1.0)
        tip = list(frame_positions(frames).values())[-1]
        x = model.tip_position(q)
        axes = getattr(model, "_axes", np.arange(len(x)))  # the URDF arm's task axes
        np.testing.assert_allclose(tip[axes], x, atol=1e-9)


def test_levels_for_the_log_panel():
    assert level_of("safety_stop", "joint elbow: encoder jump") == "Error"
    assert level_of("stop", "stopped on error: bus can0: bus-off") == "Error"
    assert level_of("stop", "interrupted (SIGINT/SIGTERM); drivers stopped") == "Error"
    assert level_of("stop", "completed 1000 ticks") == "Info"
    assert level_of("bus_error", "bus can0: send failed") == "Warning"
    assert level_of("payload_attach", "1.0 kg") == "Info"


def test_a_scene_draws_once_per_period_of_run_time():
    from hil.config import load_config
    scene = ArmScene.of(load_config(CONFIGS / "two_link_sim.toml").model, "joint", rate_hz=30.0)
    drawn = [k for k in range(1000) if scene.due(k * 1e-3)]
    assert drawn[0] == 0 and len(drawn) == 30
    assert np.diff(drawn).min() >= 33


def test_a_stopped_runs_log_panel_and_3d_view_in_foxglove_studio(tmp_path):
    """A run stopped by an encoder jump: the stop is an Error in /log, the frames in /tf
    are the measured q's (the model's kinematics, stood up in the z-up world), and the
    scene holds the arm and its reference ghost."""
    from hil.config import load_config
    from hil.log_reader import read_log
    from hil.runner import run
    from hil.safety import SafetyStop
    cfg = load_config(CONFIGS / "two_link_pd.toml", ["loop.duration_s=0.5", "faults=[{kind='encoder_jump', "
                                                     "joint='elbow', start_s=0.2, jump_rad=0.5}]"])
    path = tmp_path / "stop.mcap"
    with pytest.raises(SafetyStop):
        run(cfg, path)
    log = read_log(path)
    (got,) = map(json.loads, node("foxglove_parse.mjs", str(studio_base()), str(path)).splitlines())
    ch = {c["topic"]: c for c in got["channels"]}
    for topic in ("/log", "/tf", "/scene"):
        assert ch[topic]["error"] is None and ch[topic]["missing"] == [], (topic, ch[topic])
    assert ch["/log"]["schema"] == "foxglove.Log" and ch["/tf"]["schema"] == "foxglove.FrameTransforms"
    # every event, in order, with Foxglove's LogLevel numbers: INFO 2, WARNING 3, ERROR 4
    entries = [(e["level"], e["message"]) for e in ch["/log"]["all"]]
    assert [m for _, m in entries] == [f"{e['kind']}: {e['message']}" for e in log.events]
    levels = {e["kind"]: level for e, (level, _) in zip(log.events, entries)}
    assert levels["start"] == 2 and levels["fault_injected"] == 3 and levels["safety_stop"] == 4
    assert levels["stop"] == 4  # stopped on the safety stop, not completed
    assert ch["/tf"]["messages"] == ch["/scene"]["messages"] == math.ceil(log.ticks * cfg.log.scene_rate_hz / 1000)
    # the first frames: the arm at its first measured q
    q0 = log.topics["/joint_state"]["position_rad"][0]
    tf = {t["child_frame_id"]: t for t in ch["/tf"]["first"]["transforms"]}
    assert tf["base"]["parent_frame_id"] == "world"
    assert tf["base"]["rotation"]["x"] == pytest.approx(math.sqrt(0.5))  # the vertical arm's plane stood up
    assert 2 * math.atan2(tf["link1"]["rotation"]["z"], tf["link1"]["rotation"]["w"]) == pytest.approx(q0[0])
    assert 2 * math.atan2(tf["link2"]["rotation"]["z"], tf["link2"]["rotation"]["w"]) == pytest.approx(q0[1])
    assert tf["link2"]["translation"]["x"] == pytest.approx(cfg.model.links[0].length)
    scene = ch["/scene"]["first"]["entities"]
    assert [e["id"] for e in scene] == ["arm", "reference"] and scene[1]["lines"][0]["color"]["a"] < 1


def test_a_realtime_run_writing_inline_draws_no_arm(tmp_path):
    """In the loop's own thread a draw would make a late tick: a realtime run with the
    inline writer logs no /tf or /scene (its /log still)."""
    from mcap.reader import make_reader

    from conftest import run_realtime_or_skip
    from hil.config import load_config
    cfg = load_config(CONFIGS / "two_link_sim.toml", ["loop.duration_s=0.2", "loop.clock=\"realtime\"",
                                                     "log.writer=\"inline\"", "loop.floor_s=0"])
    path = run_realtime_or_skip(cfg, tmp_path / "rt.mcap").log_path
    with open(path, "rb") as f:
        topics = {c.topic for c in make_reader(f).get_summary().channels.values()}
    assert "/log" in topics and not {"/tf", "/scene"} & topics

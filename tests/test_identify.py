"""hil identify and hil excite: the arm's parameters from a logged exciting run, on the
regressor the adaptive laws use, checked against the simulated arm's own
(hil.true_parameters); and the bad inputs, one line each."""
import json
import subprocess
import sys

import numpy as np
import pytest

from conftest import CONFIGS


def hil(*args, timeout=600):
    return subprocess.run([sys.executable, "-m", "hil.cli", *map(str, args)], capture_output=True, text=True,
                          timeout=timeout)


@pytest.fixture(scope="module")
def excited(tmp_path_factory):
    from hil.config import load_config
    from hil.runner import run
    return run(load_config(CONFIGS / "two_link_excite.toml"), tmp_path_factory.mktemp("id") / "ex.mcap").log_path


def test_the_shipped_excitation_identifies_the_arm(excited):
    """Measured in this session (noise-free lockstep, the MIT drivers' quantised replies,
    20 s of hil excite's series): the gravity and first inertia terms within 1 %, every
    parameter above 1 % of the largest within 3 %; the small a4 and the friction levels
    are not (the drivers' 12-bit velocity, see docs/identify.md)."""
    r = hil("identify", excited, "--friction", "--json")
    assert r.returncode == 0, r.stderr
    out = json.loads(r.stdout)
    assert out["torque_source"] == "measured" and out["condition_number"] < 5
    by = {p["name"]: p for p in out["parameters"]}
    for name in ("a1", "a3", "a5", "a7"):
        assert by[name]["relative_error"] < 0.01, by[name]
    for name in ("a2", "a8"):
        assert by[name]["relative_error"] < 0.03, by[name]
    assert abs(by["a6"]["estimate"]) < 0.01 * by["a5"]["estimate"]  # true a6 = 0 (the upper arm's com on its axis)
    assert all(v < 0.02 for v in out["residual_rms_nm"].values())
    # the table says the same in words
    table = hil("identify", excited, "--friction").stdout
    assert "torque: measured" in table and "condition number" in table and "a5" in table


def test_the_fit_uses_commanded_torque_where_the_drivers_report_none(excited):
    from hil.config import load_config
    from hil.identify import identify
    from hil.log_reader import read_log
    log = read_log(excited)
    log.topics["/joint_state"]["torque_nm"] = np.zeros_like(log.topics["/joint_state"]["torque_nm"])
    r = identify(log, load_config(CONFIGS / "two_link_excite.toml").model, friction=True)
    assert r.torque_source == "commanded"
    assert abs(r.estimate[4] - r.true[4]) / r.true[4] < 0.01  # a5: the shoulder's gravity term


def test_a_run_that_excites_nothing_is_refused_naming_the_parameters(tmp_path):
    from hil.config import load_config
    from hil.runner import run
    zeros = "[[0.0, 0.0, 0.0, 0.0], [0.0, 0.0, 0.0, 0.0]]"
    still = run(load_config(CONFIGS / "two_link_excite.toml", ["loop.duration_s=3", f"trajectory.a={zeros}",
                                                              f"trajectory.b={zeros}"]), tmp_path / "s.mcap")
    r = hil("identify", still.log_path)
    assert r.returncode == 2 and r.stderr.count("\n") == 1
    assert "cannot be told apart in this run" in r.stderr or "does not excite" in r.stderr, r.stderr


def test_a_log_too_short_is_one_line(tmp_path):
    from hil.config import load_config
    from hil.runner import run
    short = run(load_config(CONFIGS / "two_link_excite.toml", ["loop.duration_s=0.5"]), tmp_path / "s.mcap")
    r = hil("identify", short.log_path)
    assert r.returncode == 2 and r.stderr.count("\n") == 1 and "too short to identify from" in r.stderr


def test_excite_keeps_the_arm_inside_its_limits_and_beats_a_hand_chosen_series():
    from hil.config import load_config
    from hil.excite import _series, excite
    cfg = load_config(CONFIGS / "two_link_excite.toml")
    e = excite(cfg, harmonics=3, samples=40)
    n, L = 2, 3
    wl = 2 * np.pi * e.base_frequency_hz * np.arange(1, L + 1)
    t = np.linspace(0, 1 / e.base_frequency_hz, 400)
    x = np.concatenate([e.a[:, :-1].ravel(), e.b.ravel()])
    offset, a, b, q, qd, qdd = _series(x, n, L, wl, np.asarray(cfg.plant.q0_rad), t)
    assert np.allclose(a, e.a) and np.allclose(offset, e.offset_rad)
    assert np.allclose(q[0], cfg.plant.q0_rad) and np.allclose(qd[0], 0.0, atol=1e-12)  # starts at rest
    lo = np.array([j.position_min_rad for j in cfg.joints])
    hi = np.array([j.position_max_rad for j in cfg.joints])
    assert ((q >= lo) & (q <= hi)).all() and (np.abs(qd) <= 3.0 + 1e-6).all()
    assert e.max_torque_fraction <= 0.8 + 1e-6 and e.condition_number < 6


def test_validation_on_another_run_and_a_config_that_starts_from_the_estimate(excited, tmp_path):
    """The estimate predicts a different run's torques (the same series at 0.2 Hz), and
    the main job started from it tracks better in its first second than from zero."""
    from hil.analysis import analyze
    from hil.config import load_config
    from hil.runner import run
    other = run(load_config(CONFIGS / "two_link_excite.toml", ["loop.duration_s=10", "trajectory.base_frequency_hz=0.2"]),
                tmp_path / "other.mcap").log_path
    out = tmp_path / "sim.toml"
    r = hil("identify", excited, "--friction", "--validate", other, "--write-config", CONFIGS / "two_link_sim.toml",
            "--out", out, "--json")
    assert r.returncode == 0, r.stderr
    got = json.loads(r.stdout)
    assert all(v < 0.05 for v in got["validation"]["nrmse"].values()), got["validation"]
    assert got["wrote"]["a_hat0"] == ["a1", "a2", "a3", "a4", "a5", "a6", "a7", "a8"]
    first = ["loop.duration_s=1.0"]
    started = analyze(run(load_config(out, first), tmp_path / "a.mcap").log_path)
    cold = analyze(run(load_config(CONFIGS / "two_link_sim.toml", first), tmp_path / "b.mcap").log_path)
    for warm, zero in zip(started["joints"], cold["joints"]):
        assert warm["rms_error_rad"] < zero["rms_error_rad"], (warm, zero)

"""Plugins: a package a user installs adds a law or a protocol that `hil run` finds
through its entry points; a broken or incomplete one is a one-line config error."""
import subprocess
import sys
import textwrap

import pytest

from conftest import ROOT

EXAMPLE = ROOT / "examples" / "hil_computed_torque"


def _install(project, target):
    """pip-install ``project`` (no dependencies: hil is the running one) into ``target``."""
    r = subprocess.run([sys.executable, "-m", "pip", "install", "-q", "--no-deps",
                        "--target", str(target), str(project)], capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr


def _hil(target, *args, cwd):
    env = {"PYTHONPATH": str(target), "PATH": "/usr/bin:/bin"}
    return subprocess.run([sys.executable, "-m", "hil.cli", *args], capture_output=True, text=True, cwd=cwd,
                          env=env, timeout=300)


@pytest.fixture(scope="module")
def installed(tmp_path_factory):
    """The shipped example plugin and a deliberately broken one, installed as a user would."""
    target = tmp_path_factory.mktemp("site")
    _install(EXAMPLE, target)
    broken = tmp_path_factory.mktemp("broken_src")
    (broken / "hil_broken_plugin").mkdir()
    (broken / "hil_broken_plugin" / "__init__.py").write_text(textwrap.dedent("""
        from firmware_bridge.protocols.mit import MitDriver

        class NoTwin(MitDriver):  # a protocol nobody wrote a simulated driver for
            pass

        class NotALaw:
            pass
        """))
    (broken / "pyproject.toml").write_text(textwrap.dedent("""
        [build-system]
        requires = ["setuptools>=68"]
        build-backend = "setuptools.build_meta"
        [project]
        name = "hil-broken-plugin"
        version = "0.1.0"
        [project.entry-points."hil.controllers"]
        not_a_law = "hil_broken_plugin:NotALaw"
        missing = "hil_broken_plugin.nowhere:Law"
        [project.entry-points."hil.protocols"]
        no_twin = "hil_broken_plugin:NoTwin"
        """))
    _install(broken, target)
    return target


def test_the_example_plugin_runs_from_hil_run_and_tracks(installed, tmp_path):
    """Computed torque on the exact model keeps both joints inside the 0.01 rad tolerance
    from the first tick (what is left is the tick's hold and the torque quantisation)."""
    r = _hil(installed, "run", str(EXAMPLE / "computed_torque.toml"), "--out", str(tmp_path / "ct.mcap"), cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    r = _hil(installed, "analyze", str(tmp_path / "ct.mcap"), "--json", cwd=tmp_path)
    import json
    m = json.loads(r.stdout)
    assert m["controller"] == "computed_torque"
    assert m["tolerance"] == 0.01
    assert all(j["max_error_rad"] < 0.01 for j in m["joints"]), m["joints"]  # measured 2.1e-3, 1.1e-3


def test_without_the_plugin_the_kind_is_unknown(tmp_path):
    r = _hil(tmp_path, "run", str(EXAMPLE / "computed_torque.toml"), "--out", str(tmp_path / "x.mcap"), cwd=tmp_path)
    assert r.returncode == 2
    assert r.stderr.strip().startswith(f"hil: {EXAMPLE / 'computed_torque.toml'}: controller.kind: unknown value "
                                       f"'computed_torque'; expected one of adaptive_force"), r.stderr


@pytest.mark.parametrize("override, message", [
    (["controller.kind=not_a_law"],
     "controller.kind: the plugin 'hil_broken_plugin:NotALaw' (hil.controllers entry point 'not_a_law') is not a "
     "Controller"),
    (["controller.kind=missing"],
     "controller.kind: the plugin 'hil_broken_plugin.nowhere:Law' (hil.controllers entry point 'missing') failed to "
     "load: ModuleNotFoundError: No module named 'hil_broken_plugin.nowhere'"),
    (["joints.0.protocol=no_twin", "joints.1.protocol=no_twin"],  # both: an MIT reply could not be told apart
     "joints[0].protocol: 'no_twin' has no simulated driver (its codec names one in simulated_by, or a plugin gives "
     "one as a 'hil.sim_drivers' entry point of that name); on the real drivers, set plant.simulated = false"),
])
def test_a_broken_or_incomplete_plugin_is_one_line(installed, tmp_path, override, message):
    sets = [x for o in override for x in ("--set", o)]
    r = _hil(installed, "run", str(EXAMPLE / "computed_torque.toml"), *sets, "--out",
             str(tmp_path / "x.mcap"), cwd=tmp_path)
    assert r.returncode == 2, r.stderr
    assert r.stderr == f"hil: {EXAMPLE / 'computed_torque.toml'}: {message}\n"


def test_a_protocol_names_its_simulated_twin(monkeypatch, tmp_path):
    """A protocol added in three files (its codec, naming its twin in simulated_by; the
    PROTOCOLS entry; the twin): a simulated run finds the twin with no registry of the
    simulator's touched. A twin that does not load is one line."""
    from firmware_bridge.protocols import PROTOCOLS, MitDriver
    from hil.config import ConfigError, load_config
    from hil.runner import run
    from sim_plant.drivers import SIM_DRIVERS

    class Clone(MitDriver):
        simulated_by = "sim_plant.drivers.mit:SimMitDriver"

    class Misnamed(MitDriver):
        simulated_by = "sim_plant.drivers.mit:NoSuchDriver"

    monkeypatch.setitem(PROTOCOLS, "mit_clone", Clone)
    monkeypatch.setitem(PROTOCOLS, "misnamed", Misnamed)
    import sim_plant.drivers as drivers
    monkeypatch.setattr(drivers, "SIM_DRIVERS", dict(SIM_DRIVERS))  # what the run registers goes with the test
    both = ["joints.0.protocol=mit_clone", "joints.1.protocol=mit_clone", "loop.duration_s=0.2"]
    result = run(load_config(ROOT / "configs" / "two_link_sim.toml", both), tmp_path / "clone.mcap")
    assert result.loop.ticks == 200 and result.loop.stop_reason == "completed"
    assert drivers.SIM_DRIVERS["mit_clone"].__name__ == "SimMitDriver"
    with pytest.raises(ConfigError, match=r"joints\[0\]\.protocol: 'misnamed': its simulated driver "
                                          r"'sim_plant.drivers.mit:NoSuchDriver' does not load"):
        load_config(ROOT / "configs" / "two_link_sim.toml", ["joints.0.protocol=misnamed", "joints.1.protocol=misnamed"])

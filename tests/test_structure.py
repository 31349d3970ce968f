"""The packages' import contracts (import-linter's "forbidden" contracts, checked with
``ast`` over the sources and in fresh interpreters) and Pinocchio as an optional
dependency: only URDF arms need it."""
import ast
import json
import subprocess
import sys

import pytest

from conftest import CONFIGS, ROOT

PACKAGES = ("arm_model", "firmware_bridge", "hil", "sim_plant")

#: hil's core: the loop and what it runs, which must work against any plant
HIL_CORE = ("hil.loop", "hil.clock", "hil.safety", "hil.controllers", "hil.trajectories", "hil.signals", "hil.log",
            "hil.log_writer", "hil.log_reader", "hil.analysis", "hil.arm", "hil.columns", "hil.table")

#: (importers, forbidden): no module in (or under) an importer imports a forbidden module or anything under it
CONTRACTS = [
    (("arm_model",), ("hil", "firmware_bridge", "sim_plant")),
    (("firmware_bridge",), ("hil", "sim_plant")),
    (("sim_plant",), ("hil.runner", "hil.cli")),
    (HIL_CORE, ("sim_plant",)),
]

#: the modules of hil outside its core that import sim_plant, each only inside the functions a
#: simulated run (or a config with simulator sections) calls (to shrink, never to grow)
HIL_SIM_PLANT_USERS = {"hil.cli", "hil.config", "hil.runner"}

NO_PINOCCHIO = "import sys\nsys.modules['pinocchio'] = None  # any import of it fails, as if not installed\n"
URDF_MISSING = ("hil: configs/two_link_urdf.toml: plant.model: \"urdf\" needs Pinocchio, which is not installed: "
                "pip install 'hil-motor-runtime[urdf]'")


def _under(name: str, prefixes) -> bool:
    return any(name == p or name.startswith(p + ".") for p in prefixes)


def _modules() -> dict[str, object]:
    """Every module of the four packages: dotted name -> source file."""
    found = {}
    for pkg in PACKAGES:
        for path in sorted((ROOT / pkg).rglob("*.py")):
            parts = list(path.relative_to(ROOT).with_suffix("").parts)
            if parts[-1] == "__init__":
                parts.pop()
            found[".".join(parts)] = path
    return found


def _imported(module: str, path) -> set[str]:
    """What the module's source imports anywhere (module level, functions, ``try``),
    absolute; ``from a import b`` counts as both ``a`` and ``a.b`` (b may be a module)."""
    package = module.split(".") if path.name == "__init__.py" else module.split(".")[:-1]
    names = set()
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            names.update(a.name for a in node.names)
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                base = ".".join(package[:len(package) - node.level + 1] + ([node.module] if node.module else []))
            names.add(base)
            names.update(f"{base}.{a.name}" for a in node.names if a.name != "*")
        elif (isinstance(node, ast.Call) and node.args and isinstance(node.args[0], ast.Constant)
              and isinstance(node.args[0].value, str)
              and (getattr(node.func, "attr", None) == "import_module" or getattr(node.func, "id", None) == "__import__")):
            names.add(node.args[0].value)
    return names


def _violations(importers, forbidden) -> list[str]:
    return [f"{m} imports {name}" for m, path in _modules().items() if _under(m, importers)
            for name in sorted(_imported(m, path)) if _under(name, forbidden)]


def test_every_hil_core_module_exists():
    """A renamed core module must be renamed here too, or its contract checks nothing."""
    modules = _modules()
    assert [m for m in HIL_CORE if m not in modules] == []


@pytest.mark.parametrize("importers, forbidden", CONTRACTS, ids=lambda x: ",".join(x))
def test_forbidden_imports_in_the_sources(importers, forbidden):
    assert _violations(importers, forbidden) == []


def test_hil_outside_its_core_imports_sim_plant_only_where_it_does_today():
    users = {m for m, path in _modules().items() if _under(m, ("hil",))
             and any(_under(name, ("sim_plant",)) for name in _imported(m, path))}
    assert users <= HIL_SIM_PLANT_USERS, f"new importers of sim_plant in hil: {sorted(users - HIL_SIM_PLANT_USERS)}"


def _loaded(modules, walk: bool) -> set[str]:
    """sys.modules of a fresh interpreter after importing ``modules`` (with ``walk``, each
    package with all its submodules)."""
    code = ("import importlib, json, pkgutil, sys\n"
            f"for name in {list(modules)!r}:\n"
            "    m = importlib.import_module(name)\n"
            f"    for sub in pkgutil.walk_packages(getattr(m, '__path__', []) if {walk} else [], name + '.'):\n"
            "        importlib.import_module(sub.name)\n"
            "print(json.dumps(sorted(sys.modules)))\n")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT)
    assert r.returncode == 0, r.stderr
    return set(json.loads(r.stdout))


@pytest.mark.parametrize("importers, forbidden, walk", [
    (("arm_model", "arm_model.base", "arm_model.one_link", "arm_model.two_link"),  # not arm_model.urdf: Pinocchio's
     ("hil", "firmware_bridge", "sim_plant", "pinocchio"), False),
    (("firmware_bridge",), ("hil", "sim_plant"), True),
    (("sim_plant",), ("hil.runner", "hil.cli"), True),
    (HIL_CORE, ("sim_plant",), True),
], ids=["arm_model", "firmware_bridge", "sim_plant", "hil-core"])
def test_forbidden_imports_at_run_time(importers, forbidden, walk):
    """The same contracts through everything the modules import in turn."""
    loaded = _loaded(importers, walk)
    assert sorted(m for m in loaded if _under(m, forbidden)) == []


def test_hil_config_does_not_import_pinocchio():
    r = subprocess.run([sys.executable, "-c", "import hil.config; import sys; print('pinocchio' in sys.modules)"],
                       capture_output=True, text=True, cwd=ROOT)
    assert (r.returncode, r.stdout) == (0, "False\n"), r.stderr


def _hil_without_pinocchio(*args, cwd):
    code = NO_PINOCCHIO + "from hil.cli import main\nsys.exit(main(sys.argv[1:]))\n"
    return subprocess.run([sys.executable, "-c", code, *args], capture_output=True, text=True, cwd=cwd)


def test_a_urdf_config_without_pinocchio_says_what_to_install(tmp_path):
    r = _hil_without_pinocchio("run", "configs/two_link_urdf.toml", "--out", str(tmp_path / "u.mcap"), cwd=ROOT)
    assert (r.returncode, r.stdout, r.stderr) == (2, "", URDF_MISSING + "\n")
    assert not (tmp_path / "u.mcap").exists()


def test_the_main_job_runs_without_pinocchio(tmp_path):
    out = tmp_path / "r.mcap"
    r = _hil_without_pinocchio("run", str(CONFIGS / "two_link_sim.toml"), "--duration", "0.2", "--out", str(out),
                               cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    assert f"log: {out}" in r.stdout and out.stat().st_size > 0


def test_every_closed_form_config_loads_and_builds_its_arm_without_pinocchio():
    """Each shipped config either builds its arm with Pinocchio unimportable or is a URDF
    config that says what to install."""
    code = NO_PINOCCHIO + (
        "import json\n"
        "from pathlib import Path\n"
        "from hil.config import ConfigError, load_config\n"
        "out = {}\n"
        "for path in sorted(p for p in Path('configs').rglob('*.toml') if 'sweeps' not in p.parts):\n"
        "    try:\n"
        "        out[str(path)] = type(load_config(path).plant.build_model()).__name__\n"
        "    except ConfigError as e:\n"
        "        out[str(path)] = str(e)\n"
        "print(json.dumps(out))\n")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT)
    assert r.returncode == 0, r.stderr
    built = json.loads(r.stdout)
    urdf = {p for p in built if 'model = "urdf"' in (ROOT / p).read_text()}
    assert urdf and len(built) > len(urdf)
    for path, result in built.items():
        if path in urdf:
            assert result == f'{path}: plant.model: "urdf" needs Pinocchio, which is not installed: ' \
                             "pip install 'hil-motor-runtime[urdf]'"
        else:
            assert result in ("OneLink", "TwoLink"), f"{path}: {result}"


BLOCK_SIMULATOR = """
import sys
sys.modules['sim_plant'] = None  # any import of the simulator fails
from hil.cli import main
sys.exit(main(sys.argv[1:]))
"""


def test_the_runtime_loads_the_simulator_only_when_a_run_asks_for_one(tmp_path):
    """hil.config, hil.runner and hil.cli load without sim_plant; a real-driver config is read
    and checked without it; a simulated run is what loads it."""
    assert not {m for m in _loaded(("hil.config", "hil.runner", "hil.cli"), False) if _under(m, ("sim_plant",))}
    r = subprocess.run([sys.executable, "-c", BLOCK_SIMULATOR, "run", "configs/hardware/ak70_two_joint.toml",
                        "--set", "bus.interface=virtual", "--set", "bus.channel=nobody", "--set", "safety.stale_feedback_s=0.05",
                        "--duration", "0.05", "--out", str(tmp_path / "hw.mcap")],
                       capture_output=True, text=True, cwd=ROOT, timeout=60)
    # no driver answers on the empty bus: the run is refused at enable, after the config, the
    # wire and the log were built without the simulator
    assert r.returncode == 1 and "no answer within 0.5 s from joint(s)" in r.stderr, r.stderr
    r = subprocess.run([sys.executable, "-c", BLOCK_SIMULATOR, "run", "configs/two_link_pd.toml", "--duration", "0.05",
                        "--out", str(tmp_path / "sim.mcap")], capture_output=True, text=True, cwd=ROOT, timeout=60)
    assert r.returncode != 0 and "sim_plant" in r.stderr  # a simulated run needs it

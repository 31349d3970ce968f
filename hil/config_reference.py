"""The config reference, generated from the validators themselves: every shipped config
is parsed with a recording :class:`hil.table.Table`, which notes what each key accepts
(type, default, range or choices) as it is read. ``hil config --reference`` prints it;
docs/config.md holds a copy that a test keeps current::

    python -m hil.config_reference --docs     # rewrite docs/config.md's generated block

Kinds no shipped config uses are reached through :data:`VARIANTS` (shipped configs
with overrides); the test that checks the copy also checks that every registered
controller, trajectory, protocol and fault kind appears.
"""
from __future__ import annotations

import math
import sys
import tomllib
from pathlib import Path

from hil.config import ConfigError, apply_overrides, parse_config

ROOT = Path(__file__).resolve().parents[1]
DOCS_PAGE = ROOT / "docs" / "config.md"
START, END = "<!-- config-reference:start -->", "<!-- config-reference:end -->"
#: a key's unit, from how its name ends (the naming rule of the project)
UNITS = sorted((("_rad_s2", "rad/s²"), ("_rad_s", "rad/s"), ("_rad", "rad"), ("_nm_s_rad", "N·m·s/rad"),
                ("_nm_s", "N·m/s"), ("_nm", "N·m"), ("_n_s_m", "N·s/m"), ("_n_m", "N/m"), ("_m_s", "m/s"),
                ("_hz", "Hz"), ("_deg", "deg"), ("_ms", "ms"), ("_s", "s"), ("_m", "m"), ("_n", "N"), ("_kg", "kg"), ("_per_n", "1/N")),
               key=lambda u: -len(u[0]))  # the longest ending first: _nm_s_rad before _rad


#: shipped configs with overrides, for what none of them uses as it ships (and for defaults
#: that depend on other keys: a sensor's reply_id on its can_id)
VARIANTS = (
    ("configs/two_link_sim.toml", ["trajectory={kind='sine', amplitude_rad=0.3, frequency_hz=0.5}"]),
    ("configs/two_link_operational_space.toml", ["trajectory={kind='point', target_m=[0.3, -0.2]}"]),
    ("configs/two_link_operational_space.toml",
     ["trajectory={kind='line', start_m=[0.3, -0.2], target_m=[0.35, -0.1], duration_s=1.0}"]),
    ("configs/two_link_force.toml", ["sensors.0.can_id=0x11"]),
    ("configs/two_link_pd.toml", [
        "faults=[{kind='drop_replies', start_s=1}, {kind='delay_replies', delay_s=0.01, start_s=1}, "
        "{kind='corrupt_frames', start_s=1}, {kind='stuck_encoder', start_s=1}, "
        "{kind='encoder_jump', jump_rad=0.5, start_s=1}, {kind='driver_fault', start_s=1}, "
        "{kind='bus_off', start_s=1}, {kind='plant_crash', start_s=1}, "
        "{kind='slow_controller', extra_s=0.001, start_s=1}]"]),
    ("configs/one_link_sim.toml", ["faults=[{kind='drop_replies', joint='pendulum', start_s=1}]"]),
)


def shipped_configs() -> list[tuple[Path, list[str]]]:
    """(config, overrides): every shipped config as it is, then :data:`VARIANTS`."""
    found = sorted(p for p in (ROOT / "configs").rglob("*.toml") if "sweeps" not in p.parts) + \
        sorted((ROOT / "examples").rglob("*.toml"))
    return [(path, []) for path in found] + [(ROOT / path, list(over)) for path, over in VARIANTS]


def collect(configs: list[tuple[Path, list[str]]]) -> dict:
    """(key path, context) -> what the validators accept, over every config that parses here
    (a URDF config without Pinocchio, or one naming a plugin not installed, is left out)."""
    spec: dict = {}
    for path, overrides in configs:
        raw = tomllib.loads(path.read_text())
        try:
            apply_overrides(raw, overrides, str(path))
            parse_config(raw, path, spec)
        except ConfigError:
            continue
    return spec


def _unit(path: str, entry: dict) -> str:
    """The reader's ``unit`` (``"-"``: none, whatever the name ends in), else the one the key's name ends in."""
    if entry["unit"] == "-":
        return ""
    name = path.rsplit(".", 1)[-1]
    return entry["unit"] or next((unit for suffix, unit in UNITS if name.endswith(suffix)), "")


def _number(x) -> str:
    return f"{x:g}" if isinstance(x, float) else str(x)


def _range(entry: dict) -> str:
    if len(entry["choice_sets"]) > 1:  # the choices came from the config itself (its bus or joint names)
        return "a name the config gives"
    if entry["choices"]:
        return " \\| ".join(f"`{c}`" for c in sorted(entry["choices"]))
    if entry["range"] is None:
        return ""
    lo, hi, strict = entry["range"]
    parts = [f"{'>' if strict else '≥'} {_number(lo)}"] if lo is not None else []
    return ", ".join(parts + ([f"≤ {_number(hi)}"] if hi is not None and math.isfinite(hi) else []))


def _default(entry: dict) -> str:
    given = entry["defaults"] - {"required", "None", "[]"}
    if len(given) > 1:  # a default taken from elsewhere in the config (a motor's t_max, a protocol's own)
        return "depends on the config"
    shown = []
    for d in sorted(entry["defaults"]):
        shown.append("required" if d == "required" else "none" if d in ("None", "[]") else f"`{d}`")
    return " or ".join(shown)


def format_reference(spec: dict) -> str:
    """The reference as Markdown: one row per key, grouped by section, in the order read."""
    rows = ["| key | for | meaning | type | default | accepts | unit |", "|---|---|---|---|---|---|---|"]
    for (path, context), entry in spec.items():
        if entry["type"] in ("table", "array of tables"):
            continue
        meaning = entry["doc"].replace("|", "\\|")
        rows.append(f"| `{path}` | {context or ''} | {meaning} | {entry['type']} | "
                    f"{_default(entry)} | {_range(entry)} | {_unit(path, entry)} |")
    return "\n".join(rows)


def reference() -> str:
    return format_reference(collect(shipped_configs()))


def in_docs(text: str) -> str:
    """docs/config.md's generated block."""
    return text[text.index(START) + len(START):text.index(END)].strip("\n")


def main(argv: list[str]) -> int:
    if argv == ["--docs"]:
        text = DOCS_PAGE.read_text()
        head, tail = text[:text.index(START) + len(START)], text[text.index(END):]
        DOCS_PAGE.write_text(f"{head}\n{reference()}\n{tail}")
        print(f"config reference -> {DOCS_PAGE}")
    else:
        print(reference())
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))

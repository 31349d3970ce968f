"""Behaviour unchanged across a refactor: every shipped lockstep config logs the same
signals, to the bit, as when the digests were recorded (before the run-building layer
was restructured, issue 14). Wall-clock stage times are left out (:func:`conftest.tick_bytes`).

Each config runs 2 s (a payload, where there is one, grasped at 1 s), so the start,
the transient and the grasp are covered. A change meant to alter behaviour records new
digests, and says so in its commit::

    python tests/test_lockstep_digests.py --record
"""
import hashlib
import json
import sys
import tomllib
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parent))
from conftest import CONFIGS, ROOT, run_configs, tick_bytes  # noqa: E402

DIGESTS = Path(__file__).resolve().parent / "vectors" / "lockstep_digests.json"


def lockstep_configs() -> list[Path]:
    out = []
    for path in run_configs():
        raw = tomllib.loads(path.read_text())
        if raw.get("loop", {}).get("clock", "lockstep") == "lockstep" and raw.get("plant", {}).get("simulated", True):
            out.append(path)
    return out


def overrides(path: Path) -> list[str]:
    raw = tomllib.loads(path.read_text())
    return ["loop.duration_s=2.0"] + (["plant.payload.at_s=1.0"] if "payload" in raw.get("plant", {}) else [])


def digest(path: Path, out: Path) -> str:
    """sha256 of the log's /tick messages (without their timing part) and its events."""
    from hil.analysis import read_log
    from hil.config import load_config
    from hil.runner import run

    log_path = run(load_config(path, overrides(path)), out).log_path
    h = hashlib.sha256()
    for data in tick_bytes(log_path):
        h.update(data)
    for e in read_log(log_path, topics=()).events:
        h.update(json.dumps([e["t_s"], e["kind"], e["message"]]).encode())
    return h.hexdigest()


@pytest.mark.parametrize("path", lockstep_configs(), ids=lambda p: str(p.relative_to(CONFIGS)))
def test_a_shipped_lockstep_config_logs_what_it_did_when_recorded(path, tmp_path):
    recorded = json.loads(DIGESTS.read_text())
    key = str(path.relative_to(ROOT))
    assert key in recorded, f"{key}: no digest recorded (python tests/test_lockstep_digests.py --record)"
    assert digest(path, tmp_path / "run.mcap") == recorded[key]


def test_every_lockstep_config_has_a_digest():
    assert set(json.loads(DIGESTS.read_text())) == {str(p.relative_to(ROOT)) for p in lockstep_configs()}


if __name__ == "__main__" and sys.argv[1:] == ["--record"]:
    import tempfile
    sys.path.insert(0, str(ROOT))
    with tempfile.TemporaryDirectory() as tmp:
        found = {str(p.relative_to(ROOT)): digest(p, Path(tmp) / f"{i}.mcap") for i, p in enumerate(lockstep_configs())}
    DIGESTS.write_text(json.dumps(found, indent=2) + "\n")
    print(f"{len(found)} digests -> {DIGESTS}")

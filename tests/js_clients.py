"""The JavaScript clients the tests run over hil's output (tests/js): installed on first
use with npm into tests/js/node_modules, and Foxglove Studio's package unpacked into
tests/js/studio-base. Without node or npm, or without the registry, the tests that need
them skip, except under CI (``CI=true``), where that is a failure: CI must check them."""
from __future__ import annotations

import os
import shutil
import subprocess
import tarfile
from pathlib import Path

import pytest

JS = Path(__file__).resolve().parent / "js"
STUDIO_BASE = "@foxglove/studio-base@1.48.0"
PARSER_MARKER = b"CONCATENATED MODULE: ../mcap-support/src/parseJsonSchema.ts"


def _unavailable(why: str):
    if os.environ.get("CI") == "true":
        pytest.fail(f"{why} (CI must run the third-party clients)")
    pytest.skip(why)


def _npm(*args: str, timeout_s: float = 600) -> None:
    if shutil.which("node") is None or shutil.which("npm") is None:
        _unavailable("node and npm are needed for the third-party JavaScript clients")
    r = subprocess.run(["npm", *args, "--no-audit", "--no-fund"], cwd=JS, capture_output=True, text=True,
                       timeout=timeout_s)
    if r.returncode != 0:
        _unavailable(f"npm {' '.join(args)} failed: {(r.stderr.strip().splitlines() or ['?'])[-1]}")


def node_modules() -> Path:
    """tests/js/node_modules with the packages of tests/js/package.json."""
    if not (JS / "node_modules" / ".package-lock.json").exists():
        _npm("ci" if (JS / "package-lock.json").exists() else "install")
    return JS / "node_modules"


def studio_base() -> Path:
    """The unpacked @foxglove/studio-base package: only the bundle that holds mcap-support's
    parser (the package is 36 MB, nearly all of it the app's other code)."""
    dest = JS / "studio-base"
    assets = dest / "assets"
    if not any(assets.glob("*.js")):
        node_modules()
        _npm("pack", STUDIO_BASE, "--pack-destination", str(JS))
        tgz = next(JS.glob("foxglove-studio-base-*.tgz"))
        assets.mkdir(parents=True, exist_ok=True)
        with tarfile.open(tgz) as tar:
            for m in tar:
                if m.isfile() and m.name.startswith("package/assets/") and m.name.endswith(".js") and m.size < 2_000_000:
                    data = tar.extractfile(m).read()
                    if PARSER_MARKER in data:
                        (assets / Path(m.name).name).write_bytes(data)
        tgz.unlink()
        if not any(assets.glob("*.js")):
            pytest.fail(f"{STUDIO_BASE} no longer holds mcap-support's parseJsonSchema where tests/js expects it")
    return dest


def node(script: str, *args: str, timeout_s: float = 300) -> str:
    """Run tests/js/``script`` with node; its stdout. A failure shows node's stderr."""
    node_modules()
    r = subprocess.run(["node", str(JS / script), *args], cwd=JS, capture_output=True, text=True, timeout=timeout_s)
    assert r.returncode == 0, r.stderr
    return r.stdout


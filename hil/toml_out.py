"""Writing a resolved config back as TOML (``hil config LOG``).

Covers what configs hold: tables, arrays of tables, strings, booleans, integers,
floats (repr round-trips exactly) and arrays of those.
"""
from __future__ import annotations

import json
import math
import re


def toml_value(v) -> str:
    """``v`` as a TOML value (what ``--set key=VALUE`` takes)."""
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        if math.isnan(v):
            return "nan"
        return ("inf" if v > 0 else "-inf") if math.isinf(v) else repr(v)
    if isinstance(v, str):
        return json.dumps(v)  # JSON's escapes are TOML basic-string escapes
    if isinstance(v, list):
        return "[" + ", ".join(toml_value(x) for x in v) + "]"
    if isinstance(v, dict):  # an inline table
        return "{" + ", ".join(f"{_key(k)} = {toml_value(x)}" for k, x in v.items()) + "}"
    raise TypeError(f"cannot write {type(v).__name__} as TOML")


def _key(k: str) -> str:
    return k if re.fullmatch(r"[A-Za-z0-9_-]+", k) else json.dumps(k)


def _is_table_array(v) -> bool:
    return isinstance(v, list) and bool(v) and all(isinstance(x, dict) for x in v)


def dumps(config: dict) -> str:
    lines: list[str] = []

    def emit(table: dict, prefix: str) -> None:
        for k, v in table.items():
            if not isinstance(v, dict) and not _is_table_array(v):
                lines.append(f"{k} = {toml_value(v)}")
        for k, v in table.items():
            if isinstance(v, dict):
                lines.extend(["", f"[{prefix}{k}]"])
                emit(v, f"{prefix}{k}.")
            elif _is_table_array(v):
                for item in v:
                    lines.extend(["", f"[[{prefix}{k}]]"])
                    emit(item, f"{prefix}{k}.")

    emit(config, "")
    return "\n".join(lines).lstrip("\n") + "\n"

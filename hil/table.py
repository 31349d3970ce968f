"""Checked access to one TOML table: every problem names its key path, one line."""
from __future__ import annotations

import math
import re
from pathlib import Path
from typing import Any

import numpy as np

from hil.errors import InputError

REQUIRED = object()


class ConfigError(InputError):
    """A config problem; ``str()`` is the one line shown to the user."""


def _type_name(value: Any) -> str:
    return {bool: "a boolean", int: "an integer", float: "a number", str: "a string",
            list: "an array", dict: "a table"}.get(type(value), type(value).__name__)


class Table:
    """A TOML table being validated. Reads mark keys used; :meth:`done` rejects the rest.

    ``spec`` (optional, shared with every sub-table): each read also records what the
    validator accepts for its key (the key path with ``[]`` for array indices -> type,
    default, range, choices, and the reader's ``doc``: the key's meaning in one line, and
    ``unit`` where the key's name does not end in one; ``"-"`` where its ending is not
    a unit, as ``gamma_m``'s), which is what the config
    reference (:mod:`hil.config_reference`) is generated from."""

    def __init__(self, data: dict, path: str, source: str, spec: dict | None = None):
        self.data, self.path, self.source, self.spec = data, path, source, spec
        #: what this table's keys depend on (a controller's kind, a joint's protocol), for the reference
        self.context: str | None = None
        self._used: set[str] = set()
        #: every key read, with defaults filled in: the config as it was used
        self.resolved: dict = {}

    def _note(self, key: str, kind: str, default: Any, lo=None, hi=None, strict_min: bool = False,
              choices=None, doc: str = "", unit: str = "") -> None:
        if self.spec is None:
            return
        path = re.sub(r"\[\d+\]", "[]", self.key(key))
        entry = self.spec.setdefault((path, self.context), {"type": kind, "defaults": set(), "range": None,
                                                            "choices": set(), "choice_sets": set(),
                                                            "doc": "", "unit": ""})
        entry["doc"] = entry["doc"] or doc
        entry["unit"] = entry["unit"] or unit
        entry["defaults"].add("required" if default is REQUIRED else repr(default))
        if lo is not None or hi is not None:
            entry["range"] = (lo, hi, strict_min)
        if choices is not None:
            entry["choices"] |= set(choices)
            entry["choice_sets"].add(frozenset(choices))

    def key(self, key: str) -> str:
        return f"{self.path}.{key}" if self.path else key

    def error(self, key: str, problem: str) -> ConfigError:
        return ConfigError(f"{self.source}: {self.key(key)}: {problem}")

    def _keep(self, key: str, value: Any) -> Any:
        if value is not None:
            self.resolved[key] = (value.tolist() if isinstance(value, np.ndarray)
                                  else str(value) if isinstance(value, Path) else value)
        return value

    def _raw(self, key: str, default: Any) -> Any:
        self._used.add(key)
        if key not in self.data:
            if default is REQUIRED:
                raise ConfigError(f"{self.source}: {self.key(key)}: missing (required)")
            return default
        return self.data[key]

    def number(self, key: str, default: Any = REQUIRED, *, min: float | None = None,
               max: float | None = None, strict_min: bool = False, doc: str = "", unit: str = "") -> float:
        self._note(key, "number", default, min, max, strict_min, doc=doc, unit=unit)
        v = self._raw(key, default)
        if v is None:
            return v
        if isinstance(v, bool) or not isinstance(v, (int, float)):
            raise self.error(key, f"expected a number, got {_type_name(v)}")
        return self._keep(key, self._check_range(key, float(v), min, max, strict_min))

    def integer(self, key: str, default: Any = REQUIRED, *, min: int | None = None, max: int | None = None,
                doc: str = "", unit: str = "") -> int:
        self._note(key, "integer", default, min, max, doc=doc, unit=unit)
        v = self._raw(key, default)
        if v is None:
            return v
        if isinstance(v, bool) or not isinstance(v, int):
            raise self.error(key, f"expected an integer, got {_type_name(v)}")
        return self._keep(key, int(self._check_range(key, v, min, max, False)))

    def string(self, key: str, default: Any = REQUIRED, *, choices: Any = None, doc: str = "") -> str:
        self._note(key, "string", default, choices=choices, doc=doc)
        v = self._raw(key, default)
        if v is None:
            return v
        if not isinstance(v, str):
            raise self.error(key, f"expected a string, got {_type_name(v)}")
        if choices is not None and v not in choices:
            raise self.error(key, f"unknown value {v!r}; expected one of {', '.join(sorted(choices))}")
        return self._keep(key, v)

    def file(self, key: str, relative_to: Path, default: Any = REQUIRED, *, doc: str = "") -> Path | None:
        """A file's path, a relative one taken from ``relative_to`` (the config file's folder);
        kept resolved, so a log's config finds the file wherever the log is read."""
        v = self.string(key, default, doc=doc)
        if v is None:
            return v
        path = Path(v)
        return self._keep(key, (path if path.is_absolute() else relative_to / path).resolve())

    def string_or_integer(self, key: str, default: Any = REQUIRED, *, doc: str = "") -> str | int:
        self._note(key, "string or integer", default, doc=doc)
        v = self._raw(key, default)
        if isinstance(v, bool) or not isinstance(v, (str, int)):
            raise self.error(key, f"expected a string or an integer, got {_type_name(v)}")
        return self._keep(key, v)

    def boolean(self, key: str, default: Any = REQUIRED, *, doc: str = "") -> bool:
        self._note(key, "boolean", default, doc=doc)
        v = self._raw(key, default)
        if not isinstance(v, bool):
            raise self.error(key, f"expected true or false, got {_type_name(v)}")
        return self._keep(key, v)

    def per_joint(self, key: str, n: int, default: Any = REQUIRED, *, min: float | None = None,
                  max: float | None = None, strict_min: bool = False, each: str = "joint", doc: str = "",
                  unit: str = "") -> np.ndarray:
        """A number for every joint (or every ``each``): an array of ``n`` numbers, or one number for all."""
        self._note(key, f"number per {each}", default, min, max, strict_min, doc=doc, unit=unit)
        v = self._raw(key, default)
        if v is None:
            return None
        values = v if isinstance(v, list) else [v]
        if isinstance(v, list) and len(v) != n:
            raise self.error(key, f"expected {n} values (one per {each}), got {len(v)}")
        out = []
        for x in values:
            if isinstance(x, bool) or not isinstance(x, (int, float)):
                raise self.error(key, f"expected a number or an array of {n} numbers, got {_type_name(x)}")
            out.append(self._check_range(key, float(x), min, max, strict_min))
        return self._keep(key, np.array(out * n if not isinstance(v, list) else out, dtype=float))

    def matrix(self, key: str, rows: int, default: Any = REQUIRED, *, each: str = "joint", doc: str = "",
               unit: str = "") -> np.ndarray:
        """``rows`` lists of numbers, all as long (one list per joint): an array (rows, columns)."""
        self._note(key, f"numbers per {each} (a list each)", default, doc=doc, unit=unit)
        v = self._raw(key, default)
        if v is None:
            return None
        if not isinstance(v, list) or len(v) != rows or not all(isinstance(r, list) and r for r in v):
            raise self.error(key, f"expected {rows} lists of numbers (one per {each})")
        if len({len(r) for r in v}) != 1:
            raise self.error(key, f"expected lists of one length, got lengths {[len(r) for r in v]}")
        if any(isinstance(x, bool) or not isinstance(x, (int, float)) for r in v for x in r):
            raise self.error(key, "expected numbers")
        return self._keep(key, np.array(v, dtype=float))

    def table(self, key: str, required: bool = False, *, doc: str = "") -> Table | None:
        self._note(key, "table", REQUIRED if required else None, doc=doc)
        v = self._raw(key, REQUIRED if required else None)
        if v is None:
            return None
        if not isinstance(v, dict):
            raise self.error(key, f"expected a table, got {_type_name(v)}")
        sub = Table(v, self.key(key), self.source, self.spec)
        self.resolved[key] = sub.resolved
        return sub

    def tables(self, key: str, required: bool = False, *, doc: str = "") -> list[Table]:
        self._note(key, "array of tables", REQUIRED if required else [], doc=doc)
        v = self._raw(key, REQUIRED if required else [])
        if not isinstance(v, list) or not all(isinstance(x, dict) for x in v):
            raise self.error(key, f"expected an array of tables ([[{self.key(key)}]]), got {_type_name(v)}")
        subs = [Table(x, f"{self.key(key)}[{i}]", self.source, self.spec) for i, x in enumerate(v)]
        self.resolved[key] = [sub.resolved for sub in subs]
        return subs

    def empty(self, key: str) -> Table:
        """A sub-table with nothing in it, for a section the file leaves out (its defaults)."""
        return Table({}, self.key(key), self.source, self.spec)

    def done(self) -> None:
        unknown = sorted(set(self.data) - self._used)
        if unknown:
            raise self.error(unknown[0], "unknown key")

    def _check_range(self, key, v, lo, hi, strict_min):
        if not math.isfinite(v):
            raise self.error(key, f"must be a finite number, got {v}")
        if lo is not None and (v <= lo if strict_min else v < lo):
            raise self.error(key, f"must be {'>' if strict_min else '>='} {lo:g}, got {v:g}")
        if hi is not None and v > hi:
            raise self.error(key, f"must be <= {hi:g}, got {v:g}")
        return v

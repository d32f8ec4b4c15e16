"""The field readers of ``scene.toml`` (docs/SCENES.md): a :class:`Table` being validated, and
one reader per kind of value (``number``, ``vector``, ``rgb``, ``file_path`` …), each called as
``table.get(key, reader, default, **limits)``. Every error is a :class:`SceneError` naming the file
and the key path; a table rejects keys it does not know, with a suggestion (a near spelling, or
the missing unit suffix: lengths ``_m`` in metres, angles ``_deg`` in degrees)."""

from __future__ import annotations

import difflib
from pathlib import Path
from typing import Any

import numpy as np

from ibl_dr.core.conventions import check_rigid


class SceneError(ValueError):
    """A scene file is missing, malformed or inconsistent; the message names file and key."""


class Table:
    """A TOML table being validated: records which keys were read, then rejects the rest."""

    def __init__(self, data: Any, where: str, file: Path):
        self.file, self.where = file, where
        if not isinstance(data, dict):
            self.fail(f"expected a table, got {type(data).__name__}")
        self.data = data
        self.used: set[str] = set()

    def fail(self, msg: str, key: str | None = None):
        path = f"{self.where}.{key}" if key and self.where else (key or self.where or "<top>")
        raise SceneError(f"{self.file}: {path}: {msg}")

    def allow(self, *keys: str) -> Table:
        """Declare every key this table may hold; reject unknown ones now, before any check that
        an unknown (misspelt) key would make confusing."""
        known = set(keys)
        for key in self.data:
            if key not in known:
                self.used |= known
                self._unknown(key)
        return self

    def has(self, key: str) -> bool:
        return key in self.data

    def get(self, key: str, kind, default=..., **kw):
        self.used.add(key)
        if key not in self.data:
            if default is ...:
                self.fail("missing required key", key)
            return default
        return kind(self, key, self.data[key], **kw)

    def sub(self, key: str, default=...) -> Table | None:
        self.used.add(key)
        if key not in self.data:
            if default is ...:
                self.fail("missing required table", key)
            return None
        return Table(self.data[key], f"{self.where}.{key}" if self.where else key, self.file)

    def _unknown(self, key: str):
        hint = difflib.get_close_matches(key, sorted(self.used), n=1)
        extra = f" (did you mean {hint[0]!r}?)" if hint else ""
        for unit, what in (("_m", "lengths in metres"), ("_deg", "angles in degrees")):
            if key + unit in self.used:
                extra = f" (units are part of the name: {key}{unit}, {what})"
        self.fail(f"unknown key{extra}; known keys: {', '.join(sorted(self.used))}", key)

    def finish(self) -> None:
        for key in self.data:
            if key not in self.used:
                self._unknown(key)


def number(t, key, v, *, lo=-np.inf, hi=np.inf, lo_open=False):
    if isinstance(v, bool) or not isinstance(v, int | float) or not np.isfinite(v):
        t.fail(f"expected a finite number, got {v!r}", key)
    if v < lo or v > hi or (lo_open and v == lo):
        t.fail(f"{v!r} out of range {'(' if lo_open else '['}{lo}, {hi}]", key)
    return float(v)


def integer(t, key, v, *, lo=None):
    if isinstance(v, bool) or not isinstance(v, int):
        t.fail(f"expected an integer, got {v!r}", key)
    if lo is not None and v < lo:
        t.fail(f"{v} must be ≥ {lo}", key)
    return int(v)


def vector(t, key, v, *, n=3, lo=-np.inf, hi=np.inf, lo_open=False, unit=""):
    if not isinstance(v, list) or len(v) != n:
        t.fail(f"expected {n} numbers{unit}, got {v!r}", key)
    return tuple(number(t, key, x, lo=lo, hi=hi, lo_open=lo_open) for x in v)


def int_vector(t, key, v, *, n=2, lo=1, unit=""):
    if not isinstance(v, list) or len(v) != n:
        t.fail(f"expected {n} integers{unit}, got {v!r}", key)
    return tuple(integer(t, key, x, lo=lo) for x in v)


def rgb(t, key, v):
    if isinstance(v, int | float) and not isinstance(v, bool):
        v = [v, v, v]
    return vector(t, key, v, n=3, lo=0.0, hi=1.0, unit=" (linear RGB albedo in [0, 1])")


def string(t, key, v, *, choices=None):
    if not isinstance(v, str) or not v:
        t.fail(f"expected a non-empty string, got {v!r}", key)
    if choices and v not in choices:
        t.fail(f"{v!r} is not one of {', '.join(choices)}", key)
    return v


def boolean(t, key, v):
    if not isinstance(v, bool):
        t.fail(f"expected true or false, got {v!r}", key)
    return v


def file_path(t, key, v, *, root: Path, must_exist: bool = True):
    s = string(t, key, v)
    p = (root / s).resolve()
    if must_exist and not p.is_file():
        t.fail(f"file {s!r} not found (looked for {p})", key)
    return p


def matrix4(t, key, v):
    if not (
        isinstance(v, list) and len(v) == 4 and all(isinstance(r, list) and len(r) == 4 for r in v)
    ):
        t.fail("expected a 4×4 matrix (a list of 4 rows of 4 numbers)", key)
    m = np.array([[number(t, key, x) for x in r] for r in v])
    try:
        return check_rigid(m, name="matrix")
    except ValueError as e:
        t.fail(str(e), key)


def raw(t, key, v):
    """The value as TOML gave it (checked by the caller)."""
    return v


def list_of_tables(top: Table, key: str, required: bool) -> list[Table]:
    """The tables of an array of tables ``[[key]]`` of ``top`` (none when absent, unless
    ``required``)."""
    top.used.add(key)
    items = top.data.get(key)
    if items is None:
        if required:
            top.fail("missing required list of tables", key)
        return []
    if not isinstance(items, list) or not items:
        top.fail("expected a non-empty list of tables ([[" + key + "]])", key)
    where = f"{top.where}.{key}" if top.where else key
    return [Table(x, f"{where}[{i}]", top.file) for i, x in enumerate(items)]

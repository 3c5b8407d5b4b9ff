"""TOML written back: the scenario and study files the project reads, as text.

``tomllib`` reads TOML but does not write it; scenario overrides, study
files and converter bundles need the reverse for documents of nested tables
of scalars and arrays.
"""

from __future__ import annotations

import json
import math
import re
from collections.abc import Mapping


def toml_value(value, where: str = "value") -> str:
    """One scalar or array as a TOML value (``where`` names it in an error)."""
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, int):
        return str(value)
    if isinstance(value, float):
        if math.isnan(value):
            return "nan"
        if math.isinf(value):
            return "inf" if value > 0 else "-inf"
        return repr(value)
    if isinstance(value, str):
        # JSON string escapes are valid TOML basic-string escapes.
        return json.dumps(value, ensure_ascii=False)
    if isinstance(value, list | tuple):
        return "[" + ", ".join(toml_value(v, where) for v in value) + "]"
    raise ValueError(f"{where}: cannot write {value!r} back as a TOML value")


_BARE_KEY = re.compile(r"[A-Za-z0-9_-]+")


def toml_key(key: str) -> str:
    """A key, bare where TOML allows it, else quoted."""
    return key if _BARE_KEY.fullmatch(key) else json.dumps(key, ensure_ascii=False)


def toml_dumps(doc: Mapping) -> str:
    """Write nested tables of scalars and arrays as TOML (what scenario files hold).

    ``tomllib.loads(toml_dumps(doc)) == doc`` for such documents (no arrays
    of tables, no dates).

    >>> print(toml_dumps({"a": {"b": 1, "c": {"d": [1.5, "x"]}}}))
    [a]
    b = 1
    <BLANKLINE>
    [a.c]
    d = [1.5, "x"]
    <BLANKLINE>
    """
    out: list[str] = []

    def table(prefix: tuple[str, ...], body: Mapping) -> None:
        scalars = {k: v for k, v in body.items() if not isinstance(v, Mapping)}
        if prefix and (scalars or not body):
            out.append("[" + ".".join(toml_key(p) for p in prefix) + "]")
        for key, value in scalars.items():
            out.append(f"{toml_key(key)} = {toml_value(value, '.'.join(prefix) or 'top level')}")
        if prefix and (scalars or not body):
            out.append("")
        for key, value in body.items():
            if isinstance(value, Mapping):
                table((*prefix, key), value)

    table((), doc)
    return "\n".join(out) + ("\n" if out and out[-1] != "" else "")

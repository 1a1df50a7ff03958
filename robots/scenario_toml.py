"""Scenario files written from data: the one TOML writer that tests, benchmarks and the
network sweep share (``tomllib`` reads TOML; the standard library writes none).

It writes the subset a scenario uses: top-level keys, tables (``[robot]``,
``[network]``), arrays of tables (``[[robots]]``, ``[[commands]]``) and, inside them,
strings, booleans, numbers, arrays and inline tables.
"""

from __future__ import annotations

import json
import math
import tomllib
from collections.abc import Mapping, Sequence
from typing import Any

from robots.scenario import parse_scenario

__all__ = ["scenario_toml", "toml_value"]


def toml_value(value: Any) -> str:
    """``value`` as a TOML value (inline tables for mappings); raises ``TypeError`` for
    anything TOML cannot hold and ``ValueError`` for a non-finite number."""
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, int):
        return str(value)
    if isinstance(value, float):
        if not math.isfinite(value):
            raise ValueError(f"no finite TOML form for {value!r}")
        return repr(value)
    if isinstance(value, str):
        return json.dumps(value)  # a JSON string escapes exactly as a TOML basic string
    if isinstance(value, Mapping):
        return "{ " + ", ".join(f"{_key(k)} = {toml_value(v)}" for k, v in value.items()) + " }"
    if isinstance(value, Sequence):
        return "[" + ", ".join(toml_value(v) for v in value) + "]"
    raise TypeError(f"no TOML form for {type(value).__name__}")


def _key(key: str) -> str:
    bare = key.replace("_", "").replace("-", "").isalnum() and key.isascii()
    return key if bare else json.dumps(key)


def _is_table_array(value: Any) -> bool:
    return (isinstance(value, Sequence) and not isinstance(value, str) and bool(value)
            and all(isinstance(v, Mapping) for v in value))


def scenario_toml(data: Mapping[str, Any], *, validate: bool = True) -> str:
    """The text of a scenario file that decodes to ``data``.

    ``data`` is validated as a scenario first (``validate=False`` writes deliberately bad
    files, for tests of the errors), so a typo fails here with the ``ScenarioError`` that
    loading the file would give. The text is checked to read back as ``data``.
    """
    if validate:
        parse_scenario(data, "<scenario_toml>")
    scalars = [f"{_key(k)} = {toml_value(v)}" for k, v in data.items()
               if not isinstance(v, Mapping) and not _is_table_array(v)]
    blocks = ["\n".join(scalars)] if scalars else []
    for k, v in data.items():
        if isinstance(v, Mapping):
            blocks.append("\n".join([f"[{_key(k)}]",
                                     *(f"{_key(f)} = {toml_value(x)}" for f, x in v.items())]))
        elif _is_table_array(v):
            blocks += ["\n".join([f"[[{_key(k)}]]",
                                  *(f"{_key(f)} = {toml_value(x)}" for f, x in entry.items())])
                       for entry in v]
    text = "\n\n".join(blocks) + "\n"
    if tomllib.loads(text) != _plain(data):
        raise ValueError("scenario_toml: the text does not read back as the data")
    return text


def _plain(value: Any) -> Any:
    """``value`` as ``tomllib`` gives it back: dicts and lists."""
    if isinstance(value, Mapping):
        return {k: _plain(v) for k, v in value.items()}
    if isinstance(value, Sequence) and not isinstance(value, str):
        return [_plain(v) for v in value]
    return value

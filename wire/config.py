"""Reading and validating JSON files: the one implementation for every package.

Airframes, scenarios, camera calibrations, autopilot parameter files and the harness's
extra parameters are all read by :func:`read_json` and checked against a JSON Schema by
:func:`validate`. A bad file is refused with one error (a :class:`ConfigError`, or the
subclass a caller names) whose message names the file, the field (as a JSON path) and the
rule that failed, e.g.::

    airframes/bad.json: mass_kg: -1 is less than the minimum of 0.01

The schemas of the project's file formats are package data of this package
(``wire/schemas/<name>.schema.json``, read with :mod:`importlib.resources`), so an
installed wheel finds them from any directory.
"""

from __future__ import annotations

import json
import math
from collections.abc import Mapping
from functools import cache
from importlib import resources
from pathlib import Path
from typing import Any

import jsonschema


class ConfigError(ValueError):
    """An invalid configuration file; the message names file, field and rule."""


@cache
def schema(name: str) -> dict[str, Any]:
    """The packaged JSON Schema ``wire/schemas/<name>.schema.json`` (e.g. ``"airframe"``)."""
    text = resources.files("wire").joinpath("schemas", f"{name}.schema.json").read_text(
        encoding="utf-8")
    loaded: dict[str, Any] = json.loads(text)
    return loaded


def field_path(error: jsonschema.ValidationError) -> str:
    """Dotted JSON path of a validation error (``rotors[2].spin``), ``<root>`` for the top."""
    parts: list[str] = []
    for p in error.absolute_path:
        if isinstance(p, int):
            parts.append(f"[{p}]")
        else:
            parts.append(("." if parts else "") + str(p))
    return "".join(parts) or "<root>"


def schema_errors(data: Any, schema_doc: Mapping[str, Any]) -> list[jsonschema.ValidationError]:
    """Every error of ``data`` against ``schema_doc`` (draft 2020-12), in a fixed order:
    by JSON path, then by message (so the first one reported does not depend on dict
    order)."""
    validator = jsonschema.Draft202012Validator(schema_doc)
    return sorted(validator.iter_errors(data), key=lambda e: (list(e.absolute_path), e.message))


def validate(data: Any, schema_ref: str | Mapping[str, Any], source: str,
             error: type[ConfigError] = ConfigError) -> None:
    """Validate ``data`` against a schema: a packaged one by name (:func:`schema`) or a
    schema document. Raises ``error`` with ``"<source>: <field>: <rule> (and N more)"``."""
    doc = schema(schema_ref) if isinstance(schema_ref, str) else schema_ref
    errors = schema_errors(data, doc)
    if errors:
        first = errors[0]
        more = f" (and {len(errors) - 1} more)" if len(errors) > 1 else ""
        raise error(f"{source}: {field_path(first)}: {first.message}{more}")


def non_finite_path(obj: Any, path: str = "") -> str | None:
    """Where ``obj`` (parsed JSON) holds NaN or an infinity (Python's json reads the
    non-JSON tokens NaN and Infinity, and 1e400 as inf), or None."""
    if isinstance(obj, float) and not math.isfinite(obj):
        return path or "<root>"
    if isinstance(obj, dict):
        items: Any = obj.items()
    elif isinstance(obj, list):
        items = ((f"[{i}]", v) for i, v in enumerate(obj))
    else:
        return None
    for k, v in items:
        key = str(k)
        sub = non_finite_path(v, path + key if key.startswith("[") else
                               (f"{path}.{key}" if path else key))
        if sub is not None:
            return sub
    return None


def read_text(path: str | Path, error: type[Exception] = ConfigError,
              encoding: str = "utf-8",
              not_text: str = "not UTF-8 text (a JSON file is expected)") -> str:
    """The text of the file ``path``; an unreadable file raises ``error`` with
    ``"<path>: cannot read: <why>"``, one that is not ``encoding`` text ``"<path>:
    <not_text>"``. (The one place files are read for configuration, keys and plans.)"""
    p = Path(path)
    try:
        return p.read_text(encoding=encoding)
    except OSError as exc:
        raise error(f"{p}: cannot read: {exc.strerror or exc}") from None
    except UnicodeDecodeError:
        raise error(f"{p}: {not_text}") from None


def read_json(path: str | Path, error: type[ConfigError] = ConfigError) -> Any:
    """Read a JSON file, turning I/O and syntax errors into ``error`` naming the file
    (also NaN and infinities, which Python's json reads but no schema bound refuses)."""
    p = Path(path)
    text = read_text(p, error)
    try:
        data = json.loads(text)
    except json.JSONDecodeError as exc:
        raise error(f"{p}: line {exc.lineno} column {exc.colno}: {exc.msg}") from None
    where = non_finite_path(data)
    if where is not None:
        raise error(f"{p}: {where}: not a finite number")
    return data


def load_validated(path: str | Path, schema_ref: str | Mapping[str, Any],
                   error: type[ConfigError] = ConfigError) -> Any:
    """Read ``path`` (:func:`read_json`) and validate it (:func:`validate`)."""
    data = read_json(path, error)
    validate(data, schema_ref, str(path), error)
    return data

"""JSON configuration loading with JSON Schema validation.

Every airframe and scenario file goes through :func:`load_validated`, which refuses an
invalid file with a :class:`ConfigError` whose message names the file, the field (as a
JSON path) and the rule that failed, e.g.::

    airframes/bad.json: mass_kg: -1 is less than the minimum of 0.01
"""

from __future__ import annotations

import json
import math
from functools import cache
from importlib import resources
from pathlib import Path
from typing import Any

import jsonschema


class ConfigError(ValueError):
    """An invalid configuration file; the message names file, field and rule."""


@cache
def schema(name: str) -> dict[str, Any]:
    """Return the packaged JSON Schema ``sim/schemas/<name>.schema.json``."""
    text = resources.files("sim").joinpath("schemas", f"{name}.schema.json").read_text()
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


def validate(data: Any, schema_name: str, source: str) -> None:
    """Validate ``data`` against a packaged schema, raising :class:`ConfigError`."""
    validator = jsonschema.Draft202012Validator(schema(schema_name))
    errors = sorted(validator.iter_errors(data), key=lambda e: (list(e.absolute_path), e.message))
    if errors:
        first = errors[0]
        more = f" (and {len(errors) - 1} more)" if len(errors) > 1 else ""
        raise ConfigError(f"{source}: {field_path(first)}: {first.message}{more}")


def read_json(path: str | Path) -> Any:
    """Read a JSON file, turning I/O and syntax errors into :class:`ConfigError` (also
    NaN and infinities, which Python's json reads but no schema bound refuses)."""
    p = Path(path)
    try:
        text = p.read_text(encoding="utf-8")
    except OSError as exc:
        raise ConfigError(f"{p}: cannot read: {exc.strerror or exc}") from None
    except UnicodeDecodeError:
        raise ConfigError(f"{p}: not UTF-8 text (a JSON file is expected)") from None
    try:
        data = json.loads(text)
    except json.JSONDecodeError as exc:
        raise ConfigError(f"{p}: line {exc.lineno} column {exc.colno}: {exc.msg}") from None
    where = non_finite_path(data)
    if where is not None:
        raise ConfigError(f"{p}: {where}: not a finite number")
    return data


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


def load_validated(path: str | Path, schema_name: str) -> Any:
    """Read ``path`` and validate it against schema ``schema_name``."""
    data = read_json(path)
    validate(data, schema_name, str(path))
    return data

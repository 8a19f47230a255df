"""Small schema helpers: YAML mappings to typed values, with errors naming file and key.

Every reader in the project uses these, so every mistake in every config gets the same
kind of message: ``FILE: key 'a.b.c': what is wrong``.
"""
from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import yaml

from .errors import ConfigError


class Ctx:
    """Where we are in a config: the file and the dotted key path."""

    def __init__(self, file: str | Path | None, path: str = ""):
        self.file = str(file) if file is not None else None
        self.path = path

    def sub(self, key) -> "Ctx":
        return Ctx(self.file, f"{self.path}.{key}" if self.path else str(key))

    def error(self, message: str) -> ConfigError:
        return ConfigError(message, file=self.file, key=self.path or None)


def load_yaml(path: str | Path) -> dict:
    """Read a YAML mapping; a missing file or bad YAML is a ConfigError naming the file."""
    p = Path(path)
    if not p.is_file():
        raise ConfigError("file not found", file=str(path))
    try:
        data = yaml.safe_load(p.read_text())
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        where = f" (line {mark.line + 1})" if mark else ""
        raise ConfigError(f"not valid YAML{where}: {getattr(exc, 'problem', exc)}", file=str(path))
    if data is None:
        data = {}
    if not isinstance(data, dict):
        raise ConfigError("the top level must be a mapping of keys", file=str(path))
    return data


def check_keys(d: Any, allowed, ctx: Ctx, required=()) -> dict:
    """Require a mapping whose keys are all in ``allowed`` and include ``required``."""
    if not isinstance(d, dict):
        raise ctx.error(f"must be a mapping, got {type(d).__name__}")
    for k in d:
        if k not in allowed:
            raise ctx.sub(k).error(f"unknown key (allowed: {', '.join(sorted(allowed))})")
    for k in required:
        if k not in d:
            raise ctx.sub(k).error("missing required key")
    return d


def as_float(v: Any, ctx: Ctx, *, min=None, max=None, allow_none=False):
    if v is None and allow_none:
        return None
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        raise ctx.error(f"must be a number, got {v!r}")
    v = float(v)
    if not math.isfinite(v):
        raise ctx.error(f"must be finite, got {v!r}")
    if min is not None and v < min:
        raise ctx.error(f"must be >= {min}, got {v}")
    if max is not None and v > max:
        raise ctx.error(f"must be <= {max}, got {v}")
    return v


def as_int(v: Any, ctx: Ctx, *, min=None, max=None):
    if isinstance(v, bool) or not isinstance(v, int):
        raise ctx.error(f"must be an integer, got {v!r}")
    if min is not None and v < min:
        raise ctx.error(f"must be >= {min}, got {v}")
    if max is not None and v > max:
        raise ctx.error(f"must be <= {max}, got {v}")
    return v


def as_str(v: Any, ctx: Ctx, choices=None) -> str:
    if not isinstance(v, str):
        raise ctx.error(f"must be a string, got {v!r}")
    if choices is not None and v not in choices:
        raise ctx.error(f"must be one of {', '.join(choices)}, got {v!r}")
    return v


def as_bool(v: Any, ctx: Ctx) -> bool:
    if not isinstance(v, bool):
        raise ctx.error(f"must be true or false, got {v!r}")
    return v


def as_float_list(v: Any, ctx: Ctx, length=None) -> list:
    if not isinstance(v, (list, tuple)):
        raise ctx.error(f"must be a list of numbers, got {v!r}")
    if length is not None and len(v) != length:
        raise ctx.error(f"must have {length} entries, got {len(v)}")
    return [as_float(x, ctx.sub(i)) for i, x in enumerate(v)]

"""Small schema helpers: YAML mappings to typed values, with errors naming file and key.

Every reader in the project uses these, so every mistake in every config gets the same
kind of message: ``FILE: key 'a.b.c': what is wrong``.
"""
from __future__ import annotations

import math
import re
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


#: the safe loader's limits: nesting depth of a document, extra nodes that aliases may add
#: when expanded (a "billion laughs" document is refused, not expanded), and the text size
MAX_DEPTH = 100
MAX_ALIAS_EXPANSION = 10_000
MAX_TEXT_BYTES = 64 * 1024 * 1024

#: files read by the loaders in this process (resolved paths); outputs are checked against it
#: so that no command writes over one of its inputs (see ``beamnlp.outputs``)
_INPUTS: set = set()


def record_input(path) -> None:
    try:
        _INPUTS.add(Path(path).resolve())
    except (OSError, RuntimeError):
        pass


def inputs_read() -> set:
    return set(_INPUTS)


def reset_inputs() -> None:
    _INPUTS.clear()


def read_text(path: str | Path, *, what: str = "file", error=ConfigError) -> str:
    """The text of a file as UTF-8 (a BOM is accepted); every failure is one ``error`` naming it.

    Missing files, folders, unreadable files (permissions), other encodings and files larger
    than ``MAX_TEXT_BYTES`` are refused; nothing else reads config or data text.
    """
    p = Path(path)
    try:
        if p.is_dir():
            raise error(f"is a folder, not a {what}", file=str(path))
        if not p.is_file():
            raise error(f"{what} not found", file=str(path))
        size = p.stat().st_size
        if size > MAX_TEXT_BYTES:
            raise error(f"{what} is {size / 2**20:.0f} MiB; at most {MAX_TEXT_BYTES // 2**20} MiB "
                        "is read", file=str(path))
        raw = p.read_bytes()
    except PermissionError:
        raise error(f"{what} is not readable (permission denied)", file=str(path)) from None
    except OSError as exc:
        raise error(f"cannot read {what}: {exc.strerror or exc}", file=str(path)) from None
    record_input(p)
    try:
        return raw.decode("utf-8-sig")
    except UnicodeDecodeError as exc:
        line = raw[:exc.start].count(b"\n") + 1
        raise error(f"not UTF-8 text (byte 0x{raw[exc.start]:02x} at line {line}); save the file "
                    "as UTF-8", file=str(path)) from None


# YAML 1.2 floats: PyYAML's 1.1 resolver reads 1e9, -1e300 and 1.0e9 as strings
_FLOAT_12 = re.compile(r"""^(?:[-+]?(?:[0-9][0-9_]*\.[0-9_]*|\.[0-9][0-9_]*)(?:[eE][-+]?[0-9]+)?
                        |[-+]?[0-9][0-9_]*[eE][-+]?[0-9]+
                        |[-+]?\.(?:inf|Inf|INF)
                        |\.(?:nan|NaN|NAN))$""", re.X)


class _Resolver(yaml.resolver.Resolver):
    pass


_Resolver.yaml_implicit_resolvers = {k: [(tag, rx) for tag, rx in v if tag != "tag:yaml.org,2002:float"]
                                     for k, v in yaml.resolver.Resolver.yaml_implicit_resolvers.items()}
_Resolver.add_implicit_resolver("tag:yaml.org,2002:float", _FLOAT_12, list("-+0123456789."))


class SafeLoader(yaml.reader.Reader, yaml.scanner.Scanner, yaml.parser.Parser,
                 yaml.composer.Composer, yaml.constructor.SafeConstructor, _Resolver):
    """PyYAML's safe loader with limits: nesting depth, alias expansion, duplicate keys refused."""

    def __init__(self, stream):
        yaml.reader.Reader.__init__(self, stream)
        yaml.scanner.Scanner.__init__(self)
        yaml.parser.Parser.__init__(self)
        yaml.composer.Composer.__init__(self)
        yaml.constructor.SafeConstructor.__init__(self)
        _Resolver.__init__(self)
        self._depth = 0

    def compose_node(self, parent, index):
        if self.check_event(yaml.events.AliasEvent):
            return super().compose_node(parent, index)
        self._depth += 1
        if self._depth > MAX_DEPTH:
            raise yaml.composer.ComposerError(None, None, f"nested deeper than {MAX_DEPTH} levels",
                                              self.peek_event().start_mark)
        try:
            return super().compose_node(parent, index)
        finally:
            self._depth -= 1

    def construct_mapping(self, node, deep=False):
        if isinstance(node, yaml.MappingNode):
            seen = {}
            for k, _ in node.value:
                if isinstance(k, yaml.ScalarNode):
                    if k.value in seen:
                        raise yaml.constructor.ConstructorError(
                            None, None, f"duplicate key {k.value!r} (first on line {seen[k.value] + 1})",
                            k.start_mark)
                    seen[k.value] = k.start_mark.line
        return super().construct_mapping(node, deep=deep)


def _expanded_size(node, memo, stack=()) -> int:
    """Nodes of the document with every alias expanded (memoised: linear in the composed size)."""
    key = id(node)
    if key in memo:
        return memo[key]
    if isinstance(node, yaml.ScalarNode):
        n = 1
    elif isinstance(node, yaml.SequenceNode):
        n = 1 + sum(_expanded_size(c, memo) for c in node.value)
    else:
        n = 1 + sum(_expanded_size(k, memo) + _expanded_size(v, memo) for k, v in node.value)
    memo[key] = n
    return n


def _composed_count(node, seen) -> int:
    if id(node) in seen:
        return 0
    seen.add(id(node))
    if isinstance(node, yaml.ScalarNode):
        return 1
    if isinstance(node, yaml.SequenceNode):
        return 1 + sum(_composed_count(c, seen) for c in node.value)
    return 1 + sum(_composed_count(k, seen) + _composed_count(v, seen) for k, v in node.value)


def parse_yaml(text: str, file=None):
    """One YAML document through the safe loader; errors are a ConfigError naming ``file``."""
    loader = SafeLoader(text)
    try:
        node = loader.get_single_node()
        if node is None:
            raise ConfigError("empty document: the file has no keys", file=file)
        extra = _expanded_size(node, {}) - _composed_count(node, set())
        if extra > MAX_ALIAS_EXPANSION:
            raise ConfigError(f"aliases expand to {extra} more nodes than written (at most "
                              f"{MAX_ALIAS_EXPANSION}): refusing an alias bomb", file=file)
        return loader.construct_document(node)
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        where = f" (line {mark.line + 1})" if mark else ""
        raise ConfigError(f"not valid YAML{where}: {getattr(exc, 'problem', None) or exc}",
                          file=file) from None
    except (ValueError, OverflowError, RecursionError) as exc:   # e.g. an int of 5000 digits
        raise ConfigError(f"not valid YAML: {str(exc)[:200]}", file=file) from None
    finally:
        loader.dispose()


def load_yaml(path: str | Path) -> dict:
    """Read a YAML mapping through the one safe loader; every problem is a ConfigError naming the file.

    UTF-8 (BOM accepted), no duplicate keys, nesting at most ``MAX_DEPTH``, aliases adding at
    most ``MAX_ALIAS_EXPANSION`` nodes, YAML 1.2 floats (``1e9`` is a number). An empty
    document (or only ``---``) is an error, as is a top level that is not a mapping.
    """
    text = read_text(path, what="config file")
    data = parse_yaml(text, file=str(path))
    if data is None:
        raise ConfigError("empty document: the file has no keys", file=str(path))
    if not isinstance(data, dict):
        raise ConfigError("the top level must be a mapping of keys", file=str(path))
    if not data:
        raise ConfigError("empty document: the file has no keys", file=str(path))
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


def _short(v) -> str:
    """repr of a value for a message, cut to 80 characters."""
    r = repr(v) if not isinstance(v, int) or abs(v) < 10**30 else f"an integer of {len(str(abs(v)))} digits"
    return r if len(r) <= 80 else r[:77] + "..."


def as_float(v: Any, ctx: Ctx, *, min=None, max=None, allow_none=False):
    if v is None and allow_none:
        return None
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        raise ctx.error(f"must be a number, got {_short(v)}")
    try:
        v = float(v)
    except OverflowError:
        raise ctx.error(f"must be a finite number, got an integer of {len(str(abs(v)))} digits") from None
    if not math.isfinite(v):
        raise ctx.error(f"must be finite, got {_short(v)}")
    if min is not None and v < min:
        raise ctx.error(f"must be >= {min}, got {_short(v)}")
    if max is not None and v > max:
        raise ctx.error(f"must be <= {max}, got {_short(v)}")
    return v


def as_int(v: Any, ctx: Ctx, *, min=None, max=None):
    if isinstance(v, bool) or not isinstance(v, int):
        raise ctx.error(f"must be an integer, got {_short(v)}")
    if min is not None and v < min:
        raise ctx.error(f"must be >= {min}, got {_short(v)}")
    if max is not None and v > max:
        raise ctx.error(f"must be <= {max}, got {_short(v)}")
    return v


def as_str(v: Any, ctx: Ctx, choices=None) -> str:
    if not isinstance(v, str):
        raise ctx.error(f"must be a string, got {_short(v)}")
    if choices is not None and v not in choices:
        raise ctx.error(f"must be one of {', '.join(choices)}, got {_short(v)}")
    return v


def as_bool(v: Any, ctx: Ctx) -> bool:
    if not isinstance(v, bool):
        raise ctx.error(f"must be true or false, got {_short(v)}")
    return v


def as_float_list(v: Any, ctx: Ctx, length=None) -> list:
    if not isinstance(v, (list, tuple)):
        raise ctx.error(f"must be a list of numbers, got {_short(v)}")
    if length is not None and len(v) != length:
        raise ctx.error(f"must have {length} entries, got {len(v)}")
    return [as_float(x, ctx.sub(i)) for i, x in enumerate(v)]

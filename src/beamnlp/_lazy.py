"""Lazy exports for the package ``__init__``s (PEP 562): a name is imported on first access.

``import beamnlp`` and the light layers stay cheap (no CasADi, no matplotlib) until a name
that needs them is used.
"""
from __future__ import annotations

import importlib


def lazy(package: str, exports: dict):
    """(__getattr__, __dir__) for a package whose ``exports`` map a name to its module."""

    def __getattr__(name):
        mod = exports.get(name)
        if mod is None:
            raise AttributeError(f"module {package!r} has no attribute {name!r}")
        value = getattr(importlib.import_module(mod, package), name)
        globals_ = importlib.import_module(package).__dict__
        globals_[name] = value               # next access is a plain attribute
        return value

    def __dir__():
        return sorted(set(importlib.import_module(package).__dict__) | set(exports))

    return __getattr__, __dir__

"""Errors that the command line turns into one clear message and exit code 2."""
from __future__ import annotations


class InputError(Exception):
    """Bad input: a config, data file or argument. The message names the file and key or row."""

    def __init__(self, message: str, *, file: str | None = None, key: str | None = None,
                 row: int | None = None):
        self.file, self.key, self.row = file, key, row
        where = []
        if file:
            where.append(str(file))
        if key:
            where.append(f"key '{key}'")
        if row is not None:
            where.append(f"row {row}")
        super().__init__((": ".join([", ".join(where), message])) if where else message)
        self.bare = message


class ConfigError(InputError):
    """A malformed YAML config (unknown key, wrong type, bad value, missing file)."""


class DataError(InputError):
    """A malformed experiment file (docs/formats.md, section 3)."""

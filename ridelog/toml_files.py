"""Reading TOML files (scenarios, estimator settings): every way a file can be unusable is one line
naming the file, raised as `ConfigError`. Imports nothing from ridelog but its errors."""

from __future__ import annotations

import tomllib
from pathlib import Path
from typing import Any

from ridelog.errors import ConfigError


def read_toml(path: str | Path, what: str = "TOML file") -> dict[str, Any]:
    """The table in `path`; `what` names the kind of file in the messages ('scenario file', ...)."""
    path = Path(path)
    try:
        raw = path.read_bytes()
    except FileNotFoundError:
        raise ConfigError(f"{path}: {what} not found") from None
    except IsADirectoryError:
        raise ConfigError(f"{path}: is a directory, not {_article(what)} {what}") from None
    except NotADirectoryError:  # a parent is a regular file
        raise ConfigError(f"{path}: {what} not found (a parent is not a directory)") from None
    except PermissionError:
        raise ConfigError(f"{path}: cannot read {_article(what)} {what}: permission denied") from None
    except OSError as exc:
        raise ConfigError(f"{path}: cannot read {_article(what)} {what}: {exc.strerror or exc}") from None
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise ConfigError(f"{path}: not a TOML text file (not UTF-8 at byte {exc.start})") from None
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        first = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
        raise ConfigError(f"{path}: not valid TOML: {first}") from None


def _article(noun: str) -> str:
    return "an" if noun[:1].lower() in "aeiou" else "a"

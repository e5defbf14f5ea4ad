"""One-line descriptions of pydantic validation errors, naming the dotted key."""

from __future__ import annotations

from typing import Any

import pydantic

#: Discriminator tags pydantic puts in error locations of tagged unions; not part of the key.
_UNION_TAGS = ("bump", "markov", "iso8608", "flat")


def validation_error_key(exc: pydantic.ValidationError) -> str:
    """The dotted key of the first error ('' for an error of the whole table)."""
    return ".".join(str(p) for p in exc.errors()[0]["loc"] if not _is_union_tag(p))


def describe_validation_error(exc: pydantic.ValidationError) -> str:
    """The first error as 'dotted.key: message', with a count of the others."""
    err = exc.errors()[0]
    loc = validation_error_key(exc)
    kind, msg = err["type"], err["msg"]
    if kind in ("extra_forbidden", "unexpected_keyword_argument"):
        msg = "unknown key"
    elif kind == "value_error":
        msg = msg.removeprefix("Value error, ")
    elif "input" in err and kind != "missing" and not isinstance(err["input"], dict):
        msg = f"{msg} (got {err['input']!r})"
    more = f" (and {exc.error_count() - 1} more)" if exc.error_count() > 1 else ""
    return f"{loc + ': ' if loc else ''}{msg}{more}"


def _is_union_tag(part: Any) -> bool:
    return part in _UNION_TAGS

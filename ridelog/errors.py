"""User-facing errors: the CLI prints them as one line on stderr and exits non-zero, without a traceback.

Two kinds, told apart by the exit status (docs/cli.md):

- `UsageError` (exit status 2): what the user gave cannot be used: an option, a scenario or settings file,
  an input or output path. Raised before the work starts wherever it can be checked then.
- `RidelogFailure` (exit status 1): the input was usable but the work failed: a damaged log (`LogError`),
  an output that could not be written once the work was done.
"""


class RidelogError(Exception):
    """Base of every error caused by the user's input or environment (files, options), not by a bug."""

    exit_code = 2


class UsageError(RidelogError):
    """A bad option, file name or path: the command cannot start as given (exit status 2)."""

    exit_code = 2


class ConfigError(UsageError):
    """A scenario or estimator configuration file (or an option overriding one) is malformed or has a bad value."""


class RidelogFailure(RidelogError):
    """The work started and failed: a damaged log, an output that could not be written (exit status 1)."""

    exit_code = 1


class LogError(RidelogFailure):
    """An MCAP log is truncated, corrupt, or lacks what is needed."""

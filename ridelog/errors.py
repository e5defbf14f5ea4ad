"""User-facing errors: the CLI prints them as one line and exits non-zero, without a traceback."""


class RidelogError(Exception):
    """Base of every error caused by the user's input (files, options), not by a bug."""

    exit_code = 2


class ConfigError(RidelogError):
    """A scenario or estimator configuration file is malformed or has a bad value."""


class LogError(RidelogError):
    """An MCAP log is missing, truncated, corrupt, or lacks what is needed."""

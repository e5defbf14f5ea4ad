"""ridelog: record half-car scenarios as MCAP logs, replay them through estimators."""

__version__ = "0.1.0"

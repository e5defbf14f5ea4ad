"""What a replay produced, besides the estimators' own state."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field

from ridelog.logformat import topics as T
from ridelog.replay.logfile import LogSummary
from ridelog.replay.source import StreamStatus


@dataclass
class ReplayOutcome:
    """The results rows, what the log held and how far it was readable, and what was rejected."""

    rows: Sequence[dict]  # `rows.ResultRows`: kept as columns, read as dicts
    summary: LogSummary
    status: StreamStatus
    counts: dict[str, int] = field(default_factory=dict)  # messages read per topic
    wheel_rejected: int = 0
    map_rejected: int = 0
    time_rejected: int = 0  # samples and camera frames whose log time repeats or goes back, dropped

    @property
    def lost_seconds(self) -> float:
        """Scenario duration not replayed (a truncated log), from the run metadata."""
        run = self.summary.metadata.get(T.RUN_METADATA, {})
        if "duration_s" not in run:
            return 0.0
        return max(0.0, float(run["duration_s"]) - (self.status.last_ns / 1e9 + 1e-3))

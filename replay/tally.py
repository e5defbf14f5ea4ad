"""What a replay counts as it reads the log (messages per topic, what it rejects), for its outcome."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field

from ridelog.replay.logfile import LogSummary
from ridelog.replay.outcome import ReplayOutcome
from ridelog.replay.source import StreamStatus


@dataclass
class Tally:
    """Counted while the blocks are read: the messages of each topic, the samples and camera frames
    whose log time repeats or goes back (dropped), and the map's landmarks rejected."""

    counts: dict[str, int] = field(default_factory=dict)
    time_rejected: int = 0
    map_rejected: int = 0

    def outcome(self, rows: Sequence[dict], summary: LogSummary, status: StreamStatus, wheel_rejected: int) -> ReplayOutcome:
        """The replay's outcome: its rows, what the log held and how far it was readable, and the counts."""
        return ReplayOutcome(
            rows=rows, summary=summary, status=status, counts=self.counts,
            wheel_rejected=wheel_rejected, map_rejected=self.map_rejected, time_rejected=self.time_rejected,
        )

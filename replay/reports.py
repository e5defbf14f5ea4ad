"""One estimator's reports on a run of frames, by name: what the engine hands the results rows and the sinks."""

from __future__ import annotations

from collections.abc import Sequence
from typing import NamedTuple

from ridelog.estimator.base import FrameReport, FrameReports


class EstimatorRun(NamedTuple):
    """One estimator's reports on a run of frames, their numbers stacked (`FrameReports`)."""

    name: str
    reports: FrameReports

    @classmethod
    def of(cls, name: str, reports: Sequence[FrameReport]) -> EstimatorRun:
        """The run of `track`'s reports: a list stacked, `FrameReports` as they are."""
        return cls(name, reports if isinstance(reports, FrameReports) else FrameReports.stack(reports))


__all__ = ["EstimatorRun"]

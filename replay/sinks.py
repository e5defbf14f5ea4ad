"""What watches a replay as it happens (the Rerun recording, for one), what it is given, and what
takes the results rows as they come (`ResultsSink`)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import NamedTuple, Protocol

import numpy as np

from ridelog.estimator.base import CameraModel, Estimator, FrameReport, LandmarkMap, Observation
from ridelog.replay.buffers import Samples
from ridelog.replay.logfile import LogSummary
from ridelog.replay.reports import EstimatorRun


class ReplaySink(Protocol):
    """Something that watches a replay as it happens."""

    #: Keep every n-th truth and road sample for the sink (0: none).
    truth_decimation: int

    def begin(self, summary: LogSummary, landmarks: LandmarkMap, camera: CameraModel, estimators: list[Estimator]) -> None: ...

    def samples(self, accel_t: np.ndarray, accel: np.ndarray, wheel_t: np.ndarray, x_w: np.ndarray,
                truth_t: np.ndarray, truth: np.ndarray, road_t: np.ndarray, road: np.ndarray) -> None:
        """Samples up to the next frame (times in s): measured accelerations (n, 2), the wheel motion
        x_w (m, 4), decimated truth (TruthState fields, × 14) and road (RoadInput fields, × 3)."""

    def frame(self, frame: Observation, truth: np.ndarray | None, reports: list[tuple[str, FrameReport]]) -> None: ...

    # Optional: `frame_run(run: FrameRun)` takes a run of frames at once, as `samples(...)` then
    # `frame(...)` for each frame would (RerunRecording): the samples concatenated over the run, the
    # estimators' numbers stacked.


class ResultsSink(Protocol):
    """What takes a replay's results rows as they come (instead of the engine keeping them)."""

    #: Frames of rows per `rows` call.
    batch_frames: int

    def begin(self, estimators: list[Estimator], summary: LogSummary) -> None:
        """The estimators, in order (the offline ones among them: `Estimator.offline`), and the log's
        summary (its truth channels, its run metadata): what the table's columns are (`replay.results.schema`)."""

    def rows(self, rows: list[dict]) -> None:
        """The next `batch_frames` frames' rows of the online estimators (fewer at the end):
        frame by frame, the estimators in order within a frame."""

    def offline_rows(self, name: str, rows: list[dict]) -> None:
        """An offline estimator's rows, one per frame, after the last `rows` call."""

    # Optional: `columns(rows: RowColumns)` takes a batch `rows` would take, given as numpy columns
    # (the rows all alike: the built-in estimators'); without it the engine gives their dicts to `rows`.


class SinkSamples(NamedTuple):
    """The decimated truth (TruthState fields) and road (RoadInput fields) samples only the sinks get (times in ns)."""

    truth: Samples
    road: Samples

    def split_at(self, frame_ns: list[int]) -> list[SinkSamples]:
        """Cut at the frame times, as a take per frame would."""
        return [SinkSamples(*parts) for parts in zip(self.truth.split_at(frame_ns), self.road.split_at(frame_ns))]


@dataclass(frozen=True)
class FrameRun:
    """A run of frames the engine processed together, for a sink's `frame_run`: what `samples` and
    `frame` per frame would have been given, the samples concatenated (times in s)."""

    frames: list[Observation]
    truths: list[np.ndarray | None]  # the truth at each frame (TruthState fields), None where none
    accel_t: np.ndarray
    accel: np.ndarray  # (n, 2) measured accelerations
    wheel_t: np.ndarray
    x_w: np.ndarray  # (m, 4) wheel motion
    truth_t: np.ndarray
    truth: np.ndarray  # (p, 14) decimated truth
    road_t: np.ndarray
    road: np.ndarray  # (q, 3) decimated road
    estimators: list[EstimatorRun]  # the online estimators, in order

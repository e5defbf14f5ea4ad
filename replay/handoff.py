"""What a replay hands on as it processes runs of frames: the results rows (`RowKeeper`: kept, or
handed to a results sink in batches) and what the sinks watch (`SinkFeed`: a `FrameRun` at once,
or samples + frame per frame).

Each run of frames gives one results row per frame and estimator (`replay.results.rows`), frame by frame,
the estimators in order within a frame, with the truth at the frame time where the log has it.
Offline estimators (smoothers) revise every frame at the end: their rows are replaced then.
"""

from __future__ import annotations

import numpy as np

from ridelog.estimator.base import CameraModel, Estimator, FrameReport, LandmarkMap, Observation
from ridelog.replay.logfile import LogSummary
from ridelog.replay.reports import EstimatorRun
from ridelog.replay.results.rows import ResultRows, RowColumns, result_columns, result_rows
from ridelog.replay.sinks import FrameRun, ReplaySink, ResultsSink, SinkSamples
from ridelog.replay.stepping import SeenFrame
from ridelog.replay.wheel_feed import WheelRun, WheelSpan


class RowKeeper:
    """The results rows: kept as columns where the rows of a run are all alike (`ResultRows`), or,
    with a results sink, handed to it every `batch_frames` frames (the online estimators' only)."""

    def __init__(self, estimators: list[Estimator], results: ResultsSink | None) -> None:
        self.rows = ResultRows()
        self.results = results  # where the rows go, in batches (None: kept in self.rows)
        # with a results sink, the online estimators' rows wait here for the next batch
        self.streamed = [not getattr(e, "offline", False) for e in estimators] if results is not None else None
        self.batch_rows = results.batch_frames * max(1, sum(self.streamed)) if results is not None else 0

    def begin(self, estimators: list[Estimator], summary: LogSummary) -> None:
        """Tell the results sink (if any) the estimators and the log (`ResultsSink.begin`)."""
        if self.results is not None:
            self.results.begin(estimators, summary)

    def keep(self, tracked: list[EstimatorRun], frames: list[Observation], truths: list[np.ndarray | None],
             body: np.ndarray | None, wheel_rejected: list[int], states: list[dict[str, float]] | None) -> None:
        """The run's results rows: frame by frame, the estimators in order within a frame (`body`: the
        truths' body states where every frame has its truth; `states`: the truth of the states beyond
        the body, where an estimator reports them). With a results sink, only the online estimators'
        (the offline ones' come from `offline`), handed over every `batch_frames` frames."""
        if self.streamed is not None:
            tracked = [run for run, streamed in zip(tracked, self.streamed) if streamed]
        columns = None
        if states is None and body is not None:
            observed = np.array([len(frame.ids) for frame in frames], dtype=np.int64)
            parts = [result_columns(run, frames, truths, wheel_rejected, body, observed) for run in tracked]
            if parts and all(p is not None for p in parts):
                columns = RowColumns.interleaved(parts)
        if columns is not None:
            self.rows.add(columns)
        else:
            rows = [result_rows(run, frames, truths, wheel_rejected, states, body) for run in tracked]
            self.rows.add([rows_of_e[k] for k in range(len(frames)) for rows_of_e in rows])
        if self.results is not None:
            self.hand(self.batch_rows)

    def hand_all(self) -> None:
        """Give the results sink (if any) every row kept."""
        if self.results is not None:
            self.hand(0)

    def hand(self, batch: int) -> None:
        """Give the results sink the rows kept, `batch` at a time (all of them if 0): as columns to a sink
        that takes them (`ResultsSink.columns`), else as dicts."""
        take_columns = getattr(self.results, "columns", None)
        while len(self.rows) and len(self.rows) >= batch:
            part = self.rows.take(batch or None)
            if isinstance(part, RowColumns):
                if callable(take_columns):
                    take_columns(part)
                    continue
                part = part.dicts()
            self.results.rows(part)

    def offline(self, name: str, reports: list[FrameReport], seen: list[SeenFrame], wheel_rejected: int) -> None:
        """An offline estimator's final reports: its rows replaced (or handed to the results sink)."""
        seen = seen[: len(reports)]
        rows = result_rows(EstimatorRun.of(name, reports), [s.frame for s in seen], [s.truth for s in seen],
                           [wheel_rejected] * len(reports))
        if self.results is not None:
            self.results.offline_rows(name, rows)
        else:
            rows = iter(rows)
            self.rows = ResultRows([next(rows) if row["estimator"] == name else row for row in self.rows])


class SinkFeed:
    """The sinks of a replay: those with `frame_run` take each run at once, the others frame by frame."""

    def __init__(self, sinks: tuple[ReplaySink, ...]) -> None:
        self.sinks = sinks
        # the sinks given samples + frame per frame (those without `frame_run`)
        self.frame_by_frame = [sink for sink in sinks if not callable(getattr(sink, "frame_run", None))]
        #: every n-th truth and road sample the sinks are given (0: none)
        self.truth_every = max((s.truth_decimation for s in sinks), default=0)

    def begin(self, summary: LogSummary, landmarks: LandmarkMap, camera: CameraModel, estimators: list[Estimator]) -> None:
        for sink in self.sinks:
            sink.begin(summary, landmarks, camera, estimators)

    def show(self, frames: list[Observation], frame_ns: list[int], truths: list[np.ndarray | None], wheel: WheelRun,
             online: list[EstimatorRun], samples: SinkSamples) -> None:
        """Give the sinks the run: a `FrameRun` to those that take one, samples + frame per frame to the others."""
        whole: FrameRun | None = None
        parts: list[SinkSamples] | None = None
        for sink in self.sinks:
            frame_run = getattr(sink, "frame_run", None)
            if callable(frame_run):  # a sink that takes the run at once
                if whole is None:
                    whole = _frame_run(frames, truths, wheel, samples, online)
                frame_run(whole)
                continue
            if parts is None:
                parts = samples.split_at(frame_ns)
            for k, (frame, span, part) in enumerate(zip(frames, wheel.spans, parts)):
                _give_samples(sink, span, part)
                sink.frame(frame, truths[k], [(run.name, run.reports[k]) for run in online])

    def offline(self, name: str, reports: list[FrameReport], seen: list[SeenFrame]) -> None:
        """An offline estimator's final reports, frame by frame."""
        for sink in self.sinks:
            for report, s in zip(reports, seen):
                sink.frame(s.frame, s.truth, [(name, report)])

    def drain(self, span: WheelSpan, samples: SinkSamples) -> None:
        """The samples after the last frame (the estimators have no use for them)."""
        for sink in self.sinks:
            _give_samples(sink, span, samples)


def _give_samples(sink: ReplaySink, span: WheelSpan, samples: SinkSamples) -> None:
    """A sink's `samples` call (times in s)."""
    truth, road = samples
    sink.samples(span.accel_t, span.accel, span.times, span.x_w, truth.times / 1e9, truth.values, road.times / 1e9,
                 road.values)


def _frame_run(frames: list[Observation], truths: list[np.ndarray | None], wheel: WheelRun, samples: SinkSamples,
               online: list[EstimatorRun]) -> FrameRun:
    """The run for a sink's `frame_run`: the samples concatenated (times in s)."""
    accel_t, accel = wheel.accelerations
    truth, road = samples
    return FrameRun(frames=frames, truths=truths, accel_t=accel_t / 1e9, accel=accel, wheel_t=wheel.times, x_w=wheel.x_w,
                    truth_t=truth.times / 1e9, truth=truth.values, road_t=road.times / 1e9, road=road.values,
                    estimators=online)

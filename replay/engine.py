"""The replay engine: one pass over a log, feeding several estimators in log-time order.

The log comes in blocks (`replay.source.MessageBlock`: a chunk group's messages in log-time order,
as columns). Per block the engine decodes each sample channel in bulk (`replay.messages`) and
appends the rows to per-channel buffers (`replay.buffers`, `replay.wheel_feed`); the few other
messages (camera frames, camera info, map) are handled one by one at their place in the order. A
camera frame is held until the stream has passed its timestamp (so messages with equal timestamps
are all in, whatever their order in the file); then the wheel samples up to the frame are turned
into wheel motion x_w once, shared by all estimators, each estimator propagates through them (or,
one that declares `wheel_input = "accelerations"`, through the accelerometer samples themselves,
joined to the /wheel/state rows if it asks for them: `wheel_states`) and
updates with the frame, and one results row per estimator is kept (`replay.rows`), with the truth
at the frame time where the log has it (for the states beyond the body an estimator reports,
`Estimator.reported_states`: the wheel states, the road under each tyre and the accelerometer
biases). A frame only ever takes samples at or before its own time, and the blocks come in log-time
order, so buffering the rest of a block, or of the next blocks until `RUN_FRAMES` frames are ready,
first changes nothing; the sinks are given each run as it is processed (`FrameRun`, or frame by frame).

A sample whose log time repeats or goes back from the last one kept on its channel, and a camera
frame whose time does not come after the previous frame's, is dropped before the estimators see it
and counted (`ReplayOutcome.time_rejected`): each channel reaches the filters strictly in time order.
"""

from __future__ import annotations

import gc
from bisect import bisect_left
from pathlib import Path
from typing import NamedTuple

import numpy as np

from ridelog.errors import LogError
from ridelog.estimator.base import ACCELERATIONS, CameraModel, Estimator, FrameStep, LandmarkMap, Observation
from ridelog.estimator.config import EstimatorSettings
from ridelog.logformat import messages as pb
from ridelog.logformat import topics as T
from ridelog.logformat.blocks import BlockDecoder
from ridelog.progress import progress_bar
from ridelog.replay.buffers import EncodedTruthBuffer, SampleBuffer, TruthBuffer, TruthRows
from ridelog.replay.channels import check_channels, read_topics, required_topics, wants_wheel_states
from ridelog.replay.logfile import LogSummary, read_summary
from ridelog.replay.messages import (
    camera_model,
    decode_message,
    decode_rows,
    landmark_map,
    observation,
    parse_frames,
    undecodable,
)
from ridelog.replay.outcome import ReplayOutcome
from ridelog.replay.reports import EstimatorRun
from ridelog.replay.rows import TRUTH_COLUMNS, ResultRows, RowColumns, StateTruth, result_columns, result_rows
from ridelog.replay.sinks import FrameRun, ReplaySink, ResultsSink, SinkSamples
from ridelog.replay.source import MessageBlock, StreamStatus, iter_log_blocks
from ridelog.replay.wheel_feed import WheelFeed, WheelRun, WheelSpan, wheel_sample_interval

_ACCEL = BlockDecoder(pb.WheelAcceleration)
_TRUTH = BlockDecoder(pb.TruthState)
_ROAD = BlockDecoder(pb.RoadInput)
_WHEEL = BlockDecoder(pb.WheelState)
_ONE_BY_ONE = (T.CAMERA_LANDMARKS.topic, T.CAMERA_INFO.topic, T.MAP_LANDMARKS.topic)
#: Ready frames wait for this many before they are processed in one run (the blocks come in log-time
#: order, so the samples of later blocks are all after a ready frame's time), with sinks or without.
RUN_FRAMES = 400


class SeenFrame(NamedTuple):
    """A frame processed, kept with its truth for the offline estimators' final reports."""

    frame: Observation
    truth: np.ndarray | None


class _Engine:
    def __init__(
        self, path: Path, estimators: list[Estimator], settings: EstimatorSettings, sinks: tuple[ReplaySink, ...] = (),
        results: ResultsSink | None = None,
    ) -> None:
        self.path = path
        self.estimators = estimators
        self.settings = settings
        self.sinks = sinks
        # the sinks given samples + frame per frame (those without `frame_run`)
        self.frame_by_frame = [sink for sink in sinks if not callable(getattr(sink, "frame_run", None))]
        self.wheel_source = settings.wheel_motion.source
        # which estimators propagate through the accelerometer samples instead of x_w
        self.on_accelerations = [getattr(e, "wheel_input", None) == ACCELERATIONS for e in estimators]
        # and which of those take the wheel-state rows beside them (`Estimator.wheel_states`)
        self.with_states = [wants_wheel_states(e) for e in estimators]
        self.wheel = WheelFeed(self.wheel_source, accelerations=self.wheel_source == "accelerometer" or bool(sinks)
                               or any(self.on_accelerations), wheel_states=any(self.with_states))
        # the truth of the states beyond the body, wanted if an estimator reports them
        self.state_truth: StateTruth | None = None
        self.road_truth = TruthBuffer(3) if any(getattr(e, "reported_states", ()) for e in estimators) else None
        self.truth_every = max((s.truth_decimation for s in sinks), default=0)
        self.landmarks: LandmarkMap | None = None
        self.camera: CameraModel | None = None
        self.started = False
        self.pending: list[Observation] = []  # frames decoded, waiting for their processing point
        self.ready: list[Observation] = []  # frames past their processing point, to process in one go
        self.truth_samples, self.road_samples = SampleBuffer((len(_TRUTH.field_names),)), SampleBuffer((3,))
        self.truth = EncodedTruthBuffer(_TRUTH)
        self.channel_topics: dict[int, str] = {}
        self.frame_at_arrival = settings.replay.frame_time == "arrival"
        self.rows = ResultRows()  # kept as columns where the rows of a run are all alike
        self.counts: dict[str, int] = {}
        self.kept: dict[str, int] = {}  # samples kept per channel
        self.last_ns: dict[str, int] = {}  # the log time of the last sample kept per channel
        self.last_frame_ns = -1  # the time of the last camera frame kept
        self.map_rejected = 0
        self.time_rejected = 0
        self.offline = [e for e in estimators if getattr(e, "offline", False)]
        self.frames_seen: list[SeenFrame] = []  # kept only for offline estimators
        self.results = results  # where the rows go, in batches (None: kept in self.rows)
        # with a results sink, the online estimators' rows wait here for the next batch
        self.streamed = [not getattr(e, "offline", False) for e in estimators] if results is not None else None
        self.batch_rows = results.batch_frames * max(1, sum(self.streamed)) if results is not None else 0

    # -- per block ----------------------------------------------------------------------------
    def handle_block(self, block: MessageBlock) -> None:
        """Buffer the block's samples, then handle its frames and one-off messages in log-time order,
        processing every pending frame where the message-by-message order would have."""
        log_time = block.log_time
        events: dict[int, str] = {}  # position -> topic, for the messages handled one by one
        for cid, rows in _channel_rows(block.channel_id).items():
            topic = self._topic(cid)
            before = self.counts.get(topic, 0)
            self.counts[topic] = before + rows.size
            if topic in _ONE_BY_ONE:
                events.update(dict.fromkeys(rows.tolist(), topic))
            else:
                self._samples(topic, block, self._in_time_order(topic, rows, block.log_time[rows]))
        # A frame is processed before the first later message past its time (flush_frames_before):
        # the positions where that can happen are all there is to visit besides the events.
        stops = set(events)
        if self.pending:
            stops.update(np.searchsorted(log_time, [_frame_ns(f) for f in self.pending], side="right").tolist())
        frames_at = np.sort(np.array([p for p, topic in events.items() if topic == T.CAMERA_LANDMARKS.topic], dtype=np.int64))
        if frames_at.size:
            t_ns = (log_time if self.frame_at_arrival else block.publish_time)[frames_at]
            stops.update(np.maximum(frames_at + 1, np.searchsorted(log_time, t_ns, side="right")).tolist())
        parsed = dict(zip(frames_at.tolist(), parse_frames(block, frames_at))) if frames_at.size else {}
        visits = sorted(stops)
        visits = visits[: bisect_left(visits, len(block))]
        # camera frames alone: the visits only move frames to `ready`
        if not (len(events) == frames_at.size and self._frames_alone(block, frames_at, parsed, visits[-1] if visits else None)):
            self._visit(block, events, parsed, visits)
        if len(self.ready) >= RUN_FRAMES:
            self.process_ready()

    def _frames_alone(self, block: MessageBlock, frames_at: np.ndarray, parsed: dict, last: int | None) -> bool:
        """`_visit` of a block whose messages handled one by one are all camera frames: nothing is processed
        before the block's end, so the frames are taken in order and made ready at the last visit (the
        pending frames before the last visit's time, as the visits one after the other would). True: done."""
        positions = frames_at.tolist()
        for p, log_ns, publish_ns in zip(positions, block.log_time[frames_at].tolist(), block.publish_time[frames_at].tolist()):
            if p == last:  # a frame at the last visit comes after its flush
                break
            self._frame_at(block, p, parsed, log_ns, publish_ns)
        if last is None:
            return True
        if self.pending:
            self.flush_frames_before(int(block.log_time[last]))
        if positions and positions[-1] == last:
            self._frame_at(block, last, parsed, int(block.log_time[last]), int(block.publish_time[last]))
        return True

    def _frame_at(self, block: MessageBlock, p: int, parsed: dict, log_ns: int, publish_ns: int) -> None:
        frame = parsed.get(p)
        if frame is not None:
            self._frame(frame, log_ns, publish_ns)
        else:
            self.handle_message(T.CAMERA_LANDMARKS.topic, block.payload(p), log_ns, publish_ns)

    def _visit(self, block: MessageBlock, events: dict[int, str], parsed: dict, visits: list[int]) -> None:
        """Go through the block's visits (positions) in order: the pending frames before each one's time
        made ready, then its message handled (the ready frames processed before a map or camera message)."""
        log_time = block.log_time
        at = np.array(visits, dtype=np.int64)
        for p, log_ns, publish_ns in zip(visits, log_time[at].tolist(), block.publish_time[at].tolist()):
            if self.pending:
                self.flush_frames_before(log_ns)
            topic = events.get(p)
            if topic is not None:
                if topic != T.CAMERA_LANDMARKS.topic:
                    self.process_ready()  # the frames before a map or camera message see the old ones
                frame = parsed.get(p)
                if frame is not None:
                    self._frame(frame, log_ns, publish_ns)
                else:
                    self.handle_message(topic, block.payload(p), log_ns, publish_ns)

    def _topic(self, cid: int) -> str:
        topic = self.channel_topics.get(cid)
        if topic is None:
            ch = self.status.channels.get(cid)
            topic = self.channel_topics[cid] = ch.topic if ch else ""
        return topic

    def _in_time_order(self, topic: str, rows: np.ndarray, times: np.ndarray) -> np.ndarray:
        """The rows of a sample channel whose log time comes after every earlier one kept; the others are counted."""
        last = self.last_ns.get(topic, -1)
        if times[0] > last and (times.size == 1 or bool(np.all(times[1:] > times[:-1]))):
            self.last_ns[topic] = int(times[-1])
            return rows
        keep = times > np.maximum.accumulate(np.concatenate(([last], times[:-1])))
        self.time_rejected += int(keep.size - np.count_nonzero(keep))
        self.last_ns[topic] = max(last, int(times.max()))
        return rows[keep]

    def _samples(self, topic: str, block: MessageBlock, rows: np.ndarray) -> None:
        """Decode and buffer a sample channel's rows of a block (those in time order)."""
        if not rows.size:
            return
        before = self.kept.get(topic, 0)  # the channel's samples kept so far
        self.kept[topic] = before + rows.size
        times = block.log_time[rows]
        if topic in (T.WHEEL_FRONT_ACCEL.topic, T.WHEEL_REAR_ACCEL.topic):
            if self.wheel.accelerations:
                values = decode_rows(_ACCEL, block, rows, topic, self.path).values[:, 0]
                (self.wheel.front if topic == T.WHEEL_FRONT_ACCEL.topic else self.wheel.rear).extend(times, values)
        elif topic == T.WHEEL_STATE.topic:
            if self.wheel.keeps_states:
                self.wheel.states.extend(times, decode_rows(_WHEEL, block, rows, topic, self.path).values)
        elif topic == T.TRUTH_STATE.topic:
            # decoded where a frame uses a row (an undecodable one fails only then)
            self.truth.extend(times, block.data, block.offset[rows], block.length[rows])
            if self.truth_every:
                kept = rows[self._decimated(rows.size, before)]
                self.truth_samples.extend(block.log_time[kept], decode_rows(_TRUTH, block, kept, topic, self.path).values)
        elif topic == T.TRUTH_ROAD.topic:
            if self.road_truth is not None:
                self.road_truth.extend(times, _ROAD.decode(block.data, block.offset[rows], block.length[rows]), before)
            if self.truth_every:
                kept = rows[self._decimated(rows.size, before)]
                self.road_samples.extend(block.log_time[kept], decode_rows(_ROAD, block, kept, topic, self.path).values)

    def _decimated(self, n: int, before: int) -> slice:
        """Which of n new samples the sinks get: every truth_every-th message of the channel."""
        return slice((-before) % self.truth_every, n, self.truth_every)

    def _frame(self, frame: tuple[np.ndarray, np.ndarray], log_time: int, publish_time: int) -> None:
        """A camera frame parsed in bulk (`parse_frames`): as `handle_message` takes it."""
        t_ns = log_time if self.frame_at_arrival else publish_time
        if t_ns <= self.last_frame_ns:  # a frame repeated, or out of time order
            self.time_rejected += 1
            return
        self.last_frame_ns = t_ns
        self.pending.append(Observation(t=t_ns / 1e9, ids=frame[0], xy=frame[1]))

    def handle_message(self, topic: str, data: bytes, log_time: int, publish_time: int) -> None:
        """A camera frame, camera info or map message."""
        if topic == T.CAMERA_LANDMARKS.topic:
            t_ns = log_time if self.frame_at_arrival else publish_time
            if t_ns <= self.last_frame_ns:  # a frame repeated, or out of time order
                self.time_rejected += 1
                return
            self.last_frame_ns = t_ns
            msg = decode_message(pb.LandmarkFrame, data, log_time, topic, self.path)
            self.pending.append(observation(msg, t_ns / 1e9))
        elif topic == T.CAMERA_INFO.topic:
            self.camera = camera_model(decode_message(pb.CameraInfo, data, log_time, topic, self.path), self.path)
        elif topic == T.MAP_LANDMARKS.topic:
            msg = decode_message(pb.LandmarkMap, data, log_time, topic, self.path)
            self.landmarks = landmark_map(msg)
            self.map_rejected += len(msg.landmarks) - len(self.landmarks.ids)

    # -- per run of frames -----------------------------------------------------------------------
    def flush_frames_before(self, t_ns: int | None) -> None:
        """Make every pending frame strictly before t_ns (all of them if None) ready: it is processed,
        in order with the other ready frames, before the next one-off message or a block's end."""
        while self.pending and (t_ns is None or self.pending[0].t * 1e9 < t_ns - 0.5):
            self.ready.append(self.pending.pop(0))

    def _start(self, t0: float) -> None:
        if self.landmarks is None or self.camera is None:
            missing = T.MAP_LANDMARKS.topic if self.landmarks is None else T.CAMERA_INFO.topic
            raise LogError(f"{self.path}: no {missing} message before the first camera frame")
        self.wheel.start(self.settings.wheel_motion.corner_hz, wheel_sample_interval(self.summary, self.wheel_source))
        for e in self.estimators:
            e.start(self.landmarks, self.camera, t0)
        for sink in self.sinks:
            sink.begin(self.summary, self.landmarks, self.camera, self.estimators)
        self.started = True

    def process_ready(self) -> None:
        """`_process_ready`, the cyclic garbage collector paused meanwhile (what a run makes lives until
        its rows are kept: a collection in between would only go through the heap again)."""
        if not self.ready:
            return
        collecting = gc.isenabled()
        if collecting:
            gc.disable()
        try:
            self._process_ready()
        finally:
            if collecting:
                gc.enable()

    def _process_ready(self) -> None:
        """Process the ready frames: each estimator tracks them all in one call (`Estimator.track`),
        its reports stacked once (`EstimatorRun`); then the rows, frame by frame, and the sinks (a
        `FrameRun` at once, or samples + frame per frame), as if each frame had been processed on its
        own (the samples of a frame are the same, the buffers holding only later samples besides)."""
        if not self.ready:
            return
        frames, self.ready = self.ready, []
        if not self.started:
            self._start(0.0)
        frame_ns = [round(f.t * 1e9) for f in frames]
        # each frame's own accelerometer samples only where something takes them frame by frame
        wheel = self.wheel.take_frames(frame_ns, accel_spans=any(self.on_accelerations) or bool(self.frame_by_frame))
        truth = self._truths_at(frame_ns)
        truths = truth.as_list()
        steps = [FrameStep(span.times, span.x_w, frame) for span, frame in zip(wheel.spans, frames)]
        if any(self.on_accelerations):
            accel_steps = [FrameStep(span.accel_t, span.accel, frame) for span, frame in zip(wheel.spans, frames)]
            joined_steps = [FrameStep(span.joined_t, span.joined, frame) for span, frame in zip(wheel.spans, frames)] \
                if any(self.with_states) else []
            tracked = [EstimatorRun.of(e.name, e.track(joined_steps if j else accel_steps if a else steps))
                       for e, a, j in zip(self.estimators, self.on_accelerations, self.with_states)]
        else:
            tracked = [EstimatorRun.of(e.name, e.track(steps)) for e in self.estimators]
        body = truth.values[:, TRUTH_COLUMNS] if truth.found.all() else None
        self._keep_rows(tracked, frames, truths, body, [span.rejected for span in wheel.spans], frame_ns)
        if self.offline:
            self.frames_seen.extend(map(SeenFrame, frames, truths))
        if self.sinks:
            online = [run for e, run in zip(self.estimators, tracked) if not getattr(e, "offline", False)]
            self._show(frames, frame_ns, truths, wheel, online)

    def _keep_rows(self, tracked: list[EstimatorRun], frames: list[Observation], truths: list[np.ndarray | None],
                   body: np.ndarray | None, wheel_rejected: list[int], frame_ns: list[int]) -> None:
        """The run's results rows: frame by frame, the estimators in order within a frame (`body`: the
        truths' body states where every frame has its truth). With a results sink, only the online
        estimators' (the offline ones' come from `finish`), handed over every `batch_frames` frames."""
        states = self._state_truths(truths, frame_ns) if self.road_truth is not None else None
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
            self._hand_rows(self.batch_rows)

    def _hand_rows(self, batch: int) -> None:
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

    def _show(self, frames: list[Observation], frame_ns: list[int], truths: list[np.ndarray | None], wheel: WheelRun,
              online: list[EstimatorRun]) -> None:
        """Give the sinks the run: a `FrameRun` to those that take one, samples + frame per frame to the others."""
        samples = self._sink_samples_until(max(frame_ns))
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

    def _state_truths(self, truths: list[np.ndarray | None], frame_ns: list[int]) -> list[dict[str, float]]:
        """The truth of the states beyond the body at each frame (`StateTruth.at`)."""
        if self.state_truth is None:
            self.state_truth = StateTruth.of_run(self.summary.metadata.get(T.RUN_METADATA, {}))
        out = []
        for truth, t_ns in zip(truths, frame_ns):
            road = self.road_truth.at(t_ns)
            if road is not None and road.error is not None:
                raise undecodable(self.path, T.TRUTH_ROAD.topic, road.log_ns, road.error)
            out.append(self.state_truth.at(truth, road.row if road is not None else None))
        return out

    def _sink_samples_until(self, t_ns: int) -> SinkSamples:
        return SinkSamples(self.truth_samples.take_until(t_ns), self.road_samples.take_until(t_ns))

    def _truths_at(self, frame_ns: list[int]) -> TruthRows:
        """The truth at each frame time (the last at or before it: frames arrive late when the camera
        has latency); a LogError for the first frame whose truth protobuf cannot decode."""
        found = self.truth.rows_at(frame_ns)
        if found.errors:
            k = min(found.errors)
            raise undecodable(self.path, T.TRUTH_STATE.topic, int(found.log_ns[k]), found.errors[k])
        return found

    # -- the end -------------------------------------------------------------------------------
    def _finish_offline(self) -> None:
        """Offline estimators (smoothers) revise every frame at the end: replace their rows."""
        if self.results is not None:
            self._hand_rows(0)
        for e in self.offline:
            reports = e.finish()
            seen = self.frames_seen[: len(reports)]
            rows = result_rows(EstimatorRun.of(e.name, reports), [s.frame for s in seen], [s.truth for s in seen],
                               [self.wheel.rejected] * len(reports))
            if self.results is not None:
                self.results.offline_rows(e.name, rows)
            else:
                rows = iter(rows)
                self.rows = ResultRows([next(rows) if row["estimator"] == e.name else row for row in self.rows])
            for sink in self.sinks:
                for report, s in zip(reports, self.frames_seen):
                    sink.frame(s.frame, s.truth, [(e.name, report)])

    def _drain_sinks(self) -> None:
        """Give the sinks the samples after the last frame (the estimators have no use for them)."""
        if not (self.sinks and self.started):
            return
        end = 2**63 - 1
        span, samples = self.wheel.take_until(end), self._sink_samples_until(end)
        for sink in self.sinks:
            _give_samples(sink, span, samples)

    # -- the pass ------------------------------------------------------------------------------
    def run(self, summary: LogSummary, progress: bool | None) -> ReplayOutcome:
        self.summary = summary
        if self.results is not None:
            self.results.begin([e.name for e in self.estimators], [e.name for e in self.offline])
        status = self.status = StreamStatus()
        run = summary.metadata.get(T.RUN_METADATA, {})
        total = float(run.get("duration_s", summary.duration_s or 0.0))
        bar = progress_bar(progress, total=round(total, 3), unit="s", desc=f"replay {self.path.name}", leave=False)
        shown = 0.0
        topics = read_topics(self.wheel_source, self.wheel.accelerations, bool(self.sinks), road=self.road_truth is not None,
                             wheel_states=self.wheel.wheel_states)
        with bar:
            for block in iter_log_blocks(self.path, status, topics):
                self.handle_block(block)
                t = int(block.log_time[-1]) / 1e9
                if t - shown >= 0.5:
                    bar.update(round(t - shown, 3))
                    shown = t
            self.flush_frames_before(None)
            self.process_ready()
            if not (self.started or status.complete):
                raise LogError(f"{self.path}: no camera frame before the damage ({status.problem})")
            self._finish_offline()
            self._drain_sinks()
        return ReplayOutcome(
            rows=self.rows, summary=summary, status=status, counts=self.counts,
            wheel_rejected=self.wheel.rejected, map_rejected=self.map_rejected, time_rejected=self.time_rejected,
        )


def _channel_rows(channel_id: np.ndarray) -> dict[int, np.ndarray]:
    """Channel id → the positions of its messages in a block (ascending), as `MessageBlock.rows_of`
    gives them, the ids present found by one count instead of a sort."""
    ids = np.flatnonzero(np.bincount(channel_id)).tolist()
    if len(ids) == 1:
        return {ids[0]: np.arange(channel_id.size)}
    return {c: np.flatnonzero(channel_id == c) for c in ids}


def _frame_ns(frame: Observation) -> int:
    return round(frame.t * 1e9)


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


def replay_log(
    path: str | Path, estimators: list[Estimator], settings: EstimatorSettings, progress: bool | None = None,
    sinks: tuple[ReplaySink, ...] = (), results: ResultsSink | None = None,
) -> ReplayOutcome:
    """Replay one log through the estimators, in one pass; sinks watch it happen. The results rows
    are kept in the outcome, or with `results` handed to it in batches (the outcome's rows then empty)."""
    summary = read_summary(path)
    try:
        check_channels(summary, required_topics(estimators, settings))
    except LogError as exc:
        if summary.complete:
            raise
        raise LogError(f"{exc} ({summary.problem})") from None
    return _Engine(Path(path), estimators, settings, tuple(sinks), results).run(summary, progress)


# Names importers take from here; each is defined in its own module.
__all__ = ["EstimatorRun", "FrameRun", "ReplayOutcome", "ReplaySink", "ResultsSink", "check_channels", "replay_log", "required_topics"]

"""The replay engine: one pass over a log, feeding several estimators in log-time order.

The log comes in blocks (`replay.source.MessageBlock`: a chunk group's messages in log-time order,
as columns). Per block the engine decodes each sample channel in bulk (`logformat.blocks`) and
appends the rows to per-channel buffers; the few other messages (camera frames, camera info, map)
are handled one by one at their place in the order. A camera frame is held until the stream has
passed its timestamp (so messages with equal timestamps are all in, whatever their order in the
file); then the wheel samples up to the frame are turned into wheel motion x_w once, shared by all
estimators, each estimator propagates through them and updates with the frame, and one results
row per estimator is kept, with the truth at the frame time where the log has it. A frame only
ever takes samples at or before its own time, so buffering the rest of a block first changes nothing.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Protocol

import numpy as np
from google.protobuf.message import DecodeError
from tqdm import tqdm

from ridelog.errors import LogError
from ridelog.estimator.base import CameraModel, Estimator, FrameReport, LandmarkMap, Observation
from ridelog.estimator.config import EstimatorSettings
from ridelog.estimator.kernels import normalized_squared_errors
from ridelog.logformat import messages as pb
from ridelog.logformat import topics as T
from ridelog.logformat.blocks import BlockDecoder, DecodedBlock
from ridelog.replay.logfile import LogSummary, read_summary
from ridelog.replay.source import MessageBlock, StreamStatus, iter_log_blocks
from ridelog.replay.wheel_motion import AccelerometerWheelMotion, WheelStateMotion
from ridelog.vehicle.camera import CameraGeometry
from ridelog.vehicle.halfcar import BODY_STATE

_ACCEL = BlockDecoder(pb.WheelAcceleration)
_TRUTH = BlockDecoder(pb.TruthState)
_ROAD = BlockDecoder(pb.RoadInput)
_WHEEL = BlockDecoder(pb.WheelState)
_TRUTH_COLUMNS = np.array([_TRUTH.field_names.index(name) for name in BODY_STATE])
_ROW_KEYS = ("t", "estimator", *BODY_STATE, *(f"sd_{name}" for name in BODY_STATE), "nis", "dof", "iterations",
             "landmarks", "observed", "rejected", "diverged", "wheel_rejected")
_NO_TIMES, _NO_ACCEL = np.empty(0, dtype=np.int64), np.empty((0, 2))  # no accelerometer samples wanted
_TRUE_NAMES = tuple(f"true_{name}" for name in BODY_STATE)
_ERR_NAMES = tuple(f"err_{name}" for name in BODY_STATE)


class _SampleBuffer:
    """Time-stamped sample rows waiting for the next frame, in log-time order (ns).

    Rows are never changed in place: what `take_until` returns stays valid."""

    def __init__(self, shape: tuple[int, ...] = ()) -> None:
        self.times = np.empty(0, dtype=np.int64)
        self.values = np.empty((0, *shape))

    def extend(self, times: np.ndarray, values: np.ndarray) -> None:
        if not times.size:
            return
        if self.times.size:
            times, values = np.concatenate((self.times, times)), np.concatenate((self.values, values))
        self.times, self.values = times, values

    def take_until(self, t_ns: int) -> tuple[np.ndarray, np.ndarray]:
        """Remove and return the samples at or before t_ns."""
        n = int(np.searchsorted(self.times, t_ns, side="right"))
        times, values = self.times[:n], self.values[:n]
        self.times, self.values = self.times[n:], self.values[n:]
        return times, values


def _split(times: np.ndarray, values: np.ndarray, frame_ns: list[int]) -> list[tuple[np.ndarray, np.ndarray]]:
    """Samples (times in ns) cut as successive `take_until(t)` calls at the frame times would."""
    cuts = np.maximum.accumulate(np.searchsorted(times, frame_ns, side="right")).tolist()
    return [(times[a:b], values[a:b]) for a, b in zip([0, *cuts[:-1]], cuts)]


class _TruthBuffer:
    """Truth rows since the last frame processed; rows protobuf could not decode fail when used."""

    def __init__(self) -> None:
        self.times = np.empty(0, dtype=np.int64)
        self.values = np.empty((0, len(_TRUTH.field_names)))
        self.errors: dict[int, str] = {}  # row (counted from the first truth message) -> reason
        self.base = 0  # row number of times[0]
        self.head = 0  # the oldest row still wanted

    def extend(self, times: np.ndarray, block: DecodedBlock, first_row: int) -> None:
        keep = slice(self.head, None)
        self.base += self.head
        self.errors = {r: e for r, e in self.errors.items() if r >= self.base}
        self.errors.update({first_row + i: e for i, e in block.errors.items()})
        self.times = np.concatenate((self.times[keep], times))
        self.values = np.concatenate((self.values[keep], block.values))
        self.head = 0

    def at(self, t_ns: int) -> tuple[int, np.ndarray | str] | None:
        """(log time, row or decode error) of the last truth at or before t_ns; None if none."""
        last = int(np.searchsorted(self.times, t_ns, side="right")) - 1
        self.head = max(self.head, last)
        if self.head >= self.times.size or self.times[self.head] > t_ns:
            return None
        row = self.base + self.head
        return int(self.times[self.head]), self.errors.get(row, self.values[self.head].copy())


class ReplaySink(Protocol):
    """Something that watches a replay as it happens (the Rerun recording, for one)."""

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


@dataclass(frozen=True)
class EstimatorRun:
    """One estimator's reports on a run of frames, their numbers stacked (computed once, for the
    results rows and the sinks alike)."""

    name: str
    reports: list[FrameReport]
    x: np.ndarray  # (k, 5) body state
    P: np.ndarray  # (k, 5, 5) its covariance
    nis: np.ndarray  # (k,)
    dof: np.ndarray  # (k,) int
    iterations: np.ndarray  # (k,) int

    @classmethod
    def of(cls, name: str, reports: list[FrameReport]) -> EstimatorRun:
        n = len(BODY_STATE)
        x = np.array([np.asarray(r.x, dtype=float)[:n] for r in reports], dtype=float).reshape(-1, n)
        P = np.array([np.asarray(r.P, dtype=float)[:n, :n] for r in reports], dtype=float).reshape(-1, n, n)
        nis = np.array([r.nis for r in reports], dtype=float)
        dof = np.array([r.dof for r in reports], dtype=np.int64)
        iterations = np.array([r.iterations for r in reports], dtype=np.int64)
        return cls(name, reports, x, P, nis, dof, iterations)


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


@dataclass
class ReplayOutcome:
    """Everything a replay produced, besides the results table."""

    rows: list[dict]
    summary: LogSummary
    status: StreamStatus
    counts: dict[str, int] = field(default_factory=dict)
    wheel_rejected: int = 0
    map_rejected: int = 0

    @property
    def lost_seconds(self) -> float:
        """Scenario duration not replayed (a truncated log), from the run metadata."""
        run = self.summary.metadata.get(T.RUN_METADATA, {})
        if "duration_s" not in run:
            return 0.0
        return max(0.0, float(run["duration_s"]) - (self.status.last_ns / 1e9 + 1e-3))


def required_topics(estimators: list[Estimator], settings: EstimatorSettings) -> list[T.ChannelSpec]:
    specs = [T.CAMERA_INFO, T.MAP_LANDMARKS, T.CAMERA_LANDMARKS]
    if any(e.uses_wheel_motion for e in estimators):
        if settings.wheel_motion.source == "accelerometer":
            specs += [T.WHEEL_FRONT_ACCEL, T.WHEEL_REAR_ACCEL]
        else:
            specs += [T.WHEEL_STATE]
    return specs


def check_channels(summary: LogSummary, specs: list[T.ChannelSpec]) -> None:
    """Every needed channel present, with the expected schema and encoding; else name it."""
    for spec in specs:
        ch = summary.channels.get(spec.topic)
        if ch is None:
            raise LogError(
                f"{summary.path}: missing channel {spec.topic} ({spec.schema_name}); "
                f"the log has {', '.join(summary.channels) or 'no channels'}"
            )
        if ch.schema != spec.schema_name or ch.encoding != "protobuf":
            raise LogError(
                f"{summary.path}: channel {spec.topic} has schema '{ch.schema}' ({ch.encoding}), "
                f"expected {spec.schema_name} (protobuf)"
            )


class _Engine:
    def __init__(
        self, path: Path, estimators: list[Estimator], settings: EstimatorSettings, sinks: tuple[ReplaySink, ...] = ()
    ) -> None:
        self.path = path
        self.estimators = estimators
        self.settings = settings
        self.sinks = sinks
        self.wheel_source = settings.wheel_motion.source
        self.want_accel = self.wheel_source == "accelerometer" or bool(sinks)
        self.truth_every = max((s.truth_decimation for s in sinks), default=0)
        self.landmarks: LandmarkMap | None = None
        self.camera: CameraModel | None = None
        self.started = False
        self.pending: list[Observation] = []  # frames decoded, waiting for their processing point
        self.ready: list[Observation] = []  # frames past their processing point, to process in one go
        self.front, self.rear, self.states = _SampleBuffer(), _SampleBuffer(), _SampleBuffer((4,))
        self.truth_samples, self.road_samples = _SampleBuffer((14,)), _SampleBuffer((3,))
        self.truth = _TruthBuffer()
        self.channel_topics: dict[int, str] = {}
        self.frame_at_arrival = settings.replay.frame_time == "arrival"
        self.rows: list[dict] = []
        self.counts: dict[str, int] = {}
        self.map_rejected = 0
        self.motion = None
        self.offline = [e for e in estimators if getattr(e, "offline", False)]
        self.frames_seen: list[tuple[Observation, object]] = []  # kept only for offline estimators

    # -- per block ----------------------------------------------------------------------------
    def handle_block(self, block: MessageBlock) -> None:
        """Buffer the block's samples, then handle its frames and one-off messages in log-time order,
        processing every pending frame where the message-by-message order would have."""
        log_time = block.log_time
        events: dict[int, str] = {}  # position -> topic, for the messages handled one by one
        for cid, rows in block.rows_of().items():
            topic = self._topic(cid)
            before = self.counts.get(topic, 0)
            self.counts[topic] = before + rows.size
            if topic in (T.CAMERA_LANDMARKS.topic, T.CAMERA_INFO.topic, T.MAP_LANDMARKS.topic):
                events.update(dict.fromkeys(rows.tolist(), topic))
            else:
                self._samples(topic, block, rows, before)
        # A frame is processed before the first later message past its time (flush_frames_before):
        # the positions where that can happen are all there is to visit besides the events.
        stops = set(events)
        for t_ns in [self._frame_ns(f) for f in self.pending]:
            stops.add(int(np.searchsorted(log_time, t_ns, side="right")))
        for p, topic in events.items():
            if topic == T.CAMERA_LANDMARKS.topic:
                t_ns = int(log_time[p] if self.frame_at_arrival else block.publish_time[p])
                stops.add(max(p + 1, int(np.searchsorted(log_time, t_ns, side="right"))))
        for p in sorted(stops):
            if p >= len(block):
                break
            if self.pending:
                self.flush_frames_before(int(log_time[p]))
            topic = events.get(p)
            if topic is not None:
                if topic != T.CAMERA_LANDMARKS.topic:
                    self.process_ready()  # the frames before a map or camera message see the old ones
                self.handle_message(topic, block.payload(p), int(log_time[p]), int(block.publish_time[p]))
        self.process_ready()

    def _topic(self, cid: int) -> str:
        topic = self.channel_topics.get(cid)
        if topic is None:
            ch = self.status.channels.get(cid)
            topic = self.channel_topics[cid] = ch.topic if ch else ""
        return topic

    def _samples(self, topic: str, block: MessageBlock, rows: np.ndarray, before: int) -> None:
        """Decode and buffer a sample channel's rows of a block (`before`: its messages so far)."""
        times = block.log_time[rows]
        if topic in (T.WHEEL_FRONT_ACCEL.topic, T.WHEEL_REAR_ACCEL.topic):
            if self.want_accel:
                values = self._bulk(_ACCEL, block, rows, topic).values[:, 0]
                (self.front if topic == T.WHEEL_FRONT_ACCEL.topic else self.rear).extend(times, values)
        elif topic == T.WHEEL_STATE.topic:
            if self.wheel_source == "wheel-state":
                self.states.extend(times, self._bulk(_WHEEL, block, rows, topic).values)
        elif topic == T.TRUTH_STATE.topic:
            decoded = _TRUTH.decode(block.data, block.offset[rows], block.length[rows])
            self.truth.extend(times, decoded, before)  # undecodable rows fail only if a frame uses them
            if self.truth_every:
                kept = self._decimated(rows.size, before)
                self._check(decoded, kept, times, topic)
                self.truth_samples.extend(times[kept], decoded.values[kept])
        elif topic == T.TRUTH_ROAD.topic:
            if self.truth_every:
                kept = rows[self._decimated(rows.size, before)]
                self.road_samples.extend(block.log_time[kept], self._bulk(_ROAD, block, kept, topic).values)

    def _decimated(self, n: int, before: int) -> np.ndarray:
        """Which of n new samples the sinks get: every truth_every-th message of the channel."""
        return np.flatnonzero((np.arange(before, before + n) % self.truth_every) == 0)

    def _bulk(self, decoder: BlockDecoder, block: MessageBlock, rows: np.ndarray, topic: str) -> DecodedBlock:
        decoded = decoder.decode(block.data, block.offset[rows], block.length[rows])
        self._check(decoded, np.arange(rows.size), block.log_time[rows], topic)
        return decoded

    def _check(self, decoded: DecodedBlock, used: np.ndarray, times: np.ndarray, topic: str) -> None:
        """A LogError naming the first used row protobuf could not decode."""
        bad = [i for i in used.tolist() if i in decoded.errors] if decoded.errors else []
        if bad:
            i = bad[0]
            raise LogError(f"{self.path}: undecodable {topic} message at t = {int(times[i]) / 1e9:.6f} s ({decoded.errors[i]})")

    def handle_message(self, topic: str, data: bytes, log_time: int, publish_time: int) -> None:
        """A camera frame, camera info or map message."""
        if topic == T.CAMERA_LANDMARKS.topic:
            frame = self._decode(pb.LandmarkFrame, data, log_time, topic)
            obs = frame.observations
            self.pending.append(
                Observation(
                    t=(log_time if self.frame_at_arrival else publish_time) / 1e9,
                    ids=np.array([o.id for o in obs], dtype=np.int64),
                    xy=np.array([(o.x, o.y) for o in obs], dtype=float).reshape(-1, 2),
                )
            )
        elif topic == T.CAMERA_INFO.topic:
            self.camera = self._camera(self._decode(pb.CameraInfo, data, log_time, topic))
        elif topic == T.MAP_LANDMARKS.topic:
            self.landmarks = self._map(self._decode(pb.LandmarkMap, data, log_time, topic))

    def _decode(self, cls, data: bytes, log_time: int, topic: str):
        try:
            return cls.FromString(data)
        except DecodeError as exc:
            raise LogError(f"{self.path}: undecodable {topic} message at t = {log_time / 1e9:.6f} s ({exc})") from None

    @staticmethod
    def _frame_ns(frame: Observation) -> int:
        return round(frame.t * 1e9)

    def _camera(self, info) -> CameraModel:
        try:
            geometry = CameraGeometry(
                focal_length=info.focal_length, d0=info.d0, l=info.l, image_width=info.image_width,
                image_height=info.image_height, columns=info.columns, rows=info.rows,
            )
        except ValueError as exc:
            raise LogError(f"{self.path}: bad {T.CAMERA_INFO.topic} message: {str(exc).splitlines()[0]}") from None
        if not np.isfinite(info.cg_height):
            raise LogError(f"{self.path}: bad {T.CAMERA_INFO.topic} message: cg_height is not finite")
        return CameraModel(geometry=geometry, cg_height=info.cg_height)

    def _map(self, msg) -> LandmarkMap:
        rows = [(l.id, l.x, l.y, l.z) for l in msg.landmarks]
        good = [r for r in rows if np.all(np.isfinite(r[1:]))]
        self.map_rejected += len(rows) - len(good)
        return LandmarkMap(
            ids=tuple(r[0] for r in good), positions=np.array([r[1:] for r in good], dtype=float).reshape(-1, 3)
        )

    # -- per frame -----------------------------------------------------------------------------
    def flush_frames_before(self, t_ns: int | None) -> None:
        """Make every pending frame strictly before t_ns (all of them if None) ready: it is processed,
        in order with the other ready frames, before the next one-off message or the block's end."""
        while self.pending and (t_ns is None or self.pending[0].t * 1e9 < t_ns - 0.5):
            self.ready.append(self.pending.pop(0))

    def _start(self, t0: float) -> None:
        if self.landmarks is None or self.camera is None:
            missing = T.MAP_LANDMARKS.topic if self.landmarks is None else T.CAMERA_INFO.topic
            raise LogError(f"{self.path}: no {missing} message before the first camera frame")
        dt = self._wheel_dt()
        if self.wheel_source == "accelerometer":
            self.motion = AccelerometerWheelMotion(self.settings.wheel_motion.corner_hz, dt)
        else:
            self.motion = WheelStateMotion()
        for e in self.estimators:
            e.start(self.landmarks, self.camera, t0)
        for sink in self.sinks:
            sink.begin(self.summary, self.landmarks, self.camera, self.estimators)
        self.started = True

    def _wheel_dt(self) -> float:
        ch = self.summary.channels.get(
            T.WHEEL_FRONT_ACCEL.topic if self.wheel_source == "accelerometer" else T.WHEEL_STATE.topic
        )
        rate = float(ch.metadata.get("rate_hz", "0") or 0) if ch else 0.0
        return 1.0 / rate if rate > 0 else 1e-3

    def _accelerations_until(self, t_ns: int) -> tuple[np.ndarray, np.ndarray]:
        """(times [ns], front and rear accelerations (k, 2)) of the buffered samples up to t_ns."""
        if not self.want_accel:
            return _NO_TIMES, _NO_ACCEL
        front_t, front = self.front.take_until(t_ns)
        rear_t, rear = self.rear.take_until(t_ns)
        front, rear = np.array(front, dtype=float), np.array(rear, dtype=float)
        if rear_t.size and not np.array_equal(rear_t, front_t):
            rear = np.interp(front_t, rear_t, rear)  # pair the rear samples with the front ones
        elif not rear_t.size:
            rear = np.zeros(front_t.size)
        return front_t, np.column_stack((front, rear))

    def _wheel_motion_until(self, t_ns: int) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """(times [s], x_w (n, 4), accelerometer times [s], accelerations (k, 2)) up to t_ns."""
        accel_t, accel = self._accelerations_until(t_ns)
        if self.wheel_source == "accelerometer":
            times = accel_t
            x_w = self.motion.process(accel[:, 0], accel[:, 1]) if times.size else np.empty((0, 4))
        else:
            times, states = self.states.take_until(t_ns)
            x_w = self.motion.process(np.array(states)) if times.size else np.empty((0, 4))
        return times / 1e9, x_w, accel_t / 1e9, accel

    def process_ready(self) -> None:
        """Process the ready frames: each estimator tracks them all in one call (`Estimator.track`),
        its reports stacked once (`EstimatorRun`); then the rows, frame by frame, and the sinks (a
        `FrameRun` at once, or samples + frame per frame), as if each frame had been processed on its
        own (the samples of a frame are the same, the buffers being filled only at a block's start)."""
        if not self.ready:
            return
        frames, self.ready = self.ready, []
        if not self.started:
            self._start(0.0)
        inputs, run_samples = self._frame_inputs(frames)
        steps = [(times, x_w, frame) for (times, x_w, *_), frame in zip(inputs, frames)]
        tracked = [EstimatorRun.of(e.name, e.track(steps)) for e in self.estimators]
        truths, rejected = [i[5] for i in inputs], [i[4] for i in inputs]
        rows = [self._rows_of(e, run, frames, truths, rejected) for e, run in zip(self.estimators, tracked)]
        for k in range(len(frames)):
            self.rows.extend(rows_of_e[k] for rows_of_e in rows)  # frame by frame, estimators in order
        if self.offline:
            self.frames_seen.extend(zip(frames, truths))
        if not self.sinks:
            return
        online = [run for e, run in zip(self.estimators, tracked) if not getattr(e, "offline", False)]
        whole: FrameRun | None = None
        for sink in self.sinks:
            frame_run = getattr(sink, "frame_run", None)
            if callable(frame_run):  # a sink that takes the run at once
                if whole is None:
                    whole = self._frame_run(frames, truths, steps, online, run_samples)
                frame_run(whole)
                continue
            for k, (frame, (times, x_w, accel_t, accel, _, truth, sink_samples)) in enumerate(zip(frames, inputs)):
                (truth_t, truth_rows), (road_t, road_rows) = sink_samples
                sink.samples(accel_t, accel, times, x_w, truth_t / 1e9, truth_rows, road_t / 1e9, road_rows)
                sink.frame(frame, truth, [(run.name, run.reports[k]) for run in online])

    def _frame_run(self, frames: list[Observation], truths: list, steps: list[tuple], online: list[EstimatorRun],
                   run_samples: tuple) -> FrameRun:
        (accel_t, accel), (truth_t, truth), (road_t, road) = run_samples
        wheel_t = np.concatenate([np.asarray(t, dtype=float) for t, _, _ in steps])
        x_w = np.concatenate([np.asarray(u, dtype=float).reshape(-1, 4) for _, u, _ in steps])
        return FrameRun(frames=frames, truths=truths, accel_t=accel_t / 1e9, accel=accel, wheel_t=wheel_t, x_w=x_w,
                        truth_t=truth_t / 1e9, truth=truth, road_t=road_t / 1e9, road=road, estimators=online)

    def _frame_inputs(self, frames: list[Observation]) -> tuple[list[tuple], tuple | None]:
        """Per frame, what the sequential `_wheel_motion_until` + `_truth_at` per frame would give:
        (x_w times [s], x_w, accelerometer times [s], accelerations, wheel_rejected so far, truth,
        the sinks' (truth, road) samples), each buffer taken once and split at the frame times; and
        the run's sink samples unsplit ((accelerometer), (truth), (road) as (times [ns], rows)), None
        without sinks."""
        frame_ns = [round(f.t * 1e9) for f in frames]
        last = max(frame_ns)
        if self.want_accel:
            accel_all = self._accelerations_until(last)
            accel_parts = _split(*accel_all, frame_ns)
        else:
            accel_all = (_NO_TIMES, _NO_ACCEL)
            accel_parts = [accel_all] * len(frames)
        if self.wheel_source == "accelerometer":
            wheel_parts = accel_parts
        else:
            wheel_parts = _split(*self.states.take_until(last), frame_ns)
        run_samples = None
        if self.sinks:
            truth_all, road_all = self.truth_samples.take_until(last), self.road_samples.take_until(last)
            run_samples = (accel_all, truth_all, road_all)
            sink_parts = list(zip(_split(*truth_all, frame_ns), _split(*road_all, frame_ns)))
        else:
            sink_parts = [None] * len(frames)
        out = []
        for t_ns, (times, values), (accel_t, accel), samples in zip(frame_ns, wheel_parts, accel_parts, sink_parts):
            if not times.size:
                x_w = np.empty((0, 4))
            elif self.wheel_source == "accelerometer":
                x_w = self.motion.process(values[:, 0], values[:, 1])
            else:
                x_w = self.motion.process(values)
            out.append((times / 1e9, x_w, accel_t / 1e9, accel, self.motion.rejected, self._truth_at(t_ns), samples))
        return out, run_samples

    def _finish_offline(self) -> None:
        """Offline estimators (smoothers) revise every frame at the end: replace their rows."""
        for e in self.offline:
            reports = e.finish()
            final = self.motion.rejected if self.motion else 0
            seen = self.frames_seen[: len(reports)]
            rows = iter(self._rows_of(e, EstimatorRun.of(e.name, reports), [f for f, _ in seen], [t for _, t in seen],
                                      [final] * len(reports)))
            self.rows = [next(rows) if row["estimator"] == e.name else row for row in self.rows]
            for sink in self.sinks:
                for report, (frame, truth) in zip(reports, self.frames_seen):
                    sink.frame(frame, truth, [(e.name, report)])

    def _drain_sinks(self) -> None:
        """Give the sinks the samples after the last frame (the estimators have no use for them)."""
        if not (self.sinks and self.started):
            return
        end = 2**63 - 1
        times, x_w, accel_t, accel = self._wheel_motion_until(end)
        truth_t, truth_rows = self.truth_samples.take_until(end)
        road_t, road_rows = self.road_samples.take_until(end)
        for sink in self.sinks:
            sink.samples(accel_t, accel, times, x_w, truth_t / 1e9, truth_rows, road_t / 1e9, road_rows)

    def _truth_at(self, t_ns: int) -> np.ndarray | None:
        """The last truth at or before t_ns (TruthState fields; frames arrive late when the camera
        has latency)."""
        found = self.truth.at(t_ns)
        if found is None:
            return None
        log_time, truth = found
        if isinstance(truth, str):
            raise LogError(f"{self.path}: undecodable {T.TRUTH_STATE.topic} message at t = {log_time / 1e9:.6f} s ({truth})")
        return truth

    def _rows_of(self, e: Estimator, run: EstimatorRun, frames: list[Observation],
                 truths: list[np.ndarray | None], wheel_rejected: list[int]) -> list[dict]:
        """The results rows of one estimator's reports on these frames (errors and NEES where there
        is truth), the numbers computed for all frames at once."""
        reports, X = run.reports, run.x
        SD = np.sqrt(np.maximum(np.diagonal(run.P, axis1=1, axis2=2), 0.0))
        rows = [
            dict(zip(_ROW_KEYS, (r.t, e.name, *x, *sd, r.nis, r.dof, r.iterations, r.landmarks, len(frame.ids),
                                 r.rejected, r.diverged, w)))
            for r, frame, x, sd, w in zip(reports, frames, X.tolist(), SD.tolist(), wheel_rejected)
        ]
        for row, r in zip(rows, reports):
            for name, (value, sigma) in r.parameters.items():  # self-calibrating estimators
                row[f"param_{name}"], row[f"sd_param_{name}"] = value, sigma
        known = [k for k, truth in enumerate(truths) if truth is not None]
        if known:
            true = np.array([truths[k][_TRUTH_COLUMNS] for k in known])
            errors = X[known] - true
            # normalised estimation error squared (NaN where P is not positive definite)
            nees = normalized_squared_errors(errors, np.ascontiguousarray(run.P[known]))
            for k, t_row, e_row, value in zip(known, true.tolist(), errors.tolist(), nees.tolist()):
                row = rows[k]
                for true_name, err_name, t_value, error in zip(_TRUE_NAMES, _ERR_NAMES, t_row, e_row):
                    row[true_name], row[err_name] = t_value, error
                row["nees"] = value
        return rows

    # -- the pass ------------------------------------------------------------------------------
    def topics(self) -> set[str]:
        """The topics this replay reads; the others are skipped without being decoded."""
        wanted = {T.CAMERA_INFO.topic, T.MAP_LANDMARKS.topic, T.CAMERA_LANDMARKS.topic, T.TRUTH_STATE.topic}
        if self.want_accel:
            wanted |= {T.WHEEL_FRONT_ACCEL.topic, T.WHEEL_REAR_ACCEL.topic}
        if self.wheel_source == "wheel-state":
            wanted.add(T.WHEEL_STATE.topic)
        if self.sinks:
            wanted.add(T.TRUTH_ROAD.topic)
        return wanted

    def run(self, summary: LogSummary, progress: bool | None) -> ReplayOutcome:
        self.summary = summary
        status = self.status = StreamStatus()
        run = summary.metadata.get(T.RUN_METADATA, {})
        total = float(run.get("duration_s", summary.duration_s or 0.0))
        bar = tqdm(total=round(total, 3), unit="s", desc=f"replay {self.path.name}",
                   disable=None if progress is None else not progress, leave=False)
        shown = 0.0
        with bar:
            for block in iter_log_blocks(self.path, status, self.topics()):
                self.handle_block(block)
                t = int(block.log_time[-1]) / 1e9
                if t - shown >= 0.5:
                    bar.update(round(t - shown, 3))
                    shown = t
            self.flush_frames_before(None)
            self.process_ready()
            self._finish_offline()
            self._drain_sinks()
        return ReplayOutcome(
            rows=self.rows, summary=summary, status=status, counts=self.counts,
            wheel_rejected=self.motion.rejected if self.motion else 0, map_rejected=self.map_rejected,
        )


def replay_log(
    path: str | Path, estimators: list[Estimator], settings: EstimatorSettings, progress: bool | None = None,
    sinks: tuple[ReplaySink, ...] = (),
) -> ReplayOutcome:
    """Replay one log through the estimators, in one pass; sinks watch it happen."""
    summary = read_summary(path)
    check_channels(summary, required_topics(estimators, settings))
    return _Engine(Path(path), estimators, settings, tuple(sinks)).run(summary, progress)

"""The replay engine: one pass over a log, feeding several estimators in log-time order.

Per message the engine only decodes and buffers. A camera frame is held until the stream has
passed its timestamp (so messages with equal timestamps are all in, whatever their order in the
file); then the wheel samples up to the frame are turned into wheel motion x_w once, shared by all
estimators, each estimator propagates through them and updates with the frame, and one results
row per estimator is kept, with the truth at the frame time where the log has it.
"""

from __future__ import annotations

from bisect import bisect_right
from collections import deque
from dataclasses import dataclass, field
from pathlib import Path
from typing import Protocol

import numpy as np
from google.protobuf.message import DecodeError
from tqdm import tqdm

from estimator.base import CameraModel, Estimator, FrameReport, LandmarkMap, Observation
from estimator.config import EstimatorSettings
from logformat import messages as pb
from logformat import topics as T
from logformat.encoding import DoubleMessageDecoder
from replay.logfile import LogSummary, read_summary
from replay.source import StreamStatus, iter_log_messages
from replay.wheel_motion import AccelerometerWheelMotion, WheelStateMotion
from ridelog.errors import LogError
from vehicle.camera import CameraGeometry
from vehicle.halfcar import BODY_STATE


_ACCEL = DoubleMessageDecoder(pb.WheelAcceleration)
_TRUTH = DoubleMessageDecoder(pb.TruthState)
_ROAD = DoubleMessageDecoder(pb.RoadInput)
_WHEEL = DoubleMessageDecoder(pb.WheelState)


class _SampleBuffer:
    """Time-stamped samples waiting for the next frame."""

    def __init__(self) -> None:
        self.times: list[int] = []
        self.values: list = []

    def add(self, t_ns: int, value) -> None:
        self.times.append(t_ns)
        self.values.append(value)

    def take_until(self, t_ns: int) -> tuple[np.ndarray, list]:
        """Remove and return the samples at or before t_ns (times in ns)."""
        n = bisect_right(self.times, t_ns)
        times, values = np.array(self.times[:n], dtype=np.int64), self.values[:n]
        del self.times[:n], self.values[:n]
        return times, values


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
        self.pending: list[Observation] = []
        self.front, self.rear, self.states = _SampleBuffer(), _SampleBuffer(), _SampleBuffer()
        self.truth_samples, self.road_samples = _SampleBuffer(), _SampleBuffer()
        self.truth_recent: deque[tuple[int, bytes]] = deque()  # truth since the last frame processed
        self.frame_at_arrival = settings.replay.frame_time == "arrival"
        self.rows: list[dict] = []
        self.counts: dict[str, int] = {}
        self.map_rejected = 0
        self.motion = None
        self.offline = [e for e in estimators if getattr(e, "offline", False)]
        self.frames_seen: list[tuple[Observation, object]] = []  # kept only for offline estimators

    # -- per message ---------------------------------------------------------------------------
    def handle(self, topic: str, m) -> None:
        n = self.counts[topic] = self.counts.get(topic, 0) + 1
        if topic == T.WHEEL_FRONT_ACCEL.topic:
            if self.want_accel:
                self.front.add(m.log_time, self._fast(_ACCEL, m, topic)[0])
        elif topic == T.WHEEL_REAR_ACCEL.topic:
            if self.want_accel:
                self.rear.add(m.log_time, self._fast(_ACCEL, m, topic)[0])
        elif topic == T.TRUTH_STATE.topic:
            self.truth_recent.append((m.log_time, m.data))
            if self.truth_every and (n - 1) % self.truth_every == 0:
                self.truth_samples.add(m.log_time, self._fast(_TRUTH, m, topic))
        elif topic == T.TRUTH_ROAD.topic:
            if self.truth_every and (n - 1) % self.truth_every == 0:
                self.road_samples.add(m.log_time, self._fast(_ROAD, m, topic))
        elif topic == T.CAMERA_LANDMARKS.topic:
            frame = self._decode(pb.LandmarkFrame, m, topic)
            obs = frame.observations
            self.pending.append(
                Observation(
                    t=(m.log_time if self.frame_at_arrival else m.publish_time) / 1e9,
                    ids=np.array([o.id for o in obs], dtype=np.int64),
                    xy=np.array([(o.x, o.y) for o in obs], dtype=float).reshape(-1, 2),
                )
            )
        elif topic == T.WHEEL_STATE.topic:
            if self.wheel_source == "wheel-state":
                self.states.add(m.log_time, self._fast(_WHEEL, m, topic))
        elif topic == T.CAMERA_INFO.topic:
            self.camera = self._camera(self._decode(pb.CameraInfo, m, topic))
        elif topic == T.MAP_LANDMARKS.topic:
            self.landmarks = self._map(self._decode(pb.LandmarkMap, m, topic))

    def _fast(self, decoder: DoubleMessageDecoder, m, topic):
        try:
            return decoder.decode(m.data)
        except DecodeError as exc:
            raise LogError(f"{self.path}: undecodable {topic} message at t = {m.log_time / 1e9:.6f} s ({exc})") from None

    def _decode(self, cls, m, topic):
        try:
            return cls.FromString(m.data)
        except DecodeError as exc:
            raise LogError(f"{self.path}: undecodable {topic} message at t = {m.log_time / 1e9:.6f} s ({exc})") from None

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
        """Process every pending frame strictly before t_ns (all of them if None)."""
        while self.pending and (t_ns is None or self.pending[0].t * 1e9 < t_ns - 0.5):
            self._process(self.pending.pop(0))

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

    def _wheel_motion_until(self, t_ns: int) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """(times [s], x_w (n, 4), accelerometer times [s], accelerations (k, 2)) up to t_ns."""
        front_t, front = self.front.take_until(t_ns)
        rear_t, rear = self.rear.take_until(t_ns)
        front, rear = np.array(front, dtype=float), np.array(rear, dtype=float)
        if rear_t.size and not np.array_equal(rear_t, front_t):
            rear = np.interp(front_t, rear_t, rear)  # pair the rear samples with the front ones
        elif not rear_t.size:
            rear = np.zeros(front_t.size)
        accel = np.column_stack((front, rear))
        if self.wheel_source == "accelerometer":
            times = front_t
            x_w = self.motion.process(front, rear) if times.size else np.empty((0, 4))
        else:
            times, states = self.states.take_until(t_ns)
            x_w = self.motion.process(np.array(states)) if times.size else np.empty((0, 4))
        return times / 1e9, x_w, front_t / 1e9, accel

    def _process(self, frame: Observation) -> None:
        t_ns = round(frame.t * 1e9)
        if not self.started:
            self._start(0.0)
        times, x_w, accel_t, accel = self._wheel_motion_until(t_ns)
        truth = self._truth_at(t_ns)
        reports = []
        for e in self.estimators:
            e.propagate(times, x_w)
            report = e.update(frame)
            if not getattr(e, "offline", False):
                reports.append((e.name, report))
            self.rows.append(self._row(e, report, frame, truth))
        if self.offline:
            self.frames_seen.append((frame, truth))
        if self.sinks:
            truth_t, truth_rows = self.truth_samples.take_until(t_ns)
            road_t, road_rows = self.road_samples.take_until(t_ns)
            for sink in self.sinks:
                sink.samples(accel_t, accel, times, x_w, truth_t / 1e9, np.array(truth_rows).reshape(-1, 14),
                             road_t / 1e9, np.array(road_rows).reshape(-1, 3))
                sink.frame(frame, None if truth is None else np.array(_fields(truth)), reports)

    def _finish_offline(self) -> None:
        """Offline estimators (smoothers) revise every frame at the end: replace their rows."""
        for e in self.offline:
            reports = e.finish()
            rows = iter(self._row(e, r, f, truth) for r, (f, truth) in zip(reports, self.frames_seen))
            self.rows = [next(rows) if row["estimator"] == e.name else row for row in self.rows]
            for sink in self.sinks:
                for report, (frame, truth) in zip(reports, self.frames_seen):
                    sink.frame(frame, None if truth is None else np.array(_fields(truth)), [(e.name, report)])

    def _drain_sinks(self) -> None:
        """Give the sinks the samples after the last frame (the estimators have no use for them)."""
        if not (self.sinks and self.started):
            return
        end = 2**63 - 1
        times, x_w, accel_t, accel = self._wheel_motion_until(end)
        truth_t, truth_rows = self.truth_samples.take_until(end)
        road_t, road_rows = self.road_samples.take_until(end)
        for sink in self.sinks:
            sink.samples(accel_t, accel, times, x_w, truth_t / 1e9, np.array(truth_rows).reshape(-1, 14),
                         road_t / 1e9, np.array(road_rows).reshape(-1, 3))

    def _truth_at(self, t_ns: int):
        """The last truth at or before t_ns (frames arrive late when the camera has latency)."""
        recent = self.truth_recent
        while len(recent) > 1 and recent[1][0] <= t_ns:
            recent.popleft()
        if not recent or recent[0][0] > t_ns:
            return None
        return pb.TruthState.FromString(recent[0][1])

    def _row(self, e: Estimator, r: FrameReport, frame: Observation, truth) -> dict:
        sd = np.sqrt(np.clip(np.diag(r.P), 0.0, None))
        row = {"t": r.t, "estimator": e.name}
        for i, name in enumerate(BODY_STATE):
            row[name] = float(r.x[i])
        for i, name in enumerate(BODY_STATE):
            row[f"sd_{name}"] = float(sd[i])
        row.update(
            nis=r.nis, dof=r.dof, iterations=r.iterations, landmarks=r.landmarks,
            observed=len(frame.ids), rejected=r.rejected, diverged=r.diverged,
            wheel_rejected=self.motion.rejected if self.motion else 0,
        )
        for name, (value, sigma) in r.parameters.items():  # self-calibrating estimators
            row[f"param_{name}"], row[f"sd_param_{name}"] = value, sigma
        if truth is not None:
            err = np.empty(len(BODY_STATE))
            for i, name in enumerate(BODY_STATE):
                row[f"true_{name}"] = float(getattr(truth, name))
                err[i] = row[f"err_{name}"] = row[name] - row[f"true_{name}"]
            try:
                row["nees"] = float(err @ np.linalg.solve(r.P, err))  # normalised estimation error squared
            except np.linalg.LinAlgError:
                row["nees"] = float("nan")
        return row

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
        status = StreamStatus()
        topics: dict[int, str] = {}
        run = summary.metadata.get(T.RUN_METADATA, {})
        total = float(run.get("duration_s", summary.duration_s or 0.0))
        bar = tqdm(total=round(total, 3), unit="s", desc=f"replay {self.path.name}",
                   disable=None if progress is None else not progress, leave=False)
        shown = 0.0
        with bar:
            for m in iter_log_messages(self.path, status, self.topics()):
                topic = topics.get(m.channel_id)
                if topic is None:
                    ch = status.channels.get(m.channel_id)
                    topic = topics[m.channel_id] = ch.topic if ch else ""
                if self.pending:
                    self.flush_frames_before(m.log_time)
                self.handle(topic, m)
                if m.log_time / 1e9 - shown >= 0.5:
                    bar.update(round(m.log_time / 1e9 - shown, 3))
                    shown = m.log_time / 1e9
            self.flush_frames_before(None)
            self._finish_offline()
            self._drain_sinks()
        return ReplayOutcome(
            rows=self.rows, summary=summary, status=status, counts=self.counts,
            wheel_rejected=self.motion.rejected if self.motion else 0, map_rejected=self.map_rejected,
        )


def _fields(msg) -> tuple[float, ...]:
    """A flat message's fields in field-number order."""
    return tuple(getattr(msg, f.name) for f in msg.DESCRIPTOR.fields)


def replay_log(
    path: str | Path, estimators: list[Estimator], settings: EstimatorSettings, progress: bool | None = None,
    sinks: tuple[ReplaySink, ...] = (),
) -> ReplayOutcome:
    """Replay one log through the estimators, in one pass; sinks watch it happen."""
    summary = read_summary(path)
    check_channels(summary, required_topics(estimators, settings))
    return _Engine(Path(path), estimators, settings, tuple(sinks)).run(summary, progress)

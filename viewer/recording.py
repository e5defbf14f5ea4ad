"""A Rerun recording of a replay, streamed while the replay runs (`ReplaySink`).

Per-frame values are copied into preallocated numpy buffers (a row per frame and estimator); every
`flush_frames` frames the derived series are computed over the batch in numpy and each entity goes to
Rerun as one column (`rr.send_columns`), never one call per sample. Entity paths (docs/viewer.md):

    /truth/<state>                    truth, 100 Hz           /estimate/<name>/<state>[/band]
    /error/<name>/<state>[/band]      (band: 2 scalars a row)  /nis/<name>[/chi2_band]
    /iterations/<name>                /wheel/{front,rear}/accel   /road/{front,rear}
    /camera/image/{observed,predicted/<name>}                 /world/... 3-D scene
    /scenario, /comparison            markdown documents

An estimator that reports states beyond the body (`Estimator.reported_states`, `kinetic-full`: the
wheels, accelerometer biases and roads) adds `/estimate/<name>/<state>[/band]` for each, the wheel
states' truth `/truth/{x1,x1_dot,x2,x2_dot}` (the road's is `/road/{front,rear}`), and in the 3-D
scene its wheels `/world/<name>/wheels` and the road under its front tyre `/world/<name>/road` beside
the truth's `/world/truth/wheels` and `/world/road`.

The recording's concerns each have their module: `viewer.buffers` (what is buffered between
flushes, at the columns of `viewer.fields`), `viewer.series` (the time series and their bands),
`viewer.nis` (NIS against its χ² band, iterations), `viewer.scene` (the 3-D scene and the image
plane), `viewer.documents` (the markdown documents), `viewer.entity_styles` (the entities' look),
`viewer.send` (columns to the stream) and `viewer.stream` (where the stream goes).
"""

from __future__ import annotations

import numpy as np
import rerun as rr

from ridelog.estimator.base import CameraModel, Estimator, FrameReport, LandmarkMap, Observation
from ridelog.replay.logfile import LogSummary
from ridelog.replay.sinks import FrameRun
from ridelog.viewer.blueprint import build_blueprint
from ridelog.viewer.buffers import EstimatorBuffer, RowBuffer
from ridelog.viewer.documents import comparison_markdown, scenario_markdown
from ridelog.viewer.entity_styles import log_styles
from ridelog.viewer.fields import BODY_TRUTH, HAS_TRUTH, NPRED, PREFIX, TIME, TRUTH_BODY, TRUTH_FIELDS, WHEEL_TRUTH, X
from ridelog.viewer.nis import nis_band, send_consistency
from ridelog.viewer.scene import BODY_SIZE, FRONT_ROAD, WHEEL_RADIUS, WHEEL_STATES, Scene
from ridelog.viewer.send import TIMELINE, Sender, time_column
from ridelog.viewer.series import (
    send_accelerations,
    send_estimates,
    send_parameters,
    send_road,
    send_states,
    send_truth,
    send_wheel_truth,
)
from ridelog.viewer.stream import open_stream, send_blueprint
from ridelog.viewer.style import color


class RerunRecording:
    """Streams a replay into a Rerun RecordingStream (file, live viewer, or both).

    Per-frame values are copied into preallocated numpy buffers; every `flush_frames` frames the
    derived series (±2σ bands, errors, poses, pixels) are computed over the whole batch and each
    entity is sent as one column."""

    truth_decimation = 10  # 1 kHz truth → 100 Hz plots

    def __init__(self, stream: rr.RecordingStream, settings_text: str = "", flush_frames: int = 1000) -> None:
        self.rec = stream
        self.send = Sender(stream)
        self.settings_text = settings_text
        self.flush_frames = flush_frames
        self._accel = RowBuffer(3)  # t, front, rear
        self._truth = RowBuffer(1 + len(TRUTH_FIELDS))  # t, TruthState fields
        self._roads = RowBuffer(4)  # t, RoadInput fields (front, rear, front tyre distance)
        self._observed = RowBuffer(3)  # X, Y, landmark id of every observed point, frame after frame
        self._frame_rows = RowBuffer(2)  # t, observed points of every frame() call
        self._estimators: dict[str, EstimatorBuffer] = {}
        self._road: list[np.ndarray] = []  # (front height, front tyre distance) blocks, for the static strip
        self._no_truth = np.full(PREFIX, np.nan)
        self._no_truth[HAS_TRUTH] = 0.0
        self._prefix = np.empty(PREFIX)
        self._frames = 0
        self._styled: set[str] = set()  # parameter entities whose SeriesLines are logged

    # -- ReplaySink ----------------------------------------------------------------------------
    def begin(self, summary: LogSummary, landmarks: LandmarkMap, camera: CameraModel, estimators: list[Estimator]) -> None:
        self.names = [e.name for e in estimators]
        self.camera_names = [e.name for e in estimators if e.uses_camera]
        self.camera = camera
        self.summary = summary
        params = summary.scenario_parameters()
        self.W_A = float(params.get("vehicle.W_A", 1.353))
        self.W_B = float(params.get("vehicle.W_B", 1.337))
        self.scene = Scene(self.send, camera, self.W_A, self.W_B)
        g = camera.geometry
        self.image_size = (g.columns, g.rows)
        #: estimator → the states beyond the body it reports (`Estimator.reported_states`)
        self.state_names = {e.name: tuple(e.reported_states) for e in estimators if getattr(e, "reported_states", ())}
        self._estimators = {name: EstimatorBuffer(name, name in self.camera_names, self.state_names.get(name, ()))
                            for name in self.names}
        self.send.static("/", rr.ViewCoordinates.URF)  # paper axes: X up, Y right, Z forward
        log_styles(self.send, self.names, self.camera_names, self.state_names, g)
        self.scene.log_static(landmarks)
        markdown = scenario_markdown(summary, self.names, self.settings_text)
        self.send.static("/scenario", rr.TextDocument(markdown, media_type="text/markdown"))
        parameters = {e.name: tuple(e.parameters) for e in estimators
                      if isinstance(getattr(e, "parameters", None), (tuple, list)) and e.parameters}
        self.blueprint = build_blueprint(self.names, self.camera_names, self.image_size, parameters, self.state_names)
        send_blueprint(self.rec, self.blueprint)

    def samples(self, accel_t: np.ndarray, accel: np.ndarray, wheel_t: np.ndarray, x_w: np.ndarray,
                truth_t: np.ndarray, truth: np.ndarray, road_t: np.ndarray, road: np.ndarray) -> None:
        """Buffer the accelerometer, decimated truth and road samples (the wheel motion is not shown)."""
        for buffer, t, values in ((self._accel, accel_t, accel), (self._truth, truth_t, truth), (self._roads, road_t, road)):
            buffer.add_samples(t, values, len(values))

    def frame(self, frame: Observation, truth: np.ndarray | None, reports: list[tuple[str, FrameReport]]) -> None:
        """Buffer the frame's observed points and each report (state, variances, NIS, predicted points)."""
        t = frame.t
        xy = np.asarray(frame.xy, dtype=float).reshape(-1, 2)
        m = len(xy)
        if m:
            block = self._observed.reserve(m)
            block[:, :2] = xy
            block[:, 2] = frame.ids
        counts = self._frame_rows.row()
        counts[0], counts[1] = t, m
        if truth is None:
            prefix = self._no_truth
        else:
            prefix = self._prefix
            prefix[BODY_TRUTH] = truth[TRUTH_BODY]
            prefix[HAS_TRUTH] = 1.0
        prefix[TIME] = t
        for name, r in reports:
            self._estimator(name).add_report(t, prefix, r)
        self._frames += 1
        if self._frames % self.flush_frames == 0:
            self.flush()

    def frame_run(self, run: FrameRun) -> None:
        """A run of frames the engine processed together, as `samples` then `frame` for each frame
        would buffer it: its samples arrive concatenated, its estimators' numbers stacked."""
        frames = run.frames
        if not frames:
            return
        for buffer, t, values in ((self._accel, run.accel_t, run.accel), (self._truth, run.truth_t, run.truth),
                                  (self._roads, run.road_t, run.road)):
            buffer.add_samples(t, values, len(t))
        times = np.array([f.t for f in frames], dtype=float)
        counts = self._frame_rows.reserve(len(frames))
        counts[:, 0] = times
        xys = [np.asarray(f.xy, dtype=float).reshape(-1, 2) for f in frames]
        counts[:, 1] = [len(xy) for xy in xys]
        points = int(counts[:, 1].sum())
        if points:
            block = self._observed.reserve(points)
            block[:, :2] = np.concatenate(xys)
            block[:, 2] = np.concatenate([f.ids for f in frames])
        prefix = _run_prefix(times, run.truths)
        for er in run.estimators:
            self._estimator(er.name).add_run(times, prefix, er)
        before, self._frames = self._frames, self._frames + len(frames)
        if self._frames // self.flush_frames > before // self.flush_frames:
            self.flush()

    def _estimator(self, name: str) -> EstimatorBuffer:
        est = self._estimators.get(name)
        if est is None:  # a report from an estimator begin() was not told about
            est = self._estimators[name] = EstimatorBuffer(name, name in self.camera_names)
        return est

    # -- closing -------------------------------------------------------------------------------
    def finish(self, comparison_markdown: str) -> None:
        """Send what is buffered, the road profile and the comparison table."""
        self.flush()
        self.scene.road_strips(self._road, [(est.name, k, est.road) for k, est in enumerate(self._estimators.values())])
        self.send.static("/comparison", rr.TextDocument(comparison_markdown, media_type="text/markdown"))
        self.rec.flush()

    def flush(self) -> None:
        """Send everything buffered since the last flush: one `send_columns` per entity."""
        self._flush_samples()
        frames = self._frame_rows.take()
        if len(frames):
            observed = self._observed.take()
            self.scene.image_points("/camera/image/observed", time_column(frames[:, 0]), observed[:, :2],
                                    frames[:, 1].astype(np.int64), observed[:, 2].astype(np.int64))
        for est in self._estimators.values():
            self._flush_estimator(est)

    # -- sending -------------------------------------------------------------------------------
    def _flush_samples(self) -> None:
        accel = self._accel.take()
        if len(accel):
            send_accelerations(self.send, accel)
        road = self._roads.take()
        if len(road):
            send_road(self.send, road)
            self._road.append(road[:, [1, 3]])  # front height and the front tyre's distance
        truth = self._truth.take()
        if len(truth):
            fields = truth[:, 1:]
            times = time_column(truth[:, 0])
            send_truth(self.send, times, fields)
            self.scene.truth(times, fields)
            if self.state_names:  # the wheel states' truth, beside an estimator's
                send_wheel_truth(self.send, times, fields)

    def _flush_estimator(self, est: EstimatorBuffer) -> None:
        rows = est.rows.take()
        if len(rows):
            name, t = est.name, rows[:, TIME]
            times = time_column(t)
            send_estimates(self.send, name, rows, t, times)
            if est.camera:
                send_consistency(self.send, name, rows, t, times)
                self.scene.image_points(f"/camera/image/predicted/{name}", times, est.predicted.take(),
                                        rows[:, NPRED].astype(np.int64))
            x = rows[:, X]
            if name == "kinetic":
                self.scene.pose("/world/kinetic/body", times, x[:, 0], x[:, 2], x[:, 4] * t)
            if est.state_rows is not None:
                self._flush_states(est, x[:, 4] * t)
        if est.parameters:
            c = color(est.name, self.names.index(est.name) if est.name in self.names else 0)
            send_parameters(self.send, est.name, est.parameters, self._styled, c)

    def _flush_states(self, est: EstimatorBuffer, z: np.ndarray) -> None:
        """The states beyond the body, each with its ±2σ band; in the 3-D scene the wheels at the
        estimated distance z = v̂ t, and the road under the front tyre kept for the static strip."""
        block = est.state_rows.take()
        if not len(block):
            return
        k = len(est.states)
        times = time_column(block[:, 0])
        values, two_sd = block[:, 1 : 1 + k], 2 * block[:, 1 + k :]
        send_states(self.send, est.name, est.states, times, values, two_sd)
        if len(z) != len(block):  # the body rows and the states come from the same reports
            return
        index = {name: i for i, name in enumerate(est.states)}
        if all(name in index for name in WHEEL_STATES):
            x1, x2 = (values[:, index[name]] for name in WHEEL_STATES)
            self.scene.estimated_wheels(est.name, times, x1, x2, z)
        if FRONT_ROAD in index:
            est.road.append(np.column_stack((values[:, index[FRONT_ROAD]], z + self.W_A)))


def _run_prefix(times: np.ndarray, truths: list[np.ndarray | None]) -> np.ndarray:
    """The columns shared by the estimators of each frame of a run: its time and its truth (NaN, and
    0.0 in HAS_TRUTH, where none)."""
    prefix = np.full((len(times), PREFIX), np.nan)
    prefix[:, TIME], prefix[:, HAS_TRUTH] = times, 0.0
    with_truth = [k for k, truth in enumerate(truths) if truth is not None]
    if with_truth:
        prefix[with_truth, BODY_TRUTH] = np.array([truths[k][TRUTH_BODY] for k in with_truth])
        prefix[with_truth, HAS_TRUTH] = 1.0
    return prefix


# Names importers take from here; each but RerunRecording is defined in its own module.
__all__ = ["BODY_SIZE", "TIMELINE", "TRUTH_BODY", "TRUTH_FIELDS", "WHEEL_RADIUS", "WHEEL_TRUTH", "RerunRecording",
           "comparison_markdown", "nis_band", "open_stream", "send_blueprint"]

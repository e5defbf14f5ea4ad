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
"""

from __future__ import annotations

from functools import lru_cache
from pathlib import Path

import numpy as np
import rerun as rr

from ridelog.estimator.base import CameraModel, Estimator, FrameReport, FrameReports, LandmarkMap, Observation
from ridelog.logformat import topics as T
from ridelog.replay.logfile import LogSummary
from ridelog.replay.sinks import FrameRun
from ridelog.vehicle.halfcar import BODY_STATE
from ridelog.viewer.blueprint import build_blueprint
from ridelog.viewer.style import STATE_LABELS, TRUTH, color, faded

TIMELINE = "time"
#: TruthState fields, in field-number order (the engine passes rows in this order).
TRUTH_FIELDS = ("x1", "x1_dot", "x2", "x2_dot", "x_c", "x_c_dot", "theta", "theta_dot", "v", "z",
                "x1_ddot", "x2_ddot", "x_c_ddot", "theta_ddot")
#: Columns of BODY_STATE in a TruthState row (contiguous: x_c ... v).
TRUTH_BODY = slice(TRUTH_FIELDS.index(BODY_STATE[0]), TRUTH_FIELDS.index(BODY_STATE[-1]) + 1)
assert TRUTH_FIELDS[TRUTH_BODY] == BODY_STATE, "BODY_STATE is no longer a contiguous run of TruthState"
BODY_SIZE = (1.3, 1.7, 4.2)  # X (height), Y (width), Z (length) of the drawn body [m]
WHEEL_RADIUS = 0.32
_SCALARS = rr.Scalars.descriptor_scalars()

# Columns of an estimator's buffered frames (one row per report).
_T, _TRUTH, _HAS_TRUTH = 0, slice(1, 6), 6  # frame time, truth of BODY_STATE (NaN if none), 1.0 if truth
_PREFIX = 7  # the columns above, shared by every estimator of a frame
_X, _VAR, _ITER, _NIS, _DOF, _NPRED, _WIDTH = slice(7, 12), slice(12, 17), 17, 18, 19, 20, 21
#: The reported states drawn in the 3-D scene: the wheels' displacements and the road under the front tyre.
_WHEEL_STATES, _FRONT_ROAD = ("x1", "x2"), "road_front"
#: The wheel states whose truth is plotted beside an estimator's (TruthState fields).
WHEEL_TRUTH = ("x1", "x1_dot", "x2", "x2_dot")


class _Buffer:
    """Rows of a fixed width, appended in place into a preallocated array that doubles when full."""

    def __init__(self, width: int, capacity: int = 512) -> None:
        self._data = np.empty((capacity, width))
        self.n = 0

    def reserve(self, k: int) -> np.ndarray:
        """The next k rows, a view to fill in."""
        if self.n + k > len(self._data):
            grown = np.empty((max(2 * len(self._data), self.n + k), self._data.shape[1]))
            grown[: self.n] = self._data[: self.n]
            self._data = grown
        self.n += k
        return self._data[self.n - k : self.n]

    def row(self) -> np.ndarray:
        """The next row, a view to fill in."""
        if self.n == len(self._data):
            self.reserve(1)
            return self._data[self.n - 1]
        self.n += 1
        return self._data[self.n - 1]

    def take(self) -> np.ndarray:
        """The filled rows; the buffer starts afresh (the returned array is never written again)."""
        out = self._data[: self.n]
        self._data = np.empty_like(self._data)
        self.n = 0
        return out


class _EstimatorBuffer:
    """One estimator's buffered frames: a row per report, its predicted points, its parameters and
    the states it reports beyond the body (`states`, in that order: rows of t, the values, the σ)."""

    def __init__(self, name: str, camera: bool, states: tuple[str, ...] = ()) -> None:
        self.name = name
        self.camera = camera
        self.rows = _Buffer(_WIDTH)
        self.predicted = _Buffer(2)  # image-plane (X, Y) of h(x̂), every frame's in turn
        self.parameters: dict[str, _Buffer] = {}  # name -> (t, value, σ) rows
        self.states = states
        self.state_rows = _Buffer(1 + 2 * len(states), 64) if states else None
        self.road: list[np.ndarray] = []  # (road under the front tyre, its z) blocks, for the static strip

    def add_states(self, t: float, states: dict[str, tuple[float, float]]) -> None:
        row = self.state_rows.row()
        row[0] = t
        for i, name in enumerate(self.states):
            row[1 + i], row[1 + len(self.states) + i] = states[name]


class RerunRecording:
    """Streams a replay into a Rerun RecordingStream (file, live viewer, or both).

    Per-frame values are copied into preallocated numpy buffers; every `flush_frames` frames the
    derived series (±2σ bands, errors, poses, pixels) are computed over the whole batch and each
    entity is sent as one column."""

    truth_decimation = 10  # 1 kHz truth → 100 Hz plots

    def __init__(self, stream: rr.RecordingStream, settings_text: str = "", flush_frames: int = 1000) -> None:
        self.rec = stream
        self.settings_text = settings_text
        self.flush_frames = flush_frames
        self._accel = _Buffer(3)  # t, front, rear
        self._truth = _Buffer(1 + len(TRUTH_FIELDS))  # t, TruthState fields
        self._roads = _Buffer(4)  # t, RoadInput fields (front, rear, front tyre distance)
        self._observed = _Buffer(3)  # X, Y, landmark id of every observed point, frame after frame
        self._frame_rows = _Buffer(2)  # t, observed points of every frame() call
        self._estimators: dict[str, _EstimatorBuffer] = {}
        self._road: list[np.ndarray] = []  # (front height, front tyre distance) blocks, for the static strip
        self._no_truth = np.full(_PREFIX, np.nan)
        self._no_truth[_HAS_TRUTH] = 0.0
        self._prefix = np.empty(_PREFIX)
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
        g = camera.geometry
        self.image_size = (g.columns, g.rows)
        #: estimator → the states beyond the body it reports (`Estimator.reported_states`)
        self.state_names = {e.name: tuple(e.reported_states) for e in estimators if getattr(e, "reported_states", ())}
        self._estimators = {name: _EstimatorBuffer(name, name in self.camera_names, self.state_names.get(name, ()))
                            for name in self.names}
        rr.log("/", rr.ViewCoordinates.URF, static=True, recording=self.rec)  # paper axes: X up, Y right, Z forward
        self._styles()
        self._static_scene(landmarks)
        rr.log("/scenario", rr.TextDocument(self._scenario_markdown(), media_type="text/markdown"), static=True, recording=self.rec)
        parameters = {e.name: tuple(e.parameters) for e in estimators
                      if isinstance(getattr(e, "parameters", None), (tuple, list)) and e.parameters}
        self.blueprint = build_blueprint(self.names, self.camera_names, self.image_size, parameters, self.state_names)
        send_blueprint(self.rec, self.blueprint)

    def samples(self, accel_t: np.ndarray, accel: np.ndarray, wheel_t: np.ndarray, x_w: np.ndarray,
                truth_t: np.ndarray, truth: np.ndarray, road_t: np.ndarray, road: np.ndarray) -> None:
        """Buffer the accelerometer, decimated truth and road samples (the wheel motion is not shown)."""
        for buffer, t, values in ((self._accel, accel_t, accel), (self._truth, truth_t, truth), (self._roads, road_t, road)):
            k = len(values)
            if k:
                block = buffer.reserve(k)
                block[:, 0] = t
                block[:, 1:] = values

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
            prefix[_TRUTH] = truth[TRUTH_BODY]
            prefix[_HAS_TRUTH] = 1.0
        prefix[_T] = t
        for name, r in reports:
            est = self._estimators.get(name)
            if est is None:  # a report from an estimator begin() was not told about
                est = self._estimators[name] = _EstimatorBuffer(name, name in self.camera_names)
            row = est.rows.row()
            row[:_PREFIX] = prefix
            row[_X] = r.x[:5]
            row[_VAR] = r.P.diagonal()[:5]
            row[_ITER] = r.iterations
            row[_NIS] = r.nis
            row[_DOF] = r.dof
            if est.camera:
                predicted = np.asarray(r.predicted_xy, dtype=float).reshape(-1, 2)
                row[_NPRED] = len(predicted)
                if len(predicted):
                    est.predicted.reserve(len(predicted))[:] = predicted
            else:
                row[_NPRED] = 0.0
            for param, (value, sigma) in r.parameters.items():  # self-calibrating estimators
                buffer = est.parameters.get(param)
                if buffer is None:
                    buffer = est.parameters[param] = _Buffer(3, 64)
                buffer.row()[:] = (t, value, sigma)
            if est.state_rows is not None:
                est.add_states(t, r.states)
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
            if len(t):
                block = buffer.reserve(len(t))
                block[:, 0] = t
                block[:, 1:] = values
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
        prefix = np.full((len(frames), _PREFIX), np.nan)
        prefix[:, _T], prefix[:, _HAS_TRUTH] = times, 0.0
        with_truth = [k for k, truth in enumerate(run.truths) if truth is not None]
        if with_truth:
            prefix[with_truth, _TRUTH] = np.array([run.truths[k][TRUTH_BODY] for k in with_truth])
            prefix[with_truth, _HAS_TRUTH] = 1.0
        for er in run.estimators:
            est = self._estimators.get(er.name)
            if est is None:  # a report from an estimator begin() was not told about
                est = self._estimators[er.name] = _EstimatorBuffer(er.name, er.name in self.camera_names)
            block = est.rows.reserve(len(frames))
            block[:, :_PREFIX] = prefix
            block[:, _X] = er.x
            block[:, _VAR] = np.diagonal(er.P, axis1=1, axis2=2)
            block[:, _ITER] = er.iterations
            block[:, _NIS] = er.nis
            block[:, _DOF] = er.dof
            stacked = isinstance(er.reports, FrameReports)
            if est.camera:
                lengths, predicted = _stacked_predictions(er.reports) if stacked else _predictions(er.reports)
                block[:, _NPRED] = lengths
                if len(predicted):
                    est.predicted.reserve(len(predicted))[:] = predicted
            else:
                block[:, _NPRED] = 0.0
            if stacked and est.state_rows is None:
                # the batched frames report no parameters and no further states: only those reported one by one may
                reported = [(times[k], r) for k, r in sorted(er.reports.made.items())]
            else:
                reported = zip(times, er.reports)
            for t, r in reported:
                for param, (value, sigma) in r.parameters.items():  # self-calibrating estimators
                    buffer = est.parameters.get(param)
                    if buffer is None:
                        buffer = est.parameters[param] = _Buffer(3, 64)
                    buffer.row()[:] = (t, value, sigma)
                if est.state_rows is not None:
                    est.add_states(t, r.states)
        before, self._frames = self._frames, self._frames + len(frames)
        if self._frames // self.flush_frames > before // self.flush_frames:
            self.flush()

    # -- closing -------------------------------------------------------------------------------
    def finish(self, comparison_markdown: str) -> None:
        """Send what is buffered, the road profile and the comparison table."""
        self.flush()
        if self._road:
            road = np.vstack(self._road)
            strip = np.column_stack((road[:, 0], np.zeros(len(road)), road[:, 1] + self.W_A))
            rr.log("/world/road", rr.LineStrips3D([strip], colors=[(150, 150, 150)], radii=[0.01]), static=True, recording=self.rec)
        for k, est in enumerate(self._estimators.values()):
            if est.road:  # the road under the front tyre as the estimator has it, beside the truth's
                road = np.vstack(est.road)
                strip = np.column_stack((road[:, 0], np.zeros(len(road)), road[:, 1]))
                rr.log(f"/world/{est.name}/road", rr.LineStrips3D([strip], colors=[color(est.name, k)], radii=[0.01]),
                       static=True, recording=self.rec)
        rr.log("/comparison", rr.TextDocument(comparison_markdown, media_type="text/markdown"), static=True, recording=self.rec)
        self.rec.flush()

    def flush(self) -> None:
        """Send everything buffered since the last flush: one `send_columns` per entity."""
        self._flush_samples()
        frames = self._frame_rows.take()
        if len(frames):
            observed = self._observed.take()
            self._send_points("/camera/image/observed", _time_column(frames[:, 0]), self._pixels(observed[:, :2]),
                              frames[:, 1].astype(np.int64), observed[:, 2].astype(np.int64))
        for est in self._estimators.values():
            self._flush_estimator(est)

    # -- sending -------------------------------------------------------------------------------
    def _flush_samples(self) -> None:
        accel = self._accel.take()
        if len(accel):
            times = _time_column(accel[:, 0])
            for i, side in enumerate(("front", "rear")):
                self._send_scalars(f"/wheel/{side}/accel", times, accel[:, 1 + i])
        road = self._roads.take()
        if len(road):
            times = _time_column(road[:, 0])
            for i, side in enumerate(("front", "rear")):
                self._send_scalars(f"/road/{side}", times, road[:, 1 + i])
            self._road.append(road[:, [1, 3]])  # front height and the front tyre's distance
        truth = self._truth.take()
        if len(truth):
            t, fields = truth[:, 0], truth[:, 1:]
            times = _time_column(t)
            for i, name in enumerate(BODY_STATE):
                self._send_scalars(f"/truth/{name}", times, fields[:, TRUTH_BODY.start + i])
            x_c, theta, z = (fields[:, TRUTH_FIELDS.index(f)] for f in ("x_c", "theta", "z"))
            self._send_pose("/world/truth/body", times, x_c, theta, z)
            n = len(z)
            wheels = np.empty((n, 2, 3))
            wheels[:, 0, 0] = fields[:, TRUTH_FIELDS.index("x1")] + WHEEL_RADIUS
            wheels[:, 1, 0] = fields[:, TRUTH_FIELDS.index("x2")] + WHEEL_RADIUS
            wheels[:, :, 1] = 0.0
            wheels[:, 0, 2] = z + self.W_A
            wheels[:, 1, 2] = z - self.W_B
            self._send_points("/world/truth/wheels", times, wheels.reshape(-1, 3), np.full(n, 2), None)
            if self.state_names:  # the wheel states' truth, beside an estimator's
                for name in WHEEL_TRUTH:
                    self._send_scalars(f"/truth/{name}", times, fields[:, TRUTH_FIELDS.index(name)])

    def _flush_estimator(self, est: _EstimatorBuffer) -> None:
        rows = est.rows.take()
        if len(rows):
            name, t = est.name, rows[:, _T]
            times = _time_column(t)
            x = rows[:, _X]
            two_sd = 2 * np.sqrt(np.clip(rows[:, _VAR], 0.0, None))
            upper, lower = x + two_sd, x - two_sd
            has_truth = rows[:, _HAS_TRUTH] > 0
            any_truth, every = bool(has_truth.any()), bool(has_truth.all())
            if any_truth:
                error = x[has_truth] - rows[has_truth, _TRUTH]
                error_sd = two_sd if every else two_sd[has_truth]
                error_times = times if every else _time_column(t[has_truth])
            for i, state in enumerate(BODY_STATE):
                base = f"/estimate/{name}/{state}"
                self._send_scalars(base, times, x[:, i])
                self._send_scalars(f"{base}/band", times, np.column_stack((upper[:, i], lower[:, i])))
                if any_truth:
                    base = f"/error/{name}/{state}"
                    self._send_scalars(base, error_times, error[:, i])
                    self._send_scalars(f"{base}/band", error_times, np.column_stack((error_sd[:, i], -error_sd[:, i])))
            if est.camera:
                self._send_scalars(f"/iterations/{name}", times, rows[:, _ITER])
                dof = rows[:, _DOF]
                used = dof != 0
                if used.any():
                    nis_times = times if used.all() else _time_column(t[used])
                    dofs, which = np.unique(dof[used].astype(np.int64), return_inverse=True)
                    bands = np.array([nis_band(int(d)) for d in dofs]).reshape(-1, 2)[which]
                    self._send_scalars(f"/nis/{name}", nis_times, rows[used, _NIS])
                    self._send_scalars(f"/nis/{name}/chi2_band", nis_times, bands)
                self._send_points(f"/camera/image/predicted/{name}", times, self._pixels(est.predicted.take()),
                                  rows[:, _NPRED].astype(np.int64), None)
            if name == "kinetic":
                self._send_pose("/world/kinetic/body", times, x[:, 0], x[:, 2], x[:, 4] * t)
            if est.state_rows is not None:
                self._flush_states(est, x[:, 4] * t)
        for param, buffer in est.parameters.items():
            block = buffer.take()
            if len(block):
                base = f"/parameters/{est.name}/{param}"
                if base not in self._styled:  # parameters appear with the first report that has them
                    self._styled.add(base)
                    c = color(est.name, self.names.index(est.name) if est.name in self.names else 0)
                    label = f"{est.name} {param}"
                    rr.log(base, rr.SeriesLines(colors=[c], names=[label], widths=[1.5]), static=True, recording=self.rec)
                    rr.log(f"{base}/band", rr.SeriesLines(colors=[faded(c)] * 2, names=[label] * 2, widths=[0.7] * 2),
                           static=True, recording=self.rec)
                times = _time_column(block[:, 0])
                value, two_sigma = block[:, 1], 2 * block[:, 2]
                self._send_scalars(base, times, value)
                self._send_scalars(f"{base}/band", times, np.column_stack((value + two_sigma, value - two_sigma)))

    def _flush_states(self, est: _EstimatorBuffer, z: np.ndarray) -> None:
        """The states beyond the body, each with its ±2σ band; in the 3-D scene the wheels at the
        estimated distance z = v̂ t, and the road under the front tyre kept for the static strip."""
        block = est.state_rows.take()
        if not len(block):
            return
        k = len(est.states)
        times = _time_column(block[:, 0])
        values, two_sd = block[:, 1 : 1 + k], 2 * block[:, 1 + k :]
        for i, state in enumerate(est.states):
            base = f"/estimate/{est.name}/{state}"
            self._send_scalars(base, times, values[:, i])
            self._send_scalars(f"{base}/band", times, np.column_stack((values[:, i] + two_sd[:, i], values[:, i] - two_sd[:, i])))
        if len(z) != len(block):  # the body rows and the states come from the same reports
            return
        index = {name: i for i, name in enumerate(est.states)}
        if all(name in index for name in _WHEEL_STATES):
            n = len(block)
            wheels = np.zeros((n, 2, 3))
            for j, (name, offset) in enumerate(zip(_WHEEL_STATES, (self.W_A, -self.W_B))):
                wheels[:, j, 0] = values[:, index[name]] + WHEEL_RADIUS
                wheels[:, j, 2] = z + offset
            self._send_points(f"/world/{est.name}/wheels", times, wheels.reshape(-1, 3), np.full(n, 2), None)
        if _FRONT_ROAD in index:
            est.road.append(np.column_stack((values[:, index[_FRONT_ROAD]], z + self.W_A)))

    def _send_scalars(self, path: str, times: rr.TimeColumn, values: np.ndarray) -> None:
        """One scalar a row, or with (n, k) values k scalars a row, i.e. k lines of one entity (the
        bands: one row for both sides costs the SDK half the rows). The column is a fresh contiguous
        copy: Rerun may keep the memory."""
        values = np.array(values, dtype=float)
        column = rr.ComponentColumn(_SCALARS, rr.components.ScalarBatch(values.reshape(-1)))
        if values.ndim == 2:
            column = column.partition(np.full(len(values), values.shape[1]))
        rr.send_columns(path, indexes=[times], columns=[column], recording=self.rec)

    def _send_points(self, path: str, times: rr.TimeColumn, positions: np.ndarray, lengths: np.ndarray,
                     class_ids: np.ndarray | None) -> None:
        """Variable-length point batches: row i holds the next lengths[i] positions (and class ids:
        the landmark ids, labelled by the annotation context of `begin`)."""
        kwargs = {"positions": positions} if class_ids is None else {"positions": positions, "class_ids": class_ids}
        column = (rr.Points3D if positions.shape[1] == 3 else rr.Points2D).columns(**kwargs).partition(lengths)
        rr.send_columns(path, indexes=[times], columns=column, recording=self.rec)

    def _send_pose(self, path: str, times: rr.TimeColumn, x_c: np.ndarray, theta: np.ndarray, z: np.ndarray) -> None:
        """Body-to-world transforms: CG at (x_c + h, 0, z), rotated by θ about +Y (eqs 1-2, 26)."""
        h = self.camera.cg_height
        translation = np.column_stack((x_c + h, np.zeros_like(z), z))
        half = 0.5 * theta
        quaternion = np.column_stack((np.zeros_like(half), np.sin(half), np.zeros_like(half), np.cos(half)))
        rr.send_columns(path, indexes=[times], columns=rr.Transform3D.columns(translation=translation, quaternion=quaternion),
                        recording=self.rec)

    # -- helpers -------------------------------------------------------------------------------
    def _pixels(self, xy: np.ndarray) -> np.ndarray:
        """Image-plane (X up, Y right) → pixel (column right, row down) coordinates."""
        g = self.camera.geometry
        xy = np.asarray(xy, dtype=float).reshape(-1, 2)
        u = (xy[:, 1] / g.image_width + 0.5) * g.columns
        v = (0.5 - xy[:, 0] / g.image_height) * g.rows
        return np.column_stack((u, v))

    def _styles(self) -> None:
        log = lambda path, archetype: rr.log(path, archetype, static=True, recording=self.rec)  # noqa: E731
        for state in BODY_STATE:
            log(f"/truth/{state}", rr.SeriesLines(colors=[TRUTH], names=["truth"], widths=[2.0]))
        for k, name in enumerate(self.names):
            c = color(name, k)
            for state in BODY_STATE:
                log(f"/estimate/{name}/{state}", rr.SeriesLines(colors=[c], names=[name], widths=[1.5]))
                log(f"/error/{name}/{state}", rr.SeriesLines(colors=[c], names=[f"{name} error"], widths=[1.5]))
                # the band's two lines (+2σ, −2σ) carry the estimate's name: one legend entry per estimator
                log(f"/estimate/{name}/{state}/band", rr.SeriesLines(colors=[faded(c)] * 2, names=[name] * 2, widths=[0.7] * 2))
                log(f"/error/{name}/{state}/band", rr.SeriesLines(colors=[faded(c)] * 2, names=[f"{name} error"] * 2, widths=[0.7] * 2))
            for state in self.state_names.get(name, ()):
                log(f"/estimate/{name}/{state}", rr.SeriesLines(colors=[c], names=[f"{name} {state}"], widths=[1.5]))
                log(f"/estimate/{name}/{state}/band", rr.SeriesLines(colors=[faded(c)] * 2, names=[f"{name} {state}"] * 2,
                                                                     widths=[0.7] * 2))
            if self.state_names.get(name):
                log(f"/world/{name}/wheels", rr.Points3D.from_fields(radii=[WHEEL_RADIUS], colors=[(*c, 120)]))
            if name in self.camera_names:
                log(f"/nis/{name}", rr.SeriesPoints(colors=[c], names=[f"{name} NIS"], marker_sizes=[2.0]))
                log(f"/iterations/{name}", rr.SeriesPoints(colors=[c], names=[name], marker_sizes=[2.0]))
                log(f"/nis/{name}/chi2_band", rr.SeriesLines(colors=[(160, 160, 160)] * 2, names=["95 % χ² band"] * 2, widths=[1.0] * 2))
                log(f"/camera/image/predicted/{name}", rr.Points2D.from_fields(colors=[c], radii=[6.0]))
        if self.state_names:
            for state in WHEEL_TRUTH:
                log(f"/truth/{state}", rr.SeriesLines(colors=[TRUTH], names=["truth"], widths=[2.0]))
        for side, c in (("front", (220, 80, 80)), ("rear", (80, 160, 220))):
            log(f"/wheel/{side}/accel", rr.SeriesLines(colors=[c], names=[f"{side} wheel accelerometer"], widths=[0.8]))
            log(f"/road/{side}", rr.SeriesLines(colors=[c], names=[f"road under {side} tyre"], widths=[1.2]))
        log("/camera/image/observed", rr.Points2D.from_fields(colors=[TRUTH], radii=[10.0], show_labels=[True]))
        g = self.camera.geometry
        log("/camera/image/frame", rr.Boxes2D(mins=[0, 0], sizes=[g.columns, g.rows], colors=[(90, 90, 90)]))

    def _static_scene(self, landmarks: LandmarkMap) -> None:
        log = lambda path, archetype: rr.log(path, archetype, static=True, recording=self.rec)  # noqa: E731
        # observed points carry their landmark id as a class id; this names them (integers, not strings,
        # per point: cheaper to log, labelled the same)
        log("/camera/image", rr.AnnotationContext([(int(i), str(i)) for i in landmarks.ids]))
        log("/world/landmarks", rr.Points3D(landmarks.positions, radii=[0.4], colors=[(250, 200, 60)],
                                            labels=[str(i) for i in landmarks.ids], show_labels=True))
        half = np.array(BODY_SIZE) / 2
        log("/world/truth/body", rr.Boxes3D(half_sizes=[half], colors=[(200, 200, 200)], fill_mode="solid"))
        log("/world/kinetic/body", rr.Boxes3D(half_sizes=[half], colors=[(*color("kinetic"), 90)], fill_mode="majorwireframe",
                                              radii=[0.02]))
        log("/world/truth/wheels", rr.Points3D.from_fields(radii=[WHEEL_RADIUS], colors=[(60, 60, 60)]))
        g = self.camera.geometry
        px, _ = g.pixel_pitch
        log("/world/truth/body/camera", rr.Transform3D(translation=[g.d0, 0.0, g.l]))
        log("/world/truth/body/camera", rr.Pinhole(
            focal_length=g.focal_length / px, width=g.columns, height=g.rows,
            camera_xyz=rr.ViewCoordinates.URF, image_plane_distance=0.3,
        ))

    def _scenario_markdown(self) -> str:
        run = self.summary.metadata.get(T.RUN_METADATA, {})
        params = self.summary.scenario_parameters()
        lines = [
            f"# {run.get('scenario', 'log')} (seed {run.get('seed', '?')})",
            "",
            f"Log `{Path(self.summary.path).name}`, ridelog {run.get('ridelog_version', '?')}; "
            f"estimators: {', '.join(self.names)}.",
            "",
            "## Scenario parameters",
            "",
            "| parameter | value |",
            "|---|---|",
        ]
        lines += [f"| `{k}` | {_md(v)} |" for k, v in params.items() if k != "landmarks.positions"]
        if "landmarks.positions" in params:
            lines.append("| `landmarks.positions` | " + "; ".join(str(p) for p in params["landmarks.positions"]) + " |")
        if self.settings_text:
            lines += ["", "## Estimator settings", "", "```toml", self.settings_text.strip(), "```"]
        return "\n".join(lines)


@lru_cache(maxsize=64)
def nis_band(dof: int) -> tuple[float, float]:
    """The 95 % band of a χ²(dof) NIS."""
    from scipy.stats import chi2

    return float(chi2.ppf(0.025, dof)), float(chi2.ppf(0.975, dof))


def _time_column(seconds) -> rr.TimeColumn:
    """A `time` column from seconds, converted to exact nanoseconds in one numpy step (a list of
    floats would be converted one element at a time)."""
    nanos = np.round(np.asarray(seconds, dtype=float) * 1e9).astype(np.int64)
    return rr.TimeColumn(TIMELINE, duration=nanos.astype("timedelta64[ns]"))


def _md(value) -> str:
    text = str(value)
    return text.replace("|", "\\|")


def comparison_markdown(table) -> str:
    """The replay's comparison table (RMSE and bias per state) as a markdown table."""
    if table.empty:
        return "No truth in the log: no comparison."
    states = list(BODY_STATE)
    out = ["# Comparison with the truth", "", "RMSE (bias) per state; steady = last half of the frames.", "",
           "| estimator | window | " + " | ".join(STATE_LABELS[s] for s in states) + " |",
           "|---|---|" + "---|" * len(states)]
    for (name, window), row in table.iterrows():
        cells = [f"{row[('rmse', s)]:.3g} ({row[('bias', s)]:+.2g})" for s in states]
        out.append(f"| {name} | {window} | " + " | ".join(cells) + " |")
    return "\n".join(out)


def open_stream(recording_id: str, rrd: Path | None = None, spawn: bool = False, connect: str | None = None) -> rr.RecordingStream:
    """A RecordingStream writing to an .rrd file and/or a viewer. Only our own `time` timeline is
    kept (no wall-clock log_time or log_tick), so the recording depends on the log alone."""
    rec = rr.RecordingStream("ridelog", recording_id=recording_id)
    rec.set_log_time_enabled(False)
    rec.set_log_tick_enabled(False)
    sinks = []
    if rrd is not None:
        sinks.append(rr.FileSink(str(rrd)))
    if spawn:
        rr.spawn(connect=False)
        sinks.append(rr.GrpcSink())
    if connect:
        sinks.append(rr.GrpcSink(connect))
    if sinks:
        rec.set_sinks(*sinks)
    return rec


def send_blueprint(rec: rr.RecordingStream, blueprint) -> None:
    rec.send_blueprint(blueprint, make_active=True, make_default=True)



def _predictions(reports) -> tuple[list[int], np.ndarray]:
    """The predicted image points of each report, stacked, and how many each frame has."""
    predicted = [np.asarray(r.predicted_xy, dtype=float).reshape(-1, 2) for r in reports]
    lengths = [len(p) for p in predicted]
    return lengths, (np.concatenate(predicted) if sum(lengths) else np.empty((0, 2)))


def _stacked_predictions(reports: FrameReports) -> tuple[np.ndarray, np.ndarray]:
    """`_predictions` of stacked reports, read from their parts without a `FrameReport` per frame (the
    frames reported one by one, `FrameReports.made`, from their reports), in frame order."""
    lengths = np.zeros(len(reports), dtype=int)
    points: list[tuple[int, np.ndarray]] = []  # (first frame, its points and those of the frames after it)
    for first, bounds, _, h in reports.parts:
        frames = np.arange(first, first + len(bounds) - 1)
        seen = reports.dof[frames] != 0
        m = np.diff(bounds)
        lengths[frames[seen]] = m[seen] // 2
        if np.all(seen | (m == 0)):  # the part's points in frame order, as they are stacked
            points.append((first, np.asarray(h[int(bounds[0]):int(bounds[-1])], dtype=float).reshape(-1, 2)))
            continue
        for k in np.flatnonzero(seen & (m > 0)).tolist():
            points.append((first + k, np.asarray(h[int(bounds[k]):int(bounds[k + 1])], dtype=float).reshape(-1, 2)))
    for k, report in reports.made.items():  # outside the parts
        predicted = np.asarray(report.predicted_xy, dtype=float).reshape(-1, 2)
        lengths[k] = len(predicted)
        points.append((k, predicted))
    points.sort(key=lambda part: part[0])
    return lengths, (np.concatenate([p for _, p in points]) if points else np.empty((0, 2)))

__all__ = ["RerunRecording", "comparison_markdown", "open_stream", "send_blueprint"]

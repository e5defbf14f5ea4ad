"""A Rerun recording of a replay, streamed while the replay runs (`ReplaySink`).

Long series go to Rerun in columns (`rr.send_columns`), a batch every `flush_frames` frames, never
one call per sample. Entity paths (docs/viewer.md):

    /truth/<state>                    truth, 100 Hz           /estimate/<name>/<state>[/upper|/lower]
    /error/<name>/<state>[/upper|/lower]                      /nis/<name>[/chi2_lower|/chi2_upper]
    /iterations/<name>                /wheel/{front,rear}/accel   /road/{front,rear}
    /camera/image/{observed,predicted/<name>}                 /world/... 3-D scene
    /scenario, /comparison            markdown documents
"""

from __future__ import annotations

from functools import lru_cache
from pathlib import Path

import numpy as np
import rerun as rr
from scipy.stats import chi2

from estimator.base import CameraModel, Estimator, FrameReport, LandmarkMap, Observation
from logformat import topics as T
from replay.logfile import LogSummary
from vehicle.halfcar import BODY_STATE
from viewer.blueprint import build_blueprint
from viewer.style import STATE_LABELS, TRUTH, color, faded

TIMELINE = "time"
#: TruthState fields, in field-number order (the engine passes rows in this order).
TRUTH_FIELDS = ("x1", "x1_dot", "x2", "x2_dot", "x_c", "x_c_dot", "theta", "theta_dot", "v", "z",
                "x1_ddot", "x2_ddot", "x_c_ddot", "theta_ddot")
BODY_SIZE = (1.3, 1.7, 4.2)  # X (height), Y (width), Z (length) of the drawn body [m]
WHEEL_RADIUS = 0.32


class RerunRecording:
    """Streams a replay into a Rerun RecordingStream (file, live viewer, or both)."""

    truth_decimation = 10  # 1 kHz truth → 100 Hz plots

    def __init__(self, stream: rr.RecordingStream, settings_text: str = "", flush_frames: int = 400) -> None:
        self.rec = stream
        self.settings_text = settings_text
        self.flush_frames = flush_frames
        self._series: dict[str, tuple[list, list]] = {}  # path -> (times, values)
        self._points: dict[str, tuple[list, list, list]] = {}  # path -> (times, positions, labels)
        self._poses: dict[str, tuple[list, list, list]] = {}  # path -> (times, translations, quaternions)
        self._road: list[np.ndarray] = []
        self._frames = 0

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
        rr.log("/", rr.ViewCoordinates.URF, static=True, recording=self.rec)  # paper axes: X up, Y right, Z forward
        self._styles()
        self._static_scene(landmarks)
        rr.log("/scenario", rr.TextDocument(self._scenario_markdown(), media_type="text/markdown"), static=True, recording=self.rec)
        self.blueprint = build_blueprint(self.names, self.camera_names, self.image_size)
        send_blueprint(self.rec, self.blueprint)

    def samples(self, accel_t, accel, wheel_t, x_w, truth_t, truth, road_t, road) -> None:
        for i, side in enumerate(("front", "rear")):
            if accel.shape[0]:
                self._add_many(f"/wheel/{side}/accel", accel_t, accel[:, i])
            if road.shape[0]:
                self._add_many(f"/road/{side}", road_t, road[:, i])
        if road.shape[0]:
            self._road.append(road[:, [0, 2]])  # front height and the front tyre's distance
        if truth.shape[0]:
            for name in BODY_STATE:
                self._add_many(f"/truth/{name}", truth_t, truth[:, TRUTH_FIELDS.index(name)])
            x_c, theta, z = truth[:, 4], truth[:, 6], truth[:, 9]
            self._pose("/world/truth/body", truth_t, x_c, theta, z)
            wheels = np.stack(
                (
                    np.column_stack((truth[:, 0] + WHEEL_RADIUS, np.zeros_like(z), z + self.W_A)),
                    np.column_stack((truth[:, 2] + WHEEL_RADIUS, np.zeros_like(z), z - self.W_B)),
                ),
                axis=1,
            )
            store = self._points.setdefault("/world/truth/wheels", ([], [], []))
            for t, pair in zip(truth_t.tolist(), wheels):
                store[0].append(t)
                store[1].append(pair)
                store[2].append(None)

    def frame(self, frame: Observation, truth: np.ndarray | None, reports: list[tuple[str, FrameReport]]) -> None:
        t = frame.t
        self._add_points("/camera/image/observed", t, self._pixels(frame.xy), [str(i) for i in frame.ids.tolist()])
        for name, r in reports:
            sd = np.sqrt(np.clip(np.diag(r.P), 0.0, None))
            for i, state in enumerate(BODY_STATE):
                base = f"/estimate/{name}/{state}"
                self._add(base, t, r.x[i])
                self._add(f"{base}/upper", t, r.x[i] + 2 * sd[i])
                self._add(f"{base}/lower", t, r.x[i] - 2 * sd[i])
                if truth is not None:
                    err = r.x[i] - truth[TRUTH_FIELDS.index(state)]
                    self._add(f"/error/{name}/{state}", t, err)
                    self._add(f"/error/{name}/{state}/upper", t, 2 * sd[i])
                    self._add(f"/error/{name}/{state}/lower", t, -2 * sd[i])
            if name in self.camera_names:
                self._add(f"/iterations/{name}", t, float(r.iterations))
                if r.dof:
                    self._add(f"/nis/{name}", t, r.nis)
                    lower, upper = nis_band(r.dof)
                    self._add(f"/nis/{name}/chi2_lower", t, lower)
                    self._add(f"/nis/{name}/chi2_upper", t, upper)
                self._add_points(f"/camera/image/predicted/{name}", t, self._pixels(r.predicted_xy), None)
            for param, (value, sigma) in r.parameters.items():  # self-calibrating estimators
                base = f"/parameters/{name}/{param}"
                self._add(base, t, value)
                self._add(f"{base}/upper", t, value + 2 * sigma)
                self._add(f"{base}/lower", t, value - 2 * sigma)
            if name == "kinetic":
                self._pose("/world/kinetic/body", np.array([t]), r.x[[0]], r.x[[2]], np.array([r.x[4] * t]))
        self._frames += 1
        if self._frames % self.flush_frames == 0:
            self.flush()

    # -- closing -------------------------------------------------------------------------------
    def finish(self, comparison_markdown: str) -> None:
        """Send what is buffered, the road profile and the comparison table."""
        self.flush()
        if self._road:
            road = np.vstack(self._road)
            strip = np.column_stack((road[:, 0], np.zeros(len(road)), road[:, 1] + self.W_A))
            rr.log("/world/road", rr.LineStrips3D([strip], colors=[(150, 150, 150)], radii=[0.01]), static=True, recording=self.rec)
        rr.log("/comparison", rr.TextDocument(comparison_markdown, media_type="text/markdown"), static=True, recording=self.rec)
        self.rec.flush()

    def flush(self) -> None:
        for path, (times, values) in self._series.items():
            if times:
                rr.send_columns(path, indexes=[_time_column(times)],
                                columns=rr.Scalars.columns(scalars=values), recording=self.rec)
                times.clear()
                values.clear()
        for path, (times, positions, labels) in self._points.items():
            if times:
                lengths = [len(p) for p in positions]
                flat = np.vstack([np.asarray(p, dtype=float).reshape(-1, len(p[0]) if len(p) else 2) for p in positions])
                kwargs = {"positions": flat}
                if all(l is not None for l in labels):
                    kwargs["labels"] = [x for l in labels for x in l]
                column = (rr.Points3D if flat.shape[1] == 3 else rr.Points2D).columns(**kwargs).partition(lengths)
                rr.send_columns(path, indexes=[_time_column(times)], columns=column, recording=self.rec)
                times.clear()
                positions.clear()
                labels.clear()
        for path, (times, translations, quaternions) in self._poses.items():
            if times:
                rr.send_columns(
                    path, indexes=[_time_column(times)],
                    columns=rr.Transform3D.columns(translation=np.vstack(translations), quaternion=np.vstack(quaternions)),
                    recording=self.rec,
                )
                times.clear()
                translations.clear()
                quaternions.clear()

    # -- helpers -------------------------------------------------------------------------------
    def _add(self, path: str, t: float, value: float) -> None:
        times, values = self._series.setdefault(path, ([], []))
        times.append(t)
        values.append(float(value))

    def _add_many(self, path: str, t: np.ndarray, values: np.ndarray) -> None:
        times, vals = self._series.setdefault(path, ([], []))
        times.extend(t.tolist())
        vals.extend(np.asarray(values, dtype=float).tolist())

    def _add_points(self, path: str, t: float, positions: np.ndarray, labels: list[str] | None) -> None:
        times, pos, labs = self._points.setdefault(path, ([], [], []))
        times.append(t)
        pos.append(np.asarray(positions, dtype=float).reshape(-1, 2))
        labs.append(labels)

    def _pose(self, path: str, t: np.ndarray, x_c: np.ndarray, theta: np.ndarray, z: np.ndarray) -> None:
        """Body-to-world transform: CG at (x_c + h, 0, z), rotated by θ about +Y (eqs 1-2, 26)."""
        times, translations, quaternions = self._poses.setdefault(path, ([], [], []))
        h = self.camera.cg_height
        times.extend(np.asarray(t).tolist())
        translations.append(np.column_stack((x_c + h, np.zeros_like(z), z)))
        half = 0.5 * np.asarray(theta)
        quaternions.append(np.column_stack((np.zeros_like(half), np.sin(half), np.zeros_like(half), np.cos(half))))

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
                for side in ("upper", "lower"):  # same name as the estimate: one legend entry per estimator
                    log(f"/estimate/{name}/{state}/{side}", rr.SeriesLines(colors=[faded(c)], names=[name], widths=[0.7]))
                    log(f"/error/{name}/{state}/{side}", rr.SeriesLines(colors=[faded(c)], names=[f"{name} error"], widths=[0.7]))
            if name in self.camera_names:
                log(f"/nis/{name}", rr.SeriesPoints(colors=[c], names=[f"{name} NIS"], marker_sizes=[2.0]))
                log(f"/iterations/{name}", rr.SeriesPoints(colors=[c], names=[name], marker_sizes=[2.0]))
                for side in ("chi2_lower", "chi2_upper"):
                    log(f"/nis/{name}/{side}", rr.SeriesLines(colors=[(160, 160, 160)], names=["95 % χ² band"], widths=[1.0]))
                log(f"/camera/image/predicted/{name}", rr.Points2D.from_fields(colors=[c], radii=[6.0]))
        for side, c in (("front", (220, 80, 80)), ("rear", (80, 160, 220))):
            log(f"/wheel/{side}/accel", rr.SeriesLines(colors=[c], names=[f"{side} wheel accelerometer"], widths=[0.8]))
            log(f"/road/{side}", rr.SeriesLines(colors=[c], names=[f"road under {side} tyre"], widths=[1.2]))
        log("/camera/image/observed", rr.Points2D.from_fields(colors=[TRUTH], radii=[10.0], show_labels=[True]))
        g = self.camera.geometry
        log("/camera/image/frame", rr.Boxes2D(mins=[0, 0], sizes=[g.columns, g.rows], colors=[(90, 90, 90)]))

    def _static_scene(self, landmarks: LandmarkMap) -> None:
        log = lambda path, archetype: rr.log(path, archetype, static=True, recording=self.rec)  # noqa: E731
        log("/world/landmarks", rr.Points3D(landmarks.positions, radii=[0.4], colors=[(250, 200, 60)],
                                            labels=[str(i) for i in landmarks.ids], show_labels=True))
        half = np.array(BODY_SIZE) / 2
        log("/world/truth/body", rr.Boxes3D(half_sizes=[half], colors=[(200, 200, 200)], fill_mode="solid"))
        log("/world/kinetic/body", rr.Boxes3D(half_sizes=[half], colors=[(*color("kinetic"), 90)], fill_mode="majorwireframe", radii=[0.02]))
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


__all__ = ["RerunRecording", "comparison_markdown", "open_stream", "send_blueprint"]

"""The Rerun sink fed directly (no replay): what it sends, read back with Rerun's own reader, against the
values it was given; frames without truth, without a camera update, with a varying number of points,
self-calibrated parameters, an offline pass; and the content does not depend on the flush batching."""

from __future__ import annotations

import collections
from pathlib import Path

import numpy as np
import pytest
import rerun.chunk as rc

from ridelog.estimator.base import CameraModel, FrameReport, LandmarkMap, Observation
from ridelog.logformat import topics as T
from ridelog.replay.logfile import LogSummary
from ridelog.replay.reports import EstimatorRun
from ridelog.replay.sinks import FrameRun
from ridelog.vehicle.camera import CameraGeometry
from ridelog.vehicle.halfcar import BODY_STATE
from ridelog.viewer.recording import TRUTH_FIELDS, WHEEL_RADIUS, RerunRecording, nis_band, open_stream

FRAMES = 23
DT = 0.05
H = 2.0  # CG height of the camera model
W_A, W_B = 1.2, 1.4
NAMES = ("kinetic", "kinematic", "direct", "adaptive")
CAMERA = {"kinetic", "kinematic", "adaptive"}
GEOMETRY = CameraGeometry(focal_length=0.18)


class _Estimator:
    def __init__(self, name: str) -> None:
        self.name, self.uses_camera = name, name in CAMERA


def _inputs(seed: int = 4) -> dict:
    """Synthetic sink calls: per frame the samples, the observation, the truth (or None) and the reports."""
    rng = np.random.default_rng(seed)
    frames = []
    for k in range(FRAMES):
        t = DT * (k + 1)
        accel_t = t - DT + DT / 7 * np.arange(1, 8)
        truth_t = t - DT / 2 + DT / 2 * np.arange(2)
        samples = (accel_t, rng.normal(size=(7, 2)), accel_t, rng.normal(size=(7, 4)),
                   truth_t, rng.normal(size=(2, 14)), truth_t, rng.normal(size=(2, 3)))
        m = k % 3 + 1
        obs = Observation(t=t, ids=np.arange(m) + 10 * k, xy=rng.uniform(-1, 1, size=(m, 2)))
        truth = None if k % 4 == 1 else rng.normal(size=14)
        reports = []
        for name in NAMES:
            A = rng.normal(size=(5, 5))
            P = A @ A.T
            if name == "kinematic" and k == 5:
                P[1, 1] = -1e-9  # a variance rounded below zero: its band collapses to the estimate
            dof = 0 if k % 3 == 0 else 2 * (k % 4 + 1)
            reports.append((name, FrameReport(
                t=t, x=rng.normal(size=5), P=P, nis=float(rng.chisquare(4)), dof=dof, iterations=k % 4,
                predicted_xy=rng.uniform(-1, 1, size=(k % 5, 2)),
                parameters={"W_A": (1.3 + 0.01 * k, 0.1 / (k + 1))} if name == "adaptive" else {},
            )))
        frames.append((samples, obs, truth, reports))
    return {"frames": frames}


def _frame_run(items: list[tuple]) -> FrameRun:
    """The engine's FrameRun of per-frame (samples, frame, truth, reports) items: samples
    concatenated, each estimator's reports stacked."""
    joined = [np.concatenate([samples[i] for samples, *_ in items]) for i in range(8)]
    names = [name for name, _ in items[0][3]]
    runs = [EstimatorRun.of(name, [dict(reports)[name] for *_, reports in items]) for name in names]
    return FrameRun([f for _, f, _, _ in items], [t for _, _, t, _ in items], *joined, estimators=runs)


def _record(inputs: dict, path: Path, flush_frames: int, offline: bool = False, run: int = 0) -> Path:
    """Drive the sink as the engine does; with `offline`, the kinetic reports again at the end (a
    smoother); with `run`, through `frame_run` in runs of that many frames."""
    summary = LogSummary(path=Path("synthetic.mcap"), size=0, library="",
                         metadata={"ridelog.scenario": {"vehicle.W_A": str(W_A), "vehicle.W_B": str(W_B)}})
    camera = CameraModel(geometry=GEOMETRY, cg_height=H)
    landmarks = LandmarkMap(ids=(1, 2), positions=np.array([[1.0, 2.0, 30.0], [0.5, -2.0, 40.0]]))
    stream = open_stream("synthetic", rrd=path)
    sink = RerunRecording(stream, flush_frames=flush_frames)
    sink.begin(summary, landmarks, camera, [_Estimator(n) for n in NAMES])
    if run:
        items = inputs["frames"]
        for start in range(0, len(items), run):
            sink.frame_run(_frame_run(items[start:start + run]))
    else:
        for samples, obs, truth, reports in inputs["frames"]:
            sink.samples(*samples)
            sink.frame(obs, truth, reports)
    if offline:
        for _, obs, truth, reports in inputs["frames"]:
            sink.frame(obs, truth, [reports[0]])
    sink.finish("# comparison")
    stream.flush()
    stream.disconnect()
    return path


@pytest.fixture(scope="module")
def store(tmp_path_factory):
    path = _record(_inputs(), tmp_path_factory.mktemp("sink") / "synthetic.rrd", flush_frames=5)
    return rc.RrdReader(path).stream().collect()


def _column(store, entity: str, component: str) -> tuple[np.ndarray, list]:
    table = store.reader(index="time", contents={entity: [component]}).to_arrow_table()
    name = next(n for n in table.column_names if n.endswith(component) and n.startswith(entity))
    times = np.array([t.total_seconds() for t in table.column("time").to_pylist()])
    return times, table.column(name).to_pylist()


def _scalars(store, entity: str) -> tuple[np.ndarray, np.ndarray]:
    times, values = _column(store, entity, "Scalars:scalars")
    assert all(len(v) == 1 for v in values), entity
    return times, np.array(values).ravel()


def _band(store, entity: str) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Times and the two sides of a band entity (two scalars a row)."""
    times, values = _column(store, entity, "Scalars:scalars")
    assert all(len(v) == 2 for v in values), entity
    values = np.array(values).reshape(-1, 2)
    return times, values[:, 0], values[:, 1]


def _pixels(xy: np.ndarray) -> np.ndarray:
    u = (xy[:, 1] / GEOMETRY.image_width + 0.5) * GEOMETRY.columns
    v = (0.5 - xy[:, 0] / GEOMETRY.image_height) * GEOMETRY.rows
    return np.column_stack((u, v))


def test_estimates_bands_and_errors(store):
    frames = _inputs()["frames"]
    t = DT * np.arange(1, FRAMES + 1)
    with_truth = np.array([truth is not None for _, _, truth, _ in frames])
    for j, name in enumerate(NAMES):
        x = np.array([reports[j][1].x for *_, reports in frames])
        sd = np.sqrt(np.clip(np.array([np.diag(reports[j][1].P) for *_, reports in frames]), 0.0, None))
        truth = np.array([tr[4:9] for _, _, tr, _ in frames if tr is not None])
        for i, state in enumerate(BODY_STATE):
            times, values = _scalars(store, f"/estimate/{name}/{state}")
            np.testing.assert_allclose(times, t, atol=1e-9)
            np.testing.assert_array_equal(values, x[:, i])
            band_t, upper, lower = _band(store, f"/estimate/{name}/{state}/band")
            np.testing.assert_allclose(band_t, t, atol=1e-9)
            np.testing.assert_array_equal(upper, x[:, i] + 2 * sd[:, i])
            np.testing.assert_array_equal(lower, x[:, i] - 2 * sd[:, i])
            times, error = _scalars(store, f"/error/{name}/{state}")  # only the frames with truth
            np.testing.assert_allclose(times, t[with_truth], atol=1e-9)
            np.testing.assert_array_equal(error, x[with_truth, i] - truth[:, TRUTH_FIELDS.index(state) - 4])
            band_t, upper, lower = _band(store, f"/error/{name}/{state}/band")
            np.testing.assert_allclose(band_t, t[with_truth], atol=1e-9)
            np.testing.assert_array_equal(upper, 2 * sd[with_truth, i])
            np.testing.assert_array_equal(lower, -2 * sd[with_truth, i])
    k = NAMES.index("kinematic")
    np.testing.assert_array_equal(_band(store, "/estimate/kinematic/x_c_dot/band")[1][5], frames[5][3][k][1].x[1])


def test_nis_iterations_and_parameters(store):
    frames = _inputs()["frames"]
    t = DT * np.arange(1, FRAMES + 1)
    for j, name in enumerate(NAMES):
        reports = [f[3][j][1] for f in frames]
        if name not in CAMERA:
            assert not store.reader(index="time", contents=[f"/nis/{name}/**", f"/iterations/{name}"]).to_arrow_table().num_rows
            continue
        np.testing.assert_array_equal(_scalars(store, f"/iterations/{name}")[1], [r.iterations for r in reports])
        used = np.array([r.dof > 0 for r in reports])
        times, nis = _scalars(store, f"/nis/{name}")  # only the frames with a camera update
        np.testing.assert_allclose(times, t[used], atol=1e-9)
        np.testing.assert_array_equal(nis, [r.nis for r in reports if r.dof])
        bands = np.array([nis_band(r.dof) for r in reports if r.dof])
        assert len(np.unique(bands[:, 0])) == 4  # the band follows each frame's degrees of freedom
        band_t, lower, upper = _band(store, f"/nis/{name}/chi2_band")
        np.testing.assert_allclose(band_t, t[used], atol=1e-9)
        np.testing.assert_array_equal(lower, bands[:, 0])
        np.testing.assert_array_equal(upper, bands[:, 1])
    reports = [f[3][NAMES.index("adaptive")][1] for f in frames]
    value = np.array([r.parameters["W_A"][0] for r in reports])
    sigma = np.array([r.parameters["W_A"][1] for r in reports])
    times, logged = _scalars(store, "/parameters/adaptive/W_A")
    np.testing.assert_allclose(times, t, atol=1e-9)
    np.testing.assert_array_equal(logged, value)
    _, upper, lower = _band(store, "/parameters/adaptive/W_A/band")
    np.testing.assert_array_equal(upper, value + 2 * sigma)
    np.testing.assert_array_equal(lower, value - 2 * sigma)


def test_image_points(store):
    frames = _inputs()["frames"]
    _, observed = _column(store, "/camera/image/observed", "Points2D:positions")
    _, class_ids = _column(store, "/camera/image/observed", "Points2D:class_ids")
    assert len(observed) == FRAMES
    for (_, obs, _, _), points, ids in zip(frames, observed, class_ids):
        np.testing.assert_allclose(np.array(points), _pixels(obs.xy), rtol=1e-6)  # f32 positions
        assert list(ids) == obs.ids.tolist()  # the landmark ids, named by the annotation context
    for j, name in enumerate(("kinetic", "kinematic")):
        _, predicted = _column(store, f"/camera/image/predicted/{name}", "Points2D:positions")
        assert len(predicted) == FRAMES
        for (*_, reports), points in zip(frames, predicted):
            xy = reports[j][1].predicted_xy
            assert len(points) == len(xy)
            if len(xy):
                np.testing.assert_allclose(np.array(points), _pixels(xy), rtol=1e-6)


def test_poses_wheels_and_samples(store):
    frames = _inputs()["frames"]
    truth_t = np.concatenate([f[0][4] for f in frames])
    truth = np.vstack([f[0][5] for f in frames])
    f = {name: truth[:, i] for i, name in enumerate(TRUTH_FIELDS)}
    times, translation = _column(store, "/world/truth/body", "Transform3D:translation")
    np.testing.assert_allclose(times, truth_t, atol=1e-9)
    np.testing.assert_allclose(np.array(translation).reshape(-1, 3),
                               np.column_stack((f["x_c"] + H, 0 * f["z"], f["z"])), rtol=1e-6, atol=1e-7)
    _, quaternion = _column(store, "/world/truth/body", "Transform3D:quaternion")
    half = f["theta"] / 2
    np.testing.assert_allclose(np.array(quaternion).reshape(-1, 4),
                               np.column_stack((0 * half, np.sin(half), 0 * half, np.cos(half))), rtol=1e-6, atol=1e-7)
    _, wheels = _column(store, "/world/truth/wheels", "Points3D:positions")
    expected = np.stack((np.column_stack((f["x1"] + WHEEL_RADIUS, 0 * f["z"], f["z"] + W_A)),
                         np.column_stack((f["x2"] + WHEEL_RADIUS, 0 * f["z"], f["z"] - W_B))), axis=1)
    np.testing.assert_allclose(np.array(wheels), expected, rtol=1e-6, atol=1e-6)
    for state in BODY_STATE:
        times, values = _scalars(store, f"/truth/{state}")
        np.testing.assert_allclose(times, truth_t, atol=1e-9)
        np.testing.assert_array_equal(values, f[state])
    kinetic = np.array([fr[3][0][1].x for fr in frames])
    t = DT * np.arange(1, FRAMES + 1)
    _, ghost = _column(store, "/world/kinetic/body", "Transform3D:translation")
    np.testing.assert_allclose(np.array(ghost).reshape(-1, 3),
                               np.column_stack((kinetic[:, 0] + H, 0 * t, kinetic[:, 4] * t)), rtol=1e-6, atol=1e-7)
    accel_t = np.concatenate([fr[0][0] for fr in frames])
    accel = np.vstack([fr[0][1] for fr in frames])
    road = np.vstack([fr[0][7] for fr in frames])
    for i, side in enumerate(("front", "rear")):
        times, values = _scalars(store, f"/wheel/{side}/accel")
        np.testing.assert_allclose(times, accel_t, atol=1e-9)
        np.testing.assert_array_equal(values, accel[:, i])
        np.testing.assert_array_equal(_scalars(store, f"/road/{side}")[1], road[:, i])
    strip = store.reader(index=None, contents={"/world/road": ["LineStrips3D:strips"]}).to_arrow_table()
    points = np.array(strip.column(strip.column_names[-1]).to_pylist()[0][0])
    np.testing.assert_allclose(points, np.column_stack((road[:, 0], 0 * road[:, 0], road[:, 2] + W_A)), rtol=1e-6, atol=1e-6)


def _content(path: Path) -> tuple[dict, dict]:
    """Every static component and every temporal row of a recording, row ids and start time aside."""
    static, temporal = {}, collections.defaultdict(list)
    for chunk in rc.RrdReader(path).stream():
        batch = chunk.to_record_batch()
        names = sorted(n for n in batch.schema.names if n != "rerun.controls.RowId")
        columns = {n: batch.column(n).to_pylist() for n in names}
        if chunk.is_static:
            static.update({(chunk.entity_path, n): columns[n][-1] for n in names})
        else:
            components = [n for n in names if n != "time"]
            temporal[(chunk.entity_path, tuple(components))] += [
                (columns["time"][i], repr([columns[n][i] for n in components])) for i in range(batch.num_rows)]
    static.pop(("/__properties", "RecordingInfo:start_time"), None)
    return static, {key: sorted(rows) for key, rows in temporal.items()}


def test_content_does_not_depend_on_batching(tmp_path):
    """The same calls give the same recording, flushed every 3 frames or once at the end; an offline
    pass adds the kinetic rows (and the observed points) a second time."""
    inputs = _inputs()
    often = _content(_record(inputs, tmp_path / "often.rrd", flush_frames=3))
    once = _content(_record(inputs, tmp_path / "once.rrd", flush_frames=1000))
    assert often == once
    assert len(often[1]) > 40 and sum(map(len, often[1].values())) > 1000
    static, temporal = _content(_record(inputs, tmp_path / "offline.rrd", flush_frames=7, offline=True))
    assert static == often[0]
    for key, rows in temporal.items():
        twice = key[0] == "/camera/image/observed" or key[0].startswith(("/estimate/kinetic/", "/error/kinetic/")) \
            or key[0] in ("/nis/kinetic", "/nis/kinetic/chi2_band", "/iterations/kinetic",
                          "/camera/image/predicted/kinetic", "/world/kinetic/body")
        assert rows == (sorted(often[1][key] * 2) if twice else often[1][key]), key


@pytest.mark.parametrize("run", [1, 4, 100])
def test_runs_of_frames_give_the_same_recording(tmp_path, run):
    """`frame_run` (the engine's runs of frames) sends what `samples` + `frame` per frame send."""
    inputs = _inputs()
    per_frame = _content(_record(inputs, tmp_path / "per-frame.rrd", flush_frames=5))
    assert _content(_record(inputs, tmp_path / f"run{run}.rrd", flush_frames=5, run=run)) == per_frame


def test_observed_points_are_named_by_the_map(tmp_path):
    """The annotation context of /camera/image labels every landmark of the map by its id."""
    static, _ = _content(_record(_inputs(), tmp_path / "labels.rrd", flush_frames=5))
    (context,) = static[("/camera/image", "AnnotationContext:context")]  # one instance: the class list
    assert [(c["class_id"], c["class_description"]["info"]["label"]) for c in context] == [(1, "1"), (2, "2")]


class _FrameByFrame(RerunRecording):
    """The sink without `frame_run`: the engine gives it samples + frame, frame by frame."""

    frame_run = None


def test_engine_runs_of_frames_give_the_same_recording(rough_log, tmp_path):
    """A real replay, two sinks at once: the engine's FrameRun (samples concatenated, reports stacked)
    makes the same recording as its frame-by-frame calls."""
    from ridelog.estimator.config import load_settings, settings_path_for
    from ridelog.estimator.registry import make_estimator
    from ridelog.replay.engine import replay_log

    settings = load_settings(settings_path_for("rough-road"))
    paths = {kind: tmp_path / f"{kind}.rrd" for kind in ("run", "frame")}
    streams = {kind: open_stream(f"engine-{kind}", rrd=path) for kind, path in paths.items()}
    sinks = (RerunRecording(streams["run"], flush_frames=7), _FrameByFrame(streams["frame"], flush_frames=7))
    estimators = [make_estimator(n, settings) for n in ("kinetic", "kinematic", "direct")]
    replay_log(rough_log, estimators, settings, progress=False, sinks=sinks)
    for sink, stream in zip(sinks, streams.values()):
        sink.finish("# comparison")
        stream.flush()
        stream.disconnect()
    static = {kind: _content(path)[0] for kind, path in paths.items()}
    temporal = {kind: _content(path)[1] for kind, path in paths.items()}
    for key in ("run", "frame"):  # the scenario document names the recording's own id: drop it
        static[key].pop(("/__properties", "RecordingInfo:name"), None)
    assert temporal["run"] == temporal["frame"]
    assert static["run"].keys() == static["frame"].keys()
    assert len(temporal["run"][next(k for k in temporal["run"] if k[0] == "/estimate/kinetic/x_c")]) == 50


class _Capture:
    """A sink keeping what it is given: `samples` calls, and frames with each estimator's x."""

    truth_decimation = 10

    def __init__(self) -> None:
        self.samples_given: list[tuple[np.ndarray, ...]] = []
        self.frames: list[tuple[float, dict[str, np.ndarray]]] = []

    def begin(self, summary, landmarks, camera, estimators) -> None:
        pass

    def samples(self, *columns) -> None:
        self.samples_given.append(tuple(np.array(c, dtype=float) for c in columns))

    def frame(self, frame, truth, reports) -> None:
        self.frames.append((frame.t, {name: np.asarray(r.x, dtype=float)[:5] for name, r in reports}))

    def joined(self) -> list[np.ndarray]:
        """The samples of every call, each of the eight columns concatenated."""
        return [np.concatenate([given[i] for given in self.samples_given]) for i in range(8)]


class _RunCapture(_Capture):
    """The same through `frame_run`: each run's columns kept as samples, its frames with the stacked x."""

    def frame_run(self, run: FrameRun) -> None:
        self.samples_given.append(tuple(np.array(c, dtype=float) for c in (
            run.accel_t, run.accel, run.wheel_t, run.x_w, run.truth_t, run.truth, run.road_t, run.road)))
        for k, frame in enumerate(run.frames):
            self.frames.append((frame.t, {er.name: er.reports.x[k] for er in run.estimators}))


def test_engine_gives_a_run_what_it_gives_frame_by_frame(rough_log, monkeypatch):
    """Runs of 7 frames (cut across the log's blocks): a `frame_run` sink gets the samples and the
    estimates a frame-by-frame sink gets, every accelerometer sample of the log once, and the results
    rows are those of the replay without sinks, bit for bit."""
    from ridelog.estimator.config import load_settings, settings_path_for
    from ridelog.estimator.registry import make_estimator
    from ridelog.replay import engine
    from ridelog.replay.results.table import digest, results_frame

    monkeypatch.setattr(engine, "RUN_FRAMES", 7)
    settings = load_settings(settings_path_for("rough-road"))
    names = ("kinetic", "kinematic", "direct")
    plain = engine.replay_log(rough_log, [make_estimator(n, settings) for n in names], settings, progress=False)
    run, frame = _RunCapture(), _Capture()
    watched = engine.replay_log(rough_log, [make_estimator(n, settings) for n in names], settings, progress=False,
                                sinks=(run, frame))
    assert digest(results_frame(watched.rows)) == digest(results_frame(plain.rows))
    assert len(run.frames) == len(frame.frames) == 50
    assert len(run.samples_given) < len(frame.samples_given)  # a call per run (and the samples after the last frame)
    for (t_run, x_run), (t_frame, x_frame) in zip(run.frames, frame.frames):
        assert t_run == t_frame and x_run.keys() == x_frame.keys()
        for name in names:
            np.testing.assert_array_equal(x_run[name], x_frame[name])
    for a, b in zip(run.joined(), frame.joined()):
        np.testing.assert_array_equal(a, b)
    accel_t, accel = frame.joined()[:2]
    assert accel.shape == (watched.counts[T.WHEEL_FRONT_ACCEL.topic], 2) and np.all(np.diff(accel_t) > 0)
    assert len(frame.joined()[4]) == -(-watched.counts[T.TRUTH_STATE.topic] // 10)  # every 10th truth sample


def test_bands_are_styled_as_their_estimator(tmp_path):
    """Each band is two lines named after its estimator (one legend entry), faded in its colour; a
    self-calibrating estimator's parameters get the same treatment when they first appear."""
    static, _ = _content(_record(_inputs(), tmp_path / "styles.rrd", flush_frames=5))
    for entity, name in (("/estimate/kinetic/x_c/band", "kinetic"), ("/error/direct/v/band", "direct error"),
                         ("/parameters/adaptive/W_A/band", "adaptive W_A")):
        assert static[(entity, "SeriesLines:names")] == [name, name], entity
        assert len(static[(entity, "SeriesLines:colors")]) == 2, entity
    assert static[("/parameters/adaptive/W_A", "SeriesLines:names")] == ["adaptive W_A"]
    assert static[("/nis/kinetic/chi2_band", "SeriesLines:names")] == ["95 % χ² band"] * 2


def _views(container) -> list:
    """Every view of a blueprint container, depth first."""
    if type(container).__name__.endswith("View"):
        return [container]
    return [v for sub in getattr(container, "contents", []) for v in _views(sub)]


def test_blueprint_plots_each_estimated_parameter_on_its_own():
    """Parameters of different scales (W_A ~1 m, I_yy ~10³ kg m²) get a plot each, in eq (34)'s order;
    without a self-calibrating estimator there is no parameter plot."""
    from ridelog.viewer.blueprint import build_blueprint

    names = ["kinetic", "kinetic-adaptive"]
    views = _views(build_blueprint(names, names, (2000, 2000), {"kinetic-adaptive": ("I_yy", "W_A", "M_B")}).root_container)
    plots = [(v.name, v.contents) for v in views if str(v.name).startswith(("W_A", "M_B", "I_yy"))]
    assert plots == [("W_A [m] ±2σ", ["/parameters/kinetic-adaptive/W_A/**"]),
                     ("M_B [kg] ±2σ", ["/parameters/kinetic-adaptive/M_B/**"]),
                     ("I_yy [kg m²] ±2σ", ["/parameters/kinetic-adaptive/I_yy/**"])]
    plain = _views(build_blueprint(["kinetic"], ["kinetic"], (2000, 2000)).root_container)
    assert not [v for v in plain if any("/parameters/" in c for c in (v.contents or []) if isinstance(c, str))]


# -- an estimator reporting states beyond the body (kinetic-full) ------------------------------------
FULL_STATES = ("x1", "x1_dot", "x2", "x2_dot", "bias_front", "bias_rear", "road_front", "road_rear")


class _FullEstimator(_Estimator):
    reported_states = FULL_STATES


def _full_inputs(seed: int = 7) -> dict:
    """The synthetic calls with a fifth estimator, "full", whose reports carry `states`."""
    from ridelog.estimator.full.kinetic_full import FullFrameReport

    inputs = _inputs(seed)
    rng = np.random.default_rng(seed + 1)
    for _, obs, _, reports in inputs["frames"]:
        A = rng.normal(size=(5, 5))
        states = {name: (float(rng.normal()), float(rng.uniform(0.01, 0.1))) for name in FULL_STATES}
        reports.append(("full", FullFrameReport(t=obs.t, x=rng.normal(size=5), P=A @ A.T, nis=1.0, dof=2, iterations=1,
                                                states=states)))
    return inputs


def _record_full(inputs: dict, path: Path, run: int = 0) -> Path:
    summary = LogSummary(path=Path("synthetic.mcap"), size=0, library="",
                         metadata={"ridelog.scenario": {"vehicle.W_A": str(W_A), "vehicle.W_B": str(W_B)}})
    landmarks = LandmarkMap(ids=(1, 2), positions=np.array([[1.0, 2.0, 30.0], [0.5, -2.0, 40.0]]))
    stream = open_stream("synthetic-full", rrd=path)
    sink = RerunRecording(stream, flush_frames=5)
    sink.begin(summary, landmarks, CameraModel(geometry=GEOMETRY, cg_height=H),
               [_Estimator(n) for n in NAMES] + [_FullEstimator("full")])
    items = inputs["frames"]
    if run:
        for start in range(0, len(items), run):
            sink.frame_run(_frame_run(items[start:start + run]))
    else:
        for samples, obs, truth, reports in items:
            sink.samples(*samples)
            sink.frame(obs, truth, reports)
    sink.finish("# comparison")
    stream.flush()
    stream.disconnect()
    return path


def test_reported_states_wheels_and_road(tmp_path):
    """The states beyond the body: each with its ±2σ band, the wheel states' truth beside them, and in
    the 3-D scene the estimated wheels (at z = v̂ t) and the road under the front tyre (a static strip)."""
    inputs = _full_inputs()
    store = rc.RrdReader(_record_full(inputs, tmp_path / "full.rrd")).stream().collect()
    frames = inputs["frames"]
    t = DT * np.arange(1, FRAMES + 1)
    reports = [dict(f[3])["full"] for f in frames]
    for state in FULL_STATES:
        value = np.array([r.states[state][0] for r in reports])
        sigma = np.array([r.states[state][1] for r in reports])
        times, logged = _scalars(store, f"/estimate/full/{state}")
        np.testing.assert_allclose(times, t, atol=1e-9)
        np.testing.assert_array_equal(logged, value)
        _, upper, lower = _band(store, f"/estimate/full/{state}/band")
        np.testing.assert_array_equal(upper, value + 2 * sigma)
        np.testing.assert_array_equal(lower, value - 2 * sigma)
    truth_t = np.concatenate([f[0][4] for f in frames])
    truth = np.vstack([f[0][5] for f in frames])
    for state in ("x1", "x1_dot", "x2", "x2_dot"):
        times, values = _scalars(store, f"/truth/{state}")
        np.testing.assert_allclose(times, truth_t, atol=1e-9)
        np.testing.assert_array_equal(values, truth[:, TRUTH_FIELDS.index(state)])
    z = np.array([r.x[4] for r in reports]) * t
    x1, x2 = (np.array([r.states[s][0] for r in reports]) for s in ("x1", "x2"))
    times, wheels = _column(store, "/world/full/wheels", "Points3D:positions")
    np.testing.assert_allclose(times, t, atol=1e-9)
    expected = np.stack((np.column_stack((x1 + WHEEL_RADIUS, 0 * z, z + W_A)), np.column_stack((x2 + WHEEL_RADIUS, 0 * z, z - W_B))),
                        axis=1)
    np.testing.assert_allclose(np.array(wheels), expected, rtol=1e-6, atol=1e-6)
    strip = store.reader(index=None, contents={"/world/full/road": ["LineStrips3D:strips"]}).to_arrow_table()
    points = np.array(strip.column(strip.column_names[-1]).to_pylist()[0][0])
    road = np.array([r.states["road_front"][0] for r in reports])
    np.testing.assert_allclose(points, np.column_stack((road, 0 * road, z + W_A)), rtol=1e-6, atol=1e-6)
    # the runs of frames give the same recording
    assert _content(_record_full(inputs, tmp_path / "run.rrd", run=4)) == _content(tmp_path / "full.rrd")


def test_no_reported_states_no_extra_entities(tmp_path):
    """Without an estimator reporting states, none of their entities (nor the wheel states' truth) exist."""
    plain = {chunk.entity_path for chunk in rc.RrdReader(_record(_inputs(), tmp_path / "plain.rrd", 5)).stream()}
    full = {chunk.entity_path for chunk in rc.RrdReader(_record_full(_full_inputs(), tmp_path / "full.rrd")).stream()}
    extra = {p for p in full - plain if not p.startswith(("/estimate/full/", "/error/full/", "/nis/full", "/iterations/full",
                                                          "/camera/image/predicted/full"))}
    assert extra == {"/truth/x1", "/truth/x1_dot", "/truth/x2", "/truth/x2_dot", "/world/full/wheels", "/world/full/road"}


def test_blueprint_plots_each_reported_state_beside_its_truth():
    from ridelog.viewer.blueprint import build_blueprint

    names = ["kinetic", "kinetic-full"]
    views = _views(build_blueprint(names, names, (2000, 2000), None, {"kinetic-full": FULL_STATES}).root_container)
    plots = {str(v.name): v.contents for v in views}
    assert plots["front wheel x1 [m]"] == ["/truth/x1", "/estimate/kinetic-full/x1/**"]
    assert plots["road under the rear tyre x02 [m]"] == ["/road/rear", "/estimate/kinetic-full/road_rear/**"]
    assert plots["front accelerometer bias [m/s²]"] == ["/estimate/kinetic-full/bias_front/**"]
    plain = [str(v.name) for v in _views(build_blueprint(names, names, (2000, 2000)).root_container)]
    assert "front wheel x1 [m]" not in plain

"""Benchmark: the ridelog replay engine and its estimators against the bare MCAP decode ("the floor").

    .venv/bin/python benchmarks/replay.py [--quick] [--json PATH] [--profile]

Two rough-road logs are recorded once into a temporary directory (deleted afterwards), 600 s each
(`--quick`: 60 s):

* `rough-road`: the scenario as it is. At 13.45 m/s its landmarks leave the camera's view after
  about 3 s, so almost every frame is predict-only: a light IEKF load.
* `slow`: the same scenario with `speed=0.5`, so the landmarks pass slowly and stay in view: an
  IEKF update on (nearly) every frame, the fair IEKF load.

On each log, side by side in one run, it times (best of 3 repetitions each):

* the floor: `mcap.reader.make_reader(f, validate_crcs=True)` iterating every message in log-time
  order and decoding each with its generated protobuf class, doing nothing else;
  (an informational row times the same iteration without decoding);
* the physical floor: the file read, every chunk zstd-decompressed and its CRC checked, nothing
  parsed (what any reader of the file must do);
* `ridelog.replay.engine.replay_log` with a no-op estimator (the engine's own cost: reading, decoding,
  buffering, wheel motion, results rows);
* replay with each estimator alone ("kinetic", "kinematic", "direct") and all three in one pass,
  with `data/estimators/accelerometer.toml` (accelerometer wheel input) or, if that file does not
  exist, `settings_path_for("rough-road")`; and the kinetic row again with
  `settings_path_for("rough-road")` (wheel-state input). If those are the same file, the kinetic
  row is instead repeated with `default.toml` (accelerometer input), so both wheel-motion paths
  are always covered;
* replay with `kinetic-full` alone (the whole-model filter fed the raw accelerometer samples), with
  the same settings file (its `[kinetic_full]` table).

Messages/s is the number of messages in the log over the wall time of the pass.

It also times one IEKF frame update (`KineticIEKF.update`, all iterations, after propagation)
against one filterpy `ExtendedKalmanFilter` predict + update on the same data (5 states, 4
landmarks = 8 measurements, F/Q/B from the filter's own `plant.step(dt)`, h and H from
`ridelog.estimator.core.measurement.landmark_measurement`), set up as in
tests/test_estimator_math.py::test_single_iteration_equals_filterpy_ekf. Each repetition runs
many calls on fresh copies of the filter state; µs per call is the best repetition.

The Rerun logging cost: on the `rough-road` log and on a third log of the same length, `in-view` (the scenario with
`speed=0.05`, so the landmarks stay in view for the whole run and every frame has a camera update,
i.e. predicted points for both camera filters on every frame), it times, side by side and
interleaved (best of 3 each):

* (a) `ridelog replay` without Rerun: the replay with all three default estimators (kinetic,
  kinematic, direct) and `settings_path_for("rough-road")`, no sink, then its results table and
  comparison (`comparison_table(results_frame(rows))`, which the CLI prints either way);
* (b) the same with a `viewer.recording.RerunRecording` sink writing an .rrd to a temporary
  file, set up and closed exactly as `ridelog replay --rrd` does (`open_stream`, `RerunRecording`,
  `replay_log(..., sinks=(sink,))`, then `sink.finish(comparison_markdown(comparison_table(
  results_frame(rows))))`, `stream.flush()`, `stream.disconnect()`), all of it timed.

The Rerun share is (b − a) / b: the part of a replay with Rerun output that the output costs
(including the engine's extra reading and decoding of truth, road and accelerometer messages for
the sink; the results table is in both). For information, it also times the
replay with a sink that does nothing but asks for the same samples (the null sink: the engine's own
work for a sink, so b − null, its own column, is RerunRecording, the Rerun SDK and the comparison
document) and the results table alone.
The Rerun SDK encodes and writes on its own threads, so part of its work can overlap the replay
(informational columns give the process CPU time of (a) and (b), all threads, and the share of
CPU time, which another job on the machine disturbs less than the wall-clock share).
`--rerun-only` measures the Rerun logging cost alone (its two logs, a few minutes).

Goals (reported as PASS/FAIL; the script always exits 0: benchmarks report, they do not gate):

* no-op replay msgs/s ≥ 0.8 × floor msgs/s, on every log;
* kinetic IEKF replay msgs/s ≥ 0.5 × floor msgs/s, on every log and settings file;
* `kinetic-full` replay msgs/s ≥ 2 × floor msgs/s, on every log;
* the three-estimator replay's wall time ≤ 3 × the physical floor's, on every log;
* IEKF frame update (all iterations) µs ≤ 1.0 × filterpy EKF predict + update µs, at every
  timed frame;
* Rerun share of the replay time ≤ 25 %, on both Rerun logs.

If a Rerun share fails, the replay with the Rerun sink is run once more under cProfile (whatever
`--profile` says) and its top functions by cumulative time are printed. `--profile` additionally
runs each other failing path once under cProfile and prints the top functions by cumulative time.
"""

from __future__ import annotations

import argparse
import copy
import cProfile
import io
import json
import os
import pstats
import sys
import tempfile
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np
from tables import format_table  # benchmarks/tables.py, beside this script

from ridelog.estimator.base import CameraModel, Estimator, FrameReport, LandmarkMap, Observation
from ridelog.estimator.config import ESTIMATOR_DIR, EstimatorSettings, load_settings, settings_path_for

ROOT = Path(__file__).resolve().parent.parent

SCENARIO = "rough-road"
DEFAULT_SECONDS = 600.0
QUICK_SECONDS = 60.0
REPEATS = 3
ACCEL_SETTINGS = ESTIMATOR_DIR / "accelerometer.toml"
LOGS = {  # label -> scenario overrides
    "rough-road": [],
    "slow": ["speed=0.5"],
}
ESTIMATOR_NAMES = ("kinetic", "kinematic", "direct")
#: The estimators beyond the paper, one row each.
EXTRA_ESTIMATORS = ("kinetic-ukf", "kinetic-smoother", "kinetic-adaptive")
MIN_NOOP_RATIO = 0.8
MIN_KINETIC_RATIO = 0.5
#: The whole-model filter, fed the accelerometers: its replay at least this many times the floor.
FULL_ESTIMATOR = "kinetic-full"
MIN_FULL_RATIO = 2.0
PHYSICAL_FLOOR = "(floor) file read + zstd + CRC, no parsing"
MAX_PHYSICAL_TIMES = 3.0  # the three-estimator replay within 3x the physical floor's wall time
MAX_UPDATE_RATIO = 1.0
RERUN_LOGS = {  # label -> scenario overrides; "rough-road" is the log above, reused
    "rough-road": [],
    "in-view": ["speed=0.05"],  # landmarks in view all along: a camera update on every frame
}
MAX_RERUN_SHARE = 0.25
UPDATE_CALLS = 2000
QUICK_UPDATE_CALLS = 500
TIMED_FRAMES = (1, 5)  # 1-based frame numbers of the IEKF update timing (cold start, warm)


# -- the no-op estimator --------------------------------------------------------------------------
class NoOpEstimator(Estimator):
    """Takes the wheel motion and the frames and does nothing: the engine's own cost."""

    name = "noop"

    def start(self, landmarks: LandmarkMap, camera: CameraModel, t0: float) -> None:
        pass

    def propagate(self, times: np.ndarray, x_w: np.ndarray) -> None:
        pass

    def update(self, frame: Observation) -> FrameReport:
        return FrameReport(t=frame.t, x=np.zeros(5), P=np.eye(5))


# -- the logs -------------------------------------------------------------------------------------
@dataclass
class LogInfo:
    label: str
    path: str
    overrides: list[str]
    duration_s: float
    messages: int
    file_mb: float
    record_wall_s: float


def record_log(label: str, overrides: list[str], seconds: float, tmp: Path) -> LogInfo:
    from ridelog.recorder.recorder import record
    from ridelog.recorder.scenario import load_scenario

    path = tmp / f"{label}.mcap"
    start = time.perf_counter()
    record(load_scenario(SCENARIO, overrides, duration=seconds), path, progress=False)
    wall = time.perf_counter() - start
    return LogInfo(label=label, path=str(path), overrides=list(overrides), duration_s=seconds,
                   messages=count_messages(path), file_mb=path.stat().st_size / 1e6, record_wall_s=wall)


def count_messages(path: Path) -> int:
    from mcap.reader import make_reader

    with open(path, "rb") as f:
        stats = make_reader(f).get_summary().statistics
    return int(stats.message_count)


# -- the measured passes --------------------------------------------------------------------------
def decode_floor(path: str) -> int:
    """Read every message in log-time order, CRCs checked, and decode it. Returns the count."""
    from mcap.reader import make_reader

    from ridelog.logformat import messages as pb

    classes: dict[int, Any] = {}
    n = 0
    with open(path, "rb") as f:
        reader = make_reader(f, validate_crcs=True)
        for schema, _, message in reader.iter_messages(log_time_order=True):
            cls = classes.get(schema.id)
            if cls is None:
                cls = classes[schema.id] = getattr(pb, schema.name.split(".")[-1])
            cls.FromString(message.data)
            n += 1
    return n


def physical_floor(path: str) -> int:
    """The physical floor: read the file, zstd-decompress every chunk and check its CRC, parse nothing
    else (records are walked by their opcode and length; MCAP's chunk layout, mcap.dev/spec).
    Returns the chunks' total uncompressed size [bytes]."""
    import struct
    import zlib

    import zstandard

    decompressor = zstandard.ZstdDecompressor()
    data = Path(path).read_bytes()
    offset, total = 8, 0  # after the magic
    while offset + 9 <= len(data):
        opcode, length = data[offset], struct.unpack_from("<Q", data, offset + 1)[0]
        body = offset + 9
        if opcode == 0x06:  # chunk: start, end, uncompressed size, CRC, compression, records
            size, crc = struct.unpack_from("<QI", data, body + 16)
            (name_len,) = struct.unpack_from("<I", data, body + 28)
            compression = data[body + 32: body + 32 + name_len]
            (records_len,) = struct.unpack_from("<Q", data, body + 32 + name_len)
            first = body + 40 + name_len
            records = data[first: first + records_len]
            raw = decompressor.decompress(records, max_output_size=size) if compression else records
            if crc and zlib.crc32(raw) != crc:
                raise RuntimeError(f"{path}: chunk CRC mismatch at byte {offset}")
            total += len(raw)
        elif opcode == 0x02:  # footer
            break
        offset = body + length
    return total


def replay_pass(path: str, names: tuple[str, ...], settings: EstimatorSettings) -> Any:
    from ridelog.estimator.registry import make_estimator
    from ridelog.replay.engine import replay_log

    estimators = [NoOpEstimator() if n == "noop" else make_estimator(n, settings) for n in names]
    return replay_log(path, estimators, settings, progress=False)


def best_of(fn: Callable[[], Any], repeats: int = REPEATS) -> tuple[float, Any]:
    """(best wall seconds, last result) over `repeats` calls."""
    best, result = float("inf"), None
    for _ in range(repeats):
        start = time.perf_counter()
        result = fn()
        best = min(best, time.perf_counter() - start)
    return best, result


@dataclass
class ReplayRow:
    log: str
    label: str
    settings: str  # settings file name ("" for the floor)
    wheel_input: str
    wall_s: float
    messages: int
    msgs_per_s: float
    ratio: float = float("nan")  # to the floor on the same log
    frames: int = 0  # frames per estimator
    updates: int = 0  # kinetic frames with a camera update (landmarks used)
    mean_iterations: float = float("nan")  # over those updates


def read_only(path: str) -> int:
    """The floor's reading alone (no decode): shows how much of the floor is the reader itself."""
    from mcap.reader import make_reader

    n = 0
    with open(path, "rb") as f:
        for _ in make_reader(f, validate_crcs=True).iter_messages(log_time_order=True):
            n += 1
    return n


Config = tuple[str, tuple[str, ...], str, EstimatorSettings]  # label, estimator names, settings file, settings


def measure_log(log: LogInfo, configs: list[Config]) -> list[ReplayRow]:
    wall, n = best_of(lambda: decode_floor(log.path))
    if n != log.messages:
        raise RuntimeError(f"{log.path}: the floor decoded {n} messages, the summary counts {log.messages}")
    floor = ReplayRow(log=log.label, label="floor (make_reader + decode)", settings="", wheel_input="",
                      wall_s=wall, messages=n, msgs_per_s=n / wall, ratio=1.0)
    wall, _ = best_of(lambda: read_only(log.path))
    rows = [floor, ReplayRow(log=log.label, label="(info) make_reader, no decode", settings="", wheel_input="",
                             wall_s=wall, messages=n, msgs_per_s=n / wall, ratio=(n / wall) / floor.msgs_per_s)]
    wall, _ = best_of(lambda: physical_floor(log.path))
    rows.append(ReplayRow(log=log.label, label=PHYSICAL_FLOOR, settings="", wheel_input="", wall_s=wall, messages=n,
                          msgs_per_s=n / wall, ratio=(n / wall) / floor.msgs_per_s))
    for label, names, settings_name, settings in configs:
        print(f"...   {log.label}: {label}", file=sys.stderr, flush=True)
        wall, outcome = best_of(lambda: replay_pass(log.path, names, settings))
        if not outcome.status.complete:  # (the engine skips topics it does not read, so count no messages)
            raise RuntimeError(f"{label}: replay stopped early: {outcome.status.problem}")
        mine = [r for r in outcome.rows if r["estimator"] == names[0]]
        camera = next((e for e in ("kinetic", "kinematic", *EXTRA_ESTIMATORS, FULL_ESTIMATOR) if e in names), None)
        updates = [r for r in outcome.rows if r["estimator"] == camera and r["landmarks"] > 0]
        rows.append(ReplayRow(
            log=log.label, label=label, settings=settings_name, wheel_input=settings.wheel_motion.source,
            wall_s=wall, messages=log.messages, msgs_per_s=log.messages / wall,
            ratio=(log.messages / wall) / floor.msgs_per_s, frames=len(mine), updates=len(updates),
            mean_iterations=float(np.mean([r["iterations"] for r in updates])) if updates else float("nan"),
        ))
    return rows


def replay_configs() -> tuple[list[Config], str]:
    """The replay rows, and a note on the settings used. Every settings file is read once, here,
    so that all rows and logs of a run use the same settings."""
    rough = settings_path_for(SCENARIO)
    if ACCEL_SETTINGS.is_file():
        main, note = ACCEL_SETTINGS, f"main settings: {ACCEL_SETTINGS.name}"
    else:
        main = rough
        note = f"main settings: {rough.name} ({ACCEL_SETTINGS.name} does not exist yet: fallback)"
    configs = [("noop", ("noop",), main)]
    configs += [(n, (n,), main) for n in ESTIMATOR_NAMES]
    configs.append(("all three", ESTIMATOR_NAMES, main))
    configs += [(n, (n,), main) for n in EXTRA_ESTIMATORS]
    configs.append((FULL_ESTIMATOR, (FULL_ESTIMATOR,), main))
    if rough != main:
        configs.append((f"kinetic [{rough.name}]", ("kinetic",), rough))
        configs.append((f"all three [{rough.name}]", ESTIMATOR_NAMES, rough))
    else:
        default = ESTIMATOR_DIR / "default.toml"
        configs.append((f"kinetic [{default.name}]", ("kinetic",), default))
        note += (f"; the {rough.name} kinetic row is the kinetic row itself, so the extra kinetic row"
                 f" uses {default.name}")
    loaded: dict[Path, EstimatorSettings] = {}
    out = []
    for label, names, path in configs:
        if path not in loaded:
            loaded[path] = load_settings(path)
        out.append((label, names, path.name, loaded[path]))
    return out, note


# -- the Rerun logging cost -----------------------------------------------------------------------
@dataclass
class RerunRow:
    log: str
    messages: int
    frames: int  # per estimator
    updates: int  # kinetic frames with a camera update
    plain_s: float  # (a) replay, no sink
    rerun_s: float  # (b) replay with the RerunRecording sink, .rrd written and closed
    rerun_cpu_s: float  # (info) process CPU time of that (b) repetition, all threads (Rerun's own included)
    plain_cpu_s: float  # (info) process CPU time of the best (a) repetition
    null_sink_s: float  # (info) replay with a sink that does nothing: the engine's own work for a sink
    share: float  # (b - a) / b
    table_s: float  # (info) results_frame + comparison_table + comparison_markdown, inside (b)
    rrd_mb: float


class NullSink:
    """A ReplaySink that asks for what RerunRecording asks for (accelerometer, decimated truth and
    road samples, each run of frames at once: `frame_run`) and does nothing with it: the engine's own
    cost of having a sink."""

    truth_decimation = 10  # as RerunRecording

    def begin(self, summary, landmarks, camera, estimators) -> None:
        pass

    def samples(self, accel_t, accel, wheel_t, x_w, truth_t, truth, road_t, road) -> None:
        pass

    def frame(self, frame, truth, reports) -> None:
        pass

    def frame_run(self, run) -> None:
        pass


def null_sink_pass(path: str, settings: EstimatorSettings) -> Any:
    from ridelog.estimator.registry import make_estimator
    from ridelog.replay.engine import replay_log
    from ridelog.replay.results.table import comparison_table, results_frame

    estimators = [make_estimator(n, settings) for n in ESTIMATOR_NAMES]
    outcome = replay_log(path, estimators, settings, progress=False, sinks=(NullSink(),))
    comparison_table(results_frame(outcome.rows))  # as (a) and (b)
    return outcome


def rerun_pass(path: str, settings: EstimatorSettings, settings_text: str, rrd: Path | None) -> Any:
    """What `ridelog replay` does with the three default estimators: the replay and its results
    table and comparison (printed by the CLI either way); with an .rrd path, also the recording
    (the comparison goes into it, as the CLI does)."""
    from ridelog.estimator.registry import make_estimator
    from ridelog.replay.engine import replay_log
    from ridelog.replay.results.table import comparison_table, results_frame
    from ridelog.viewer.recording import RerunRecording, comparison_markdown, open_stream

    estimators = [make_estimator(n, settings) for n in ESTIMATOR_NAMES]
    if rrd is None:
        outcome = replay_log(path, estimators, settings, progress=False)
        comparison_table(results_frame(outcome.rows))
        return outcome
    stream = open_stream("bench", rrd=rrd)
    sink = RerunRecording(stream, settings_text=settings_text)
    outcome = replay_log(path, estimators, settings, progress=False, sinks=(sink,))
    sink.finish(comparison_markdown(comparison_table(results_frame(outcome.rows))))
    stream.flush()
    stream.disconnect()
    return outcome


def comparison_document(rows: list[dict]) -> str:
    from ridelog.replay.results.table import comparison_table, results_frame
    from ridelog.viewer.recording import comparison_markdown

    return comparison_markdown(comparison_table(results_frame(rows)))


def rerun_settings() -> tuple[Path, EstimatorSettings, str]:
    path = settings_path_for(SCENARIO)
    return path, load_settings(path), path.read_text(encoding="utf-8")


def measure_rerun(log: LogInfo, settings: EstimatorSettings, settings_text: str, tmp: Path) -> RerunRow:
    """(a), (b) and the null-sink pass, interleaved, best of REPEATS each."""
    from ridelog.viewer.recording import RerunRecording

    if NullSink.truth_decimation != RerunRecording.truth_decimation:
        raise RuntimeError("NullSink.truth_decimation no longer matches RerunRecording's")
    rrd = tmp / f"{log.label}.rrd"
    plain = with_sink = cpu = plain_cpu = null = float("inf")
    outcome = None
    for _ in range(REPEATS):
        start = time.perf_counter()
        null_sink_pass(log.path, settings)
        null = min(null, time.perf_counter() - start)
        start, start_cpu = time.perf_counter(), time.process_time()
        rerun_pass(log.path, settings, settings_text, None)
        wall = time.perf_counter() - start
        if wall < plain:
            plain, plain_cpu = wall, time.process_time() - start_cpu
        rrd.unlink(missing_ok=True)
        start, start_cpu = time.perf_counter(), time.process_time()
        outcome = rerun_pass(log.path, settings, settings_text, rrd)
        wall = time.perf_counter() - start
        if wall < with_sink:
            with_sink, cpu = wall, time.process_time() - start_cpu
    if not outcome.status.complete:
        raise RuntimeError(f"{log.label}: replay stopped early: {outcome.status.problem}")
    table_s, _ = best_of(lambda: comparison_document(outcome.rows))
    rrd_mb = rrd.stat().st_size / 1e6
    rrd.unlink()
    kinetic = [r for r in outcome.rows if r["estimator"] == "kinetic"]
    return RerunRow(log=log.label, messages=log.messages, frames=len(kinetic),
                    updates=sum(1 for r in kinetic if r["landmarks"] > 0), plain_s=plain, rerun_s=with_sink,
                    rerun_cpu_s=cpu, plain_cpu_s=plain_cpu, null_sink_s=null,
                    share=(with_sink - plain) / with_sink, table_s=table_s, rrd_mb=rrd_mb)


def rerun_goals(rows: list[RerunRow]) -> dict[str, dict[str, Any]]:
    return {
        f"Rerun share of replay time (b - a) / b, log {r.log}": {
            "value": r.share, "limit": f"<= {MAX_RERUN_SHARE}", "pass": r.share <= MAX_RERUN_SHARE,
            "path": ("rerun", r.log), "profile_key": ("rerun",)}
        for r in rows
    }


def rerun_profile(goals: dict[str, dict[str, Any]], logs: dict[str, LogInfo], settings: EstimatorSettings,
                  settings_text: str, tmp: Path) -> str:
    """cProfile of the replay with the Rerun sink, once, on the first log whose share fails ("" if none)."""
    failed = [g["path"][1] for g in goals.values() if g["path"][0] == "rerun" and not g["pass"]]
    if not failed:
        return ""
    rrd = tmp / "profile.rrd"
    text = profile_text(lambda: rerun_pass(logs[failed[0]].path, settings, settings_text, rrd), 25,
                        (r"/viewer/|/rerun/|replay/(handoff|frame_order)\.py", 25))
    rrd.unlink(missing_ok=True)
    return (f"cProfile, replay with the Rerun sink (b), log {failed[0]} (top functions by cumulative time; "
            f"work on the Rerun SDK's own threads is not seen):\n{text}")


# -- one IEKF update against one filterpy EKF predict + update ------------------------------------
@dataclass
class UpdateRow:
    frame: int  # 1-based
    t: float
    measurements: int
    iterations: int
    iekf_us: float
    ekf_us: float
    ratio: float
    max_iterations: int


def update_setup(settings: EstimatorSettings):
    """The data of test_single_iteration_equals_filterpy_ekf, with the filter tuned by `settings`."""
    from ridelog.estimator.core.measurement import landmark_measurement
    from ridelog.paths import DATA_DIR
    from ridelog.vehicle.camera import CameraGeometry

    table2 = np.loadtxt(DATA_DIR / "paper" / "table2_landmarks.csv", delimiter=",", skiprows=1)
    camera = CameraModel(CameraGeometry(focal_length=0.18), cg_height=2.0)
    landmarks = LandmarkMap(ids=(5, 6, 7, 8), positions=table2[4:, 1:].copy())
    rng = np.random.default_rng(3)
    frames = []
    for i in range(1, max(TIMED_FRAMES) + 1):
        t = 0.05 * i
        x_true = np.array([0.005 * np.sin(3 * t), 0.0, 0.004 * np.cos(5 * t), 0.0, 13.45])
        h, _ = landmark_measurement(x_true, t, landmarks.positions, camera)
        xy = (h + 1e-3 * rng.normal(size=h.size)).reshape(-1, 2)
        frames.append(Observation(t=t, ids=np.array(landmarks.ids), xy=xy))
    wheel_t = np.arange(0.0, 0.05 * len(frames) + 1e-4, 0.001)
    x_w = np.column_stack([0.01 * np.sin(50 * wheel_t), 0.5 * np.cos(50 * wheel_t),
                           0.01 * np.sin(40 * wheel_t), 0.4 * np.cos(40 * wheel_t)])
    return settings.kinetic, camera, landmarks, frames, wheel_t, x_w


def iekf_copies(f: Any, n: int) -> list[Any]:
    """n independent copies of a filter's state; the plant (its caches) is shared, as it is only read."""
    out = []
    for _ in range(n):
        c = copy.copy(f)
        c.x, c.P = f.x.copy(), f.P.copy()
        out.append(c)
    return out


def measure_updates(settings: EstimatorSettings, calls: int) -> tuple[list[UpdateRow], dict[str, Any]]:
    from filterpy.kalman import ExtendedKalmanFilter

    from ridelog.estimator.camera.iekf import KineticIEKF
    from ridelog.estimator.core.measurement import landmark_measurement

    cfg, camera, landmarks, frames, wheel_t, x_w = update_setup(settings)
    ours = KineticIEKF(cfg)
    ours.start(landmarks, camera, 0.0)
    dt = 1e-3
    Phi, G0, G1, Qd = ours.plant.step(dt)
    B = np.hstack((G0, G1))
    px, py = camera.geometry.pixel_pitch
    R = np.diag(np.tile([(cfg.pixel_sigma * px) ** 2, (cfg.pixel_sigma * py) ** 2], len(landmarks.ids)))
    rows, profile_inputs = [], {}
    previous_t = -1.0
    for k, frame in enumerate(frames, start=1):
        sel = np.flatnonzero((wheel_t <= frame.t + 1e-12) & (wheel_t > previous_t + 1e-12))
        previous_t = frame.t
        ours.propagate(wheel_t[sel], x_w[sel])
        if k in TIMED_FRAMES:
            # filterpy from the same prior: one 1 ms predict with the last two wheel samples, one update
            ekf = ExtendedKalmanFilter(dim_x=5, dim_z=2 * len(landmarks.ids))
            ekf.x, ekf.P = ours.x.copy(), ours.P.copy()
            ekf.F, ekf.Q, ekf.B = Phi, Qd, B
            j = sel[-1]
            u = np.concatenate((x_w[j - 1], x_w[j]))
            z = frame.xy.reshape(-1)
            positions = landmarks.positions
            t = frame.t

            def ekf_step(e, u=u, z=z, t=t):
                e.predict(u=u)
                e.update(z, HJacobian=lambda x: landmark_measurement(x, t, positions, camera)[1],
                         Hx=lambda x: landmark_measurement(x, t, positions, camera)[0], R=R)

            iekf_us = ekf_us = float("inf")
            for _ in range(REPEATS):  # fresh copies per repetition, copying outside the clock
                batch = iekf_copies(ours, calls)
                start = time.perf_counter()
                for c in batch:
                    c.update(frame)
                iekf_us = min(iekf_us, (time.perf_counter() - start) / calls * 1e6)
                batch = [copy.deepcopy(ekf) for _ in range(calls)]
                start = time.perf_counter()
                for e in batch:
                    ekf_step(e)
                ekf_us = min(ekf_us, (time.perf_counter() - start) / calls * 1e6)
            report = iekf_copies(ours, 1)[0].update(frame)
            rows.append(UpdateRow(frame=k, t=frame.t, measurements=z.size, iterations=report.iterations,
                                  iekf_us=iekf_us, ekf_us=ekf_us, ratio=iekf_us / ekf_us,
                                  max_iterations=cfg.max_iterations))
            profile_inputs[k] = (iekf_copies(ours, 1)[0], frame)
        ours.update(frame)
    return rows, profile_inputs


# -- report ---------------------------------------------------------------------------------------
def logs_table(logs: list[LogInfo]) -> str:
    return format_table(["log", "overrides", "sim s", "messages", "file MB", "record s"], [
        [l.label, " ".join(l.overrides) or "-", f"{l.duration_s:g}", f"{l.messages:,}", f"{l.file_mb:.1f}",
         f"{l.record_wall_s:.1f}"]
        for l in logs
    ])


def replay_table(rows: list[ReplayRow]) -> str:
    headers = ["log", "row", "settings", "wheel input", "wall s", "msgs/s", "x floor", "frames", "cam updates",
               "mean iter"]
    return format_table(headers, [
        [r.log, r.label, r.settings or "-", r.wheel_input or "-", f"{r.wall_s:.2f}", f"{r.msgs_per_s:,.0f}",
         f"{r.ratio:.2f}", f"{r.frames:,}" if r.settings else "-", f"{r.updates:,}" if r.updates else "-",
         f"{r.mean_iterations:.2f}" if r.updates else "-"]
        for r in rows
    ])


def update_table(rows: list[UpdateRow]) -> str:
    headers = ["frame", "t s", "z", "iterations", "IEKF update µs", "µs/iteration", "filterpy predict+update µs",
               "ratio"]
    return format_table(headers, [
        [str(r.frame), f"{r.t:.2f}", str(r.measurements), f"{r.iterations} (max {r.max_iterations})",
         f"{r.iekf_us:.1f}", f"{r.iekf_us / r.iterations:.1f}", f"{r.ekf_us:.1f}", f"{r.ratio:.2f}"]
        for r in rows
    ])


def rerun_table(rows: list[RerunRow]) -> str:
    headers = ["log", "frames", "cam updates", "(a) no sink s", "(b) Rerun .rrd s", "b - a s", "share",
               "(info) a CPU s", "(info) b CPU s", "(info) CPU share", "(info) null sink s", "(info) b - null s",
               "(info) table s", ".rrd MB"]
    return format_table(headers, [
        [r.log, f"{r.frames:,}", f"{r.updates:,}", f"{r.plain_s:.2f}", f"{r.rerun_s:.2f}",
         f"{r.rerun_s - r.plain_s:.2f}", f"{100 * r.share:.1f} %", f"{r.plain_cpu_s:.2f}", f"{r.rerun_cpu_s:.2f}",
         f"{100 * (r.rerun_cpu_s - r.plain_cpu_s) / r.rerun_cpu_s:.1f} %", f"{r.null_sink_s:.2f}",
         f"{r.rerun_s - r.null_sink_s:.2f}", f"{r.table_s:.2f}", f"{r.rrd_mb:.1f}"]
        for r in rows
    ])


def evaluate(replay: list[ReplayRow], updates: list[UpdateRow]) -> dict[str, dict[str, Any]]:
    goals: dict[str, dict[str, Any]] = {}
    physical = {r.log: r.wall_s for r in replay if r.label == PHYSICAL_FLOOR}
    for r in replay:
        if r.label.startswith("all three") and r.log in physical:
            times = r.wall_s / physical[r.log]
            goals[f"three-estimator replay / physical floor (wall), log {r.log}, {r.settings} ({r.wheel_input})"] = {
                "value": times, "limit": f"<= {MAX_PHYSICAL_TIMES}", "pass": times <= MAX_PHYSICAL_TIMES,
                "path": ("replay", r.log, r.label, r.settings)}
        if r.label == "noop":
            goals[f"no-op replay / floor, log {r.log}"] = {
                "value": r.ratio, "limit": f">= {MIN_NOOP_RATIO}", "pass": r.ratio >= MIN_NOOP_RATIO,
                "path": ("replay", r.log, "noop", r.settings)}
        elif r.label.split(" [")[0] == "kinetic":  # the kinetic rows (not kinetic-ukf, -smoother, -adaptive)
            goals[f"kinetic replay / floor, log {r.log}, {r.settings} ({r.wheel_input})"] = {
                "value": r.ratio, "limit": f">= {MIN_KINETIC_RATIO}", "pass": r.ratio >= MIN_KINETIC_RATIO,
                "path": ("replay", r.log, r.label, r.settings)}
        elif r.label == FULL_ESTIMATOR:
            goals[f"{FULL_ESTIMATOR} replay / floor, log {r.log}, {r.settings} ({r.wheel_input})"] = {
                "value": r.ratio, "limit": f">= {MIN_FULL_RATIO}", "pass": r.ratio >= MIN_FULL_RATIO,
                "path": ("replay", r.log, r.label, r.settings)}
    for u in updates:
        goals[f"IEKF update ({u.iterations} it.) / filterpy EKF predict+update, frame {u.frame}"] = {
            "value": u.ratio, "limit": f"<= {MAX_UPDATE_RATIO}", "pass": u.ratio <= MAX_UPDATE_RATIO,
            "path": ("update", u.frame), "profile_key": ("update",)}
    return goals


def profile_text(fn: Callable[[], Any], top: int = 18, *also: tuple[str, int]) -> str:
    """cProfile of one call of fn: the top functions by cumulative time; for each (regex, n) in
    `also`, the top n of the functions whose file:line(name) matches the regex, after a blank line."""
    prof = cProfile.Profile()
    prof.enable()
    fn()
    prof.disable()
    parts = [stats_text(prof, top)]
    for regex, n in also:
        parts.append(f"only functions matching '{regex}':\n" + stats_text(prof, regex, n))
    return "\n\n".join(parts)


def stats_text(prof: cProfile.Profile, *restrictions: Any) -> str:
    out = io.StringIO()
    pstats.Stats(prof, stream=out).sort_stats("cumulative").print_stats(*restrictions)
    lines = out.getvalue().splitlines()
    start = next((i for i, l in enumerate(lines) if l.lstrip().startswith("ncalls")), 0)
    head = next((l.strip() for l in lines if "function calls" in l), "")
    return "\n".join([head, *lines[start:]]).rstrip()


def profile_failures(goals: dict[str, dict[str, Any]], logs: dict[str, LogInfo], configs: list[Config],
                     profile_inputs) -> str:
    parts, seen = [], set()
    for name, g in goals.items():
        key = g.get("profile_key", g["path"])
        if g["pass"] or key in seen or g["path"][0] == "rerun":  # the Rerun path has its own profile
            continue
        seen.add(key)
        if g["path"][0] == "replay":
            _, log, label, _ = g["path"]
            _, names, _, settings = next(c for c in configs if c[0] == label)
            text = profile_text(lambda: replay_pass(logs[log].path, names, settings))
        else:
            f, frame = profile_inputs[g["path"][1]]

            def many(f=f, frame=frame):
                for c in iekf_copies(f, 500):
                    c.update(frame)

            text = profile_text(many)
        parts.append(f"cProfile, {name} (top functions by cumulative time):\n{text}")
    return "\n\n".join(parts)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help=f"smoke run: {QUICK_SECONDS:g} s logs")
    parser.add_argument("--seconds", type=float, help=f"log duration (default {DEFAULT_SECONDS:g} s)")
    parser.add_argument("--json", type=Path, help="also write the numbers to this JSON file")
    parser.add_argument("--profile", action="store_true", help="cProfile each failing path once")
    parser.add_argument("--rerun-only", action="store_true",
                        help="only the Rerun logging cost (its two logs; a few minutes instead of ~15)")
    args = parser.parse_args(argv)
    os.chdir(ROOT)

    seconds = args.seconds or (QUICK_SECONDS if args.quick else DEFAULT_SECONDS)
    calls = QUICK_UPDATE_CALLS if args.quick else UPDATE_CALLS
    configs, settings_note = replay_configs()
    main_settings = configs[0][3]
    with tempfile.TemporaryDirectory(prefix="ridelog-bench-") as tmp:
        logs: dict[str, LogInfo] = {}
        for label, overrides in LOGS.items():
            if args.rerun_only and label not in RERUN_LOGS:
                continue
            print(f"... recording {label} ({seconds:g} s)", file=sys.stderr, flush=True)
            logs[label] = record_log(label, overrides, seconds, Path(tmp))
        replay_rows: list[ReplayRow] = []
        update_rows, profile_inputs = [], None
        if not args.rerun_only:
            for log in logs.values():
                print(f"... replaying {log.label}", file=sys.stderr, flush=True)
                replay_rows += measure_log(log, configs)
            print("... IEKF update vs filterpy", file=sys.stderr, flush=True)
            update_rows, profile_inputs = measure_updates(main_settings, calls)
        rerun_path, rr_settings, rr_text = rerun_settings()
        rerun_logs = {label: logs[label] for label in RERUN_LOGS if label in logs}
        for label, overrides in RERUN_LOGS.items():
            if label not in rerun_logs:
                print(f"... recording {label} ({seconds:g} s)", file=sys.stderr, flush=True)
                rerun_logs[label] = record_log(label, overrides, seconds, Path(tmp))
        rerun_rows = []
        for log in rerun_logs.values():
            print(f"... Rerun logging cost: {log.label}", file=sys.stderr, flush=True)
            rerun_rows.append(measure_rerun(log, rr_settings, rr_text, Path(tmp)))
        goals = evaluate(replay_rows, update_rows) if not args.rerun_only else {}
        goals.update(rerun_goals(rerun_rows))

        all_logs = {**logs, **rerun_logs}
        lines = [f"Replay benchmark, scenario {SCENARIO}; best of {REPEATS} per timing; {settings_note}",
                 logs_table(list(all_logs.values())), ""]
        if not args.rerun_only:
            lines += ["Replay throughput (messages in the log / wall s; x floor = ratio to the floor on the same log)",
                      replay_table(replay_rows), "",
                      f"One IEKF frame update (all iterations, after propagation) vs one filterpy EKF predict+update "
                      f"({calls} calls per repetition; {configs[0][2]} [kinetic] tuning)",
                      update_table(update_rows), ""]
        lines += [f"Rerun logging cost: {', '.join(ESTIMATOR_NAMES)} with {rerun_path.name}; (a) no sink (replay + results table), "
                 f"(b) RerunRecording to an .rrd as `ridelog replay --rrd` (finish, flush, disconnect timed); "
                 f"share = (b - a) / b; a, b and a null sink interleaved, best of {REPEATS}",
                 rerun_table(rerun_rows), ""]
        for name, g in goals.items():
            lines.append(f"{'PASS' if g['pass'] else 'FAIL'}  {name}: {g['value']:.2f} (goal {g['limit']})")
        print("\n".join(lines), flush=True)
        text = rerun_profile(goals, rerun_logs, rr_settings, rr_text, Path(tmp))
        if text:
            print("\n" + text, flush=True)
        others = [g for g in goals.values() if g["path"][0] != "rerun"]
        if args.profile and not all(g["pass"] for g in others):
            print("\n" + profile_failures(goals, logs, configs, profile_inputs), flush=True)

    if args.json:
        args.json.write_text(json.dumps({
            "scenario": SCENARIO, "python": sys.version.split()[0], "cpus": os.cpu_count(),
            "settings_note": settings_note, "logs": [asdict(l) for l in all_logs.values()],
            "replay": [asdict(r) for r in replay_rows], "updates": [asdict(u) for u in update_rows],
            "rerun": [asdict(r) for r in rerun_rows], "rerun_settings": rerun_path.name,
            "goals": {k: {kk: vv for kk, vv in g.items() if kk in ("value", "limit", "pass")}
                      for k, g in goals.items()},
        }, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())

"""Replay logs through `kinetic-full` (and, for comparison, the kinetic filter as the engine runs it),
reading the log's channels directly; steady RMSE per body state and NEES over the runs.

    .venv/bin/python scripts/kinetic_full_replay.py --seeds 3001-3010 [--config FILE] [--scenario rough-road]
    .venv/bin/python scripts/kinetic_full_replay.py --scenario bump --config data/estimators/bump-accelerometer.toml
    .venv/bin/python scripts/kinetic_full_replay.py --log X.mcap

Logs are recorded into a temporary directory (`--keep DIR` to keep them). The steady window is the
last half of the frames, as the studies' (`studies.consistency.steady_window`).
"""

from __future__ import annotations

import argparse
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ridelog.estimator.config import load_settings
from ridelog.estimator.full.config import KineticFullConfig
from ridelog.estimator.full.kinetic_full import KineticFull
from ridelog.logformat import messages as pb
from ridelog.logformat import topics as T
from ridelog.logformat.blocks import BlockDecoder
from ridelog.replay.messages import camera_model, landmark_map, observation
from ridelog.replay.source import StreamStatus, iter_log_blocks

PAPER_NOMINAL = (0.005911, 0.021331, 0.000157, 0.006673, 0.002994)
BODY = ("x_c", "x_c_dot", "theta", "theta_dot", "v")


@dataclass(frozen=True)
class LogArrays:
    """What an estimator and its evaluation need from a log, as arrays."""

    accel_t: np.ndarray  # (n,) s
    accel: np.ndarray  # (n, 2) front, rear [m/s²]
    truth_t: np.ndarray  # (m,) s
    truth: np.ndarray  # (m, 14) TruthState fields
    road: np.ndarray  # (m, 3) x01, x02, s_front
    frames: list  # Observation, exposure time
    landmarks: object
    camera: object


def read_log(path: str | Path) -> LogArrays:
    """The accelerometers, truth, road, frames, map and camera of a ridelog log."""
    topics = {T.WHEEL_FRONT_ACCEL.topic, T.WHEEL_REAR_ACCEL.topic, T.TRUTH_STATE.topic, T.TRUTH_ROAD.topic,
              T.CAMERA_LANDMARKS.topic, T.MAP_LANDMARKS.topic, T.CAMERA_INFO.topic}
    decoders = {T.WHEEL_FRONT_ACCEL.topic: BlockDecoder(pb.WheelAcceleration), T.WHEEL_REAR_ACCEL.topic: BlockDecoder(pb.WheelAcceleration),
                T.TRUTH_STATE.topic: BlockDecoder(pb.TruthState), T.TRUTH_ROAD.topic: BlockDecoder(pb.RoadInput)}
    parts: dict[str, list] = {t: [] for t in decoders}
    times: dict[str, list] = {t: [] for t in decoders}
    frames, lmap, cam = [], None, None
    status = StreamStatus()
    for block in iter_log_blocks(path, status, topics):
        for cid, rows in block.rows_of().items():
            topic = status.channels[cid].topic
            if topic in decoders:
                parts[topic].append(decoders[topic].decode(block.data, block.offset[rows], block.length[rows]).values)
                times[topic].append(block.publish_time[rows] * 1e-9)
            else:
                for i in rows.tolist():
                    data = block.payload(i)
                    if topic == T.CAMERA_LANDMARKS.topic:
                        msg = pb.LandmarkFrame()
                        msg.ParseFromString(data)
                        frames.append(observation(msg, block.publish_time[i] * 1e-9))
                    elif topic == T.MAP_LANDMARKS.topic:
                        msg = pb.LandmarkMap()
                        msg.ParseFromString(data)
                        lmap = landmark_map(msg)
                    elif topic == T.CAMERA_INFO.topic:
                        msg = pb.CameraInfo()
                        msg.ParseFromString(data)
                        cam = camera_model(msg, Path(path))

    def cat(topic):
        return np.concatenate(times[topic]), np.concatenate(parts[topic])

    tf, af = cat(T.WHEEL_FRONT_ACCEL.topic)
    tr, ar = cat(T.WHEEL_REAR_ACCEL.topic)
    assert np.array_equal(tf, tr)
    ts, truth = cat(T.TRUTH_STATE.topic)
    _, road = cat(T.TRUTH_ROAD.topic)
    frames.sort(key=lambda f: f.t)
    return LogArrays(tf, np.column_stack((af[:, 0], ar[:, 0])), ts, truth, road, frames, lmap, cam)


@dataclass(frozen=True)
class RunResult:
    t: np.ndarray  # frame times
    err: np.ndarray  # (frames, 5) estimate − truth
    nees: np.ndarray
    nis: np.ndarray
    dof: np.ndarray
    seconds: float  # the filter's own time (propagate + update)
    samples: int


def truth_body(log: LogArrays, t: np.ndarray) -> np.ndarray:
    """(x_c, ẋ_c, θ, θ̇, v) of the truth at the frame times."""
    idx = np.searchsorted(log.truth_t, t - 1e-9)
    return log.truth[idx][:, [4, 5, 6, 7, 8]]


def run_kinetic_full(log: LogArrays, config: KineticFullConfig) -> tuple[RunResult, list]:
    """Feed the log to kinetic-full frame by frame: the samples up to each frame, then the frame."""
    est = KineticFull(config)
    est.start(log.landmarks, log.camera, 0.0)
    bounds = np.searchsorted(log.accel_t, [f.t for f in log.frames], side="right")
    reports, start = [], 0
    t0 = time.perf_counter()
    for frame, stop in zip(log.frames, bounds.tolist()):
        est.propagate(log.accel_t[start:stop], log.accel[start:stop])
        reports.append(est.update(frame))
        start = stop
    seconds = time.perf_counter() - t0
    return _result(log, reports, seconds, int(bounds[-1])), reports


def _result(log: LogArrays, reports: list, seconds: float, samples: int) -> RunResult:
    t = np.array([r.t for r in reports])
    x = np.array([r.x for r in reports])
    P = np.array([r.P for r in reports])
    err = x - truth_body(log, t)
    nees = np.einsum("ki,kij,kj->k", err, np.linalg.inv(P), err)
    return RunResult(t, err, nees, np.array([r.nis for r in reports]), np.array([r.dof for r in reports]), seconds, samples)


def run_kinetic(path: Path, settings: Path) -> RunResult:
    """The kinetic filter through the replay engine (accelerometer wheel motion, its settings)."""
    from ridelog.estimator.registry import make_estimator
    from ridelog.replay.engine import replay_log

    log = read_log(path)
    loaded = load_settings(settings)
    outcome = replay_log(path, [make_estimator("kinetic", loaded)], loaded, progress=False)
    rows = [r for r in outcome.rows if r["estimator"] == "kinetic"]
    t = np.array([r["t"] for r in rows])
    err = np.array([[r[f"err_{s}"] for s in BODY] for r in rows])
    return RunResult(t, err, np.array([r["nees"] for r in rows]), np.array([r["nis"] for r in rows]),
                     np.array([r["dof"] for r in rows]), 0.0, log.accel_t.size)


def summarise(results: list[RunResult], label: str) -> dict:
    t = results[0].t
    steady = t >= np.sort(t)[int(len(t) * 0.5)]
    err = np.stack([r.err for r in results])  # runs, frames, 5
    rmse_t = np.sqrt(np.mean(err**2, axis=0))
    steady_rmse = rmse_t[steady].mean(axis=0)
    nees = np.nanmean(np.stack([r.nees for r in results]), axis=0)
    from scipy.stats import chi2

    runs = len(results)
    lo, hi = chi2.ppf(0.025, runs * 5) / runs, chi2.ppf(0.975, runs * 5) / runs
    nis = np.stack([r.nis for r in results])
    dof = np.stack([r.dof for r in results])
    with_nis = dof.sum(axis=0) > 0
    nis_sum, dof_sum = np.nansum(nis, axis=0), dof.sum(axis=0)
    nis_in = (nis_sum >= chi2.ppf(0.025, np.maximum(dof_sum, 1))) & (nis_sum <= chi2.ppf(0.975, np.maximum(dof_sum, 1)))
    out = {"label": label, "runs": runs, "steady_rmse": steady_rmse,
           "mean_nees_steady": float(nees[steady].mean()),
           "nees_inside_steady": float(np.mean(((nees >= lo) & (nees <= hi))[steady])),
           "mean_nees": float(nees.mean()),
           "mean_nis_per_dof": float(np.nansum(nis[:, with_nis]) / dof[:, with_nis].sum()) if with_nis.any() else float("nan"),
           "nis_inside": float(np.mean(nis_in[with_nis])) if with_nis.any() else float("nan")}
    return out


def print_summary(s: dict) -> None:
    r = s["steady_rmse"]
    print(f"{s['label']:>14} ({s['runs']} runs) steady RMSE " + ", ".join(f"{n} {v:.3g}" for n, v in zip(BODY, r)))
    print(f"{'':>14} ratio to paper nominal " + ", ".join(f"{v / p:.2f}" for v, p in zip(r, PAPER_NOMINAL)))
    print(f"{'':>14} NEES mean (steady) {s['mean_nees_steady']:.2f}, inside 95% band (steady) {s['nees_inside_steady']:.0%}, "
          f"NIS/dof {s['mean_nis_per_dof']:.2f}, NIS inside {s['nis_inside']:.0%}")


def _seeds(text: str) -> list[int]:
    if "-" in text:
        a, b = text.split("-")
        return list(range(int(a), int(b) + 1))
    return [int(s) for s in text.split(",")]


def main() -> None:
    from ridelog.paths import ESTIMATOR_DIR
    from ridelog.recorder.recorder import record
    from ridelog.recorder.scenario import load_scenario

    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--seeds", default="3001-3010")
    ap.add_argument("--scenario", default="rough-road")
    ap.add_argument("--set", action="append", default=[], help="scenario override, e.g. duration=20")
    ap.add_argument("--config", default=str(ESTIMATOR_DIR / "accelerometer.toml"),
                    help="settings file whose [kinetic_full] table configures kinetic-full (the bump: bump-accelerometer.toml)")
    ap.add_argument("--kinetic-config", default=str(ESTIMATOR_DIR / "accelerometer.toml"),
                    help="settings of the kinetic filter compared with ('' to skip it)")
    ap.add_argument("--log", action="append", default=[], help="replay these logs instead of recording")
    ap.add_argument("--keep", default="")
    args = ap.parse_args()
    config = load_settings(args.config).kinetic_full
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(args.keep or tmp)
        out.mkdir(parents=True, exist_ok=True)
        paths = [Path(p) for p in args.log]
        if not paths:
            for seed in _seeds(args.seeds):
                path = out / f"{args.scenario}-{seed}.mcap"
                if not path.exists():
                    record(load_scenario(args.scenario, overrides=args.set, seed=seed), path, progress=False)
                paths.append(path)
        full, kinetic = [], []
        for path in paths:
            log = read_log(path)
            result, _ = run_kinetic_full(log, config)
            full.append(result)
            if args.kinetic_config:
                try:
                    kinetic.append(run_kinetic(path, Path(args.kinetic_config)))
                except Exception as exc:  # noqa: BLE001 - the engine is being reworked: report and go on
                    print(f"kinetic replay unavailable: {exc}")
                    args.kinetic_config = ""
        print_summary(summarise(full, "kinetic-full"))
        if kinetic:
            print_summary(summarise(kinetic, "kinetic"))
        total_s, total_n = sum(r.seconds for r in full), sum(r.samples for r in full)
        frames = sum(len(r.t) for r in full)
        print(f"kinetic-full time: {1e6 * total_s / total_n:.2f} µs per accelerometer sample (pair), "
              f"{1e6 * total_s / frames:.1f} µs per frame (first run includes compilation)")


if __name__ == "__main__":
    main()

"""Benchmark: the Monte Carlo study, 1 job vs 2 jobs, and beside a plain loop of filterpy EKF runs.

    .venv/bin/python benchmarks/study.py [--runs N] [--quick] [--json PATH]

The study is the 50-frame `rough-road` scenario (2.5 s at 20 Hz) with the three estimators
(kinetic, kinematic, direct) and `settings_path_for("rough-road")` (wheel-state wheel motion), N
runs (default 40, `--quick`: 8), seeds from `ridelog.studies.montecarlo.spawn_seeds(ROOT_SEED, N)`. Side
by side in one run, best of 3 repetitions each (1 and 2 jobs interleaved), it times:

1. `ridelog.studies.montecarlo_study(..., options=StudyOptions(jobs=1))` (no cache): every run records its log and
   replays it (studies/runs.py), then the study is summarised (curves, consistency, PCRLB);
2. the same with `jobs=2` (same seeds; the cache is off, so every run is computed again);
3. the study's replay alone: the same N logs, recorded once beforehand with the study's seeds
   (`ridelog.recorder.recorder.record(load_scenario("rough-road", seed=s), path)`), each replayed through
   `ridelog.replay.engine.replay_log` with the three estimators in one pass;
4. a plain Python loop over the same pre-recorded logs running, per log, three filterpy-based
   estimators comparable to ours: the log is read with `mcap.reader.make_reader(...,
   validate_crcs=True)` and `mcap_protobuf.decoder.DecoderFactory`, x_w is the `/wheel/state`
   channel, and for the kinetic and kinematic models a filterpy `ExtendedKalmanFilter` predicts
   once per wheel sample (F, Q and B = [Γ0 Γ1] from the filter's own `plant.step(1e-3)`,
   u = (x_w[j-1], x_w[j])) and updates once per camera frame (h and H from
   `ridelog.estimator.core.measurement.landmark_measurement`, landmarks from `/map/landmarks`, camera from
   `/camera/info`, R from the settings' pixel_sigma); direct integration is the same predict
   without updates. Initial state and covariance are the settings' own.

Runs/s is N over the wall time. CPU s (information) is the CPU time of this process, all its
threads, plus that of the pool's worker processes; CPU s / wall s is how many cores were busy
(more than 1 for one process means library threads, e.g. a BLAS thread pool). The study's runs/s include recording each log;
rows 3 and 4 start
from pre-recorded logs, so the 10x goal compares those two (the study-with-recording ratio is shown
for information). Informational rows: rows 1 and 2 again in a child process with
OPENBLAS_NUM_THREADS=1 (one process of the study otherwise keeps a second core busy in OpenBLAS
threads, which 2 jobs then contend for), the filterpy loop's reading alone (the ratio a replay would
reach if it cost no more than that reading), recording the N logs once, starting the 2-worker pool
of `ridelog.studies.parallel.executor(2)` (what `jobs=2` pays before its first run), and summarising the
study.

Goals (reported as PASS/FAIL; the script always exits 0: benchmarks report, they do not gate):

* 2 jobs runs/s ≥ 1.7 × 1 job runs/s (on this machine the speed-up is bounded by its number of
  cores: 2 on a 2-core machine);
* study replay runs/s ≥ 10 × filterpy loop runs/s, both on the same pre-recorded logs (batching
  runs or frames with numpy is fair game).

If the 10x goal fails, the study's replay and the filterpy loop are each run once more under
cProfile and their top functions by cumulative time are printed. All files go to a temporary
directory, deleted afterwards.
"""

from __future__ import annotations

import argparse
import cProfile
import io
import json
import os
import pstats
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np
from tables import format_table  # benchmarks/tables.py, beside this script

ROOT = Path(__file__).resolve().parent.parent

SCENARIO = "rough-road"
ESTIMATOR_NAMES = ("kinetic", "kinematic", "direct")
ROOT_SEED = 0
DEFAULT_RUNS = 40
QUICK_RUNS = 8
REPEATS = 3
WHEEL_DT = 1e-3  # the rough-road wheel-state rate is 1 kHz
MIN_JOBS_SPEEDUP = 1.7
MIN_FILTERPY_RATIO = 10.0


def cpu_seconds() -> float:
    """CPU time of this process (all its threads) and of its finished child processes."""
    t = os.times()
    return t.user + t.system + t.children_user + t.children_system


def best_of(fn: Callable[[], Any], repeats: int = REPEATS) -> tuple[float, float, Any]:
    """(best wall seconds, CPU seconds of that call, last result) over `repeats` calls."""
    best, cpu, result = float("inf"), float("nan"), None
    for _ in range(repeats):
        start, start_cpu = time.perf_counter(), cpu_seconds()
        result = fn()
        wall = time.perf_counter() - start
        if wall < best:
            best, cpu = wall, cpu_seconds() - start_cpu
    return best, cpu, result


def settings_path() -> str:
    from ridelog.estimator.config import settings_path_for

    return str(settings_path_for(SCENARIO))


# -- 1, 2: the study ------------------------------------------------------------------------------
def study(runs: int, jobs: int) -> Any:
    from ridelog.studies import StudyOptions, montecarlo_study

    return montecarlo_study(SCENARIO, runs, ESTIMATOR_NAMES,
                            options=StudyOptions(settings=settings_path(), seed=ROOT_SEED, jobs=jobs, cache=None, progress=False))


def _worker_ready() -> int:
    import ridelog.studies.runs  # noqa: F401 - what a study worker imports before its first run

    time.sleep(0.05)  # hold the worker, so that both workers of the pool start
    return os.getpid()


def pool_startup(jobs: int = 2) -> int:
    """Start the pool of `ridelog.studies.parallel.executor(jobs)`, one import-and-return task per worker."""
    from ridelog.studies.parallel import executor

    with executor(jobs) as pool:
        pids = {f.result() for f in [pool.submit(_worker_ready) for _ in range(jobs)]}
    return len(pids)


def study_1_vs_2(n: int) -> tuple[float, float, float, float, Any, Any]:
    """1 job and 2 jobs, interleaved (a change in the machine's load hits both alike), best of
    REPEATS each: (1-job wall, its CPU, 2-job wall, its CPU, 1-job result, 2-job result)."""
    one = two = (float("inf"), float("nan"))
    for _ in range(REPEATS):
        wall, cpu, result = best_of(lambda: study(n, 1), 1)
        one = min(one, (wall, cpu))
        wall, cpu, result2 = best_of(lambda: study(n, 2), 1)
        two = min(two, (wall, cpu))
    return one[0], one[1], two[0], two[1], result, result2


def single_blas_thread(n: int) -> dict[str, float]:
    """study_1_vs_2 in a child process started with OPENBLAS_NUM_THREADS=1 (set before numpy loads)."""
    env = {**os.environ, "OPENBLAS_NUM_THREADS": "1"}
    proc = subprocess.run([sys.executable, __file__, "--child-blas1", "--runs", str(n)], capture_output=True,
                          text=True, env=env)
    if proc.returncode != 0:
        raise RuntimeError(f"child with OPENBLAS_NUM_THREADS=1 failed:\n{proc.stderr}")
    return json.loads(proc.stdout.strip().splitlines()[-1])


# -- 3: the study's replay on pre-recorded logs ---------------------------------------------------
def record_logs(seeds: list[int], directory: Path) -> list[Path]:
    from ridelog.recorder.recorder import record
    from ridelog.recorder.scenario import load_scenario

    paths = []
    for seed in seeds:
        path = directory / f"{SCENARIO}-seed{seed}.mcap"
        record(load_scenario(SCENARIO, seed=seed), path, progress=False)
        paths.append(path)
    return paths


def replay_all(paths: list[Path]) -> list[list[dict]]:
    from ridelog.estimator.config import load_settings
    from ridelog.estimator.registry import make_estimator
    from ridelog.replay.engine import replay_log

    settings = load_settings(settings_path())
    return [replay_log(p, [make_estimator(n, settings) for n in ESTIMATOR_NAMES], settings, progress=False).rows
            for p in paths]


# -- 4: the filterpy loop -------------------------------------------------------------------------
TOPICS = ("/wheel/state", "/camera/landmarks", "/map/landmarks", "/camera/info")


def read_log(path: Path) -> tuple[np.ndarray, np.ndarray, list, dict[int, np.ndarray], Any]:
    """(wheel times [ns], x_w (n, 4), frames [(t, ids, xy)], landmark positions by id, camera)."""
    from mcap.reader import make_reader
    from mcap_protobuf.decoder import DecoderFactory

    from ridelog.estimator.base import CameraModel
    from ridelog.vehicle.camera import CameraGeometry

    wheel_t, wheel, frames, positions, camera = [], [], [], {}, None
    with open(path, "rb") as f:
        reader = make_reader(f, validate_crcs=True, decoder_factories=[DecoderFactory()])
        for _, channel, message, m in reader.iter_decoded_messages(topics=TOPICS, log_time_order=True):
            topic = channel.topic
            if topic == "/wheel/state":
                wheel_t.append(message.log_time)
                wheel.append((m.x1, m.x1_dot, m.x2, m.x2_dot))
            elif topic == "/camera/landmarks":
                frames.append((message.publish_time / 1e9, [o.id for o in m.observations],
                               np.array([(o.x, o.y) for o in m.observations], dtype=float).reshape(-1, 2)))
            elif topic == "/map/landmarks":
                positions = {l.id: np.array((l.x, l.y, l.z)) for l in m.landmarks}
            elif topic == "/camera/info":
                camera = CameraModel(CameraGeometry(
                    focal_length=m.focal_length, d0=m.d0, l=m.l, image_width=m.image_width,
                    image_height=m.image_height, columns=m.columns, rows=m.rows), cg_height=m.cg_height)
    return np.array(wheel_t, dtype=np.int64), np.array(wheel, dtype=float), frames, positions, camera


def filterpy_models(settings) -> list[tuple[str, Any, np.ndarray, np.ndarray, np.ndarray, bool]]:
    """(name, config, F, B, Q, uses camera) per estimator, from our filters' own plants."""
    from ridelog.estimator.camera.iekf import DirectIntegration, KinematicIEKF, KineticIEKF

    out = []
    for name, cls in (("kinetic", KineticIEKF), ("kinematic", KinematicIEKF), ("direct", DirectIntegration)):
        cfg = getattr(settings, name)
        Phi, G0, G1, Qd = cls(cfg).plant.step(WHEEL_DT)
        out.append((name, cfg, Phi, np.hstack((G0, G1)), Qd, cls.uses_camera))
    return out


def filterpy_run(path: Path, models) -> dict[str, np.ndarray]:
    """One log through the three filterpy estimators: per estimator, the state after each frame (frames, 5)."""
    from filterpy.kalman import ExtendedKalmanFilter

    from ridelog.estimator.core.measurement import landmark_measurement

    wheel_t, x_w, frames, positions, camera = read_log(path)
    px, py = camera.geometry.pixel_pitch
    out = {}
    for name, cfg, F, B, Q, uses_camera in models:
        ekf = ExtendedKalmanFilter(dim_x=5, dim_z=2 * len(positions))
        ekf.x = np.array(cfg.initial_state, dtype=float)
        ekf.P = np.diag(np.square(cfg.initial_sigma))
        ekf.F, ekf.B, ekf.Q = F, B, Q
        r_xy = [(cfg.pixel_sigma * px) ** 2, (cfg.pixel_sigma * py) ** 2]
        states, j, n = [], 0, len(wheel_t)
        for t, ids, xy in frames:
            t_ns = round(t * 1e9)
            while j < n and wheel_t[j] <= t_ns:  # predict through every wheel sample up to the frame
                if j > 0:
                    ekf.predict(u=np.concatenate((x_w[j - 1], x_w[j])))
                j += 1
            known = [k for k, i in enumerate(ids) if i in positions]
            if uses_camera and known:
                lm = np.array([positions[ids[k]] for k in known])
                ekf.update(xy[known].reshape(-1),
                           HJacobian=lambda x, t=t, lm=lm: landmark_measurement(x, t, lm, camera)[1],
                           Hx=lambda x, t=t, lm=lm: landmark_measurement(x, t, lm, camera)[0],
                           R=np.diag(np.tile(r_xy, len(known))))
            states.append(ekf.x.copy())
        out[name] = np.array(states)
    return out


def filterpy_all(paths: list[Path]) -> list[dict[str, np.ndarray]]:
    from ridelog.estimator.config import load_settings

    models = filterpy_models(load_settings(settings_path()))
    return [filterpy_run(p, models) for p in paths]


def agreement(ours: list[list[dict]], theirs: list[dict[str, np.ndarray]]) -> dict[str, float]:
    """Per estimator, max over runs and frames of |x_filterpy - x_ours| / σ_ours (any state): the
    direct rows should agree to rounding; the EKF (one update) may differ a little from the IEKF."""
    from ridelog.vehicle.halfcar import BODY_STATE

    worst: dict[str, float] = {}
    for rows, states in zip(ours, theirs):
        for name, x in states.items():
            mine = [r for r in rows if r["estimator"] == name]
            x_ours = np.array([[r[s] for s in BODY_STATE] for r in mine])
            sd = np.array([[r[f"sd_{s}"] for s in BODY_STATE] for r in mine])
            if x_ours.shape != x.shape:
                raise RuntimeError(f"{name}: filterpy gave {x.shape[0]} frames, the replay {x_ours.shape[0]}")
            worst[name] = max(worst.get(name, 0.0), float(np.max(np.abs(x - x_ours) / sd)))
    return worst


# -- report ---------------------------------------------------------------------------------------
@dataclass
class Row:
    label: str
    runs: int
    wall_s: float
    runs_per_s: float
    cpu_s: float  # CPU seconds of the process, all threads, and of its worker processes
    note: str = ""


def rows_table(rows: list[Row]) -> str:
    return format_table(["row", "runs", "wall s", "runs/s", "ms/run", "CPU s", "cores busy", "note"], [
        [r.label, str(r.runs), f"{r.wall_s:.2f}", f"{r.runs_per_s:.2f}" if r.runs else "-",
         f"{1e3 * r.wall_s / r.runs:.1f}" if r.runs else "-", f"{r.cpu_s:.2f}", f"{r.cpu_s / r.wall_s:.2f}", r.note]
        for r in rows
    ])


def profile_text(fn: Callable[[], Any], top: int) -> str:
    prof = cProfile.Profile()
    prof.enable()
    fn()
    prof.disable()
    out = io.StringIO()
    pstats.Stats(prof, stream=out).sort_stats("cumulative").print_stats(top)
    lines = out.getvalue().splitlines()
    start = next((i for i, l in enumerate(lines) if l.lstrip().startswith("ncalls")), 0)
    head = next((l.strip() for l in lines if "function calls" in l), "")
    return "\n".join([head, *lines[start:]]).rstrip()


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", type=int, help=f"runs per study (default {DEFAULT_RUNS})")
    parser.add_argument("--quick", action="store_true", help=f"smoke run: {QUICK_RUNS} runs")
    parser.add_argument("--json", type=Path, help="also write the numbers to this JSON file")
    parser.add_argument("--child-blas1", action="store_true", help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    os.chdir(ROOT)
    if args.child_blas1:
        one_s, one_cpu, two_s, two_cpu, _, _ = study_1_vs_2(args.runs)
        print(json.dumps({"one_s": one_s, "one_cpu": one_cpu, "two_s": two_s, "two_cpu": two_cpu}))
        return 0
    from ridelog.studies.montecarlo import spawn_seeds, summarize
    from ridelog.studies.runs import RunSpec

    n = args.runs or (QUICK_RUNS if args.quick else DEFAULT_RUNS)
    seeds = spawn_seeds(ROOT_SEED, n)
    cpus = os.cpu_count() or 1
    with tempfile.TemporaryDirectory(prefix="ridelog-bench-") as tmp:
        print(f"... recording {n} logs", file=sys.stderr, flush=True)
        record_s, record_cpu, paths = best_of(lambda: record_logs(seeds, Path(tmp)), 1)
        print("... study, 1 job and 2 jobs, interleaved", file=sys.stderr, flush=True)
        one_s, one_cpu, two_s, two_cpu, result, result2 = study_1_vs_2(n)
        print("... the same with OPENBLAS_NUM_THREADS=1 (child process)", file=sys.stderr, flush=True)
        blas1 = single_blas_thread(n)
        print("... study replay on the pre-recorded logs", file=sys.stderr, flush=True)
        replay_s, replay_cpu, ours = best_of(lambda: replay_all(paths))
        print("... filterpy loop on the pre-recorded logs", file=sys.stderr, flush=True)
        filterpy_s, filterpy_cpu, theirs = best_of(lambda: filterpy_all(paths))
        read_s, read_cpu, _ = best_of(lambda: [read_log(p) for p in paths])
        print("... pool start-up, summary", file=sys.stderr, flush=True)
        startup_s, startup_cpu, workers = best_of(pool_startup)
        spec = RunSpec(scenario=SCENARIO, seed=seeds[0], estimators=ESTIMATOR_NAMES, settings_path=settings_path())
        summary_s, summary_cpu, _ = best_of(lambda: summarize(SCENARIO, result.runs, spec, False))

        if not result.runs.equals(result2.runs):
            raise RuntimeError("the 1-job and 2-job studies gave different tables")
        frames = int((result.runs["estimator"] == "kinetic").sum() / n)
        close = agreement(ours, theirs)

        rate = lambda wall: n / wall  # noqa: E731
        rows = [
            Row("study, 1 job", n, one_s, rate(one_s), one_cpu, "montecarlo_study: record + replay each run, summary"),
            Row("study, 2 jobs", n, two_s, rate(two_s), two_cpu, f"same, studies.parallel pool of 2 ({cpus} cores here)"),
            Row("study replay only", n, replay_s, rate(replay_s), replay_cpu,
                "replay_log, 3 estimators in one pass per log"),
            Row("filterpy EKF loop", n, filterpy_s, rate(filterpy_s), filterpy_cpu,
                "make_reader + decode, 3 filterpy filters per log"),
            Row("(info) filterpy loop's reading alone", n, read_s, rate(read_s), read_cpu,
                "read_log: make_reader + DecoderFactory, 4 topics"),
            Row("(info) record the logs, once", n, record_s, rate(record_s), record_cpu, "recorder.record, study seeds"),
            Row("(info) study, 1 job, 1 BLAS thread", n, blas1["one_s"], rate(blas1["one_s"]), blas1["one_cpu"],
                "as row 1, OPENBLAS_NUM_THREADS=1"),
            Row("(info) study, 2 jobs, 1 BLAS thread", n, blas1["two_s"], rate(blas1["two_s"]), blas1["two_cpu"],
                f"as row 2, OPENBLAS_NUM_THREADS=1: {blas1['one_s'] / blas1['two_s']:.2f}x its 1 job"),
            Row("(info) 2-worker pool start-up", 0, startup_s, 0.0, startup_cpu,
                f"executor(2) + import studies.runs, {workers} workers, no runs"),
            Row("(info) summarize the study", 0, summary_s, 0.0, summary_cpu,
                "curves, consistency, PCRLB (inside rows 1, 2)"),
        ]
        speedup = rate(two_s) / rate(one_s)
        ratio = rate(replay_s) / rate(filterpy_s)
        study_ratio = rate(one_s) / rate(filterpy_s)
        warm = rate(two_s - startup_s) / rate(one_s) if two_s > startup_s else float("nan")
        bound = filterpy_s / read_s  # the ratio if our replay cost only the filterpy loop's own reading
        goals = {
            "2 jobs / 1 job runs/s": {
                "value": speedup, "limit": f">= {MIN_JOBS_SPEEDUP}", "pass": speedup >= MIN_JOBS_SPEEDUP,
                "note": f"bounded by the {cpus} cores of this machine; {warm:.2f} without the pool start-up (info)"},
            "study replay / filterpy loop runs/s (both on pre-recorded logs)": {
                "value": ratio, "limit": f">= {MIN_FILTERPY_RATIO:g}", "pass": ratio >= MIN_FILTERPY_RATIO,
                "note": f"the study with recording, 1 job: {study_ratio:.2f}x the filterpy loop; a replay costing"
                        f" only the filterpy loop's reading would be {bound:.2f}x (info)"},
        }
        lines = [
            f"Study benchmark: {SCENARIO}, {n} runs of {frames} frames, estimators {', '.join(ESTIMATOR_NAMES)}, "
            f"settings {Path(settings_path()).name}, root seed {ROOT_SEED}; best of {REPEATS} per timing; "
            f"{cpus} CPU cores (the 2-job speed-up is bounded by {min(cpus, 2)})",
            rows_table(rows), "",
            "filterpy vs our replay, max |x_filterpy - x_ours| / sd_ours over runs and frames: "
            + ", ".join(f"{k} {v:.2g}" for k, v in close.items())
            + " (direct: same model and input, to rounding; kinetic, kinematic: EKF vs IEKF)", "",
        ]
        for name, g in goals.items():
            lines.append(f"{'PASS' if g['pass'] else 'FAIL'}  {name}: {g['value']:.2f} (goal {g['limit']}; {g['note']})")
        print("\n".join(lines), flush=True)
        if not goals["study replay / filterpy loop runs/s (both on pre-recorded logs)"]["pass"]:
            print(f"\ncProfile, study replay on the {n} pre-recorded logs (top functions by cumulative time):\n"
                  + profile_text(lambda: replay_all(paths), 25), flush=True)
            print(f"\ncProfile, filterpy loop on the {n} pre-recorded logs (top functions by cumulative time):\n"
                  + profile_text(lambda: filterpy_all(paths), 15), flush=True)

    if args.json:
        args.json.write_text(json.dumps({
            "scenario": SCENARIO, "runs": n, "frames": frames, "root_seed": ROOT_SEED, "python": sys.version.split()[0],
            "cpus": cpus, "rows": [asdict(r) for r in rows], "agreement": close,
            "goals": {k: {kk: vv for kk, vv in g.items() if kk in ("value", "limit", "pass")} for k, g in goals.items()},
        }, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())

"""Benchmark: the Rerun sink's own cost (`ridelog.viewer.recording.RerunRecording`), without the replay engine.

    .venv/bin/python benchmarks/rerun_sink.py [--quick] [--seconds S] [--repeats N]

Records two rough-road logs into a temporary directory (600 s each; `--quick`: 60 s): the scenario as
it is, and `in-view` (`speed=0.05`: the landmarks stay in view, a camera update and predicted points on
every frame). Each is replayed once with kinetic, kinematic and direct (`settings_path_for("rough-road")`)
and a sink that keeps a copy of every call it gets. The captured calls are then fed to a
`RerunRecording` writing an .rrd, set up and closed as `ridelog replay --rrd` does (`open_stream`,
`begin`, every `samples`/`frame` call in order, `finish`, `stream.flush()`, `stream.disconnect()`), best
of N repetitions: the sink's own cost and the Rerun SDK's, which `benchmarks/replay.py` can only see
as a difference of two replays. Goal: ≤ 1 s on the 600 s logs.
"""

from __future__ import annotations

import argparse
import copy
import sys
import tempfile
import time
from pathlib import Path

LOGS = {"rough-road": [], "in-view": ["speed=0.05"]}
ESTIMATORS = ("kinetic", "kinematic", "direct")
GOAL_S = 1.0


class CaptureSink:
    """A ReplaySink keeping a deep copy of every call (estimators may reuse their arrays)."""

    def __init__(self, truth_decimation: int) -> None:
        self.truth_decimation = truth_decimation
        self.calls: list[tuple[str, tuple]] = []

    def begin(self, summary, landmarks, camera, estimators) -> None:
        self.calls.append(("begin", (summary, landmarks, camera, estimators)))

    def samples(self, *args) -> None:
        self.calls.append(("samples", copy.deepcopy(args)))

    def frame(self, *args) -> None:
        self.calls.append(("frame", copy.deepcopy(args)))


def capture(log: Path) -> tuple[list[tuple[str, tuple]], str, str]:
    """The sink calls of one replay, the settings text and the comparison document."""
    from ridelog.estimator.config import load_settings, settings_path_for
    from ridelog.estimator.registry import make_estimator
    from ridelog.replay.engine import replay_log
    from ridelog.replay.results.table import comparison_table, results_frame
    from ridelog.viewer.recording import RerunRecording, comparison_markdown

    path = settings_path_for("rough-road")
    settings = load_settings(path)
    sink = CaptureSink(RerunRecording.truth_decimation)
    outcome = replay_log(log, [make_estimator(n, settings) for n in ESTIMATORS], settings, progress=False, sinks=(sink,))
    return sink.calls, path.read_text(encoding="utf-8"), comparison_markdown(comparison_table(results_frame(outcome.rows)))


def feed(calls: list[tuple[str, tuple]], settings_text: str, document: str, rrd: Path) -> dict[str, float]:
    """One sink run on the captured calls; wall seconds per phase."""
    from ridelog.viewer.recording import RerunRecording, open_stream

    phases = dict.fromkeys(("begin", "samples", "frame", "close"), 0.0)
    start = time.perf_counter()
    stream = open_stream("bench", rrd=rrd)
    sink = RerunRecording(stream, settings_text=settings_text)
    for kind, args in calls:
        getattr(sink, kind)(*args)
        now = time.perf_counter()
        phases[kind] += now - start
        start = now
    sink.finish(document)
    stream.flush()
    stream.disconnect()
    phases["close"] = time.perf_counter() - start
    return phases


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="60 s logs")
    parser.add_argument("--seconds", type=float, help="log duration (default 600 s)")
    parser.add_argument("--repeats", type=int, default=3)
    args = parser.parse_args(argv)
    from ridelog.recorder.recorder import record
    from ridelog.recorder.scenario import load_scenario

    seconds = args.seconds or (60.0 if args.quick else 600.0)
    lines = [f"RerunRecording fed the captured calls of a {seconds:g} s replay ({', '.join(ESTIMATORS)}), "
             f"best of {args.repeats}; seconds (frame includes the flushes)",
             f"{'log':>10}  {'frames':>6}  {'begin':>6}  {'samples':>7}  {'frame':>6}  {'close':>6}  {'total':>6}  "
             f"{'µs/frame':>8}  {'.rrd MB':>7}"]
    verdicts = []
    with tempfile.TemporaryDirectory(prefix="ridelog-sink-") as tmp:
        for label, overrides in LOGS.items():
            print(f"... recording and capturing {label}", file=sys.stderr, flush=True)
            log = Path(tmp) / f"{label}.mcap"
            record(load_scenario("rough-road", overrides, duration=seconds), log, progress=False)
            calls, text, document = capture(log)
            rrd = Path(tmp) / f"{label}.rrd"
            feed(calls, text, document, rrd)  # warm-up: imports, first allocations
            best: dict[str, float] | None = None
            for _ in range(args.repeats):
                phases = feed(calls, text, document, rrd)
                if best is None or sum(phases.values()) < sum(best.values()):
                    best = phases
            total = sum(best.values())
            frames = sum(1 for kind, _ in calls if kind == "frame")
            lines.append(f"{label:>10}  {frames:>6,}  {best['begin']:>6.3f}  {best['samples']:>7.3f}  {best['frame']:>6.3f}  "
                         f"{best['close']:>6.3f}  {total:>6.3f}  {total / frames * 1e6:>8.1f}  {rrd.stat().st_size / 1e6:>7.1f}")
            if seconds >= 600.0:
                verdicts.append(f"{'PASS' if total <= GOAL_S else 'FAIL'}  sink's own cost, log {label}: "
                                f"{total:.2f} s (goal <= {GOAL_S:g} s on 600 s)")
    print("\n".join(lines + [""] + verdicts))
    return 0


if __name__ == "__main__":
    sys.exit(main())

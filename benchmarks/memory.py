"""Benchmark: peak memory of `ridelog replay` against the length of the log (docs/benchmarks.md, "Memory").

    .venv/bin/python benchmarks/memory.py [--quick] [--log-dir DIR] [--held] [--no-rrd] [--json PATH]

Records rough-road logs of 5, 30 and 60 minutes (`--quick`: 20, 60 and 120 s) once into a cache folder
(default ~/.cache/ridelog/memory-logs, or `--log-dir`; a log already there is reused), then runs as
subprocesses, one after the other:

* `ridelog replay LOG -o OUT.parquet --no-progress` (the three default estimators; the results streamed);
* the same with `--rrd OUT.rrd` (unless `--no-rrd`);
* with `--held`, `ridelog.replay_log(LOG, output=OUT.parquet)` from Python: the results held in memory as a
  DataFrame and written at the end, as `ridelog replay` did before it streamed them.

Wall time and peak RSS come from the child's rusage (`os.wait4`), the digest from its output. The goal:
the longest log's peak RSS within 1.2× the shortest's, for each way of running.
"""

from __future__ import annotations

import argparse
import json
import os
import re
import subprocess
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from tables import format_table  # noqa: E402

PYTHON = sys.executable
RIDELOG = str(Path(PYTHON).with_name("ridelog"))
DURATIONS_S = (300, 1800, 3600)
QUICK_DURATIONS_S = (20, 60, 120)
GOAL_RATIO = 1.2
_HELD = ("import sys, ridelog; r = ridelog.replay_log(sys.argv[1], output=sys.argv[2]); "
         "print(f'results digest {r.digest}')")


def log_for(folder: Path, duration: int) -> Path:
    """The rough-road log of that many seconds, recorded if it is not in the folder yet."""
    log = folder / f"rough-road-{duration}s.mcap"
    if not log.is_file():
        folder.mkdir(parents=True, exist_ok=True)
        part = log.with_name(log.name + ".part.mcap")
        print(f"recording {log} ...", file=sys.stderr, flush=True)
        subprocess.run([RIDELOG, "record", "rough-road", "--duration", str(duration), "-o", str(part), "--no-progress", "-q"],
                       check=True)
        part.replace(log)
    return log


def length(seconds: int) -> str:
    return f"{seconds // 60} min" if seconds % 60 == 0 else f"{seconds} s"


def run_once(argv: list[str]) -> dict:
    """Wall s, peak RSS MiB, exit status and the results digest of one run of argv."""
    with tempfile.TemporaryFile("w+") as out:
        t0 = time.perf_counter()
        proc = subprocess.Popen(argv, stdout=out, stderr=subprocess.DEVNULL, text=True)
        _, status, usage = os.wait4(proc.pid, 0)
        wall = time.perf_counter() - t0
        out.seek(0)
        found = re.search(r"results digest ([0-9a-f]{16})", out.read())
    return {"wall_s": wall, "rss_mib": usage.ru_maxrss / 1024, "status": os.waitstatus_to_exitcode(status),
            "digest": found.group(1) if found else "?"}


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help=f"logs of {', '.join(map(str, QUICK_DURATIONS_S))} s (a smoke run)")
    parser.add_argument("--log-dir", type=Path, default=Path.home() / ".cache" / "ridelog" / "memory-logs",
                        help="where the logs are recorded once and kept")
    parser.add_argument("--held", action="store_true", help="also the results held in memory (ridelog.replay from Python)")
    parser.add_argument("--no-rrd", action="store_true", help="without the --rrd runs")
    parser.add_argument("--json", type=Path, help="also write the figures as JSON")
    args = parser.parse_args()
    durations = QUICK_DURATIONS_S if args.quick else DURATIONS_S
    logs = {d: log_for(args.log_dir, d) for d in durations}
    variants = ["ridelog replay"] + ([] if args.no_rrd else ["ridelog replay --rrd"]) + (["held (API)"] if args.held else [])
    figures: dict[str, dict[int, dict]] = {v: {} for v in variants}
    with tempfile.TemporaryDirectory() as tmp:
        out, rrd = Path(tmp) / "r.parquet", Path(tmp) / "r.rrd"
        for d, log in logs.items():
            commands = {"ridelog replay": [RIDELOG, "replay", str(log), "-o", str(out), "--no-progress"],
                        "ridelog replay --rrd": [RIDELOG, "replay", str(log), "-o", str(out), "--rrd", str(rrd), "--no-progress"],
                        "held (API)": [PYTHON, "-c", _HELD, str(log), str(out)]}
            for variant in variants:
                figures[variant][d] = run_once(commands[variant])
                f = figures[variant][d]
                print(f"{variant}, {length(d)}: {f['wall_s']:.2f} s, {f['rss_mib']:.0f} MiB", file=sys.stderr, flush=True)
    rows = [[variant, length(d), f"{f['wall_s']:.2f}", f"{f['rss_mib']:.0f}", f["digest"], str(f["status"])]
            for variant, by_log in figures.items() for d, f in by_log.items()]
    print(f"peak RSS of a replay against the log's length (rough-road, three estimators; goal: "
          f"{length(durations[-1])} within {GOAL_RATIO}x {length(durations[0])})")
    print(format_table(["run", "log", "wall s", "peak RSS MiB", "digest", "exit"], rows))
    ok = True
    for variant, by_log in figures.items():
        ratio = by_log[durations[-1]]["rss_mib"] / by_log[durations[0]]["rss_mib"]
        verdict = "PASS" if ratio <= GOAL_RATIO else "FAIL"
        ok &= verdict == "PASS" or variant == "held (API)"  # the held table grows with the log by design
        print(f"{variant}: peak RSS {length(durations[-1])} / {length(durations[0])} = {ratio:.2f} "
              f"(goal <= {GOAL_RATIO}): {verdict}")
    if args.json:
        args.json.write_text(json.dumps({v: {str(d): f for d, f in by.items()} for v, by in figures.items()}, indent=2) + "\n")
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())

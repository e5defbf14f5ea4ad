"""Benchmark: the start-up of the `ridelog` command, for which a short log's replay is mostly start-up.

    .venv/bin/python benchmarks/startup.py [--repeat N] [--json PATH]

Records the 2.5 s rough-road log into a temporary directory (deleted afterwards), then runs as
subprocesses, best of N (default 5) each, all in the same run so that they share the machine's load:

* `python -c pass`: the interpreter alone, the floor;
* `ridelog --version` and `ridelog replay LOG --estimator nope` (an error found before the heavy imports);
* `ridelog replay LOG -o OUT.parquet --no-progress` (the default estimators, wheel-state input) and the
  same with `--config data/estimators/accelerometer.toml` (accelerometer input), numba's cache warm;
* the first replay after a fresh install: the same command with `NUMBA_CACHE_DIR` an empty directory
  (numba compiles every kernel the replay calls; one run, a cold cache cannot be repeated);
* `python -X importtime -c "import ridelog.cli; import ridelog.replay.engine"`: the import time of
  the replay path, the sum of the modules' own times (less sensitive to the load than the wall time);
* the Rerun output as a user pays for it: `ridelog replay LOG600 -o OUT.parquet` and the same with
  `--rrd OUT.rrd` on a 600 s rough-road log, the two interleaved, best of 3 each (`--no-long` skips it).

Wall time, CPU time (user + system) and peak RSS come from the child's rusage (`os.wait4`). The goals
for the replay with a warm cache are ≤ 1.2 s wall and ≤ 250 MiB (docs/benchmarks.md, "Start-up").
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

ROOT = Path(__file__).resolve().parent.parent
PYTHON = sys.executable
RIDELOG = str(Path(PYTHON).with_name("ridelog"))
GOAL_WALL_S, GOAL_RSS_MIB = 1.2, 250.0
#: `--rrd` adds at most this fraction to the wall time of the 600 s log's replay.
GOAL_RRD_EXTRA = 0.5


def run_once(argv: list[str], env: dict | None = None) -> tuple[float, float, float, int]:
    """(wall s, CPU s, peak RSS MiB, exit status) of one run of argv (extra environment `env`), its output discarded."""
    t0 = time.perf_counter()
    proc = subprocess.Popen(argv, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, env={**os.environ, **(env or {})})
    _, status, usage = os.wait4(proc.pid, 0)
    wall = time.perf_counter() - t0
    proc.returncode = os.waitstatus_to_exitcode(status)
    return wall, usage.ru_utime + usage.ru_stime, usage.ru_maxrss / 1024, proc.returncode


def best_of(argv: list[str], repeat: int, env: dict | None = None) -> dict:
    runs = [run_once(argv, env) for _ in range(repeat)]
    return {"wall_s": min(r[0] for r in runs), "cpu_s": min(r[1] for r in runs), "rss_mib": min(r[2] for r in runs),
            "status": runs[-1][3]}


def import_time(repeat: int) -> float:
    """Best cumulative import time [s] of the replay path (-X importtime: the modules' own times summed)."""
    best = float("inf")
    for _ in range(repeat):
        err = subprocess.run([PYTHON, "-X", "importtime", "-c", "import ridelog.cli; import ridelog.replay.engine"],
                             capture_output=True, text=True, check=True).stderr
        own = sum(int(m.group(1)) for m in re.finditer(r"^import time:\s+(\d+) \|", err, re.MULTILINE))
        best = min(best, own / 1e6)
    return best


def rrd_cost(tmp: Path) -> dict:
    """`ridelog replay` of a 600 s log without and with `--rrd`, interleaved, best of 3 each."""
    log, out, rrd = tmp / "long.mcap", tmp / "long.parquet", tmp / "long.rrd"
    subprocess.run([RIDELOG, "record", "rough-road", "--duration", "600", "-o", str(log), "--no-progress", "-q"], check=True)
    plain = [RIDELOG, "replay", str(log), "-o", str(out), "--no-progress", "-q"]
    runs: dict[str, list] = {"plain": [], "rrd": []}
    for _ in range(3):
        runs["plain"].append(run_once(plain))
        runs["rrd"].append(run_once([*plain, "--rrd", str(rrd)]))
    return {name: {"wall_s": min(r[0] for r in rs), "cpu_s": min(r[1] for r in rs), "rss_mib": min(r[2] for r in rs)}
            for name, rs in runs.items()}


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeat", type=int, default=5, help="runs of each command; the best is kept")
    parser.add_argument("--json", type=Path, help="also write the figures as JSON")
    parser.add_argument("--no-long", action="store_true", help="skip the 600 s log's replay with and without --rrd")
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        log, out = Path(tmp) / "rough.mcap", Path(tmp) / "r.parquet"
        subprocess.run([RIDELOG, "record", "rough-road", "-o", str(log), "--no-progress", "-q"], check=True)
        commands = {
            "python -c pass": [PYTHON, "-c", "pass"],
            "ridelog --version": [RIDELOG, "--version"],
            "ridelog replay (unknown estimator)": [RIDELOG, "replay", str(log), "--estimator", "nope"],
            "ridelog replay": [RIDELOG, "replay", str(log), "-o", str(out), "--no-progress"],
            "ridelog replay (accelerometer)": [RIDELOG, "replay", str(log), "-o", str(out), "--no-progress",
                                               "--config", str(ROOT / "data" / "estimators" / "accelerometer.toml")],
        }
        cold_cache = Path(tmp) / "numba-cache"
        cold = best_of(commands["ridelog replay"], 1, {"NUMBA_CACHE_DIR": str(cold_cache)})
        for argv in commands.values():  # numba's cache warm
            run_once(argv)
        figures = {name: best_of(argv, args.repeat) for name, argv in commands.items()}
        figures["ridelog replay (cold cache, first run)"] = cold
        imports = import_time(args.repeat)
        rrd = None if args.no_long else rrd_cost(Path(tmp))
    rows = [[name, f"{f['wall_s']:.3f}", f"{f['cpu_s']:.3f}", f"{f['rss_mib']:.0f}", str(f["status"])]
            for name, f in figures.items()]
    print(f"start-up, 2.5 s rough-road log, best of {args.repeat} (goal for `ridelog replay`: "
          f"<= {GOAL_WALL_S} s wall, <= {GOAL_RSS_MIB:.0f} MiB with numba's cache warm)")
    print(format_table(["command", "wall s", "cpu s", "peak RSS MiB", "exit"], rows))
    print(f"import time of ridelog.cli + ridelog.replay.engine (-X importtime, own times summed): {imports:.3f} s")
    replay = figures["ridelog replay"]
    print(f"replay over the interpreter's floor: {replay['wall_s'] - figures['python -c pass']['wall_s']:.3f} s wall")
    print(f"replay wall <= {GOAL_WALL_S} s: {'PASS' if replay['wall_s'] <= GOAL_WALL_S else 'FAIL'}")
    print(f"replay peak RSS <= {GOAL_RSS_MIB:.0f} MiB: {'PASS' if replay['rss_mib'] <= GOAL_RSS_MIB else 'FAIL'}")
    if rrd is not None:
        extra = rrd["rrd"]["wall_s"] / rrd["plain"]["wall_s"] - 1.0
        print(f"600 s rough-road log, best of 3, interleaved: `ridelog replay` {rrd['plain']['wall_s']:.2f} s wall "
              f"({rrd['plain']['rss_mib']:.0f} MiB), with --rrd {rrd['rrd']['wall_s']:.2f} s ({rrd['rrd']['rss_mib']:.0f} MiB)")
        print(f"--rrd adds {extra:.0%} <= {GOAL_RRD_EXTRA:.0%}: {'PASS' if extra <= GOAL_RRD_EXTRA else 'FAIL'}")
    if args.json:
        args.json.write_text(json.dumps({"commands": figures, "import_time_s": imports, "rrd_600s": rrd},
                                        indent=2) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())

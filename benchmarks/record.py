"""Benchmark: the ridelog recorder against the bare MCAP writer ("the floor").

    .venv/bin/python benchmarks/record.py [--minutes 1 10 60] [--long] [--quick] [--json PATH]

For each duration (1, 10 and 60 simulated minutes; `--long` adds 600, a 10 GB log, about half an hour
in all with its floor) it records the built-in `rough-road` scenario with `ridelog.recorder.recorder.record`,
then has the bare `mcap.writer.Writer` write the same number of messages, made of the recorder's
own encoded bytes, channel ids and timestamps (a short recorded sample replayed with shifted
timestamps), with the same compression, chunk size and one flush per simulated second. Every
run is a fresh subprocess, so its peak RSS (`ru_maxrss`) belongs to that run alone; the increase
over the child's RSS right after its imports is what the run itself needed.

Goals (reported as PASS/FAIL; the script always exits 0: benchmarks report, they do not gate):

* throughput: recorder msgs/s ≥ 0.5 × floor msgs/s, at every duration;
* linear time: wall seconds per simulated minute at the longest duration ≤ 1.25 × that at the
  shortest (fixed costs such as the run-in only make short runs look slower, so only growth
  counts against linearity);
* flat memory: the recorder's peak-memory increase grows by ≤ 10 MB from the shortest to the
  longest duration.

All output files go to a temporary directory, deleted afterwards.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import subprocess
import sys
import tempfile
import time
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

from tables import format_table  # benchmarks/tables.py, beside this script

SCENARIO = "rough-road"
DEFAULT_MINUTES = (1.0, 10.0, 60.0)
LONG_MINUTES = (600.0,)  # --long
QUICK_MINUTES = (0.5, 2.0)
SAMPLE_SECONDS = 10  # length of the recorded sample the floor replays
MIN_RATIO = 0.5
MAX_LINEARITY = 1.25
MAX_MEMORY_GROWTH_MB = 10.0


# -- measurements inside a child process ----------------------------------------------------------
def max_rss_mb() -> float:
    """Peak resident set size of this process so far, in MB."""
    rss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    return rss / 2**20 if sys.platform == "darwin" else rss / 2**10  # bytes on macOS, KiB elsewhere


def import_everything() -> None:
    """The same imports in every child, so that their baselines are comparable."""
    import mcap.reader  # noqa: F401
    import mcap.writer  # noqa: F401

    import ridelog.recorder.recorder  # noqa: F401
    import ridelog.recorder.scenario  # noqa: F401


def child_recorder(minutes: float, out: Path) -> dict[str, Any]:
    """Record `minutes` of the scenario to `out`: wall time, messages, size, memory."""
    import_everything()
    from ridelog.recorder.recorder import record
    from ridelog.recorder.scenario import load_scenario

    baseline = max_rss_mb()
    scenario = load_scenario(SCENARIO, [], duration=minutes * 60.0)
    start = time.perf_counter()
    summary = record(scenario, out, progress=False)
    wall = time.perf_counter() - start
    return {
        "wall_s": wall,
        "messages": summary.total,
        "file_bytes": out.stat().st_size,
        "chunk_size": scenario.log.chunk_size,
        "baseline_rss_mb": baseline,
        "peak_rss_mb": max_rss_mb(),
    }


@dataclass(frozen=True)
class Sample:
    """A recorded log read back in file order, split into what the recorder writes once (static)
    and what it writes every step (stream)."""

    schemas: list[Any]  # mcap.records.Schema, in id order
    channels: list[Any]  # mcap.records.Channel, in id order
    static: list[tuple[int, int, int, int, bytes]]  # (channel_id, log_time, publish_time, sequence, data)
    stream: list[tuple[int, int, int, int, bytes]]
    flush_after: list[bool]  # per stream message: the last one of its simulated second
    sequence_stride: dict[int, int]  # channel id -> stream messages per channel in the sample


def load_sample(path: Path) -> Sample:
    from mcap.reader import make_reader

    with open(path, "rb") as f:
        reader = make_reader(f, validate_crcs=True)
        summary = reader.get_summary()
        rows = [
            (channel.id, msg.log_time, msg.publish_time, msg.sequence, msg.data)
            for _, channel, msg in reader.iter_messages(log_time_order=False)
        ]
    channels = [summary.channels[i] for i in sorted(summary.channels)]
    once = {c.id for c in channels if float(c.metadata.get("rate_hz", "1")) == 0.0}
    static = [r for r in rows if r[0] in once]
    stream = [r for r in rows if r[0] not in once]
    seconds = [r[1] // 10**9 for r in stream]
    flush_after = [a != b for a, b in zip(seconds, seconds[1:])] + [True]
    stride: dict[int, int] = {}
    for r in stream:
        stride[r[0]] = stride.get(r[0], 0) + 1
    return Sample(
        schemas=[summary.schemas[i] for i in sorted(summary.schemas)],
        channels=channels, static=static, stream=stream, flush_after=flush_after, sequence_stride=stride,
    )


def write_floor(sample: Sample, messages: int, period_ns: int, out: Path, chunk_size: int) -> int:
    """Write `messages` messages with the bare Writer: the sample's static messages once, then its
    stream repeated, each repetition shifted by `period_ns`. Returns the messages written."""
    from mcap.writer import CompressionType, Writer

    with open(out, "wb") as stream:
        writer = Writer(stream, chunk_size=chunk_size, compression=CompressionType.ZSTD)
        writer.start(profile="", library="ridelog benchmark floor")
        for s in sample.schemas:
            assert writer.register_schema(name=s.name, encoding=s.encoding, data=s.data) == s.id
        for c in sample.channels:
            channel_id = writer.register_channel(
                topic=c.topic, message_encoding=c.message_encoding, schema_id=c.schema_id, metadata=c.metadata
            )
            assert channel_id == c.id
        for channel_id, log_time, publish_time, sequence, data in sample.static:
            writer.add_message(channel_id, log_time, data, publish_time, sequence)
        writer.flush()
        written, remaining, rep = len(sample.static), messages - len(sample.static), 0
        rows = list(zip(sample.stream, sample.flush_after))
        strides = sample.sequence_stride
        while remaining > 0:
            shift = rep * period_ns
            block = rows if remaining >= len(rows) else rows[:remaining]
            for (channel_id, log_time, publish_time, sequence, data), flush in block:
                writer.add_message(
                    channel_id, log_time + shift, data, publish_time + shift, sequence + rep * strides[channel_id]
                )
                if flush:
                    writer.flush()
            written += len(block)
            remaining -= len(block)
            rep += 1
        writer.finish()
    return written


def child_floor(sample_path: Path, messages: int, out: Path, chunk_size: int) -> dict[str, Any]:
    """The floor for `messages` messages: only writing is timed; memory is shown after loading
    the sample (its own cost) and at the end."""
    import_everything()
    baseline = max_rss_mb()
    sample = load_sample(sample_path)
    loaded = max_rss_mb()
    start = time.perf_counter()
    written = write_floor(sample, messages, SAMPLE_SECONDS * 10**9, out, chunk_size)
    wall = time.perf_counter() - start
    return {
        "wall_s": wall,
        "messages": written,
        "file_bytes": out.stat().st_size,
        "baseline_rss_mb": baseline,
        "sample_loaded_rss_mb": loaded,
        "peak_rss_mb": max_rss_mb(),
    }


def run_child(args: argparse.Namespace) -> dict[str, Any]:
    out = Path(args.out)
    if args.child == "recorder":
        return child_recorder(args.minutes[0], out)
    if args.child == "floor":
        return child_floor(Path(args.sample), args.messages, out, args.chunk_size)
    raise ValueError(args.child)


# -- the parent: one subprocess per measurement ---------------------------------------------------
def spawn(*args: str) -> dict[str, Any]:
    """Run this script as a child with `args`; its result is the last line it prints (JSON)."""
    proc = subprocess.run([sys.executable, __file__, *args], capture_output=True, text=True)
    if proc.returncode != 0:
        raise RuntimeError(f"child {' '.join(args)} failed:\n{proc.stderr}")
    return json.loads(proc.stdout.strip().splitlines()[-1])


@dataclass
class Row:
    """Everything measured for one duration."""

    minutes: float
    messages: int
    recorder_wall_s: float
    recorder_msgs_per_s: float
    sim_s_per_wall_s: float
    s_per_sim_minute: float
    file_mb: float
    recorder_baseline_mb: float
    recorder_peak_mb: float
    recorder_increase_mb: float
    floor_messages: int
    floor_wall_s: float
    floor_msgs_per_s: float
    floor_file_mb: float
    floor_increase_mb: float  # over the RSS with the sample loaded
    ratio: float


def measure(minutes: float, sample: Path, tmp: Path) -> Row:
    out = tmp / f"recorder-{minutes:g}min.mcap"
    rec = spawn("--child", "recorder", "--minutes", repr(minutes), "--out", str(out))
    out.unlink()
    floor_out = tmp / f"floor-{minutes:g}min.mcap"
    flo = spawn(
        "--child", "floor", "--sample", str(sample), "--messages", str(rec["messages"]),
        "--chunk-size", str(rec["chunk_size"]), "--out", str(floor_out),
    )
    floor_out.unlink()
    rec_rate = rec["messages"] / rec["wall_s"]
    floor_rate = flo["messages"] / flo["wall_s"]
    return Row(
        minutes=minutes, messages=rec["messages"], recorder_wall_s=rec["wall_s"], recorder_msgs_per_s=rec_rate,
        sim_s_per_wall_s=minutes * 60.0 / rec["wall_s"], s_per_sim_minute=rec["wall_s"] / minutes,
        file_mb=rec["file_bytes"] / 1e6, recorder_baseline_mb=rec["baseline_rss_mb"],
        recorder_peak_mb=rec["peak_rss_mb"], recorder_increase_mb=rec["peak_rss_mb"] - rec["baseline_rss_mb"],
        floor_messages=flo["messages"], floor_wall_s=flo["wall_s"], floor_msgs_per_s=floor_rate,
        floor_file_mb=flo["file_bytes"] / 1e6, floor_increase_mb=flo["peak_rss_mb"] - flo["sample_loaded_rss_mb"],
        ratio=rec_rate / floor_rate,
    )


def record_sample(tmp: Path) -> Path:
    path = tmp / "sample.mcap"
    spawn("--child", "recorder", "--minutes", repr(SAMPLE_SECONDS / 60.0), "--out", str(path))
    return path


# -- report ---------------------------------------------------------------------------------------
def runs_table(rows: list[Row]) -> str:
    headers = ["sim min", "messages", "wall s", "samples/s", "sim s/wall s", "file MB",
               "RSS base MB", "RSS peak MB", "increase MB"]
    return format_table(headers, [
        [f"{r.minutes:g}", f"{r.messages:,}", f"{r.recorder_wall_s:.2f}", f"{r.recorder_msgs_per_s:,.0f}",
         f"{r.sim_s_per_wall_s:.2f}", f"{r.file_mb:.1f}", f"{r.recorder_baseline_mb:.1f}",
         f"{r.recorder_peak_mb:.1f}", f"{r.recorder_increase_mb:.1f}"]
        for r in rows
    ])


def summary_table(rows: list[Row]) -> str:
    headers = ["sim min", "recorder msg/s", "floor msg/s", "ratio", "rec s/sim-min", "floor s/sim-min",
               "rec mem +MB", "floor mem +MB"]
    return format_table(headers, [
        [f"{r.minutes:g}", f"{r.recorder_msgs_per_s:,.0f}", f"{r.floor_msgs_per_s:,.0f}", f"{r.ratio:.2f}",
         f"{r.s_per_sim_minute:.2f}", f"{r.floor_wall_s / r.minutes:.2f}", f"{r.recorder_increase_mb:.1f}",
         f"{r.floor_increase_mb:.1f}"]
        for r in rows
    ])


def evaluate(rows: list[Row]) -> dict[str, dict[str, Any]]:
    """Each goal: the measured value, the limit, and whether it passes."""
    shortest, longest = min(rows, key=lambda r: r.minutes), max(rows, key=lambda r: r.minutes)
    worst_ratio = min(r.ratio for r in rows)
    linearity = longest.s_per_sim_minute / shortest.s_per_sim_minute
    growth = longest.recorder_increase_mb - shortest.recorder_increase_mb
    return {
        "throughput ratio (min over durations)": {
            "value": worst_ratio, "limit": f">= {MIN_RATIO}", "pass": worst_ratio >= MIN_RATIO},
        f"s/sim-min {longest.minutes:g} min / {shortest.minutes:g} min": {
            "value": linearity, "limit": f"<= {MAX_LINEARITY}", "pass": linearity <= MAX_LINEARITY},
        f"memory increase growth {shortest.minutes:g} -> {longest.minutes:g} min (MB)": {
            "value": growth, "limit": f"<= {MAX_MEMORY_GROWTH_MB}", "pass": growth <= MAX_MEMORY_GROWTH_MB},
    }


def report(rows: list[Row], goals: dict[str, dict[str, Any]]) -> str:
    lines = [f"Recorder, scenario {SCENARIO} (each run in a fresh subprocess)", runs_table(rows), "",
             "Recorder vs floor (bare mcap Writer, same bytes, zstd, same chunk size, flush per sim-second)",
             summary_table(rows), ""]
    for name, g in goals.items():
        lines.append(f"{'PASS' if g['pass'] else 'FAIL'}  {name}: {g['value']:.2f} (goal {g['limit']})")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--minutes", type=float, nargs="+", help=f"simulated minutes (default {DEFAULT_MINUTES})")
    parser.add_argument("--quick", action="store_true", help=f"smoke run: {QUICK_MINUTES} minutes")
    parser.add_argument("--long", action="store_true",
                        help=f"also {', '.join(f'{m:g}' for m in LONG_MINUTES)} minutes (a 10 GB log, ~30 min in all)")
    parser.add_argument("--json", type=Path, help="also write the numbers to this JSON file")
    for hidden in ("--child", "--out", "--sample"):
        parser.add_argument(hidden, help=argparse.SUPPRESS)
    parser.add_argument("--messages", type=int, help=argparse.SUPPRESS)
    parser.add_argument("--chunk-size", type=int, help=argparse.SUPPRESS)
    args = parser.parse_args(argv)

    if args.child:
        print(json.dumps(run_child(args)))
        return 0

    minutes = args.minutes or (QUICK_MINUTES if args.quick else DEFAULT_MINUTES + (LONG_MINUTES if args.long else ()))
    rows = []
    with tempfile.TemporaryDirectory(prefix="ridelog-bench-") as tmp:
        sample = record_sample(Path(tmp))
        for m in minutes:
            print(f"... {m:g} simulated minutes", file=sys.stderr, flush=True)
            rows.append(measure(m, sample, Path(tmp)))
    goals = evaluate(rows)
    print(report(rows, goals))
    if args.json:
        args.json.write_text(json.dumps({
            "scenario": SCENARIO, "python": sys.version.split()[0], "cpus": os.cpu_count(),
            "runs": [asdict(r) for r in rows], "goals": goals,
        }, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())

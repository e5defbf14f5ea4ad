"""Damaged logs, generated: any cut, any single-bit flip, any record repeated or two swapped, random
bytes after the magic. Each gives a replay of the intact region (equal to the intact log's, with the
damage named in the status) or a one-line LogError; never another exception, never a hang.

The intact region (docs/log-format.md): the frames before the earliest message the reader dropped,
all the frames replayed if it dropped none (a log cut short or damaged is read up to the last intact
record before the damage, and every message it holds up to then was read).
"""

from __future__ import annotations

import dataclasses
import signal
import subprocess
import sys
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from ridelog.errors import LogError
from ridelog.estimator.config import load_settings, settings_path_for
from ridelog.estimator.registry import DEFAULT_ESTIMATORS, make_estimator
from ridelog.logformat import topics as T
from ridelog.recorder.recorder import record
from ridelog.recorder.scenario import load_scenario
from ridelog.replay.engine import replay_log
from ridelog.replay.outcome import ReplayOutcome
from ridelog.replay.results.table import results_frame
from tests.logtools import file_records, rewrite

SETTINGS = load_settings(settings_path_for("rough-road"))
HANG_S = 10.0  # a replay of the 1 s log takes ~0.02 s: far beyond this, the reader does not progress
EXAMPLES = settings(max_examples=40, deadline=None, derandomize=True, database=None,
                    suppress_health_check=[HealthCheck.too_slow])


class Hang(BaseException):
    """A replay ran past HANG_S (a BaseException: no reader's except clause can swallow it)."""


def _alarm(signum, frame):
    raise Hang(f"replay still running after {HANG_S} s")


def replay(path: Path) -> ReplayOutcome:
    """The log replayed in process through the default estimators, a Hang if it does not finish in time."""
    previous = signal.signal(signal.SIGALRM, _alarm)
    signal.setitimer(signal.ITIMER_REAL, HANG_S)
    try:
        return replay_log(path, [make_estimator(n, SETTINGS) for n in DEFAULT_ESTIMATORS], SETTINGS, progress=False)
    finally:
        signal.setitimer(signal.ITIMER_REAL, 0)
        signal.signal(signal.SIGALRM, previous)


class Intact:
    """The 1 s log, its bytes and records, and its replay."""

    def __init__(self, path: Path) -> None:
        self.path = path
        self.data = path.read_bytes()
        self.records, self.trailer = file_records(self.data)
        self.results = results_frame(replay(path).rows)


@pytest.fixture(scope="module")
def intact(tmp_path_factory) -> Intact:
    """A 1 s rough-road log in chunks of 0.25 s (five chunks, ~5 000 messages)."""
    path = tmp_path_factory.mktemp("damaged") / "intact.mcap"
    record(load_scenario("rough-road", ["log.flush_interval=0.25"], duration=1.0), path, progress=False)
    return Intact(path)


@pytest.fixture(scope="module")
def damaged_path(intact) -> Path:
    return intact.path.with_name("damaged.mcap")


def check(intact: Intact, path: Path, data: bytes) -> str:
    """Replay the damaged bytes: "error" (one line naming the file), "complete" (the intact results) or
    "salvaged" (the damage named, the intact region's results equal to the intact log's)."""
    path.write_bytes(data)
    try:
        outcome = replay(path)
    except LogError as exc:
        message = str(exc)
        assert "\n" not in message and str(path) in message, message
        return "error"
    results = results_frame(outcome.rows)
    status = outcome.status
    if status.complete:
        assert not status.problem
        pd.testing.assert_frame_equal(results, intact.results, check_exact=True)
        return "complete"
    assert status.problem, "a damaged log replayed without saying what was lost"
    frames = results["t"].to_numpy()
    if status.first_lost_ns is not None:
        frames = frames[frames * 1e9 < status.first_lost_ns - 0.5]
    n = frames.size
    assert n <= len(intact.results)
    pd.testing.assert_frame_equal(results.iloc[:n], intact.results.iloc[:n], check_exact=True)
    return "salvaged"


def _records_bytes(intact: Intact, records) -> bytes:
    return intact.data[:8] + b"".join(r.raw for r in records) + intact.trailer


@EXAMPLES
@given(data=st.data())
def test_any_cut(intact, damaged_path, data):
    cut = data.draw(st.integers(0, len(intact.data) - 1), label="cut")
    outcome = check(intact, damaged_path, intact.data[:cut])
    if cut < 8:
        assert outcome == "error"
    else:
        assert outcome != "complete"


@EXAMPLES
@given(data=st.data())
def test_any_single_bit_flip(intact, damaged_path, data):
    bit = data.draw(st.integers(0, 8 * len(intact.data) - 1), label="bit")
    flipped = bytearray(intact.data)
    flipped[bit // 8] ^= 1 << (bit % 8)
    check(intact, damaged_path, bytes(flipped))


@EXAMPLES
@given(data=st.data())
def test_a_bit_flip_inside_a_chunk_is_caught_by_its_crc(intact, damaged_path, data):
    """Inside a chunk's compressed records: an error (CRC, zstd), never other numbers."""
    chunks = [r for r in intact.records if r.opcode == 0x06]
    chunk = data.draw(st.sampled_from(chunks), label="chunk")
    compressed = _compressed_length(chunk.raw)
    at = data.draw(st.integers(len(chunk.raw) - compressed, len(chunk.raw) - 1), label="byte")
    flipped = bytearray(intact.data)
    flipped[chunk.offset + at] ^= 1 << data.draw(st.integers(0, 7), label="bit")
    assert check(intact, damaged_path, bytes(flipped)) == "error"


def _compressed_length(raw: bytes) -> int:
    """The length of a chunk record's compressed records (opcode, length, 3 u64, CRC, compression, u64 length)."""
    name_length = int.from_bytes(raw[9 + 28 : 9 + 32], "little")
    return int.from_bytes(raw[9 + 32 + name_length : 9 + 40 + name_length], "little")


@EXAMPLES
@given(data=st.data())
@pytest.mark.slow
def test_a_record_repeated(intact, damaged_path, data):
    records = list(intact.records)
    i = data.draw(st.integers(0, len(records) - 1), label="record")
    at = data.draw(st.integers(i + 1, len(records)), label="copy at")
    records.insert(at, records[i])
    check(intact, damaged_path, _records_bytes(intact, records))


@EXAMPLES
@given(data=st.data())
@pytest.mark.slow
def test_two_records_swapped(intact, damaged_path, data):
    records = list(intact.records)
    i = data.draw(st.integers(0, len(records) - 1), label="first")
    j = data.draw(st.integers(0, len(records) - 1), label="second")
    records[i], records[j] = records[j], records[i]
    check(intact, damaged_path, _records_bytes(intact, records))


@EXAMPLES
@given(junk=st.binary(min_size=1, max_size=64), overwrite=st.booleans())
def test_random_bytes_after_the_magic(intact, damaged_path, junk, overwrite):
    rest = intact.data[8 + len(junk) :] if overwrite else intact.data[8:]
    check(intact, damaged_path, intact.data[:8] + junk + rest)


# -- a few through the command line: exit status, one line on stderr, no traceback -----------------

def _cli(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "ridelog.cli", *args], capture_output=True, text=True, timeout=120)


def _error_line(res: subprocess.CompletedProcess) -> str:
    lines = res.stderr.strip().splitlines()
    assert res.returncode in (1, 2) and len(lines) == 1 and "Traceback" not in res.stderr, res.stderr
    return lines[0]


@pytest.mark.slow
def test_cli_on_damaged_logs(intact, tmp_path):
    data = intact.data
    chunks = [r for r in intact.records if r.opcode == 0x06]
    index = next(r for r in intact.records if r.opcode == 0x07 and r.offset > chunks[2].offset)
    cut = tmp_path / "cut-in-index.mcap"
    cut.write_bytes(data[: index.offset + 12])  # inside a message index: what crashed the summary scan
    res = _cli("replay", str(cut), "-o", str(tmp_path / "cut.csv"), "--no-progress")
    assert res.returncode == 0 and "Traceback" not in res.stderr
    warning = [line for line in res.stderr.splitlines() if "warning" in line]
    assert len(warning) == 1 and f"after byte {index.offset}" in warning[0]

    flipped = bytearray(data)
    flipped[chunks[1].offset + len(chunks[1].raw) - 100] ^= 0x10
    bad = tmp_path / "flipped.mcap"
    bad.write_bytes(bytes(flipped))
    assert "corrupt chunk at byte" in _error_line(_cli("replay", str(bad), "-o", str(tmp_path / "f.csv")))

    early = tmp_path / "early-cut.mcap"
    early.write_bytes(data[: chunks[0].offset + 40])  # before the first frame: nothing to replay
    assert "early-cut.mcap" in _error_line(_cli("replay", str(early), "-o", str(tmp_path / "e.csv")))

    junk = tmp_path / "junk.mcap"
    junk.write_bytes(data[:8] + bytes(range(40)) + data[8:])
    assert "junk.mcap" in _error_line(_cli("replay", str(junk), "-o", str(tmp_path / "j.csv")))


# -- sample timestamps that repeat or go back ------------------------------------------------------

@pytest.mark.slow
def test_repeated_and_backward_timestamps_are_dropped_and_counted(intact, tmp_path):
    """Every 50th accelerometer and wheel-state sample repeats the time before it, every 70th goes 3 ms
    back: dropped before the filters (no divergence, estimates close to the intact log's) and counted."""
    steps = {}

    def log_time(topic: str, m) -> int:
        if topic not in (T.WHEEL_FRONT_ACCEL.topic, T.WHEEL_REAR_ACCEL.topic, T.WHEEL_STATE.topic) or m.sequence < 10:
            return m.log_time
        shift = 1_000_000 if m.sequence % 50 == 0 else 3_000_000 if m.sequence % 70 == 0 else 0
        steps[topic] = steps.get(topic, 0) + (shift > 0)
        return m.log_time - shift

    path = rewrite(intact.path, tmp_path / "times.mcap", log_time=log_time)
    for source, topics in (("accelerometer", (T.WHEEL_FRONT_ACCEL.topic, T.WHEEL_REAR_ACCEL.topic)),
                           ("wheel-state", (T.WHEEL_STATE.topic,))):
        settings_ = dataclasses.replace(SETTINGS, wheel_motion=dataclasses.replace(SETTINGS.wheel_motion, source=source))
        outcome = replay_log(path, [make_estimator(n, settings_) for n in DEFAULT_ESTIMATORS], settings_, progress=False)
        reference = replay_log(intact.path, [make_estimator(n, settings_) for n in DEFAULT_ESTIMATORS], settings_,
                               progress=False)
        assert outcome.time_rejected == sum(steps[t] for t in topics)
        assert outcome.status.complete
        got, want = results_frame(outcome.rows), results_frame(reference.rows)
        assert not got["diverged"].any()
        assert len(got) == len(want)
        for state in ("x_c", "theta"):
            rmse = [float(np.sqrt(np.mean(df[f"err_{state}"] ** 2))) for df in (got, want)]
            assert rmse[0] < 1.1 * rmse[1]

    res = _cli("replay", str(path), "-o", str(tmp_path / "t.csv"), "--no-progress")
    assert res.returncode == 0 and "log time repeats or goes back" in res.stdout


@pytest.mark.slow
@EXAMPLES
@given(data=st.data())
def test_a_bit_flip_in_a_metadata_record_is_an_error_not_other_settings(intact, damaged_path, data):
    """MCAP does not check metadata records; ridelog seals its own (logformat/integrity.py): a flip in
    one (the scenario's name, which chooses the settings; the run's seed, biases) is a one-line
    error, never a replay with other settings or other truth."""
    import ridelog.api

    spans = [(r.offset + 9, r.offset + len(r.raw)) for r in intact.records if r.opcode == 0x0C]  # metadata
    assert spans, "the log has no metadata records"
    start, end = spans[data.draw(st.integers(0, len(spans) - 1), label="record")]
    bit = data.draw(st.integers(8 * start, 8 * end - 1), label="bit")
    flipped = bytearray(intact.data)
    flipped[bit // 8] ^= 1 << (bit % 8)
    damaged_path.write_bytes(bytes(flipped))
    try:
        run = ridelog.api.replay_log(damaged_path)
    except LogError as exc:
        assert "\n" not in str(exc) and str(damaged_path) in str(exc)
        return
    assert run.digest == ridelog.api.replay_log(intact.path).digest  # a flip the reader could not see changed nothing

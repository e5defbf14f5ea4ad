"""Command-line mistakes through the CLI: one line on stderr before any work, the right exit status
(2 usage, 1 failure), nothing written, nothing destroyed; and the conventions (--version, -q)."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
RIDELOG = [sys.executable, "-m", "ridelog.cli"]


def run(*args, cwd: Path):
    return subprocess.run([*RIDELOG, *map(str, args)], capture_output=True, text=True, cwd=cwd,
                          env={**os.environ, "PYTHONPATH": str(ROOT)}, timeout=300)


def files(root: Path) -> dict[str, bytes]:
    """Every file under `root` and its bytes (directories as None)."""
    return {str(p.relative_to(root)): (p.read_bytes() if p.is_file() else None) for p in sorted(root.rglob("*"))}


def assert_one_line_error(res, status: int, *expected: str) -> str:
    assert res.returncode == status, (res.returncode, res.stderr)
    assert "Traceback" not in res.stderr, res.stderr
    lines = res.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("ridelog: error: "), res.stderr
    for text in expected:
        assert text in lines[0], (text, lines[0])
    assert ".part" not in lines[0] or "in the way" in lines[0], lines[0]
    return lines[0]


@pytest.fixture(scope="module")
def short_log(tmp_path_factory) -> Path:
    where = tmp_path_factory.mktemp("short")
    res = run("record", "rough-road", "--duration", "1", "-o", where / "rough.mcap", "-q", cwd=where)
    assert res.returncode == 0, res.stderr
    return where / "rough.mcap"


@pytest.fixture
def inputs(tmp_path: Path) -> Path:
    """A directory with the kinds of wrong files a user may name: a directory, a binary file, bad TOML,
    and a regular file that other paths try to use as a directory (root ignores chmod, not this)."""
    (tmp_path / "adir").mkdir()
    (tmp_path / "binary.toml").write_bytes(bytes(range(256)) * 4)
    (tmp_path / "syntax.toml").write_text("name = 'x'\n[road\n")
    (tmp_path / "file.txt").write_text("precious")
    return tmp_path


# -- configuration files: one loader for scenarios and settings -------------------------------------------
CONFIGS = {
    "adir": "adir: is a directory, not an estimator settings file",
    "binary.toml": "binary.toml: not a TOML text file (not UTF-8 at byte 128)",
    "syntax.toml": "syntax.toml: not valid TOML: ",
    "missing.toml": "missing.toml: estimator settings file not found",
    "file.txt/settings.toml": "file.txt/settings.toml: estimator settings file not found",
}


@pytest.mark.parametrize("config", CONFIGS)
@pytest.mark.slow
def test_a_bad_settings_file_is_one_line_before_the_replay(config, inputs, short_log):
    before = files(inputs)
    res = run("replay", short_log, "--config", config, "-o", inputs / "r.csv", cwd=inputs)
    assert_one_line_error(res, 2, CONFIGS[config])
    assert files(inputs) == before


def test_a_toml_syntax_error_gives_line_and_column(inputs, short_log):
    res = run("replay", short_log, "--config", "syntax.toml", cwd=inputs)
    assert_one_line_error(res, 2, "syntax.toml: not valid TOML", "(at line 2, column 6)")


@pytest.mark.parametrize("scenario,expected", [
    ("adir", "adir: is a directory, not a scenario file"),
    ("binary.toml", "binary.toml: not a TOML text file"),
    ("syntax.toml", "syntax.toml: not valid TOML: "),
    ("missing.toml", "missing.toml: scenario file not found"),
])
@pytest.mark.slow
def test_a_bad_scenario_file_is_one_line(scenario, expected, inputs):
    before = files(inputs)
    assert_one_line_error(run("record", scenario, "-o", "out.mcap", cwd=inputs), 2, expected)
    if scenario.endswith(".toml"):  # `info` takes any other existing path for a log
        assert_one_line_error(run("info", scenario, cwd=inputs), 2, expected)
    assert files(inputs) == before


def test_a_study_with_a_bad_settings_file_stops_before_any_run(inputs):
    before = files(inputs)
    res = run("study", "montecarlo", "rough-road", "--runs", "1", "--no-cache", "--config", "binary.toml", cwd=inputs)
    assert_one_line_error(res, 2, "binary.toml: not a TOML text file")
    assert files(inputs) == before


def test_a_module_attribute_that_is_not_a_class_is_one_line(inputs, short_log):
    res = run("replay", short_log, "--estimator", "os:path", "-o", "r.csv", cwd=inputs)
    assert_one_line_error(res, 2, "estimator 'os:path': os.path is not a ridelog Estimator class")
    assert not (inputs / "r.csv").exists()


# -- output paths, checked before the work ----------------------------------------------------------------
@pytest.mark.parametrize("args,expected", [
    (["replay", "LOG", "-o", "results.txt"], "-o results.txt: must end in .parquet or .csv"),
    (["replay", "LOG", "-o", "file.txt/out/r.parquet"], "-o file.txt/out/r.parquet: cannot write: file.txt is not a directory"),
    (["replay", "LOG", "-o", "adir"], "-o adir: must end in .parquet or .csv"),
    (["replay", "LOG", "-o", "r.csv", "--rrd", "curves.txt"], "--rrd curves.txt: must end in .rrd"),
    (["replay", "LOG", "-o", "r.csv", "--rrd", "file.txt/out.rrd"], "--rrd file.txt/out.rrd: cannot write: file.txt is not a directory"),
    (["record", "bump", "--duration", "1", "-o", "file.txt/b.mcap"], "-o file.txt/b.mcap: cannot write: file.txt is not a directory"),
    (["record", "bump", "--duration", "1", "-o", "adir"], "-o adir: is a directory"),
])
def test_an_unwritable_output_is_refused_before_the_work(args, expected, inputs, short_log):
    before = files(inputs)
    res = run(*[short_log if a == "LOG" else a for a in args], cwd=inputs)
    assert_one_line_error(res, 2, expected)
    assert files(inputs) == before
    assert not short_log.with_suffix(".results.parquet").exists()


STUDY = ["study", "montecarlo", "rough-road", "--runs", "1", "--no-progress"]


@pytest.mark.parametrize("args,expected", [
    ([*STUDY, "--no-cache", "--report", "file.txt/report"], "--report file.txt/report: cannot write: file.txt is not a directory"),
    ([*STUDY, "--no-cache", "--report", "file.txt"], "--report file.txt: exists and is not a directory"),
    ([*STUDY, "--no-cache", "--rrd", "file.txt/curves.rrd"], "--rrd file.txt/curves.rrd: cannot write: file.txt is not a directory"),
    ([*STUDY, "--no-cache", "--rrd", "curves.txt"], "--rrd curves.txt: must end in .rrd"),
    ([*STUDY, "--cache", "file.txt/cache"], "--cache file.txt/cache: cannot write: file.txt is not a directory"),
    ([*STUDY, "--no-cache", "--keep-logs", "file.txt/logs"], "--keep-logs file.txt/logs: cannot write: file.txt is not a directory"),
    (["study", "mismatch", "rough-road", "--runs", "1", "--no-cache", "--report", "file.txt/r"], "--report file.txt/r: cannot write"),
    (["study", "latency", "rough-road", "--runs", "1", "--no-cache", "--report", "file.txt/r"], "--report file.txt/r: cannot write"),
    (["study", "sensitivity", "bump", "--report", "file.txt/r"], "--report file.txt/r: cannot write"),
])
def test_a_study_output_that_cannot_be_written_stops_it_before_any_run(args, expected, inputs):
    before = files(inputs)
    res = run(*args, cwd=inputs)
    assert_one_line_error(res, 2, expected)
    assert res.stdout == ""  # no table: the study did not run
    assert files(inputs) == before


def test_a_temporary_name_in_the_way_is_refused_before_the_work(inputs, short_log):
    (inputs / "r.parquet.part").mkdir()
    (inputs / "r.parquet").write_bytes(b"previous results")
    before = files(inputs)
    res = run("replay", short_log, "-o", "r.parquet", cwd=inputs)
    assert_one_line_error(res, 2, "-o r.parquet: cannot write: r.parquet.part is a directory in the way")
    assert files(inputs) == before


@pytest.mark.skipif(not Path("/dev/full").exists(), reason="needs /dev/full")
@pytest.mark.parametrize("name", ["r.csv", "r.parquet"])
@pytest.mark.slow
def test_a_write_that_fails_after_the_work_names_the_output_and_keeps_the_old_file(name, inputs, short_log):
    (inputs / name).write_bytes(b"previous results")
    (inputs / f"{name}.part").symlink_to("/dev/full")  # every write to the temporary file fails: disk full
    res = run("replay", short_log, "-o", name, cwd=inputs)
    line = assert_one_line_error(res, 1, f"ridelog: error: {name}: cannot write results: ")
    assert ".part" not in line and "No space left on device" in line
    assert (inputs / name).read_bytes() == b"previous results"


# -- the duration: one a log can hold, on the disk it goes to ----------------------------------------------
@pytest.mark.slow
def test_record_refuses_a_duration_no_log_can_hold(inputs):
    """`--duration 1e12` was a MemoryError traceback that left r.mcap.part."""
    before = files(inputs)
    res = run("record", "rough-road", "--duration", "1e12", "-o", "r.mcap", cwd=inputs)
    assert_one_line_error(res, 2, "ridelog: error: --duration 1e+12: duration = 1e+12 s is more than a log can hold: "
                                  "at most 4294967.296 s at internal_rate_hz = 1000")
    assert res.stdout == "" and files(inputs) == before


def test_record_refuses_a_log_the_disk_cannot_hold(inputs, monkeypatch, capsys):
    """Before any work, naming the estimated size and the free space of the folder (here a folder to be made:
    its nearest existing one). shutil.disk_usage is made to report 5 MB free, in this process."""
    import shutil
    from types import SimpleNamespace

    from ridelog.cli import main

    asked = []
    monkeypatch.setattr(shutil, "disk_usage", lambda path: asked.append(str(path)) or SimpleNamespace(free=5 * 10**6))
    monkeypatch.chdir(inputs)
    before = files(inputs)
    assert main(["record", "rough-road", "--duration", "60", "-o", "new/r.mcap", "--no-progress"]) == 2
    out, err = capsys.readouterr()
    assert out == "" and err == ("ridelog: error: -o new/r.mcap: not enough free space: the log needs about 17.1 MB "
                                 "(60 s at 284.8 kB/s), and the folder . has 5.0 MB free\n")
    assert asked == ["."] and files(inputs) == before  # no folder made, no .part


# -- --set and the other scenario options name the option --------------------------------------------------
@pytest.mark.parametrize("args,expected", [
    (["--set", "camera.rate_hz=abc"], "ridelog: error: --set camera.rate_hz=abc: camera.rate_hz: Input should be a valid integer"),
    (["--set", "camera.rate_hz=7"], "ridelog: error: --set camera.rate_hz=7: camera.rate_hz = 7 must divide internal_rate_hz"),
    (["--set", "camera=3"], "ridelog: error: --set camera=3: camera: Input should be a dictionary"),
    (["--set", "road.hieght=1"], "ridelog: error: --set road.hieght=1: road.hieght: unknown key"),
    (["--set", "description.x=1"], "ridelog: error: --set description.x=1: 'description' is not a table"),
    (["--set", "=3"], "ridelog: error: --set =3: expected key=value"),
    (["--set", "road.height=0.05", "--set", "initial.mode='state'"], "ridelog: error: --set initial.mode='state': initial: mode"),
    (["--seed", "-1"], "ridelog: error: --seed -1: seed: Input should be greater than or equal to 0"),
    (["--duration", "0.0005"], "ridelog: error: --duration 0.0005: duration = 0.0005 s is not a whole number"),
])
@pytest.mark.slow
def test_a_bad_option_is_named_not_the_scenario_file(args, expected, tmp_path):
    res = run("record", "bump", "-o", "b.mcap", *args, cwd=tmp_path)
    line = assert_one_line_error(res, 2, expected)
    assert "bump.toml" not in line
    assert list(tmp_path.iterdir()) == []


def test_an_error_in_the_file_itself_still_names_the_file(tmp_path):
    (tmp_path / "s.toml").write_text("name = 's'\nseed = -3\n[landmarks]\npositions = [[1, 0.0, 0.0, 5.0]]\n")
    res = run("record", "s.toml", "--set", "camera.rate_hz=20", cwd=tmp_path)
    assert_one_line_error(res, 2, "ridelog: error: s.toml: seed: Input should be greater than or equal to 0")


# -- exit statuses -----------------------------------------------------------------------------------------
@pytest.mark.slow
def test_a_damaged_log_is_a_failure_and_a_missing_one_a_usage_error(tmp_path, short_log):
    data = bytearray(short_log.read_bytes())
    (tmp_path / "junk.mcap").write_bytes(b"hello, not an mcap file")
    assert_one_line_error(run("replay", "junk.mcap", "-o", "r.csv", cwd=tmp_path), 1, "junk.mcap: not an MCAP file")
    assert_one_line_error(run("info", "junk.mcap", cwd=tmp_path), 1, "junk.mcap: not an MCAP file")
    assert_one_line_error(run("replay", "missing.mcap", cwd=tmp_path), 2, "missing.mcap: no such file")
    assert_one_line_error(run("info", "missing.mcap", cwd=tmp_path), 2, "missing.mcap: no such file")
    (tmp_path / "cut.mcap").write_bytes(bytes(data[: len(data) * 2 // 3]))
    res = run("replay", "cut.mcap", "-o", "r.csv", "--strict", "-q", cwd=tmp_path)
    assert res.returncode == 1 and "Traceback" not in res.stderr  # what was lost is a warning line before the error
    assert res.stderr.strip().splitlines()[-1].startswith("ridelog: error: cut.mcap: ")
    assert not (tmp_path / "r.csv").exists()


def test_an_argparse_mistake_is_one_line_with_status_2(tmp_path):
    for args, expected in ((["record", "bump", "--seed", "x"], "argument --seed: invalid int value: 'x'"),
                           (["replay"], "the following arguments are required: log"),
                           (["nope"], "invalid choice: 'nope'"),
                           ([], "the following arguments are required: command")):
        assert_one_line_error(run(*args, cwd=tmp_path), 2, expected)


# -- conventions ---------------------------------------------------------------------------------------------
def test_version(tmp_path):
    import ridelog

    res = run("--version", cwd=tmp_path)
    assert res.returncode == 0 and res.stdout == f"ridelog {ridelog.__version__}\n" and res.stderr == ""
    assert ridelog.__version__ == "0.1.0"


@pytest.mark.slow
def test_quiet_keeps_results_and_drops_notes(tmp_path, short_log):
    for where in (["-q", "record"], ["record", "-q"]):
        out = tmp_path / f"{len(where[0])}.mcap"
        res = run(*where, "bump", "--duration", "1", "-o", out, cwd=tmp_path)
        assert res.returncode == 0 and res.stdout == "" and res.stderr == "", res
        assert out.stat().st_size > 0
    loud = run("replay", short_log, "-o", "loud.csv", "--no-progress", cwd=tmp_path)
    quiet = run("replay", short_log, "-o", "quiet.csv", "--quiet", cwd=tmp_path)
    assert loud.returncode == quiet.returncode == 0, loud.stderr + quiet.stderr
    assert quiet.stderr == "" and "wrote" not in quiet.stdout and "through" not in quiet.stdout
    digest = loud.stdout.strip().splitlines()[-1].rpartition("results digest ")[2]
    assert quiet.stdout.strip().splitlines()[-1] == f"results digest {digest}"
    assert "rmse x_c" in quiet.stdout  # the comparison table is the command's output
    assert (tmp_path / "quiet.csv").read_bytes() == (tmp_path / "loud.csv").read_bytes()


def test_errors_go_to_stderr_and_results_to_stdout(tmp_path, short_log):
    res = run("info", short_log, cwd=tmp_path)
    assert res.returncode == 0 and "complete" in res.stdout and res.stderr == ""
    res = run("record", "nope", cwd=tmp_path)
    assert res.stdout == "" and res.stderr.startswith("ridelog: error: unknown scenario 'nope'")

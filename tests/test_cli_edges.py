"""The command line's edges (docs/cli.md): a closed pipe ends a command quietly (status 141); no output is
an input or another output, links included; the missing folders of an output are made before the work (one
that cannot be made is a usage error then); an estimator named twice is a usage error. Each mistake is one
line on stderr before any work (status 2), the inputs untouched and no partial output left."""

from __future__ import annotations

import os
import shutil
import subprocess
from pathlib import Path

import pytest

import ridelog
from ridelog.errors import UsageError
from tests.test_cli_errors import RIDELOG, ROOT, assert_one_line_error, files, run


def run_into_closed_pipe(*args, cwd: Path, stderr_too: bool = False) -> subprocess.CompletedProcess:
    """The command with its stdout a pipe whose reader has gone (as `ridelog ... | head -1` once head exits)."""
    read, write = os.pipe()
    os.close(read)
    try:
        return subprocess.run([*RIDELOG, *map(str, args)], stdout=write, stderr=write if stderr_too else subprocess.PIPE,
                              text=True, cwd=cwd, env={**os.environ, "PYTHONPATH": str(ROOT)}, timeout=300)
    finally:
        os.close(write)


@pytest.fixture
def log_copy(tmp_path: Path, rough_log: Path) -> Path:
    """A recorded log in a folder of its own (tests name it, link it, and check that it stays as it was)."""
    folder = tmp_path / "work"
    folder.mkdir()
    shutil.copyfile(rough_log, folder / "rough.mcap")
    return folder / "rough.mcap"


# -- a closed pipe ------------------------------------------------------------------------------------------
@pytest.mark.parametrize("args", [
    ["info", "LOG"],
    ["replay", "LOG", "-o", "r.csv", "--no-progress"],
    ["record", "bump", "--duration", "1", "-o", "b.mcap"],
    ["study", "sensitivity", "bump"],
    ["study", "montecarlo", "rough-road", "--runs", "1", "--no-cache", "--estimator", "direct", "--no-progress"],
], ids=["info", "replay", "record", "study-sensitivity", "study-montecarlo"])
@pytest.mark.slow
def test_a_closed_pipe_ends_the_command_quietly(args, log_copy):
    folder = log_copy.parent
    before = log_copy.read_bytes()
    res = run_into_closed_pipe(*[log_copy if a == "LOG" else a for a in args], cwd=folder)
    assert res.returncode == 141 and res.stderr == "", (res.returncode, res.stderr)
    assert log_copy.read_bytes() == before
    assert not list(folder.rglob("*.part"))


@pytest.mark.slow
def test_a_closed_pipe_on_stdout_and_stderr_ends_quietly(log_copy):
    """`ridelog info LOG 2>&1 | head -1`: no error about the pipe can be shown, and none breaks the exit."""
    res = run_into_closed_pipe("info", log_copy, cwd=log_copy.parent, stderr_too=True)
    assert res.returncode == 141


# -- no output is an input ----------------------------------------------------------------------------------
def _link(folder: Path, name: str, target: str, hard: bool = False) -> None:
    if hard:
        os.link(folder / target, folder / name)
    else:
        (folder / name).symlink_to(target)


@pytest.mark.parametrize("setup,args,expected", [
    # the log named like a results file, replayed into itself
    (lambda f: (f / "rough.mcap").rename(f / "in.parquet"), ["replay", "in.parquet", "-o", "in.parquet"],
     "-o in.parquet: is the same file as the log in.parquet (an output must not be an input)"),
    # the same file by another spelling of its path: through a symlinked folder
    (lambda f: ((f / "rough.mcap").rename(f / "in.csv"), (f / "alias").symlink_to(".")),
     ["replay", "in.csv", "-o", "alias/in.csv"], "-o alias/in.csv: is the same file as the log in.csv"),
    # a symbolic link and a hard link to the log
    (lambda f: _link(f, "link.parquet", "rough.mcap"), ["replay", "rough.mcap", "-o", "link.parquet"],
     "-o link.parquet: is the same file as the log rough.mcap"),
    (lambda f: _link(f, "hard.rrd", "rough.mcap", hard=True), ["replay", "rough.mcap", "-o", "r.csv", "--rrd", "hard.rrd"],
     "--rrd hard.rrd: is the same file as the log rough.mcap"),
    # -o and --rrd one file: a link to a results file still to be written (resolved paths)
    (lambda f: _link(f, "r.rrd", "r.parquet"), ["replay", "rough.mcap", "-o", "r.parquet", "--rrd", "r.rrd"],
     "--rrd r.rrd: is the same file as -o r.parquet (two outputs must not be one file)"),
    # the settings file
    (lambda f: shutil.copyfile(ROOT / "data/estimators/rough-road.toml", f / "settings.csv"),
     ["replay", "rough.mcap", "--config", "settings.csv", "-o", "settings.csv"],
     "-o settings.csv: is the same file as --config settings.csv"),
    # the temporary file of an output, written first, is the log
    (lambda f: (f / "rough.mcap").rename(f / "r.csv.part"), ["replay", "r.csv.part", "-o", "r.csv"],
     "-o r.csv: cannot write: r.csv.part is in the way: it is the log r.csv.part"),
    # record: the scenario file
    (lambda f: shutil.copyfile(ROOT / "data/scenarios/bump.toml", f / "s.toml"), ["record", "s.toml", "--duration", "1", "-o", "s.toml"],
     "-o s.toml: is the same file as the scenario file s.toml"),
    (lambda f: shutil.copyfile(ROOT / "data/scenarios/bump.toml", f / "bump.mcap"), ["record", "bump.mcap", "--duration", "1"],
     "bump.mcap: is the same file as the scenario file bump.mcap"),  # the default output, NAME.mcap
    # a study's --rrd: a link to the scenario file or to the settings
    (lambda f: (shutil.copyfile(ROOT / "data/scenarios/rough-road.toml", f / "s.toml"), _link(f, "curves.rrd", "s.toml")),
     ["study", "montecarlo", "s.toml", "--runs", "1", "--no-cache", "--estimator", "direct", "--rrd", "curves.rrd"],
     "--rrd curves.rrd: is the same file as the scenario file s.toml"),
    (lambda f: (shutil.copyfile(ROOT / "data/estimators/rough-road.toml", f / "c.toml"), _link(f, "curves.rrd", "c.toml")),
     ["study", "montecarlo", "rough-road", "--runs", "1", "--no-cache", "--config", "c.toml", "--rrd", "curves.rrd"],
     "--rrd curves.rrd: is the same file as --config c.toml"),
], ids=["log-as-output", "symlinked-folder", "symlink", "hard-link", "o-is-rrd", "config",
        "part-is-log", "record-scenario", "record-default", "study-scenario", "study-config"])
@pytest.mark.slow
def test_an_output_that_is_an_input_is_refused_before_the_work(setup, args, expected, log_copy):
    folder = log_copy.parent
    setup(folder)
    before = files(folder)
    res = run(*args, cwd=folder)
    assert_one_line_error(res, 2, expected)
    assert res.stdout == ""  # no work done
    assert files(folder) == before  # every input as it was, nothing written


def test_the_api_refuses_an_output_that_is_an_input(log_copy):
    folder = log_copy.parent
    log = log_copy.rename(folder / "in.csv")
    _link(folder, "hard.rrd", "in.csv", hard=True)
    _link(folder, "r.rrd", "r.parquet")
    shutil.copyfile(ROOT / "data/scenarios/bump.toml", folder / "s.toml")
    before = files(folder)
    with pytest.raises(UsageError, match="in.csv: is the same file as the log .*in.csv"):
        ridelog.replay_log(log, "direct", output=log)
    with pytest.raises(UsageError, match="hard.rrd: is the same file as the log .*in.csv"):
        ridelog.replay_log(log, "direct", rrd=folder / "hard.rrd")
    with pytest.raises(UsageError, match="r.rrd: is the same file as .*r.parquet"):
        ridelog.replay_log(log, "direct", output=folder / "r.parquet", rrd=folder / "r.rrd", results=False)
    with pytest.raises(UsageError, match="s.toml: is the same file as the scenario file .*s.toml"):
        ridelog.record(folder / "s.toml", folder / "s.toml", duration=1.0)
    assert files(folder) == before


# -- missing output folders: made before the work ---------------------------------------------------------
@pytest.mark.parametrize("args,option", [
    (["replay", "LOG", "-o", "OUT/r.parquet", "--no-progress"], "-o"),
    (["replay", "LOG", "-o", "r.csv", "--rrd", "OUT/r.rrd", "--no-progress"], "--rrd"),
    (["record", "bump", "--duration", "1", "-o", "OUT/b.mcap"], "-o"),
    (["study", "montecarlo", "rough-road", "--runs", "1", "--no-cache", "--estimator", "direct", "--no-progress",
      "--rrd", "OUT/c.rrd"], "--rrd"),
], ids=["replay-o", "replay-rrd", "record-o", "study-rrd"])
@pytest.mark.slow
def test_a_missing_output_folder_is_made_before_the_work_or_refused_then(args, option, log_copy):
    folder = log_copy.parent
    (folder / "broken").symlink_to("nowhere/at/all")  # no folder can be made there
    before = files(folder)
    bad = [log_copy if a == "LOG" else a.replace("OUT", "broken") for a in args]
    res = run(*bad, cwd=folder)
    out = next(a for a in bad if str(a).startswith("broken/"))
    assert_one_line_error(res, 2, f"{option} {out}: cannot write: broken is a broken symbolic link")
    assert res.stdout == ""  # refused before the work, not after it
    assert files(folder) == before
    good = [log_copy if a == "LOG" else a.replace("OUT", "new/sub") for a in args]
    res = run(*good, cwd=folder)
    assert res.returncode == 0 and "Traceback" not in res.stderr, res.stderr
    made = folder / next(a for a in good if str(a).startswith("new/"))
    assert made.is_file() and made.stat().st_size > 0
    assert not list(folder.rglob("*.part")) and log_copy.read_bytes() == before["rough.mcap"]


@pytest.mark.slow
def test_a_folder_whose_name_is_too_long_is_a_usage_error(log_copy):
    folder = log_copy.parent
    before = files(folder)
    long = "a" * 300  # longer than any file system's name (255 bytes)
    res = run("replay", log_copy, "-o", f"{long}/r.parquet", cwd=folder)
    assert_one_line_error(res, 2, f"-o {long}/r.parquet: cannot write: File name too long")
    assert res.stdout == "" and files(folder) == before


@pytest.mark.slow
def test_the_folders_made_are_removed_when_the_command_then_fails(log_copy):
    folder = log_copy.parent
    (folder / "cut.mcap").write_bytes(log_copy.read_bytes()[: log_copy.stat().st_size // 3])
    (folder / "bad.toml").write_text("[kinetic\n")
    before = files(folder)
    res = run("replay", "cut.mcap", "-o", "new/sub/r.csv", "--strict", "-q", cwd=folder)
    assert res.returncode == 1 and res.stderr.strip().splitlines()[-1].startswith("ridelog: error: cut.mcap: ")
    assert_one_line_error(run("replay", log_copy, "-o", "new/r.csv", "--config", "bad.toml", cwd=folder), 2, "bad.toml")
    assert_one_line_error(run("record", "bump", "-o", "new/b.mcap", "--set", "camera.rate_hz=7", cwd=folder), 2, "rate_hz")
    assert files(folder) == before  # no empty folder left behind


def test_a_failed_replay_leaves_no_partial_recording(log_copy):
    """A cut log replayed with --strict and --rrd: exit 1, no OUT.rrd.part, and an .rrd already there as it was."""
    folder = log_copy.parent
    (folder / "cut.mcap").write_bytes(log_copy.read_bytes()[: log_copy.stat().st_size // 3])
    (folder / "old.rrd").write_bytes(b"the user's recording")
    for rrd in ("new.rrd", "old.rrd"):
        res = run("replay", "cut.mcap", "-o", "r.csv", "--rrd", rrd, "--strict", "-q", cwd=folder)
        assert res.returncode == 1 and res.stderr.strip().splitlines()[-1].startswith("ridelog: error: cut.mcap: ")
        assert not (folder / f"{rrd}.part").exists() and not (folder / "r.csv").exists()
    assert not (folder / "new.rrd").exists() and (folder / "old.rrd").read_bytes() == b"the user's recording"


# -- an estimator named twice -------------------------------------------------------------------------------
@pytest.mark.parametrize("args,expected", [
    (["replay", "LOG", "--estimator", "kinetic", "--estimator", "kinetic", "-o", "r.csv"],
     "--estimator kinetic: given twice (name each estimator once)"),
    (["replay", "LOG", "--estimator", "direct", "--estimator", "kinetic", "--estimator", "direct", "-o", "r.csv"],
     "--estimator direct: given twice"),
    (["study", "montecarlo", "rough-road", "--runs", "1", "--no-cache", "--estimator", "direct", "--estimator", "direct"],
     "--estimator direct: given twice"),
    (["study", "mismatch", "rough-road", "--runs", "1", "--no-cache", "--estimator", "kinetic", "--estimator", "kinetic"],
     "--estimator kinetic: given twice"),
], ids=["replay", "replay-apart", "study-montecarlo", "study-mismatch"])
@pytest.mark.slow
def test_an_estimator_named_twice_is_a_usage_error(args, expected, log_copy):
    folder = log_copy.parent
    before = files(folder)
    res = run(*[log_copy if a == "LOG" else a for a in args], cwd=folder)
    assert_one_line_error(res, 2, expected)
    assert res.stdout == "" and files(folder) == before


def test_the_api_refuses_an_estimator_named_twice(log_copy, tmp_path):
    from ridelog.estimator import KineticIEKF
    from ridelog.studies import montecarlo_study

    out = tmp_path / "r.parquet"
    with pytest.raises(UsageError, match="estimator 'kinetic' given twice"):
        ridelog.replay_log(log_copy, ["kinetic", "kinetic"], output=out)
    with pytest.raises(UsageError, match="given twice"):
        ridelog.replay_log(log_copy, [KineticIEKF, KineticIEKF], output=out)
    with pytest.raises(UsageError, match="both named 'kinetic'"):
        ridelog.replay_log(log_copy, ["kinetic", KineticIEKF], output=out)
    with pytest.raises(UsageError, match="estimator 'direct' given twice"):
        montecarlo_study("rough-road", 1, ("direct", "direct"))
    assert not out.exists()


# -- `ridelog info` on a log that is damaged but looks whole ----------------------------------------------
def _counts(stdout: str) -> dict[str, int]:
    return {line.split()[0]: int(line.split()[2]) for line in stdout.splitlines() if line.startswith("  /")}


@pytest.mark.parametrize("damage", ["garbage after the end", "a byte flipped in a chunk"])
def test_info_on_a_damaged_log_says_so_with_the_counts_it_could_read(damage, log_copy):
    folder, data = log_copy.parent, bytearray(log_copy.read_bytes())
    whole = _counts(run("info", log_copy, cwd=folder).stdout)
    if damage == "garbage after the end":
        data += b"garbage" * 1000
    else:
        data[len(data) // 2] ^= 0xFF  # inside a chunk's compressed records; the summary still checks
    (folder / "damaged.mcap").write_bytes(bytes(data))
    res = run("info", "damaged.mcap", cwd=folder)
    assert res.returncode == 0 and "INCOMPLETE" in res.stdout.splitlines()[0]
    assert "problem:" in res.stdout
    counts = _counts(res.stdout)
    assert counts.keys() == whole.keys() and counts["/wheel/front/accel"] > 0
    assert all(counts[t] <= whole[t] for t in whole)
    if damage == "garbage after the end":
        assert counts == whole and "7000 bytes after the log's end" in res.stdout
    else:
        assert counts["/wheel/front/accel"] < whole["/wheel/front/accel"]

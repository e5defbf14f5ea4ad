"""Scenario files: every parameter present, the paper's tables, clear errors for bad input."""

from __future__ import annotations

import csv
import tomllib

import pytest

from ridelog.errors import ConfigError
from ridelog.paths import PAPER_DIR
from ridelog.recorder.scenario import (
    builtin_scenarios,
    flatten,
    load_scenario,
    resolve_scenario_path,
    scenario_to_dict,
)


@pytest.mark.parametrize("name", builtin_scenarios())
def test_every_parameter_is_in_the_file(name):
    raw = flatten(tomllib.loads(resolve_scenario_path(name).read_text()))
    resolved = flatten(scenario_to_dict(load_scenario(name)))
    missing = set(resolved) - set(raw) - {"initial.state"}  # state only for mode = "state"
    assert not missing, f"{name}.toml lacks {sorted(missing)}"


def test_builtins():
    assert {"bump", "rough-road", "iso-c", "iso-e"} <= set(builtin_scenarios())


@pytest.mark.parametrize("name", builtin_scenarios())
def test_vehicle_is_table_1(name):
    rows = {r["symbol"]: float(r["value_si"]) for r in csv.DictReader(open(PAPER_DIR / "table1_parameters.csv"))}
    sc = load_scenario(name)
    for key, value in flatten(scenario_to_dict(sc)["vehicle"]).items():
        assert value == rows[key], key
    assert sc.camera.d0 == rows["d0"] and sc.camera.l == rows["l"]


def test_landmarks_are_table_2():
    table = {int(r["id"]): (float(r["X"]), float(r["Y"]), float(r["Z"])) for r in csv.DictReader(open(PAPER_DIR / "table2_landmarks.csv"))}
    for name, ids in (("bump", [1, 2, 3, 4]), ("rough-road", [5, 6, 7, 8])):
        positions = load_scenario(name).landmarks.positions
        assert [p[0] for p in positions] == ids
        assert all(tuple(p[1:]) == table[p[0]] for p in positions)


def test_paper_settings():
    bump, rough = load_scenario("bump"), load_scenario("rough-road")
    assert (bump.road.height, bump.road.width, bump.road.start, bump.speed) == (0.1, 0.2, 1.345, 1.345)
    assert (rough.road.sigma, rough.road.a, rough.speed) == (0.012, 0.40, 13.45)
    assert bump.camera.rate_hz == 10 and rough.camera.rate_hz == 20
    assert rough.duration * rough.camera.rate_hz == 50  # fifty frames, Section 4.2
    assert rough.initial.mode == "run-in"


def test_overrides():
    sc = load_scenario("bump", ["camera.rate_hz=20", "road.height=0.05", "description=hello world"], seed=5, duration=2.0)
    assert sc.camera.rate_hz == 20 and sc.road.height == 0.05 and sc.seed == 5 and sc.duration == 2.0
    assert sc.description == "hello world"
    sc = load_scenario("bump", ["initial.mode='state'", "initial.state=[0,0,0,0,0.01,0,0,0]"])
    assert sc.initial.state[4] == 0.01


@pytest.mark.parametrize(
    "overrides,expected",
    [
        (["road.hieght=1"], "road.hieght: unknown key"),
        (["bogus=1"], "bogus: unknown key"),
        (["road.height=-1"], "road.height: Input should be greater than 0"),
        (["road.height=nan"], "road.height"),
        (["camera.rate_hz=7"], "camera.rate_hz = 7 must divide internal_rate_hz"),
        (["road.kind='gravel'"], "road: Input tag 'gravel'"),
        (["vehicle.K_f='soft'"], "vehicle.K_f: Input should be a valid number"),
        (["initial.mode='state'"], "initial: mode = 'state' needs initial.state"),
        (["duration=0.0005"], "not a whole number of internal steps"),
        (["landmarks.positions=[[1,0,0,1],[1,0,0,2]]"], "landmark ids must be unique"),
        (["noequals"], "expected key=value"),
    ],
)
def test_bad_overrides_name_the_option_and_key(overrides, expected):
    with pytest.raises(ConfigError) as info:
        load_scenario("bump", overrides)
    message = str(info.value)
    assert expected in message
    assert "\n" not in message
    assert message.startswith(f"--set {overrides[0]}: ") and "bump.toml" not in message


def test_a_bad_value_in_the_file_names_the_file(tmp_path):
    bad = tmp_path / "s.toml"
    bad.write_text("name = 's'\nseed = -3\n[landmarks]\npositions = [[1, 0.0, 0.0, 5.0]]\n")
    with pytest.raises(ConfigError, match=r"s.toml: seed: Input should be greater than or equal to 0"):
        load_scenario(bad, ["camera.rate_hz=20"])
    with pytest.raises(ConfigError, match=r"^--seed -1: seed: "):
        load_scenario("bump", seed=-1)


def test_bad_files(tmp_path):
    bad = tmp_path / "broken.toml"
    bad.write_text("name = 'x'\n[road\n")
    with pytest.raises(ConfigError, match=r"broken.toml: not valid TOML"):
        load_scenario(bad)
    with pytest.raises(ConfigError, match=r"missing.toml: scenario file not found"):
        load_scenario(tmp_path / "missing.toml")
    with pytest.raises(ConfigError, match=r"is a directory, not a scenario file"):
        load_scenario(tmp_path)
    binary = tmp_path / "binary.toml"
    binary.write_bytes(b"name = '\xff'\n")
    with pytest.raises(ConfigError, match=r"binary.toml: not a TOML text file \(not UTF-8 at byte 8\)"):
        load_scenario(binary)
    with pytest.raises(ConfigError, match=r"unknown scenario 'nope'"):
        load_scenario("nope")
    nolandmarks = tmp_path / "nolandmarks.toml"
    nolandmarks.write_text("name = 'x'\n")
    with pytest.raises(ConfigError, match=r"nolandmarks.toml: landmarks"):
        load_scenario(nolandmarks)


@pytest.mark.parametrize("overrides,duration,expected", [
    ([], 1e12, "duration = 1e+12 s is more than a log can hold: at most 4294967.296 s at internal_rate_hz = 1000"),
    ([], 4294967.297, "4294967296 steps: a channel's sample index is its messages' sequence number, 32-bit in MCAP"),
    ([], 1e306, "duration = 1e+306 s is more than a log can hold"),  # duration × rate is inf: compared, not rounded
    (["internal_rate_hz=1000000000", "accelerometer.rate_hz=1000", "wheel_state.rate_hz=1000"], 5.0,
     "at most 4.294967296 s at internal_rate_hz = 1000000000"),
    (["camera.latency=1e300"], None, "camera.latency + camera.latency_jitter = 1e+300 s is more than a log's times"),
    (["camera.latency=9.2233e9"], 1e5, "steps: the log times, the camera's latency included, are int64 nanoseconds"),
])
def test_a_duration_no_log_can_hold_is_refused_in_one_line(overrides, duration, expected):
    """More steps than a channel's 32-bit MCAP sequence number counts, or log times past int64 nanoseconds: a
    ConfigError naming the option, found when the scenario is read (`ridelog record rough-road --duration 1e12`
    was a MemoryError after allocating; 4294967.297 s would have failed after 49 days, in struct.pack)."""
    with pytest.raises(ConfigError) as info:
        load_scenario("rough-road", overrides, duration=duration)
    message = str(info.value)
    assert expected in message and "\n" not in message
    assert message.startswith(f"--set {overrides[0]}" if overrides else f"--duration {duration:.10g}: "), message


def test_the_longest_log_is_accepted():
    assert load_scenario("rough-road", duration=4294967.296).steps == 2**32  # validated only, not recorded

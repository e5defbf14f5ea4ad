"""A user's own estimator, in its own package, found by entry point or named as module:Class,
runs in `ridelog replay` and in a study without touching ridelog (docs/plugins.md)."""

from __future__ import annotations

import dataclasses
import os
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from ridelog.errors import ConfigError
from ridelog.estimator.config import load_settings, settings_path_for
from ridelog.estimator.registry import make_estimator, settings_table
from ridelog.replay.engine import replay_log
from ridelog.replay.results.table import results_frame

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def plugin_dir(tmp_path_factory) -> Path:
    """The example plug-in as an installed distribution would look on sys.path (with entry points)."""
    d = tmp_path_factory.mktemp("plugin")
    shutil.copytree(ROOT / "examples/plugin/ridelog_example_plugin", d / "ridelog_example_plugin")
    info = d / "ridelog_example_plugin-0.1.0.dist-info"
    info.mkdir()
    (info / "METADATA").write_text("Metadata-Version: 2.1\nName: ridelog-example-plugin\nVersion: 0.1.0\n")
    (info / "entry_points.txt").write_text("[ridelog.estimators]\nkinetic-ekf = ridelog_example_plugin:KineticEKF\n")
    return d


def _run(args, plugin_dir):
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(plugin_dir), str(ROOT)])}
    return subprocess.run([sys.executable, "-m", "ridelog.cli", *args], capture_output=True, text=True, cwd=ROOT, env=env)


@pytest.mark.slow
def test_plugin_by_entry_point_in_replay(plugin_dir, rough_log, tmp_path):
    res = _run(["replay", str(rough_log), "--estimator", "kinetic-ekf", "--estimator", "kinetic",
                "-o", str(tmp_path / "r.csv"), "--no-progress"], plugin_dir)
    assert res.returncode == 0, res.stderr
    assert "kinetic-ekf" in res.stdout and "steady" in res.stdout


@pytest.mark.slow
def test_plugin_by_module_class_in_a_study(plugin_dir):
    res = _run(["study", "montecarlo", "rough-road", "--runs", "2", "--no-cache", "--no-progress",
                "--estimator", "ridelog_example_plugin:KineticEKF", "--estimator", "kinetic"], plugin_dir)
    assert res.returncode == 0, res.stderr
    assert "kinetic-ekf" in res.stdout


def test_plugin_equals_the_one_iteration_iekf(plugin_dir, rough_log, monkeypatch):
    monkeypatch.syspath_prepend(str(plugin_dir))
    settings = load_settings(settings_path_for("rough-road"))
    one = dataclasses.replace(settings, kinetic=dataclasses.replace(settings.kinetic, max_iterations=1))
    plugin = make_estimator("ridelog_example_plugin:KineticEKF", one)
    ours = make_estimator("kinetic", one)
    df = results_frame(replay_log(rough_log, [plugin, ours], one, progress=False).rows)
    a, b = df[df["estimator"] == "kinetic-ekf"], df[df["estimator"] == "kinetic"]
    for s in ("x_c", "x_c_dot", "theta", "theta_dot", "v"):
        np.testing.assert_allclose(a[s].to_numpy(), b[s].to_numpy(), rtol=1e-9, atol=1e-12)


def test_bad_plugin_names_are_clear_errors():
    settings = load_settings(settings_path_for("rough-road"))
    with pytest.raises(ConfigError, match="unknown estimator 'nope'"):
        make_estimator("nope", settings)
    with pytest.raises(ConfigError, match="cannot import no_such_module"):
        make_estimator("no_such_module:Thing", settings)
    with pytest.raises(ConfigError, match="has no Missing"):
        make_estimator("ridelog.estimator.camera.iekf:Missing", settings)
    with pytest.raises(ConfigError, match="collections.OrderedDict is not a ridelog Estimator class"):
        make_estimator("collections:OrderedDict", settings)


THREE_LINES = """from ridelog.estimator import KinematicIEKF, KineticIEKF
class MyKinetic(KineticIEKF):
    name = "my-kinetic"
class MyKinematic(KinematicIEKF):
    name = "my-kinematic"
"""


def test_a_subclass_of_a_built_in_is_built_as_its_parent(tmp_path, monkeypatch):
    (tmp_path / "my_estimators.py").write_text(THREE_LINES)
    monkeypatch.syspath_prepend(str(tmp_path))
    settings = load_settings(settings_path_for("rough-road"))
    kinetic, kinematic = make_estimator("my_estimators:MyKinetic", settings), make_estimator("my_estimators:MyKinematic", settings)
    assert (kinetic.name, kinetic.config) == ("my-kinetic", settings.kinetic)
    assert (kinematic.name, kinematic.config) == ("my-kinematic", settings.kinematic)
    from ridelog.estimator import KineticSmoother, KineticUKF

    assert settings_table(KineticUKF) == settings_table(KineticSmoother) == "kinetic"


@pytest.mark.slow
def test_a_subclass_named_as_module_class_runs_in_replay(tmp_path, rough_log):
    (tmp_path / "my_estimators.py").write_text(THREE_LINES)
    out = tmp_path / "r.csv"
    res = _run(["replay", str(rough_log), "--estimator", "my_estimators:MyKinetic", "--estimator", "kinetic",
                "-o", str(out), "--no-progress"], tmp_path)
    assert res.returncode == 0, res.stderr
    assert "through my-kinetic, kinetic" in res.stdout
    df = pd.read_csv(out)
    a, b = df[df["estimator"] == "my-kinetic"], df[df["estimator"] == "kinetic"]
    for s in ("x_c", "x_c_dot", "theta", "theta_dot", "v"):
        np.testing.assert_array_equal(a[s].to_numpy(), b[s].to_numpy())


@pytest.mark.parametrize("command", [["replay", "LOG"], ["study", "montecarlo", "rough-road", "--runs", "1", "--no-cache"]])
@pytest.mark.slow
def test_a_module_attribute_that_is_not_an_estimator_is_one_line(command, rough_log, tmp_path):
    args = [str(rough_log) if a == "LOG" else a for a in command]
    res = _run([*args, "--estimator", "os:path"], tmp_path)
    assert res.returncode == 2 and "Traceback" not in res.stderr
    lines = res.stderr.strip().splitlines()
    assert lines == ["ridelog: error: estimator 'os:path': os.path is not a ridelog Estimator class (subclass ridelog.Estimator)"]

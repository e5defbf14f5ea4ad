"""The studies' run cache (studies/runs.py) is keyed by the code of every estimator class in a run: a
plug-in edited between two studies gives new numbers, the same code reads the cached runs."""

from __future__ import annotations

import importlib
import sys

import pandas as pd

import ridelog
from ridelog.studies.runs import RunSpec, default_settings_path

PLUGIN = """import dataclasses

from ridelog.estimator import KineticIEKF

PIXEL_SIGMA = {sigma}


class Tuned(KineticIEKF):
    name = "tuned"

    def __init__(self, config):
        super().__init__(dataclasses.replace(config, pixel_sigma=PIXEL_SIGMA))
"""


def _study(cache):
    options = ridelog.studies.StudyOptions(cache=cache)
    return ridelog.studies.montecarlo_study("rough-road", 2, ("tuned_plugin:Tuned",), options=options,
                                            overrides=("duration=1.5",)).steady


def test_editing_a_plugin_invalidates_its_cached_runs(tmp_path, monkeypatch):
    monkeypatch.syspath_prepend(str(tmp_path))
    monkeypatch.setattr(sys, "dont_write_bytecode", True)
    monkeypatch.delitem(sys.modules, "tuned_plugin", raising=False)
    module = tmp_path / "tuned_plugin.py"
    module.write_text(PLUGIN.format(sigma="0.58"))
    cache = tmp_path / "cache"
    spec = RunSpec(scenario="rough-road", seed=1, estimators=("tuned_plugin:Tuned",), settings_path=default_settings_path("rough-road"))
    first, key = _study(cache), spec.key()
    runs = {p: p.stat().st_mtime_ns for p in cache.glob("*.parquet")}
    assert len(runs) == 2
    pd.testing.assert_frame_equal(_study(cache), first, check_exact=True)  # the same code: read from the cache
    assert {p: p.stat().st_mtime_ns for p in cache.glob("*.parquet")} == runs

    module.write_text(PLUGIN.format(sigma="2.5"))
    importlib.reload(sys.modules["tuned_plugin"])
    edited = _study(cache)
    assert (edited["x_c"] != first["x_c"]).all(), (first, edited)
    assert len(list(cache.glob("*.parquet"))) == 4 and spec.key() != key
    monkeypatch.delitem(sys.modules, "tuned_plugin")

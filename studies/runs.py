"""One run of a study: record a scenario with a seed, replay it, return the results table.

A run is a pure function of its `RunSpec`, so it can execute in any process (a local pool or a Dask
worker) and its result can be cached on disk, keyed by the spec and the code version.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import tempfile
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path

import pandas as pd

import ridelog
from ridelog.estimator.config import EstimatorSettings, load_settings
from ridelog.estimator.registry import make_estimator
from ridelog.paths import DATA_DIR
from ridelog.recorder.recorder import record
from ridelog.recorder.scenario import load_scenario, resolve_scenario_path
from ridelog.replay.engine import replay_log
from ridelog.replay.results import results_frame

ROOT = Path(__file__).resolve().parents[1]
SOURCE_PACKAGES = ("vehicle", "recorder", "replay", "estimator", "logformat", "studies", "ridelog")


@dataclass(frozen=True)
class Variant:
    """An estimator (default the kinetic filter) with its vehicle parameters scaled:
    `scales` = ((name, factor), ...)."""

    label: str
    scales: tuple[tuple[str, float], ...]
    estimator: str = "kinetic"


@dataclass(frozen=True)
class RunSpec:
    scenario: str  # built-in name or TOML path
    seed: int
    estimators: tuple[str, ...]
    settings_path: str
    overrides: tuple[str, ...] = ()
    wheel_input: str | None = None
    variants: tuple[Variant, ...] = ()
    frame_time: str = "exposure"  # or "arrival": ignore camera latency
    keep_dir: str | None = None  # keep the recorded log here

    def key(self) -> str:
        """Cache key: everything that determines the result, and the code and data versions."""
        scenario_text = resolve_scenario_path(self.scenario).read_text(encoding="utf-8")
        payload = {
            "spec": dataclasses.asdict(dataclasses.replace(self, keep_dir=None)),
            "scenario_text": scenario_text,
            "settings_text": Path(self.settings_path).read_text(encoding="utf-8"),
            "code": code_version(),
        }
        return hashlib.sha256(json.dumps(payload, sort_keys=True, default=str).encode()).hexdigest()[:24]


@lru_cache(maxsize=1)
def code_version() -> str:
    """Hash of ridelog's source files (a changed line invalidates cached runs)."""
    h = hashlib.sha256(ridelog.__version__.encode())
    for package in SOURCE_PACKAGES:
        for path in sorted((ROOT / package).rglob("*.py")):
            h.update(path.read_bytes())
    return h.hexdigest()[:16]


def settings_for(spec: RunSpec) -> EstimatorSettings:
    settings = load_settings(spec.settings_path)
    if spec.wheel_input:
        settings = dataclasses.replace(
            settings, wheel_motion=dataclasses.replace(settings.wheel_motion, source=spec.wheel_input)
        )
    if spec.frame_time != settings.replay.frame_time:
        settings = dataclasses.replace(settings, replay=dataclasses.replace(settings.replay, frame_time=spec.frame_time))
    return settings


def make_estimators(spec: RunSpec, settings: EstimatorSettings) -> list:
    estimators = [make_estimator(name, settings) for name in spec.estimators]
    for variant in spec.variants:
        vehicle = settings.kinetic.vehicle.scaled(**dict(variant.scales))
        scaled = dataclasses.replace(settings, kinetic=dataclasses.replace(settings.kinetic, vehicle=vehicle))
        estimator = make_estimator(variant.estimator, scaled)
        estimator.name = f"{variant.estimator} {variant.label}"
        estimators.append(estimator)
    return estimators


def run_one(spec: RunSpec) -> pd.DataFrame:
    """Record the scenario with the spec's seed, replay it, return the per-frame results."""
    scenario = load_scenario(spec.scenario, list(spec.overrides), seed=spec.seed)
    settings = settings_for(spec)
    with tempfile.TemporaryDirectory() as tmp:
        directory = Path(spec.keep_dir) if spec.keep_dir else Path(tmp)
        directory.mkdir(parents=True, exist_ok=True)
        tag = hashlib.sha256(repr(spec.overrides).encode()).hexdigest()[:8] if spec.overrides else "nominal"
        log = directory / f"{scenario.name}-seed{spec.seed}-{tag}.mcap"
        if not log.exists():
            record(scenario, log, progress=False)
        outcome = replay_log(log, make_estimators(spec, settings), settings, progress=False)
    df = results_frame(outcome.rows)
    df.insert(0, "seed", spec.seed)
    return df


def cached_run(spec: RunSpec, cache_dir: str | None) -> pd.DataFrame:
    """run_one through an on-disk cache (Parquet per run)."""
    if cache_dir is None:
        return run_one(spec)
    path = Path(cache_dir) / f"{spec.key()}.parquet"
    if path.exists():
        return pd.read_parquet(path)
    df = run_one(spec)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + f".{spec.seed}.part")
    df.to_parquet(tmp, index=False)
    tmp.replace(path)
    return df


def default_settings_path(scenario: str) -> str:
    from ridelog.estimator.config import settings_path_for

    name = load_scenario(scenario).name
    return str(settings_path_for(name))


__all__ = ["DATA_DIR", "RunSpec", "Variant", "cached_run", "code_version", "default_settings_path", "run_one"]

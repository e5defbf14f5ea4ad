"""One run of a study: record a scenario with a seed, replay it, return the results table.

A run is a pure function of its `RunSpec`, so it can execute in any process (a local pool or a Dask
worker) and its result can be cached on disk, keyed by the spec, the scenario and settings files, ridelog's
source and the code of every estimator class in the run (a plug-in's module, docs/plugins.md).
"""

from __future__ import annotations

import dataclasses
import hashlib
import importlib
import importlib.util
import inspect
import json
import sys
import tempfile
from collections.abc import Iterable
from dataclasses import dataclass
from functools import lru_cache
from importlib.metadata import Distribution, distribution, packages_distributions
from pathlib import Path

import pandas as pd

import ridelog
from ridelog.errors import ConfigError
from ridelog.estimator.config import EstimatorSettings, load_settings
from ridelog.estimator.registry import make_estimator, resolve
from ridelog.paths import DATA_DIR, RUN_CACHE_DIR
from ridelog.recorder.recorder import record
from ridelog.recorder.scenario import load_scenario, resolve_scenario_path
from ridelog.replay.engine import replay_log
from ridelog.replay.results.table import results_frame

#: ridelog's packages whose source is part of every cache key.
SOURCE_PACKAGES = tuple(f"ridelog.{p}" for p in ("vehicle", "recorder", "replay", "estimator", "logformat", "studies")) + ("ridelog",)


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

    def estimator_names(self) -> tuple[str, ...]:
        """Every estimator the run builds, its variants' included."""
        return tuple(dict.fromkeys((*self.estimators, *(v.estimator for v in self.variants))))

    def key(self) -> str:
        """Cache key: everything that determines the result, and the code and data versions."""
        scenario_text = resolve_scenario_path(self.scenario).read_text(encoding="utf-8")
        payload = {
            "spec": dataclasses.asdict(dataclasses.replace(self, keep_dir=None)),
            "scenario_text": scenario_text,
            "settings_text": Path(self.settings_path).read_text(encoding="utf-8"),
            "code": code_version(),
            "estimator_code": estimator_code(self.estimator_names()),
        }
        return hashlib.sha256(json.dumps(payload, sort_keys=True, default=str).encode()).hexdigest()[:24]


@lru_cache(maxsize=1)
def code_version() -> str:
    """Hash of ridelog's source files (a changed line invalidates cached runs)."""
    h = hashlib.sha256(ridelog.__version__.encode())
    for package in SOURCE_PACKAGES:
        for location in importlib.util.find_spec(package).submodule_search_locations:
            for path in sorted(Path(location).rglob("*.py")):
                h.update(path.read_bytes())
    return h.hexdigest()[:16]


def estimator_code(names: Iterable[str]) -> str:
    """Hash of the code of the named estimator classes beyond ridelog's own (`code_version`): the
    source of every module outside ridelog and the standard library that defines the class or one of
    its bases, with the version and RECORD of the installed distribution it belongs to, if any."""
    h = hashlib.sha256()
    for name in names:
        cls = resolve(name)
        h.update(f"{name}={cls.__module__}:{cls.__qualname__}".encode())
        for module_name in sorted({c.__module__ for c in cls.__mro__ if _outside_ridelog(c.__module__)}):
            h.update(module_code(module_name))
    return h.hexdigest()[:16]


def _outside_ridelog(module_name: str) -> bool:
    top = module_name.partition(".")[0]
    return top != "ridelog" and top not in sys.stdlib_module_names and top != "builtins"


def module_code(module_name: str) -> bytes:
    """A module's source (or compiled file) and its distribution's version and RECORD."""
    module = importlib.import_module(module_name)
    parts = [module_name.encode()]
    path = inspect.getsourcefile(module) or getattr(module, "__file__", None)
    if path and Path(path).is_file():
        parts.append(Path(path).read_bytes())
    dist = _distribution_of(module_name)
    if dist is not None:
        parts += [f"{dist.metadata['Name']} {dist.version}".encode(), (dist.read_text("RECORD") or "").encode()]
    return b"\0".join(parts)


def _distribution_of(module_name: str) -> Distribution | None:
    names = _top_level_distributions().get(module_name.partition(".")[0])
    return distribution(names[0]) if names else None


@lru_cache(maxsize=1)
def _top_level_distributions() -> dict[str, list[str]]:
    return packages_distributions()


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
        scales = dict(variant.scales)  # the vehicle of the kinetic filters' tables alike
        scaled = dataclasses.replace(
            settings, kinetic=dataclasses.replace(settings.kinetic, vehicle=settings.kinetic.vehicle.scaled(**scales)),
            kinetic_full=dataclasses.replace(settings.kinetic_full, vehicle=settings.kinetic_full.vehicle.scaled(**scales)))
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


def settings_file(settings: str | Path | None, scenario: str) -> str:
    """The settings file of a study: the one given, else the scenario's (data/estimators/<scenario>.toml)."""
    if settings is None:
        return default_settings_path(scenario)
    if not Path(settings).is_file():
        raise ConfigError(f"{settings}: estimator settings file not found")
    return str(settings)


def check_counts(runs: int, jobs: int) -> None:
    """At least one run, and one job."""
    if runs < 1:
        raise ConfigError(f"runs must be at least 1 (got {runs})")
    if jobs < 1:
        raise ConfigError(f"jobs must be at least 1 (got {jobs})")


def estimator_names(estimators: str | Iterable[str]) -> tuple[str, ...]:
    """Estimator names, in order, each known and given once (a clear error now rather than in every worker)."""
    names = tuple([estimators] if isinstance(estimators, str) else estimators)
    for k, name in enumerate(names):
        if name in names[:k]:
            raise ConfigError(f"estimator {name!r} given twice")
        resolve(name)
    return names


__all__ = ["DATA_DIR", "RUN_CACHE_DIR", "RunSpec", "Variant", "cached_run", "check_counts", "code_version",
           "default_settings_path", "estimator_code", "estimator_names", "run_one", "settings_file"]

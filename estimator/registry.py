"""Estimators by name: the built-in ones, plug-ins found through the `ridelog.estimators` entry
point group, or any class named as `module:Class` (docs/plugins.md).

How a class is built from the settings, one rule for built-ins and plug-ins alike: with its
`from_settings(settings)` classmethod, its own or inherited. The base class's builds it from the
settings table the class declares (`Estimator.settings_table`, inherited), or with no arguments. So a
subclass of a built-in is built as its parent is: `class MyKinetic(KineticIEKF): name = "my-kinetic"`
takes `[kinetic]`.
"""

from __future__ import annotations

import importlib
from collections.abc import Iterator, Mapping
from importlib.metadata import entry_points
from typing import TYPE_CHECKING

from ridelog.errors import ConfigError

if TYPE_CHECKING:  # imported where used: an unknown name is reported before the estimators' imports
    from ridelog.estimator.base import Estimator
    from ridelog.estimator.config import EstimatorSettings


class _BuiltIns(Mapping):
    """The built-in classes by name, each module imported when its class is first looked up: a replay
    imports the modules of the estimators it runs, not those of the others (scipy.optimize, scipy.signal)."""

    def __init__(self, where: dict[str, str]) -> None:
        self._where = where  # name -> "module:Class"

    def __getitem__(self, name: str) -> type[Estimator]:
        module, _, cls = self._where[name].partition(":")
        return getattr(importlib.import_module(f"ridelog.estimator.{module}"), cls)

    def __iter__(self) -> Iterator[str]:
        return iter(self._where)

    def __len__(self) -> int:
        return len(self._where)


ESTIMATORS: Mapping[str, type[Estimator]] = _BuiltIns({
    "kinetic": "camera.iekf:KineticIEKF",
    "kinematic": "camera.iekf:KinematicIEKF",
    "direct": "camera.iekf:DirectIntegration",
    "kinetic-ukf": "camera.ukf:KineticUKF",
    "kinetic-smoother": "camera.smoother:KineticSmoother",
    "kinetic-adaptive": "calibration.adaptive:KineticAdaptive",
    "kinetic-full": "full.kinetic_full:KineticFull",
    "kinetic-full-adaptive": "calibration.full_adaptive:KineticFullAdaptive",
})
DEFAULT_ESTIMATORS = ("kinetic", "kinematic", "direct")
ENTRY_POINT_GROUP = "ridelog.estimators"


def plugin_names() -> list[str]:
    """Names of the estimators installed as plug-ins (entry points)."""
    return sorted(ep.name for ep in entry_points(group=ENTRY_POINT_GROUP))


def resolve(name: str) -> type[Estimator]:
    """The estimator class for a name: built-in, entry point, or 'module:Class'."""
    if name in ESTIMATORS:
        return ESTIMATORS[name]
    for ep in entry_points(group=ENTRY_POINT_GROUP):
        if ep.name == name:
            try:
                cls = ep.load()
            except Exception as exc:  # noqa: BLE001 - a broken plug-in is the user's error to see
                raise ConfigError(f"estimator plug-in '{name}' ({ep.value}) failed to load: {exc}") from None
            return _estimator_class(name, cls, ep.value.replace(":", "."))
    if ":" in name:
        module_name, _, class_name = name.partition(":")
        try:
            module = importlib.import_module(module_name)
        except ImportError as exc:
            raise ConfigError(f"estimator '{name}': cannot import {module_name}: {exc}") from None
        cls = getattr(module, class_name, None)
        if cls is None:
            raise ConfigError(f"estimator '{name}': {module_name} has no {class_name}")
        return _estimator_class(name, cls, f"{module_name}.{class_name}")
    known = ", ".join([*ESTIMATORS, *plugin_names()])
    raise ConfigError(f"unknown estimator '{name}' (known: {known}; or module:Class)")


def _estimator_class(name: str, cls: object, where: str) -> type[Estimator]:
    from ridelog.estimator.base import Estimator

    if not (isinstance(cls, type) and issubclass(cls, Estimator)):
        raise ConfigError(f"estimator '{name}': {where} is not a ridelog Estimator class (subclass ridelog.Estimator)")
    return cls


def settings_table(cls: type) -> str | None:
    """The settings table the class declares or inherits (`Estimator.settings_table`), if any."""
    return getattr(cls, "settings_table", None)


def build_estimator(cls: type[Estimator], settings: EstimatorSettings) -> Estimator:
    """An instance of the class configured from the settings, by the rule of this module's docstring."""
    from ridelog.estimator.base import Estimator

    estimator = cls.from_settings(settings) if hasattr(cls, "from_settings") else cls()
    if not isinstance(estimator, Estimator):
        raise ConfigError(f"estimator {cls.__module__}.{cls.__qualname__} is not a ridelog Estimator (subclass ridelog.Estimator)")
    return estimator


def make_estimator(name: str, settings: EstimatorSettings) -> Estimator:
    """The estimator of that name, configured from the settings."""
    return build_estimator(resolve(name), settings)

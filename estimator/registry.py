"""Estimators by name: the built-in ones, plug-ins found through the `ridelog.estimators` entry
point group, or any class named as `module:Class` (docs/plugins.md)."""

from __future__ import annotations

import importlib
from importlib.metadata import entry_points

from ridelog.errors import ConfigError
from ridelog.estimator.adaptive import KineticAdaptive
from ridelog.estimator.base import Estimator
from ridelog.estimator.config import EstimatorSettings
from ridelog.estimator.iekf import DirectIntegration, KinematicIEKF, KineticIEKF
from ridelog.estimator.smoother import KineticSmoother
from ridelog.estimator.ukf import KineticUKF

ESTIMATORS: dict[str, type] = {
    "kinetic": KineticIEKF,
    "kinematic": KinematicIEKF,
    "direct": DirectIntegration,
    "kinetic-ukf": KineticUKF,
    "kinetic-smoother": KineticSmoother,
    "kinetic-adaptive": KineticAdaptive,
}
#: Which table of the settings file configures each built-in estimator.
SETTINGS_TABLE = {"kinetic": "kinetic", "kinematic": "kinematic", "direct": "direct", "kinetic-ukf": "kinetic",
                  "kinetic-smoother": "kinetic", "kinetic-adaptive": "kinetic"}
DEFAULT_ESTIMATORS = ("kinetic", "kinematic", "direct")
ENTRY_POINT_GROUP = "ridelog.estimators"


def plugin_names() -> list[str]:
    """Names of the estimators installed as plug-ins (entry points)."""
    return sorted(ep.name for ep in entry_points(group=ENTRY_POINT_GROUP))


def resolve(name: str) -> type:
    """The estimator class for a name: built-in, entry point, or 'module:Class'."""
    if name in ESTIMATORS:
        return ESTIMATORS[name]
    for ep in entry_points(group=ENTRY_POINT_GROUP):
        if ep.name == name:
            try:
                return ep.load()
            except Exception as exc:  # noqa: BLE001 - a broken plug-in is the user's error to see
                raise ConfigError(f"estimator plug-in '{name}' ({ep.value}) failed to load: {exc}") from None
    if ":" in name:
        module_name, _, class_name = name.partition(":")
        try:
            module = importlib.import_module(module_name)
        except ImportError as exc:
            raise ConfigError(f"estimator '{name}': cannot import {module_name}: {exc}") from None
        cls = getattr(module, class_name, None)
        if cls is None:
            raise ConfigError(f"estimator '{name}': {module_name} has no {class_name}")
        return cls
    known = ", ".join([*ESTIMATORS, *plugin_names()])
    raise ConfigError(f"unknown estimator '{name}' (known: {known}; or module:Class)")


def make_estimator(name: str, settings: EstimatorSettings) -> Estimator:
    """An estimator configured from the settings.

    Built-in estimators take their table of the settings (`kinetic-ukf` shares `kinetic`'s), or, if they have
    it, build themselves with `Class.from_settings(settings)` (`kinetic-adaptive`: `[kinetic]` and
    `[calibration]`). A plug-in class is built with `Class.from_settings(settings)` if it has that
    classmethod, else with `Class()`.
    """
    cls = resolve(name)
    if name in ESTIMATORS:
        if hasattr(cls, "from_settings"):
            return cls.from_settings(settings)
        return cls(getattr(settings, SETTINGS_TABLE[name]))
    estimator = cls.from_settings(settings) if hasattr(cls, "from_settings") else cls()
    if not isinstance(estimator, Estimator):
        raise ConfigError(f"estimator '{name}' is not a ridelog Estimator (subclass estimator.base.Estimator)")
    return estimator

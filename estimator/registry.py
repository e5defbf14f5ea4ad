"""Estimators by name, as used on the command line and in the settings files."""

from __future__ import annotations

from estimator.base import Estimator
from estimator.config import EstimatorSettings
from estimator.iekf import DirectIntegration, KinematicIEKF, KineticIEKF
from ridelog.errors import ConfigError

ESTIMATORS: dict[str, type] = {
    "kinetic": KineticIEKF,
    "kinematic": KinematicIEKF,
    "direct": DirectIntegration,
}
DEFAULT_ESTIMATORS = ("kinetic", "kinematic", "direct")


def make_estimator(name: str, settings: EstimatorSettings) -> Estimator:
    """An estimator configured from its table in the settings."""
    if name not in ESTIMATORS:
        raise ConfigError(f"unknown estimator '{name}' (known: {', '.join(ESTIMATORS)})")
    return ESTIMATORS[name](getattr(settings, name))

"""Estimators of the body state x = (x_c, ẋ_c, θ, θ̇, v), eq (20), behind one small interface.

An estimator never touches MCAP: the replay engine (replay/) gives it the landmark map and camera
model, batches of wheel motion x_w (eq 22), or of the raw wheel accelerations for an estimator that
declares `wheel_input = "accelerations"` (`kinetic-full`), and camera frames, in time order. The
interface and every built-in class are attributes of this package, loaded on first use (the filters
compile with numba).
"""

from __future__ import annotations

import importlib
from typing import Any

#: Public names and the module each comes from.
_EXPORTS = {
    "Estimator": "base", "CameraModel": "base", "FrameReport": "base", "LandmarkMap": "base", "Observation": "base",
    "KineticIEKF": "camera.iekf", "KinematicIEKF": "camera.iekf", "DirectIntegration": "camera.iekf",
    "KineticUKF": "camera.ukf", "KineticSmoother": "camera.smoother", "KineticAdaptive": "calibration.adaptive",
    "KineticFull": "full.kinetic_full", "FullFrameReport": "full.kinetic_full", "KineticFullAdaptive": "calibration.full_adaptive",
    "EstimatorSettings": "config", "FilterConfig": "config", "KineticFullConfig": "full.config", "load_settings": "config",
    "make_estimator": "registry", "resolve": "registry",
}

__all__ = list(_EXPORTS)


def __getattr__(name: str) -> Any:
    if name in _EXPORTS:
        value = getattr(importlib.import_module(f"{__name__}.{_EXPORTS[name]}"), name)
        globals()[name] = value
        return value
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


def __dir__() -> list[str]:
    return sorted({*globals(), *_EXPORTS})

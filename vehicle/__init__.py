"""Shared physics of the two-wheel (half-car) vehicle of Yao & Chellappa (1994), Section 2.

Both the recorder (which simulates the world) and the estimators (which carry a model of it)
import from here, so neither reaches into the other.
"""

from ridelog.vehicle.camera import CameraGeometry, project_landmarks
from ridelog.vehicle.discretize import foh_discretize
from ridelog.vehicle.halfcar import HalfCarModel
from ridelog.vehicle.modal import Mode, modal_analysis
from ridelog.vehicle.parameters import VehicleParameters

__all__ = [
    "CameraGeometry",
    "HalfCarModel",
    "Mode",
    "VehicleParameters",
    "foh_discretize",
    "modal_analysis",
    "project_landmarks",
]

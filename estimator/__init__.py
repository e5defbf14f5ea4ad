"""Estimators of the body state x = (x_c, ẋ_c, θ, θ̇, v), eq (20), behind one small interface.

An estimator never touches MCAP: the replay engine (replay/) gives it the landmark map and camera
model, batches of wheel motion x_w (eq 22) and camera frames, in time order.
"""

from ridelog.estimator.base import CameraModel, Estimator, FrameReport, LandmarkMap, Observation

__all__ = ["CameraModel", "Estimator", "FrameReport", "LandmarkMap", "Observation"]

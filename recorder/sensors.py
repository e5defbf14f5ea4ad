"""Sensor models: wheel accelerometers, the paper's noisy wheel states, the camera (28)."""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np

from ridelog.vehicle.camera import CameraGeometry, project_landmarks


def accelerometer_sigma(noise_density: float, rate_hz: float) -> float:
    """Standard deviation of one sample of white noise of the given density [unit/√Hz].

    Continuous-time white noise of density N sampled every Δt has σ = N / √Δt = N √rate, so that
    integrating it gives a velocity random walk of N √t whatever the rate (docs/sensors.md).
    """
    return noise_density * math.sqrt(rate_hz)


def accelerometer_samples(
    true_accel: np.ndarray, bias: float, sigma: float, rng: np.random.Generator
) -> np.ndarray:
    """True vertical acceleration + constant bias + white noise."""
    return true_accel + bias + sigma * rng.standard_normal(true_accel.shape)


def noisy_wheel_states(
    x_w: np.ndarray, variance_ratio: np.ndarray, rng: np.random.Generator
) -> np.ndarray:
    """The paper's wheel-motion errors (Section 4.1): uniform, with variance proportional to the
    true value, Var(e_i) = c_i |x_i|. A uniform error on [-b, b] has variance b²/3."""
    half_width = np.sqrt(3.0 * np.asarray(variance_ratio) * np.abs(x_w))
    return x_w + half_width * rng.uniform(-1.0, 1.0, size=x_w.shape)


class BodyPose(NamedTuple):
    """Where the body is at a frame: bounce x_c, pitch θ and the distance travelled z = v t (eq 26)."""

    x_c: float
    theta: float
    z: float


class Tracking(NamedTuple):
    """The landmark tracker's error: Gaussian, σ in pixels, then snapped to the pixel it falls in if `quantize`."""

    sigma_px: float
    quantize: bool


def camera_observations(
    landmarks: np.ndarray, pose: BodyPose, camera: CameraGeometry, h: float, tracking: Tracking, rng: np.random.Generator,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """One frame: (visible mask, X, Y) for every landmark (n, 3), eq (28).

    The tracker's error is Gaussian (σ in pixels); the reported position is then snapped to the
    pixel it falls in. Only landmarks in front of the camera and on the image plane are visible.
    Noise is drawn for every landmark, visible or not, so the random stream does not depend on
    what is in view.
    """
    X, Y, depth = (a[0] for a in project_landmarks(landmarks, pose.x_c, pose.theta, pose.z, camera, h))
    px, py = camera.pixel_pitch
    noise = rng.standard_normal((2, landmarks.shape[0])) * tracking.sigma_px
    X, Y = X + noise[0] * px, Y + noise[1] * py
    if tracking.quantize:
        X, Y = camera.quantize(X, Y)
    return camera.in_image(X, Y, depth), X, Y

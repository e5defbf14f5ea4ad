"""Camera: eq (28) at hand-computed poses, the paper's X_j(t0) form, culling, quantization."""

from __future__ import annotations

import math

import numpy as np
import pytest

from ridelog.recorder.sensors import BodyPose, Tracking, camera_observations
from ridelog.vehicle.camera import CameraGeometry, project_landmarks

CAM = CameraGeometry(focal_length=1.0, d0=0.6, l=1.35)
H = 2.0


def eq28(P, x_c, theta, t, v, f, h=2.0, d0=0.6, l=1.35):
    """Eq (28) typed in literally."""
    X0, Y0, Z0 = P
    den = math.sin(theta) * (X0 - (x_c + h)) + math.cos(theta) * (Z0 - v * t) - l
    X = f * (math.cos(theta) * (X0 - (x_c + h)) - math.sin(theta) * (Z0 - v * t) - d0) / den
    Y = f * Y0 / den
    return X, Y


def test_projection_at_rest_by_hand():
    # landmark 1 of Table 2 at t = 0, vehicle at rest: X = (-13.75 - 2 - 0.6) / (22.5 - 1.35)
    X, Y, depth = project_landmarks(np.array([[-13.75, -15.75, 22.5]]), 0.0, 0.0, 0.0, CAM, H)
    assert X[0, 0] == pytest.approx(-16.35 / 21.15, rel=1e-14)
    assert Y[0, 0] == pytest.approx(-15.75 / 21.15, rel=1e-14)
    assert depth[0, 0] == pytest.approx(21.15, rel=1e-14)


@pytest.mark.parametrize("pose", [(0.02, 0.01, 1.0), (-0.05, -0.03, 2.5), (0.1, 0.05, 0.3)])
def test_projection_equals_eq_28(pose):
    x_c, theta, t = pose
    v, f = 13.45, 0.18
    cam = CameraGeometry(focal_length=f)
    table2 = np.loadtxt("data/paper/table2_landmarks.csv", delimiter=",", skiprows=1)[:, 1:]
    X, Y, _ = project_landmarks(table2, x_c, theta, v * t, cam, H)
    for j, P in enumerate(table2):
        Xr, Yr = eq28(P, x_c, theta, t, v, f)
        assert X[0, j] == pytest.approx(Xr, rel=1e-12)
        assert Y[0, j] == pytest.approx(Yr, rel=1e-12)


def test_paper_initial_image_coordinates():
    """Section 4.1: X_j(t0) = (X0j - h - d0) / (Z0j - l), Y_j(t0) = Y0j / (Z0j - l) for f = 1."""
    table2 = np.loadtxt("data/paper/table2_landmarks.csv", delimiter=",", skiprows=1)[:, 1:]
    X, Y, _ = project_landmarks(table2, 0.0, 0.0, 0.0, CAM, H)
    np.testing.assert_allclose(X[0], (table2[:, 0] - H - 0.6) / (table2[:, 2] - 1.35), rtol=1e-14)
    np.testing.assert_allclose(Y[0], table2[:, 1] / (table2[:, 2] - 1.35), rtol=1e-14)


def test_culling_behind_and_outside():
    cam = CameraGeometry(focal_length=0.5)
    landmarks = np.array([
        [2.6, 0.0, 20.0],   # straight ahead: centre of the image
        [2.6, 0.0, -5.0],   # behind the camera
        [2.6, 30.0, 10.0],  # far to the side: Y = 0.5 * 30 / 8.65 > 1
        [2.6 + 17.0, 0.0, 10.0],  # X = 0.5 * 17 / 8.65 = 0.98: just inside
    ])
    visible, X, Y = camera_observations(landmarks, BodyPose(0.0, 0.0, 0.0), cam, H, Tracking(0.0, False), np.random.default_rng(0))
    assert visible.tolist() == [True, False, False, True]
    assert X[0] == pytest.approx(0.0, abs=1e-15) and X[3] == pytest.approx(0.5 * 17 / 8.65)


def test_quantization_to_pixel_centres():
    cam = CameraGeometry(focal_length=1.0)
    X, Y = cam.quantize(np.array([0.00049, 0.0011, -0.0001]), np.array([0.9999, -0.9999, 0.0]))
    np.testing.assert_allclose(X, [0.0005, 0.0015, -0.0005])
    np.testing.assert_allclose(Y, [0.9995, -0.9995, 0.0005])


def test_tracking_noise_statistics():
    cam = CameraGeometry(focal_length=0.6)
    landmark = np.array([[-10.0, 5.0, 20.0]])
    rng = np.random.default_rng(1)
    X0, Y0, _ = project_landmarks(landmark, 0.0, 0.0, 0.0, cam, H)
    samples = np.array([camera_observations(landmark, BodyPose(0.0, 0.0, 0.0), cam, H, Tracking(2.0, False), rng)[1:] for _ in range(4000)])
    err_px = (samples[:, 0, 0] - X0[0, 0]) / cam.pixel_pitch[0]
    assert err_px.std() == pytest.approx(2.0, rel=0.05)
    assert abs(err_px.mean()) < 4 * 2.0 / math.sqrt(4000)

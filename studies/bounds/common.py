"""What the studies' bounds share: the recorder's camera as they see it (eq 28 linearised at the truth,
`camera_information`), the covariance update of a measurement (`kalman_update`) and of a camera
frame's information (`information_update`), and the recorder's truth (`recorded_truth`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ridelog.estimator.base import CameraModel
from ridelog.recorder.recorder import RandomStreams
from ridelog.recorder.scenario import Scenario
from ridelog.recorder.simulation import simulate

# -- the camera ---------------------------------------------------------------------------------


def camera_information(
    true_states: np.ndarray, t: float, landmarks: np.ndarray, camera, r_xy: np.ndarray
) -> np.ndarray:
    """E[Hᵀ R⁻¹ H] over runs at one frame: true_states (runs, 5), landmarks in view only."""
    from ridelog.estimator.core.kernels import camera_measurement
    from ridelog.vehicle.camera import project_landmarks

    g = camera.geometry
    true_states = np.asarray(true_states, dtype=float)
    X, Y, depth = project_landmarks(landmarks, true_states[:, 0], true_states[:, 2], true_states[:, 4] * t,
                                    g, camera.cg_height)
    visible = g.in_image(X, Y, depth)  # (runs, landmarks)
    rows = np.ascontiguousarray(landmarks - np.array([camera.cg_height, 0.0, 0.0]), dtype=float)
    r_inv = np.tile(1.0 / np.asarray(r_xy, dtype=float), len(landmarks))
    h, H = np.empty(2 * len(landmarks)), np.empty((2 * len(landmarks), 5))
    info = np.zeros((5, 5))
    for x, seen in zip(true_states, visible):
        if seen.any():
            camera_measurement(np.ascontiguousarray(x), t, rows, g.focal_length, g.d0, g.l, h, H)
            weights = r_inv * np.repeat(seen, 2)  # R⁻¹ on the landmarks in view, 0 elsewhere
            info += H.T @ (weights[:, None] * H)
    return info / len(true_states)


def camera_variance(scenario: Scenario) -> np.ndarray:
    """(σ_X², σ_Y²) [image units²] of the recorder's camera: tracking σ² + 1/12 px² when quantised."""
    cam = scenario.camera
    px, py = cam.geometry.pixel_pitch
    var_px = cam.tracking_sigma_px**2 + (1.0 / 12.0 if cam.quantize else 0.0)
    return np.array([var_px * px**2, var_px * py**2])


def scenario_landmarks(scenario: Scenario) -> np.ndarray:
    """The true landmark positions (n, 3) of Table 2's kind, as the recorder projects them."""
    return np.array([row[1:] for row in scenario.landmarks.positions], dtype=float)


def scenario_camera(scenario: Scenario) -> CameraModel:
    """The recorder's camera, eqs (25)-(28), with the CG height h of eq (26)."""
    return CameraModel(scenario.camera.geometry, scenario.vehicle.h)


@dataclass(frozen=True, eq=False)
class CameraInformation:
    """The recorder's camera of a scenario as the bounds see it: `camera_information` with its true
    landmarks, its pixel variance (`camera_variance`) and its camera model."""

    landmarks: np.ndarray
    r_xy: np.ndarray
    camera: CameraModel

    @classmethod
    def of(cls, scenario: Scenario) -> CameraInformation:
        return cls(scenario_landmarks(scenario), camera_variance(scenario), scenario_camera(scenario))

    def __call__(self, true_states: np.ndarray, t: float) -> np.ndarray:
        """E[Hᵀ R⁻¹ H] (5, 5) at time t over the true body states (runs, 5)."""
        return camera_information(true_states, t, self.landmarks, self.camera, self.r_xy)


# -- the covariance updates ---------------------------------------------------------------------


def kalman_update(P: np.ndarray, H: np.ndarray, cols: slice | np.ndarray, R: np.ndarray) -> np.ndarray:
    """The covariance after a linear measurement of the components `cols` of the state (a slice or an
    index array) by the rows H with noise covariance R: P − P Hᵀ (H P Hᵀ + R)⁻¹ H P, symmetrised;
    O(n² rows), H reading only its columns."""
    PHt = P[:, cols] @ H.T
    S = H @ PHt[cols] + R
    P = P - PHt @ np.linalg.solve(S, PHt.T)
    return 0.5 * (P + P.T)


def information_update(P: np.ndarray, information: np.ndarray) -> np.ndarray:
    """(P⁻¹ + blockdiag(I, 0))⁻¹ without inverting P, for the information I of the first components (the
    camera's on the body state): I = L Lᵀ as the measurement Lᵀ with unit noise (`kalman_update`),
    O(n² rank); P itself when I is zero."""
    w, V = np.linalg.eigh(0.5 * (information + information.T))
    keep = w > w.max(initial=0.0) * 1e-15
    if not keep.any():
        return P
    L = V[:, keep] * np.sqrt(w[keep])  # (m, rank)
    return kalman_update(P, L.T, slice(0, information.shape[0]), np.eye(L.shape[1]))


def standard_deviations(cov: np.ndarray) -> np.ndarray:
    """√ of the diagonals of covariances (..., n, n), rounding's negative variances as zero."""
    return np.sqrt(np.clip(np.diagonal(cov, axis1=-2, axis2=-1), 0.0, None))


# -- the recorder's truth -----------------------------------------------------------------------


def recorded_truth(scenario: Scenario) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The recorder's true eight-state trajectory s (steps, 8) and road input x0 = (x01, x02) (steps, 2)
    over the log, and the front road from the first simulated step (the run-in's included): the same road,
    from the scenario's seed (`RandomStreams.road`), as in the recorded log."""
    road = RandomStreams.from_seed(scenario.seed).road
    blocks = list(simulate(scenario, road, 1000))
    s, x0 = np.vstack([b.state for b in blocks]), np.vstack([b.road for b in blocks])
    return s[-scenario.steps :], x0[-scenario.steps :], x0[:, 0]


def truth_of(scenario: Scenario) -> np.ndarray:
    """The recorder's true 8-state trajectory over the log (steps, 8) (`recorded_truth`)."""
    return recorded_truth(scenario)[0]


def body_states(truth: np.ndarray, speed: float) -> np.ndarray:
    """The body state (x_c, ẋ_c, θ, θ̇, v) (n, 5) of true eight-state rows (n, 8) at the constant speed."""
    return np.column_stack((truth[:, 4:8], np.full(len(truth), speed)))


__all__ = ["CameraInformation", "body_states", "camera_information", "camera_variance", "information_update",
           "kalman_update", "recorded_truth", "scenario_camera", "scenario_landmarks", "standard_deviations", "truth_of"]

"""The body-mounted camera of Section 3.2: rigid mount (25), body trajectory (26), eqs (27)-(28).

Axes follow the paper: X vertical (up), Y lateral, Z forward (the direction of travel). The camera
frame has the body frame's orientation and its origin at (d0, 0, l) in body coordinates. Image
coordinates are (X, Y) on an image plane at distance f, in the same length unit as f.
"""

from __future__ import annotations

import numpy as np
from pydantic import ConfigDict, Field
from pydantic.dataclasses import dataclass


@dataclass(frozen=True, config=ConfigDict(extra="forbid", allow_inf_nan=False))
class CameraGeometry:
    """Camera mount, focal length and image plane. Table 1 gives d0, l; Section 4.1 the image.

    The paper does not give f; see docs/camera.md for the value chosen per scenario and why.
    """

    focal_length: float = Field(gt=0.0, description="f of eq (28), image-plane units")
    d0: float = Field(0.6, description="camera offset along body X (vertical) [m], eq (25)")
    l: float = Field(1.35, description="camera offset along body Z (forward) [m], eq (25)")
    image_width: float = Field(2.0, gt=0.0, description="image plane extent along Y")
    image_height: float = Field(2.0, gt=0.0, description="image plane extent along X")
    columns: int = Field(2000, gt=0, description="pixels along Y")
    rows: int = Field(2000, gt=0, description="pixels along X")

    @property
    def pixel_pitch(self) -> tuple[float, float]:
        """(along X, along Y) size of one pixel in image-plane units."""
        return self.image_height / self.rows, self.image_width / self.columns

    def in_image(self, X: np.ndarray, Y: np.ndarray, depth: np.ndarray) -> np.ndarray:
        """True where a projection lies on the image plane and in front of the camera."""
        return (
            (depth > 0.0)
            & (np.abs(X) <= 0.5 * self.image_height)
            & (np.abs(Y) <= 0.5 * self.image_width)
        )

    def quantize(self, X: np.ndarray, Y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Snap image coordinates to the centre of the pixel they fall in."""
        px, py = self.pixel_pitch
        return (np.floor(X / px) + 0.5) * px, (np.floor(Y / py) + 0.5) * py


def camera_coordinates(
    landmarks: np.ndarray, x_c: np.ndarray, theta: np.ndarray, z: np.ndarray,
    camera: CameraGeometry, h: float,
) -> np.ndarray:
    """P_C of eq (27) for landmarks (n, 3) at body poses x_c, θ, z = vt (broadcast, shape (T,)).

    Returns (T, n, 3).
    """
    x_c, theta, z = (np.atleast_1d(np.asarray(a, dtype=float)) for a in (x_c, theta, z))
    c, s = np.cos(theta)[:, None], np.sin(theta)[:, None]
    dx = landmarks[None, :, 0] - (x_c[:, None] + h)
    dy = np.broadcast_to(landmarks[None, :, 1], dx.shape)
    dz = landmarks[None, :, 2] - z[:, None]
    # R(θ) of eq (2): rows (c, 0, -s), (0, 1, 0), (s, 0, c)
    return np.stack((c * dx - s * dz - camera.d0, dy, s * dx + c * dz - camera.l), axis=-1)


def project_landmarks(
    landmarks: np.ndarray, x_c: np.ndarray, theta: np.ndarray, z: np.ndarray,
    camera: CameraGeometry, h: float,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Image coordinates (X, Y) of eq (28) and depth P_C,z, each shaped (T, n)."""
    pc = camera_coordinates(landmarks, x_c, theta, z, camera, h)
    depth = pc[..., 2]
    f = camera.focal_length
    return f * pc[..., 0] / depth, f * pc[..., 1] / depth, depth

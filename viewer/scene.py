"""The 3-D scene and the camera's image plane: the landmarks, the body (the truth's and the kinetic
filter's) posed by x_c, θ and the distance z, the wheels, the road profile, and the observed and
predicted image points in pixels.

Paper axes: X up, Y right, Z forward (the world's `ViewCoordinates.URF`)."""

from __future__ import annotations

import numpy as np
import rerun as rr

from ridelog.estimator.base import CameraModel, LandmarkMap
from ridelog.viewer.fields import TRUTH_FIELDS
from ridelog.viewer.send import Sender
from ridelog.viewer.style import color

BODY_SIZE = (1.3, 1.7, 4.2)  # X (height), Y (width), Z (length) of the drawn body [m]
WHEEL_RADIUS = 0.32
#: The reported states drawn in the 3-D scene: the wheels' displacements and the road under the front tyre.
WHEEL_STATES, FRONT_ROAD = ("x1", "x2"), "road_front"


class Scene:
    """What one recording draws in space: `camera` for the image plane and the camera's height over the
    CG, W_A and W_B for the wheels (the CG to the front and rear axles)."""

    def __init__(self, send: Sender, camera: CameraModel, W_A: float, W_B: float) -> None:
        self.send, self.camera, self.W_A, self.W_B = send, camera, W_A, W_B

    def log_static(self, landmarks: LandmarkMap) -> None:
        """The landmarks (named on the image plane by their ids), the body boxes, the camera."""
        log = self.send.static
        # observed points carry their landmark id as a class id; this names them (integers, not strings,
        # per point: cheaper to log, labelled the same)
        log("/camera/image", rr.AnnotationContext([(int(i), str(i)) for i in landmarks.ids]))
        log("/world/landmarks", rr.Points3D(landmarks.positions, radii=[0.4], colors=[(250, 200, 60)],
                                            labels=[str(i) for i in landmarks.ids], show_labels=True))
        half = np.array(BODY_SIZE) / 2
        log("/world/truth/body", rr.Boxes3D(half_sizes=[half], colors=[(200, 200, 200)], fill_mode="solid"))
        log("/world/kinetic/body", rr.Boxes3D(half_sizes=[half], colors=[(*color("kinetic"), 90)], fill_mode="majorwireframe",
                                              radii=[0.02]))
        log("/world/truth/wheels", rr.Points3D.from_fields(radii=[WHEEL_RADIUS], colors=[(60, 60, 60)]))
        g = self.camera.geometry
        px, _ = g.pixel_pitch
        log("/world/truth/body/camera", rr.Transform3D(translation=[g.d0, 0.0, g.l]))
        log("/world/truth/body/camera", rr.Pinhole(
            focal_length=g.focal_length / px, width=g.columns, height=g.rows,
            camera_xyz=rr.ViewCoordinates.URF, image_plane_distance=0.3,
        ))

    def pose(self, path: str, times: rr.TimeColumn, x_c: np.ndarray, theta: np.ndarray, z: np.ndarray) -> None:
        """Body-to-world transforms: CG at (x_c + h, 0, z), rotated by θ about +Y (eqs 1-2, 26)."""
        h = self.camera.cg_height
        translation = np.column_stack((x_c + h, np.zeros_like(z), z))
        half = 0.5 * theta
        quaternion = np.column_stack((np.zeros_like(half), np.sin(half), np.zeros_like(half), np.cos(half)))
        self.send.transforms(path, times, translation, quaternion)

    def truth(self, times: rr.TimeColumn, fields: np.ndarray) -> None:
        """The truth's body and wheels from TruthState rows."""
        x_c, theta, z = (fields[:, TRUTH_FIELDS.index(f)] for f in ("x_c", "theta", "z"))
        self.pose("/world/truth/body", times, x_c, theta, z)
        n = len(z)
        wheels = np.empty((n, 2, 3))
        wheels[:, 0, 0] = fields[:, TRUTH_FIELDS.index("x1")] + WHEEL_RADIUS
        wheels[:, 1, 0] = fields[:, TRUTH_FIELDS.index("x2")] + WHEEL_RADIUS
        wheels[:, :, 1] = 0.0
        wheels[:, 0, 2] = z + self.W_A
        wheels[:, 1, 2] = z - self.W_B
        self.send.points("/world/truth/wheels", times, wheels.reshape(-1, 3), np.full(n, 2), None)

    def estimated_wheels(self, name: str, times: rr.TimeColumn, x1: np.ndarray, x2: np.ndarray, z: np.ndarray) -> None:
        """An estimator's wheels, at its estimated distance z, from its wheel displacements."""
        n = len(z)
        wheels = np.zeros((n, 2, 3))
        for j, (x, offset) in enumerate(zip((x1, x2), (self.W_A, -self.W_B))):
            wheels[:, j, 0] = x + WHEEL_RADIUS
            wheels[:, j, 2] = z + offset
        self.send.points(f"/world/{name}/wheels", times, wheels.reshape(-1, 3), np.full(n, 2), None)

    def road_strips(self, truth: list[np.ndarray], estimated: list[tuple[str, int, list[np.ndarray]]]) -> None:
        """The road profiles, static: the truth's under the front tyre (blocks of the front height and the
        front tyre's distance), and each estimator's (name, index, blocks of its road under the front
        tyre and z) beside it."""
        if truth:
            road = np.vstack(truth)
            strip = np.column_stack((road[:, 0], np.zeros(len(road)), road[:, 1] + self.W_A))
            self.send.static("/world/road", rr.LineStrips3D([strip], colors=[(150, 150, 150)], radii=[0.01]))
        for name, k, blocks in estimated:
            if blocks:  # the road under the front tyre as the estimator has it, beside the truth's
                road = np.vstack(blocks)
                strip = np.column_stack((road[:, 0], np.zeros(len(road)), road[:, 1]))
                self.send.static(f"/world/{name}/road", rr.LineStrips3D([strip], colors=[color(name, k)], radii=[0.01]))

    def pixels(self, xy: np.ndarray) -> np.ndarray:
        """Image-plane (X up, Y right) → pixel (column right, row down) coordinates."""
        g = self.camera.geometry
        xy = np.asarray(xy, dtype=float).reshape(-1, 2)
        u = (xy[:, 1] / g.image_width + 0.5) * g.columns
        v = (0.5 - xy[:, 0] / g.image_height) * g.rows
        return np.column_stack((u, v))

    def image_points(self, path: str, times: rr.TimeColumn, xy: np.ndarray, lengths: np.ndarray,
                     class_ids: np.ndarray | None = None) -> None:
        """Image-plane points as pixels, lengths[i] of them at times[i]."""
        self.send.points(path, times, self.pixels(xy), lengths, class_ids)

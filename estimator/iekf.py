"""The camera-aided filters: the paper's kinetic IEKF (eqs 21-24, 28) and the kinematic baseline
(eqs 31-32), sharing one iterated update; and open-loop direct integration of (21)."""

from __future__ import annotations

from functools import lru_cache

import numpy as np
from numpy.linalg import LinAlgError
from scipy.stats import chi2

from ridelog.estimator.base import CameraModel, Estimator, FrameReport, LandmarkMap, Observation
from ridelog.estimator.config import FilterConfig
from ridelog.estimator.kernels import camera_iterated_update, equal_step_runs, is_positive_definite, track_frames
from ridelog.estimator.measurement import measurement_function
from ridelog.estimator.plant import LinearPlant
from ridelog.vehicle.halfcar import HalfCarModel

#: NIS beyond this quantile of χ²(dof) on this many consecutive frames flags divergence.
DIVERGENCE_QUANTILE = 1.0 - 1e-9
DIVERGENCE_FRAMES = 3
_NO_Z, _NO_ROWS = np.empty(0), np.empty((0, 3))  # no measurements (a filter without camera)


def iterated_update(x_prior, P_prior, z, r_diag, h_fn, max_iterations: int, tolerance: float):
    """Iterated EKF measurement update (Gauss-Newton on the MAP cost; Bell & Cathey 1993).

    x_{i+1} = x̄ + K_i (z - h(x_i) - H_i (x̄ - x_i)),  K_i = P̄ H_iᵀ (H_i P̄ H_iᵀ + R)⁻¹,
    until every |x_{i+1} - x_i| < tolerance · σ̄ (σ̄ the prior standard deviations). The covariance
    uses the last linearisation, in Joseph form. With max_iterations = 1 this is the EKF.

    R is diagonal (r_diag), so the gain is computed in information form, which is the same gain:
    K_i = M_i⁻¹ H_iᵀ R⁻¹ with M_i = P̄⁻¹ + H_iᵀ R⁻¹ H_i (5 × 5, whatever the number of landmarks),
    and NIS = νᵀ S⁻¹ ν by the Woodbury identity, νᵀR⁻¹ν − bᵀ M₀⁻¹ b with b = H₀ᵀ R⁻¹ ν.

    Returns (x, P, iterations, innovation ν = z − h(x̄), NIS, h at the result).
    """
    w = 1.0 / np.sqrt(r_diag)  # whitening: R becomes the identity
    w_col = w[:, None]
    limit = tolerance * np.sqrt(np.diag(P_prior))
    P_inv = np.linalg.inv(P_prior)
    h, H = h_fn(x_prior)
    innovation = z - h
    zs = z * w
    hs, Hs = h * w, H * w_col
    delta = np.zeros_like(x_prior)  # x_i - x̄
    iterations = 0
    while True:
        iterations += 1
        information = Hs.T @ Hs  # Hᵀ R⁻¹ H at this linearisation
        M_inv = np.linalg.inv(P_inv + information)  # the posterior covariance of this linearisation
        if iterations == 1:
            b = Hs.T @ (innovation * w)
            nis = float(innovation @ (innovation / r_diag) - b @ M_inv @ b)
        delta_next = M_inv @ (Hs.T @ (zs - hs + Hs @ delta))
        converged = bool((np.abs(delta_next - delta) < limit).all())
        delta = delta_next
        h_new, H_new = h_fn(x_prior + delta)
        if converged or iterations >= max_iterations:
            break
        hs, Hs = h_new * w, H_new * w_col
    K = M_inv @ (Hs.T * w)  # the gain of the last linearisation, K = M⁻¹ Hᵀ R⁻¹
    I_KH = np.eye(len(x_prior)) - M_inv @ information  # I - K H
    P = I_KH @ P_prior @ I_KH.T + (K * r_diag) @ K.T
    return x_prior + delta, 0.5 * (P + P.T), iterations, innovation, nis, h_new


@lru_cache(maxsize=256)
def divergence_threshold(dof: int) -> float:
    """NIS above which a frame counts towards divergence (a χ²(dof) quantile)."""
    return float(chi2.ppf(DIVERGENCE_QUANTILE, dof))


class CameraFilter(Estimator):
    """A filter on x = (x_c, ẋ_c, θ, θ̇, v) with a linear plant and the camera of eq (28)."""

    def __init__(self, config: FilterConfig) -> None:
        self.config = config
        self.plant = self.make_plant()

    def make_plant(self) -> LinearPlant:
        raise NotImplementedError

    # -- Estimator interface -----------------------------------------------------------------
    def start(self, landmarks: LandmarkMap, camera: CameraModel, t0: float) -> None:
        self.landmarks, self.camera = landmarks, camera
        self._index = landmarks.index()
        self.t = t0
        self.x = np.array(self.config.initial_state, dtype=float)
        self.P = np.diag(np.square(self.config.initial_sigma))
        self.u_prev: np.ndarray | None = None
        px, py = camera.geometry.pixel_pitch
        self._r_xy = np.array([(self.config.pixel_sigma * px) ** 2, (self.config.pixel_sigma * py) ** 2])
        self._over_threshold = 0
        self._r_cache: dict[int, np.ndarray] = {}
        # landmark positions relative to the CG height (X0 - h, Y0, Z0), as the camera kernel takes them
        self._rows = np.ascontiguousarray(landmarks.positions - np.array([camera.cg_height, 0.0, 0.0]), dtype=float)
        self._known_cache: dict[bytes, tuple[np.ndarray, np.ndarray, bool]] = {}
        self.diverged = False

    def propagate(self, times: np.ndarray, x_w: np.ndarray) -> None:
        """Through every wheel sample (not only frame times), in time order: runs of equal steps in
        one batch."""
        times = np.asarray(times, dtype=float)
        if times.size == 0:
            return
        if self.u_prev is None:  # first sample: hold it back to the start time
            if times[0] > self.t:
                self.x, self.P = self.plant.propagate_held(self.x, self.P, x_w[0], times[0] - self.t)
                self._moved(times[0] - self.t, 1)
                self.t = times[0]
            self.u_prev = x_w[0]
        if times[0] <= self.t + 1e-12:  # samples at or before the state time only move the input
            later = times > self.t + 1e-12
            self.u_prev = x_w[~later][-1]
            times, x_w = times[later], x_w[later]
            if times.size == 0:
                return
        # runs of equal steps (a log's samples are evenly spaced: usually one run per frame interval)
        bounds = equal_step_runs(self.t, times, 1e-12).tolist()
        for start, end in zip(bounds[:-1], bounds[1:]):
            dt = float(times[start] - (times[start - 1] if start else self.t))
            if dt > 1e-12:  # (a repeated time stamp, a step of 0, only moves the input)
                self.x, self.P = self.plant.propagate(self.x, self.P, self.u_prev, x_w[start:end], dt)
                self._moved(dt, end - start)
            self.u_prev = x_w[end - 1]
            self.t = float(times[end - 1])

    #: Track runs of frames in one compiled call (`track`); False: frame by frame, as the base class.
    batch_frames: bool = True

    def track(self, steps: list[tuple[np.ndarray, np.ndarray, Observation]]) -> list[FrameReport]:
        """`propagate` + `update` for each (times, x_w, frame), the frames tabulated by the plant in
        one call of `track_frames` (same arithmetic, same results), the others frame by frame.
        Subclasses that change the update or watch the propagation get the frame-by-frame path."""
        cls = type(self)
        if not (self.batch_frames and cls.update is CameraFilter.update and cls.propagate is CameraFilter.propagate
                and cls._measurement_update is CameraFilter._measurement_update and cls._moved is CameraFilter._moved
                and len(steps) > 1):
            return super().track(steps)
        batch = self._batch_inputs(steps)
        reports: list[FrameReport] = []
        k = 0
        while k < len(steps):
            done = self._track_batch(batch, steps, k, reports) if self.u_prev is not None else k
            if done == k:  # not covered by the tables (or the first frame): this one frame by frame
                times, x_w, frame = steps[k]
                self.propagate(times, x_w)
                reports.append(self.update(frame))
                done = k + 1
            k = done
        return reports

    def _batch_inputs(self, steps):
        """The frames' samples and measurements concatenated, as `track_frames` takes them."""
        sample_bounds = np.zeros(len(steps) + 1, dtype=np.int64)
        measurement_bounds = np.zeros(len(steps) + 1, dtype=np.int64)
        z_parts, row_parts, rejected = [], [], []
        for k, (times, _, frame) in enumerate(steps):
            z, rows = self._usable(frame)
            rejected.append(len(frame.ids) - len(rows))
            if not self.uses_camera:
                z, rows = _NO_Z, _NO_ROWS
            z_parts.append(z)
            row_parts.append(rows)
            sample_bounds[k + 1] = sample_bounds[k] + len(times)
            measurement_bounds[k + 1] = measurement_bounds[k] + z.size
        times = np.concatenate([np.asarray(t, dtype=float) for t, _, _ in steps])
        x_w = np.ascontiguousarray(np.concatenate([np.asarray(u, dtype=float).reshape(-1, 4) for _, u, _ in steps]))
        z = np.concatenate(z_parts)
        rows = np.ascontiguousarray(np.concatenate(row_parts).reshape(-1, 3))
        r_diag = np.tile(self._r_xy, z.size // 2)
        frame_t = np.array([frame.t for _, _, frame in steps], dtype=float)
        return times, x_w, sample_bounds, frame_t, z, r_diag, rows, measurement_bounds, rejected

    def _track_batch(self, batch, steps, start: int, reports: list[FrameReport]) -> int:
        """Frames start, ... through `track_frames`, their reports appended; returns the next frame."""
        times, x_w, sample_bounds, frame_t, z, r_diag, rows, measurement_bounds, rejected = batch
        first = sample_bounds[start]
        if sample_bounds[start + 1] == first:
            return start
        dt = float(times[first] - self.t)
        if dt <= 1e-12:  # a sample at the state time only moves the input: frame by frame
            return start
        largest = int(np.diff(sample_bounds[start:]).max())
        Phi, G0, G1, _ = self.plant.step(dt)
        powers, sums = self.plant.stacked_tables(dt, largest)
        n_frames = len(steps)
        out_x, out_P = np.empty((n_frames, 5)), np.empty((n_frames, 5, 5))
        out_iterations, out_nis = np.zeros(n_frames, dtype=np.int64), np.full(n_frames, np.nan)
        out_innovation, out_h = np.empty(z.size), np.empty(z.size)
        out_positive = np.ones(n_frames, dtype=np.bool_)
        g = self.camera.geometry
        try:
            done, x, P, t, u_prev = track_frames(
                start, self.x, self.P, self.t, self.u_prev, dt, Phi, G0, G1, powers, sums, times, x_w,
                sample_bounds, frame_t, z, r_diag, rows, measurement_bounds, g.focal_length, g.d0, g.l,
                self.config.max_iterations, self.config.tolerance, self.uses_camera,
                out_x, out_P, out_iterations, out_nis, out_innovation, out_h, out_positive)
        except (ValueError, ZeroDivisionError):  # a failed update: frame by frame, which flags it
            return start
        self.t, self.u_prev = float(t), u_prev
        for k in range(start, done):
            frame = steps[k][2]
            m0, m1 = int(measurement_bounds[k]), int(measurement_bounds[k + 1])
            x_k, P_k = out_x[k], out_P[k]
            if not out_positive[k]:
                P_k = self._repaired(P_k)
            report = FrameReport(t=frame.t, x=x_k, P=P_k, rejected=rejected[k], diverged=self.diverged)
            if self.uses_camera and m1 > m0:
                nis, dof = float(out_nis[k]), m1 - m0
                self._over_threshold = self._over_threshold + 1 if nis > divergence_threshold(dof) else 0
                if self._over_threshold >= DIVERGENCE_FRAMES:
                    self.diverged = True
                report.innovation, report.nis, report.dof = out_innovation[m0:m1], nis, dof
                report.iterations, report.landmarks = int(out_iterations[k]), (m1 - m0) // 2
                report.predicted_xy, report.diverged = out_h[m0:m1].reshape(-1, 2), self.diverged
            reports.append(report)
            self.x, self.P = x_k, P_k
        return done

    def _usable(self, frame: Observation) -> tuple[np.ndarray, np.ndarray]:
        """(z, landmark rows) of the frame's observations that are in the map and finite."""
        xy = frame.xy
        known, rows, all_known = self._known(frame.ids)
        if np.isfinite(xy).all():
            return (xy.reshape(-1) if all_known else xy[known].reshape(-1)), rows
        keep = known & np.isfinite(xy).all(axis=1)
        return xy[keep].reshape(-1), self._rows[self._map_index(frame.ids[keep])]

    def update(self, frame: Observation) -> FrameReport:
        self._predict_to(frame.t)
        z, rows = self._usable(frame)
        used = len(rows)
        rejected = len(frame.ids) - used
        # the filter never changes its arrays in place, so reports can share them
        report = FrameReport(t=frame.t, x=self.x, P=self.P, rejected=rejected, diverged=self.diverged)
        if not self.uses_camera or used == 0:
            return report
        try:
            x, P, iterations, innovation, nis, h_post = self._measurement_update(z, self._r_diag(used), rows, frame.t)
        except (LinAlgError, ValueError, ZeroDivisionError):
            self.diverged = True
            report.diverged = True
            return report
        self.x, self.P = x, P
        dof = z.size
        self._over_threshold = self._over_threshold + 1 if nis > divergence_threshold(dof) else 0
        if self._over_threshold >= DIVERGENCE_FRAMES:
            self.diverged = True
        report.x, report.P = self.x, self.P
        report.innovation, report.nis, report.dof = innovation, nis, dof
        report.iterations, report.landmarks, report.diverged = iterations, used, self.diverged
        report.predicted_xy = h_post.reshape(-1, 2)
        return report

    # -- helpers -------------------------------------------------------------------------------
    def _moved(self, dt: float, steps: int) -> None:
        """Hook after the state moved by `steps` steps of dt (the smoother records the transition)."""

    def _measurement_update(self, z: np.ndarray, r_diag: np.ndarray, rows: np.ndarray, t: float):
        """(x, P, iterations, innovation, NIS, h(x)) after the frame: the iterated EKF update.

        rows are the used landmarks relative to the CG height, (X0 − h, Y0, Z0) (`self.h_fn(rows, t)`
        gives eq (28) as a function for estimators that need one)."""
        g = self.camera.geometry
        x, P, iterations, innovation, nis, h_post, positive = camera_iterated_update(
            self.x, self.P, z, r_diag, rows, t, g.focal_length, g.d0, g.l,
            self.config.max_iterations, self.config.tolerance)
        if not positive:
            P = self._repaired(P)
        return x, P, iterations, innovation, float(nis), h_post

    def h_fn(self, rows: np.ndarray, t: float):
        """x ↦ (h(x), H) of eq (28) for landmarks given as rows (X0 − h, Y0, Z0) at time t."""
        positions = rows + np.array([self.camera.cg_height, 0.0, 0.0])
        return measurement_function(positions, self.camera, t)

    def _known(self, ids: np.ndarray) -> tuple[np.ndarray, np.ndarray, bool]:
        """(mask of the ids in the map, their landmark rows, all known), cached by the frame's ids."""
        key = ids.tobytes()
        hit = self._known_cache.get(key)
        if hit is None:
            known = np.fromiter((i in self._index for i in ids.tolist()), dtype=bool, count=len(ids))
            hit = (known, np.ascontiguousarray(self._rows[self._map_index(ids[known])]), bool(known.all()))
            if len(self._known_cache) < 4096:
                self._known_cache[key] = hit
        return hit

    def _map_index(self, ids: np.ndarray) -> list[int]:
        return [self._index[i] for i in ids.tolist()]

    def _r_diag(self, landmarks: int) -> np.ndarray:
        """Diagonal of R for a frame with this many landmarks (X, Y per landmark)."""
        if landmarks not in self._r_cache:
            self._r_cache[landmarks] = np.tile(self._r_xy, landmarks)
        return self._r_cache[landmarks]

    def _predict_to(self, t: float) -> None:
        if t > self.t + 1e-12:
            u = self.u_prev if self.u_prev is not None else np.zeros(4)
            self.x, self.P = self.plant.propagate_held(self.x, self.P, u, t - self.t)
            self._moved(t - self.t, 1)
            self.t = t

    def _checked(self, P: np.ndarray) -> np.ndarray:
        """P if it is finite and positive definite; otherwise flag divergence and repair it."""
        return P if is_positive_definite(P) else self._repaired(P)

    def _repaired(self, P: np.ndarray) -> np.ndarray:
        """The nearest positive definite matrix to a broken covariance; flags divergence."""
        self.diverged = True
        w, V = np.linalg.eigh(np.nan_to_num(P))
        return (V * np.maximum(w, 1e-18)) @ V.T


def _process_noise(config: FilterConfig) -> np.ndarray:
    return np.diag(config.process_noise)


class KineticIEKF(CameraFilter):
    """The paper's kinetic IEKF: plant (21) with A, B of (23)-(24) from the filter's own vehicle
    parameters, wheel motion x_w as the control input, camera measurements (28)."""

    name = "kinetic"

    def make_plant(self) -> LinearPlant:
        A, B = HalfCarModel(self.config.vehicle).body_matrices
        return LinearPlant(A, B, _process_noise(self.config))


def kinematic_matrix() -> np.ndarray:
    """Ã of eq (32): Ã12 = Ã34 = 1, all other elements 0 (constant rates, constant v)."""
    A = np.zeros((5, 5))
    A[0, 1] = A[2, 3] = 1.0
    return A


class KinematicIEKF(CameraFilter):
    """The kinematic baseline, eqs (31)-(32): the same filter with a constant-velocity plant."""

    name = "kinematic"
    uses_wheel_motion = False

    def make_plant(self) -> LinearPlant:
        return LinearPlant(kinematic_matrix(), np.zeros((5, 4)), _process_noise(self.config))


class DirectIntegration(CameraFilter):
    """Open-loop integration of (21) with the wheel motion as input and no camera (Figs 4, 9)."""

    name = "direct"
    uses_camera = False

    def make_plant(self) -> LinearPlant:
        A, B = HalfCarModel(self.config.vehicle).body_matrices
        return LinearPlant(A, B, _process_noise(self.config))

"""The camera-aided filters: the paper's kinetic IEKF (eqs 21-24, 28) and the kinematic baseline
(eqs 31-32), sharing one iterated update; and open-loop direct integration of (21)."""

from __future__ import annotations

from collections.abc import Sequence
from typing import ClassVar, NamedTuple

import numpy as np
from numpy.linalg import LinAlgError

from ridelog.estimator.base import BatchUpdate, CameraModel, Estimator, FrameReport, FrameReports, LandmarkMap, Observation
from ridelog.estimator.camera.frame_batch import (
    FrameBatch,
    PlantTables,
    TrackInputs,
    TrackModel,
    TrackOutputs,
    covered_until,
    frame_batch,
    track_frames,
)
from ridelog.estimator.config import FilterConfig
from ridelog.estimator.core.divergence import DIVERGENCE_FRAMES, DIVERGENCE_QUANTILE, NisWatch, divergence_threshold
from ridelog.estimator.core.kernels import CameraArgs, IterationSettings, camera_iterated_update, is_positive_definite
from ridelog.estimator.core.measurement import measurement_function
from ridelog.estimator.core.observations import LandmarkSelector, UsableObservations
from ridelog.estimator.core.plant import LinearPlant
from ridelog.estimator.core.schedule import CARRIED, TIME_TOLERANCE, HeldStep, sample_schedule, segment_steps
from ridelog.vehicle.halfcar import HalfCarModel

_ZERO_INPUT = np.zeros(4)
#: A report's innovation and predicted points where the frame had no update (shared: empty).
_NO_INNOVATION, _NO_PREDICTED = np.empty(0), np.empty((0, 2))
_NAN = FrameReport.nis  # the default: NaN


class MeasurementUpdate(NamedTuple):
    """A frame's measurement update (`CameraFilter.measurement_update`)."""

    x: np.ndarray
    P: np.ndarray
    iterations: int
    innovation: np.ndarray  # ν = z − h(x̄)
    nis: float  # νᵀ S⁻¹ ν at the prior
    predicted: np.ndarray  # h at the posterior, stacked (X, Y) per landmark


#: The per-step methods: a subclass that defines one of them takes the frame-by-frame path
#: (`CameraFilter.batch_frames`), unless its class body declares `batch_frames` itself.
PER_STEP_METHODS = ("propagate", "update", "measurement_update", "moved", "predict_to", "track")


class CameraFilter(Estimator):
    """A filter on x = (x_c, ẋ_c, θ, θ̇, v) with a linear plant and the camera of eq (28).

    Hooks a subclass may override, honoured by the frame-by-frame and the batched path alike:
    `make_plant` (the plant (21) or (31)), `measurement_noise` (R's diagonal), `usable_observations`
    (which observations of a frame the update takes). The per-step methods (`propagate`, `update`,
    `measurement_update`, `moved`, `predict_to`) are what the batch does in compiled code; a subclass
    that overrides one of them is frame by frame (`batch_frames` False), unless it declares
    `batch_frames = True` in its own class body (a promise that its overrides change nothing the batch
    computes)."""

    #: The declared capability: runs of frames go through one compiled call (`track`, `track_frames`),
    #: with the same results as frame by frame. Decided per class by `__init_subclass__`.
    batch_frames: ClassVar[bool] = True

    def __init_subclass__(cls, **kwargs) -> None:
        super().__init_subclass__(**kwargs)
        if "batch_frames" not in cls.__dict__ and any(name in cls.__dict__ for name in PER_STEP_METHODS):
            cls.batch_frames = False

    def __init__(self, config: FilterConfig) -> None:
        self.config = config
        self.plant = self.make_plant()

    def make_plant(self) -> LinearPlant:
        """The filter's plant (its A, B and process noise Q_c)."""
        raise NotImplementedError

    # -- Estimator interface -----------------------------------------------------------------
    def start(self, landmarks: LandmarkMap, camera: CameraModel, t0: float) -> None:
        self.landmarks, self.camera = landmarks, camera
        self._selector = _shared_selector(landmarks)
        self.t = t0
        self.x = np.array(self.config.initial_state, dtype=float)
        self.P = np.diag(np.square(self.config.initial_sigma))
        self.u_prev: np.ndarray | None = None
        px, py = camera.geometry.pixel_pitch
        self._r_xy = np.array([(self.config.pixel_sigma * px) ** 2, (self.config.pixel_sigma * py) ** 2])
        self._nis = NisWatch()
        self._r_cache: dict[int, np.ndarray] = {}
        # landmark positions relative to the CG height (X0 - h, Y0, Z0), as the camera kernel takes them
        self._rows = np.ascontiguousarray(landmarks.positions - np.array([camera.cg_height, 0.0, 0.0]), dtype=float)
        g = camera.geometry
        self._camera_args = CameraArgs(float(g.focal_length), float(g.d0), float(g.l))
        self._iteration = IterationSettings(int(self.config.max_iterations), float(self.config.tolerance))
        self.diverged = False

    def propagate(self, times: np.ndarray, x_w: np.ndarray) -> None:
        """Through every wheel sample (not only frame times), in time order, as the propagation
        schedule lays them out (`estimator/core/schedule.py`): runs of equal steps in one batch each."""
        times = np.asarray(times, dtype=float)
        if times.size == 0:
            return
        schedule = sample_schedule(self.t, self.u_prev is not None, times)
        for step in segment_steps(schedule, 0):
            if isinstance(step, HeldStep):
                self.x, self.P = self.plant.propagate_held(self.x, self.P, x_w[step.input], step.dt)
                self.moved(step.dt, 1)
            else:
                before = self.u_prev if step.before == CARRIED else x_w[step.before]
                self.x, self.P = self.plant.propagate(self.x, self.P, before, x_w[step.first:step.last], step.dt)
                self.moved(step.dt, step.last - step.first)
            self.t = step.t_after
        if schedule.input_after[0] != CARRIED:
            self.u_prev = x_w[schedule.input_after[0]]
        self.t = float(schedule.t_after[0])

    def track(self, steps: list[tuple[np.ndarray, np.ndarray, Observation]]) -> Sequence[FrameReport]:
        """`propagate` + `update` for each (times, x_w, frame): where the class declares `batch_frames`,
        the frames whose schedule is one run of equal steps in one call of `track_frames` (same
        arithmetic, same results), the others frame by frame; the reports stacked (`FrameReports`)."""
        if not (self.batch_frames and len(steps) > 1):
            return super().track(steps)
        batch = frame_batch(steps, self.t, self.u_prev is not None, self.usable_observations, self.measurement_noise,
                            self._rows, self.uses_camera)
        reports = FrameReports.allocate(batch.measurements.frame_t, batch.rejected)
        k = 0
        while k < len(steps):
            done = self._track_batch(batch, k, reports)
            if done == k:  # not covered by the tables: this one frame by frame
                times, x_w, frame = steps[k]
                self.propagate(times, x_w)
                reports.put(k, self.update(frame))
                done = k + 1
            k = done
        return reports

    def _track_batch(self, batch: FrameBatch, start: int, reports: FrameReports) -> int:
        """Frames start, ... through `track_frames`, their numbers kept in `reports`; returns the next frame."""
        stop = covered_until(batch, start)
        if stop == start:
            return start
        runs = batch.runs
        largest = int((runs.last[start:stop] - runs.first[start:stop]).max())
        dt = int(batch.step_ns[start]) / 1e9
        Phi, G0, G1, _ = self.plant.step(dt)
        powers, sums = self.plant.stacked_tables(dt, largest)
        n_frames, measurements = len(batch.rejected), batch.measurements
        out = TrackOutputs(x=np.empty((n_frames, 5)), P=np.empty((n_frames, 5, 5)),
                           iterations=np.zeros(n_frames, dtype=np.int64), nis=np.full(n_frames, np.nan),
                           innovation=np.empty(measurements.z.size), h=np.empty(measurements.z.size),
                           positive=np.ones(n_frames, dtype=np.bool_))
        carried = self.u_prev if self.u_prev is not None else _ZERO_INPUT
        try:
            done, _, _ = track_frames(start, stop, self.x, self.P, TrackInputs(batch.inputs, carried, runs, measurements),
                                      TrackModel(PlantTables(Phi, G0, G1, powers, sums), self._camera_args, self._iteration,
                                                 self.uses_camera), out)
        except (ValueError, ZeroDivisionError):  # a failed update: frame by frame, which flags it
            return start
        if done == start:
            return start
        schedule = batch.schedule
        self.t = float(schedule.t_after[done - 1])
        if schedule.input_after[done - 1] != CARRIED:
            self.u_prev = batch.inputs[schedule.input_after[done - 1]]
        bounds = measurements.bounds[start:done + 1]
        P = out.P[start:done]
        flags = ~out.positive[start:done]  # a covariance repaired flags divergence
        for i in np.flatnonzero(flags).tolist():
            P[i] = self._repaired(P[i])
        dof = np.diff(bounds) if self.uses_camera else np.zeros(done - start, dtype=np.int64)
        updated = dof > 0
        nis = np.where(updated, out.nis[start:done], _NAN)
        for i, nis_i, dof_i in zip(np.flatnonzero(updated).tolist(), nis[updated].tolist(), dof[updated].tolist()):
            if self._nis.exceeded(nis_i, dof_i):
                flags[i] = True
        diverged = np.logical_or.accumulate(flags) | self.diverged
        self.diverged = bool(diverged[-1])
        reports.fill(start, BatchUpdate(out.x[start:done], P, nis, dof, np.where(updated, out.iterations[start:done], 0), diverged,
                                        bounds, out.innovation, out.h))
        self.x, self.P = out.x[done - 1], P[-1]
        return done

    def update(self, frame: Observation) -> FrameReport:
        self.predict_to(frame.t)
        used = self.usable_observations(frame)
        landmarks = len(used.landmarks)
        # the filter never changes its arrays in place, so reports can share them
        report = FrameReport(t=frame.t, x=self.x, P=self.P, rejected=used.rejected, diverged=self.diverged)
        if not self.uses_camera or landmarks == 0:
            return report
        try:
            result = self.measurement_update(used.z, self.measurement_noise(landmarks), self._rows[used.landmarks], frame.t)
        except (LinAlgError, ValueError, ZeroDivisionError):
            self.diverged = True
            report.diverged = True
            return report
        self.x, self.P = result.x, result.P
        dof = used.z.size
        if self._nis.exceeded(result.nis, dof):
            self.diverged = True
        report.x, report.P = self.x, self.P
        report.innovation, report.nis, report.dof = result.innovation, result.nis, dof
        report.iterations, report.landmarks, report.diverged = result.iterations, landmarks, self.diverged
        report.predicted_xy = result.predicted.reshape(-1, 2)
        return report

    # -- hooks -----------------------------------------------------------------------------------
    def usable_observations(self, frame: Observation) -> UsableObservations:
        """The frame's observations the update uses: the landmarks in the map, with finite X, Y."""
        return self._selector.usable(frame)

    def measurement_noise(self, landmarks: int) -> np.ndarray:
        """Diagonal of R for a frame with this many landmarks (X, Y per landmark: (σ_px · pitch)²)."""
        if landmarks not in self._r_cache:
            self._r_cache[landmarks] = np.tile(self._r_xy, landmarks)
        return self._r_cache[landmarks]

    def moved(self, dt: float, steps: int) -> None:
        """Called after the state moved by `steps` steps of dt (the smoother records the transition)."""

    def measurement_update(self, z: np.ndarray, r_diag: np.ndarray, rows: np.ndarray, t: float) -> MeasurementUpdate:
        """The frame's update from the prior (self.x, self.P): the iterated EKF (`camera_iterated_update`).

        rows are the used landmarks relative to the CG height, (X0 − h, Y0, Z0) (`self.h_fn(rows, t)`
        gives eq (28) as a function for estimators that need one)."""
        result = camera_iterated_update(self.x, self.P, z, r_diag, rows, t, self._camera_args, self._iteration)
        P = result.P if result.positive else self._repaired(result.P)
        return MeasurementUpdate(result.x, P, result.iterations, result.innovation, float(result.nis), result.h)

    def predict_to(self, t: float) -> None:
        """Hold the input from the state time to t (a frame after the last sample)."""
        if t > self.t + TIME_TOLERANCE:
            u = self.u_prev if self.u_prev is not None else _ZERO_INPUT
            self.x, self.P = self.plant.propagate_held(self.x, self.P, u, t - self.t)
            self.moved(t - self.t, 1)
            self.t = t

    # -- helpers -------------------------------------------------------------------------------
    def h_fn(self, rows: np.ndarray, t: float):
        """x ↦ (h(x), H) of eq (28) for landmarks given as rows (X0 − h, Y0, Z0) at time t."""
        positions = rows + np.array([self.camera.cg_height, 0.0, 0.0])
        return measurement_function(positions, self.camera, t)

    def _checked(self, P: np.ndarray) -> np.ndarray:
        """P if it is finite and positive definite; otherwise flag divergence and repair it."""
        return P if is_positive_definite(P) else self._repaired(P)

    def _repaired(self, P: np.ndarray) -> np.ndarray:
        """The nearest positive definite matrix to a broken covariance; flags divergence."""
        self.diverged = True
        w, V = np.linalg.eigh(np.nan_to_num(P))
        return (V * np.maximum(w, 1e-18)) @ V.T


_NOTHING_SEEN = UsableObservations(np.empty(0), np.empty(0, dtype=np.int64), 0)


class _SharedSelector:
    """A map's `LandmarkSelector`, shared by the camera filters started on that map, each frame's
    usable observations kept for the next filter that asks (the same frame object: the same answer)."""

    _LIMIT = 4096

    def __init__(self, landmarks: LandmarkMap) -> None:
        self.landmarks = landmarks
        self._selector = LandmarkSelector(landmarks)
        self._seen: dict[int, tuple[Observation, UsableObservations]] = {}

    def usable(self, frame: Observation) -> UsableObservations:
        if not frame.ids.size:  # no landmark seen: nothing used, nothing rejected
            return _NOTHING_SEEN
        hit = self._seen.get(id(frame))
        if hit is not None and hit[0] is frame:
            return hit[1]
        used = self._selector.usable(frame)
        if len(self._seen) >= self._LIMIT:
            self._seen.clear()
        self._seen[id(frame)] = (frame, used)
        return used


_last_selector: list[_SharedSelector] = []


def _shared_selector(landmarks: LandmarkMap) -> _SharedSelector:
    """The shared selector of this map object (the last one made, or a new one)."""
    if _last_selector and _last_selector[0].landmarks is landmarks:
        return _last_selector[0]
    _last_selector[:] = [_SharedSelector(landmarks)]
    return _last_selector[0]


def _process_noise(config: FilterConfig) -> np.ndarray:
    return np.diag(config.process_noise)


class KineticIEKF(CameraFilter):
    """The paper's kinetic IEKF: plant (21) with A, B of (23)-(24) from the filter's own vehicle
    parameters, wheel motion x_w as the control input, camera measurements (28)."""

    name = "kinetic"
    settings_table = "kinetic"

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
    settings_table = "kinematic"
    uses_wheel_motion = False

    def make_plant(self) -> LinearPlant:
        return LinearPlant(kinematic_matrix(), np.zeros((5, 4)), _process_noise(self.config))


class DirectIntegration(CameraFilter):
    """Open-loop integration of (21) with the wheel motion as input and no camera (Figs 4, 9)."""

    name = "direct"
    settings_table = "direct"
    uses_camera = False

    def make_plant(self) -> LinearPlant:
        A, B = HalfCarModel(self.config.vehicle).body_matrices
        return LinearPlant(A, B, _process_noise(self.config))


__all__ = ["DIVERGENCE_FRAMES", "DIVERGENCE_QUANTILE", "CameraFilter", "DirectIntegration", "KinematicIEKF", "KineticIEKF",
           "MeasurementUpdate", "divergence_threshold", "kinematic_matrix"]

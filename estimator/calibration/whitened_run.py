"""`kinetic-full-adaptive`'s runs of `kinetic-full` over the buffered log (`estimator/calibration/full_adaptive.py`):
`WhitenedRun` keeps the run's whitened innovations (the calibration's residuals) and follows or records the
register's schedule of model keys; `SmoothedRun` is the final pass's smoother by state augmentation."""

from __future__ import annotations

import numpy as np

from ridelog.estimator.base import CameraModel, FrameReport, LandmarkMap, Observation
from ridelog.estimator.core.kernels import camera_measurement
from ridelog.estimator.full.config import KineticFullConfig
from ridelog.estimator.full.kinetic_full import KineticFull
from ridelog.estimator.full.register import CORE


class WhitenedRun(KineticFull):
    """`kinetic-full` keeping its whitened innovations: the accelerometers' and each frame's L⁻¹ν at the prior."""

    def __init__(self, config: KineticFullConfig, schedule: list[tuple[float, float]] | None = None) -> None:
        super().__init__(config)
        #: the (model speed, σ_v) keys of the register's model, one per use, in order: followed if given
        #: (so a run at another p is linearised as the reference run was, its innovations smooth in p), else
        #: recorded from this run's own estimates
        self.schedule: list[tuple[float, float]] = [] if schedule is None else schedule
        self._follow = schedule is not None
        self._uses = 0
        self._at_start = False

    def _register_stationary(self) -> np.ndarray:
        self._at_start = True  # the start's law (cached per model: computed or not) is not in the schedule
        try:
            return super()._register_stationary()
        finally:
            self._at_start = False

    def phase_key(self) -> tuple[float, float]:
        if self._at_start:
            return super().phase_key()
        if self._follow and self._uses < len(self.schedule):
            key = self.schedule[self._uses]
        else:
            key = super().phase_key()
            if not self._follow:
                self.schedule.append(key)
        self._uses += 1
        return key

    def start(self, landmarks: LandmarkMap, camera: CameraModel, t0: float) -> None:
        self._accelerometer_residuals: list[np.ndarray] = []
        super().start(landmarks, camera, t0)
        self._accelerometer_residuals = []  # not the start's run-in (no samples)
        self.reports: list[FrameReport] = []
        self._camera_residuals: list[np.ndarray] = []

    def accelerometer_innovations(self, white: np.ndarray) -> None:
        self._accelerometer_residuals.append(white.copy())  # (samples, 2), NaN where a channel had none

    def update(self, frame: Observation) -> FrameReport:
        if frame.t > self.t + 1e-12:
            self._predict(frame.t - self.t)
            self.t = float(frame.t)
        used = self._selector.usable(frame)
        if used.z.size:
            x, P = self.x[self._body], self.P[self._body_block]
            h, H = np.empty(used.z.size), np.empty((used.z.size, 5))
            g = self._camera_args
            camera_measurement(np.ascontiguousarray(x), float(frame.t), self._rows[used.landmarks], g.focal_length, g.d0, g.l, h, H)
            S = H @ P @ H.T + np.diag(np.tile(self._r_xy, used.z.size // 2))
            self._camera_residuals.append(np.linalg.solve(np.linalg.cholesky(S), used.z - h))
        return super().update(frame)

    def residuals(self) -> np.ndarray:
        """Every whitened innovation of the run, stacked: the accelerometers', then the frames'."""
        accelerometers = [w[np.isfinite(w)] for w in self._accelerometer_residuals]
        return np.concatenate([np.empty(0), *accelerometers, *self._camera_residuals])

    def states(self) -> list[FrameReport]:
        """The run's reports, each frame's state and covariance the forward pass's."""
        return self.reports


class SmoothedRun(WhitenedRun):
    """`WhitenedRun` as a smoother by state augmentation: after each frame's update a copy of the body state
    joins the state as a static state (constant, unmeasured: `register_pass` carries it, its
    cross-covariance with the rest updated by every later sample and frame), so at the end of the log
    each copy's mean and covariance are the body state at its frame given the whole log (the fixed-interval
    smoother of the model linearised along the forward pass)."""

    def __init__(self, config: KineticFullConfig, schedule: list[tuple[float, float]] | None = None, lag: int = 0) -> None:
        super().__init__(config, schedule)
        #: frames a copy is carried (0: to the end): the oldest copy leaves the state when there are more
        self.lag = lag

    def start(self, landmarks: LandmarkMap, camera: CameraModel, t0: float) -> None:
        super().start(landmarks, camera, t0)
        self._copies: list[int] = []  # the frames whose copies are in the state, oldest first
        self._left: dict[int, tuple[np.ndarray, np.ndarray]] = {}  # the copies that left it (`lag`): frame → (x, P)

    def update(self, frame: Observation) -> FrameReport:
        report = super().update(frame)
        self._copy_body()
        return report

    def _copy_body(self) -> None:
        """The body state joins the state as a static copy (its row and column of P copied), after the
        static states already there; beyond `lag` copies the oldest leaves, its mean and covariance kept."""
        body, n = self._body, self.x.size
        x = np.concatenate((self.x, self.x[body]))
        P = np.empty((n + body.size, n + body.size))
        P[:n, :n] = self.P
        P[:n, n:] = self.P[:, body]
        P[n:, :n] = self.P[body, :]
        P[n:, n:] = self.P[self._body_block]
        self._copies.append(len(self.reports))  # the frame being updated (its report is appended after)
        if self.lag and len(self._copies) > self.lag:
            first = self._static_start()
            idx = np.arange(first, first + body.size)
            self._left[self._copies.pop(0)] = (x[idx].copy(), P[np.ix_(idx, idx)].copy())
            keep = np.r_[0:first, first + body.size : x.size]
            x, P = x[keep], P[np.ix_(keep, keep)]
        self.x, self.P = x, P

    def _static_start(self) -> int:
        """The index of the first static state (after the core and the knot ring)."""
        return CORE + self.layout.knots

    def states(self) -> list[FrameReport]:
        """The reports with each frame's body state and covariance smoothed (its copy's: over the whole log,
        or over the next `lag` frames)."""
        first, size = self._static_start(), self._body.size
        carried = {frame: first + j * size for j, frame in enumerate(self._copies)}
        for k, report in enumerate(self.reports):
            if k in self._left:
                report.x, report.P = self._left[k]
            elif k in carried:
                idx = np.arange(carried[k], carried[k] + size)
                report.x, report.P = self.x[idx].copy(), self.P[np.ix_(idx, idx)].copy()
        return self.reports


__all__ = ["SmoothedRun", "WhitenedRun"]

"""`kinetic-adaptive`'s calibration by the filter-error method (`estimator/calibration/adaptive.py`): the
maximum a posteriori p of the filter's own whitened innovations on the buffered log,

    p̂ = argmin_p  ½ Σ_k ‖L_k⁻¹ ν_k(p)‖² + ½ ‖p / σ_p‖²,

by trust-region Gauss-Newton (scipy's `least_squares`, Jacobian by differences) from the best points of
a coarse grid (`from_grid`), Σ_p = (JᵀJ)⁻¹ at p̂ (`checkpoint`); and the same calibration repeated on an
expanding window, warm-started (`history`: the windows of `checkpoint_schedule`)."""

from __future__ import annotations

import itertools
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from scipy.optimize import OptimizeResult, least_squares

from ridelog.estimator.calibration.buffered_log import BufferedLog
from ridelog.estimator.calibration.checkpoints import Checkpoint, checkpoint_schedule
from ridelog.estimator.config import CalibrationSettings

#: The whitened residual of a run that fails (a model so wrong that S is not positive definite).
_FAILED = 1e3


@dataclass
class FilterErrorCalibration:
    """The calibration of p on a buffered log: `innovations(p, frames)` are the filter's whitened
    innovations of the frames [0, frames) at λ(p) (LinAlgError where the filter fails), `bounds` p's."""

    innovations: Callable[[np.ndarray, int], np.ndarray]
    log: BufferedLog
    settings: CalibrationSettings
    bounds: tuple[np.ndarray, np.ndarray]
    evaluations: int = 0  # filter runs of the checkpoint under way

    def residuals(self, p: np.ndarray, frames: int) -> np.ndarray:
        """L_k⁻¹ ν_k(p) of the frames [0, frames), stacked, and the prior's p / σ_p (the MAP cost's residuals)."""
        self.evaluations += 1
        try:
            r = self.innovations(p, frames)
        except np.linalg.LinAlgError:  # a model so wrong that S is not positive definite
            r = np.full(self.log.measurement_count(frames), _FAILED)
        return np.concatenate((r, p / self.settings.prior_sigma))

    def optimise(self, start: np.ndarray, frames: int) -> OptimizeResult:
        """Trust-region Gauss-Newton from `start` on the frames [0, frames)."""
        cal = self.settings
        lower, upper = self.bounds
        return least_squares(self.residuals, np.clip(start, lower, upper), args=(frames,), bounds=(lower, upper),
                             method="trf", diff_step=cal.diff_step, x_scale=cal.prior_sigma,
                             max_nfev=cal.max_evaluations, xtol=cal.step_tolerance, ftol=cal.cost_tolerance)

    def from_grid(self, measured: int) -> list[OptimizeResult]:
        """The calibration on the first `measured` frames with landmarks from the start grid: the best
        solutions, best first.

        The cost has local minima (a wrong W_A traded against M_B, I_yy): the grid p_i ∈ {−σ_p, 0, σ_p}
        on the first min(measured, `grid_frames`) frames with landmarks, `starts` optimisations from its
        best points there, and, if the window is longer, one more optimisation on it from the best."""
        cal = self.settings
        lower, upper = self.bounds
        coarse, window = self.log.window(min(measured, cal.grid_frames)), self.log.window(measured)
        grid = np.clip(np.array(list(itertools.product((-1.0, 0.0, 1.0), repeat=len(lower)))) * cal.prior_sigma, lower, upper)
        costs = [float(np.sum(self.residuals(g, coarse) ** 2)) for g in grid]
        solutions = sorted((self.optimise(start, coarse) for start in grid[np.argsort(costs)[: cal.starts]]),
                           key=lambda r: r.cost)
        if window > coarse:
            solutions = [self.optimise(solutions[0].x, window)]
        return solutions

    def checkpoint(self, solutions: list[OptimizeResult], measured: int) -> Checkpoint:
        """The best solution on the first `measured` frames with landmarks, its Σ_p = (JᵀJ)⁻¹."""
        best = solutions[0]
        return Checkpoint(end=self.log.window(measured), measured=measured, log_scale=best.x,
                          log_scale_cov=np.linalg.pinv(best.jac.T @ best.jac), evaluations=self.evaluations)

    def history(self) -> list[Checkpoint]:
        """The calibration repeated on an expanding window: the first n frames with landmarks for each n
        of `checkpoint_schedule` (the last: all of them, up to `calibration_frames`).

        The first checkpoint is calibrated from the grid (`from_grid`), each later one warm-started
        from the previous solutions: while the window holds at most `grid_frames` frames with
        landmarks, the `starts` solutions of the grid are each followed (the basins they are in may
        swap as data come in; solutions that met are merged), after it the best alone. Each
        checkpoint's Σ_p is the Gauss-Newton (JᵀJ)⁻¹ at its p̂. The last checkpoint (the whole-log
        calibration) is the better, by cost, of that warm start and the direct calibration from the grid."""
        cal = self.settings
        schedule = checkpoint_schedule(len(self.log.measured), cal.checkpoint_every, cal.checkpoint_growth,
                                       cal.calibration_frames)
        history: list[Checkpoint] = []
        solutions: list[OptimizeResult] = []
        for n, measured in enumerate(schedule):
            self.evaluations = 0
            if not solutions:
                solutions = self.from_grid(measured)
            else:
                end = self.log.window(measured)
                follow = solutions[: cal.starts if measured <= cal.grid_frames else 1]
                solutions = sorted((self.optimise(s.x, end) for s in follow), key=lambda r: r.cost)
                if n == len(schedule) - 1:
                    # the last checkpoint is the whole-log calibration the states use: also calibrate
                    # directly from the grid and keep the better, so the states never depend on the
                    # basin the early, poorly determined checkpoints led into
                    solutions = sorted(solutions + self.from_grid(measured), key=lambda r: r.cost)
            checkpoint = self.checkpoint(solutions, measured)
            sd = np.sqrt(np.diag(checkpoint.log_scale_cov))
            solutions = solutions[:1] + [r for r in solutions[1:]  # merge solutions that met (within σ/10)
                                         if not (np.abs(r.x - solutions[0].x) <= 0.1 * sd).all()]
            history.append(checkpoint)
        return history


__all__ = ["FilterErrorCalibration"]

"""One estimator's reports on a run of frames, their numbers stacked once (for the results rows and the sinks alike)."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from ridelog.estimator.base import FrameReport, FrameReports
from ridelog.vehicle.halfcar import BODY_STATE


@dataclass(frozen=True)
class EstimatorRun:
    """One estimator's reports on a run of frames, their numbers stacked."""

    name: str
    reports: Sequence[FrameReport]  # a list, or `FrameReports` (numbers stacked already)
    x: np.ndarray  # (k, 5) body state
    P: np.ndarray  # (k, 5, 5) its covariance
    nis: np.ndarray  # (k,)
    dof: np.ndarray  # (k,) int
    iterations: np.ndarray  # (k,) int

    @classmethod
    def of(cls, name: str, reports: Sequence[FrameReport]) -> EstimatorRun:
        n = len(BODY_STATE)
        if isinstance(reports, FrameReports):
            return cls(name, reports, reports.x, reports.P, reports.nis, reports.dof, reports.iterations)
        try:  # every report's x (m,) and P (m, m) of one size m >= n: stacked at once, then cut
            x = np.array([r.x for r in reports], dtype=float)
            P = np.array([r.P for r in reports], dtype=float)
            stacked = x.ndim == 2 and P.ndim == 3 and x.shape[1] >= n and P.shape[1] >= n and P.shape[2] >= n
        except ValueError:
            stacked = False
        if stacked:
            x, P = np.ascontiguousarray(x[:, :n]), np.ascontiguousarray(P[:, :n, :n])
        else:
            x = np.array([np.asarray(r.x, dtype=float)[:n] for r in reports], dtype=float).reshape(-1, n)
            P = np.array([np.asarray(r.P, dtype=float)[:n, :n] for r in reports], dtype=float).reshape(-1, n, n)
        nis = np.array([r.nis for r in reports], dtype=float)
        dof = np.array([r.dof for r in reports], dtype=np.int64)
        iterations = np.array([r.iterations for r in reports], dtype=np.int64)
        return cls(name, reports, x, P, nis, dof, iterations)

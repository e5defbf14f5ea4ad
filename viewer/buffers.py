"""What the recording buffers between flushes: rows of a fixed width in preallocated arrays, and per
estimator a row per report (the columns of `viewer.fields`), its predicted points, its parameters and
the states it reports beyond the body."""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from ridelog.estimator.base import FrameReport, FrameReports
from ridelog.viewer.fields import DOF, ITER, NIS, NPRED, PREFIX, VAR, WIDTH, X

if TYPE_CHECKING:
    from ridelog.replay.reports import EstimatorRun


class RowBuffer:
    """Rows of a fixed width, appended in place into a preallocated array that doubles when full."""

    def __init__(self, width: int, capacity: int = 512) -> None:
        self._data = np.empty((capacity, width))
        self.n = 0

    def reserve(self, k: int) -> np.ndarray:
        """The next k rows, a view to fill in."""
        if self.n + k > len(self._data):
            grown = np.empty((max(2 * len(self._data), self.n + k), self._data.shape[1]))
            grown[: self.n] = self._data[: self.n]
            self._data = grown
        self.n += k
        return self._data[self.n - k : self.n]

    def row(self) -> np.ndarray:
        """The next row, a view to fill in."""
        if self.n == len(self._data):
            self.reserve(1)
            return self._data[self.n - 1]
        self.n += 1
        return self._data[self.n - 1]

    def add_samples(self, t: np.ndarray, values: np.ndarray, k: int) -> None:
        """k time-stamped rows: the times, then the values (none if k is 0)."""
        if k:
            block = self.reserve(k)
            block[:, 0] = t
            block[:, 1:] = values

    def take(self) -> np.ndarray:
        """The filled rows; the buffer starts afresh (the returned array is never written again)."""
        out = self._data[: self.n]
        self._data = np.empty_like(self._data)
        self.n = 0
        return out


class EstimatorBuffer:
    """One estimator's buffered frames: a row per report, its predicted points, its parameters and
    the states it reports beyond the body (`states`, in that order: rows of t, the values, the σ)."""

    def __init__(self, name: str, camera: bool, states: tuple[str, ...] = ()) -> None:
        self.name = name
        self.camera = camera
        self.rows = RowBuffer(WIDTH)
        self.predicted = RowBuffer(2)  # image-plane (X, Y) of h(x̂), every frame's in turn
        self.parameters: dict[str, RowBuffer] = {}  # name -> (t, value, σ) rows
        self.states = states
        self.state_rows = RowBuffer(1 + 2 * len(states), 64) if states else None
        self.road: list[np.ndarray] = []  # (road under the front tyre, its z) blocks, for the static strip

    def add_states(self, t: float, states: dict[str, tuple[float, float]]) -> None:
        row = self.state_rows.row()
        row[0] = t
        for i, name in enumerate(self.states):
            row[1 + i], row[1 + len(self.states) + i] = states[name]

    def add_report(self, t: float, prefix: np.ndarray, r: FrameReport) -> None:
        """A frame's report (`prefix`: the frame's columns shared by the estimators)."""
        row = self.rows.row()
        row[:PREFIX] = prefix
        row[X] = r.x[:5]
        row[VAR] = r.P.diagonal()[:5]
        row[ITER] = r.iterations
        row[NIS] = r.nis
        row[DOF] = r.dof
        if self.camera:
            predicted = np.asarray(r.predicted_xy, dtype=float).reshape(-1, 2)
            row[NPRED] = len(predicted)
            if len(predicted):
                self.predicted.reserve(len(predicted))[:] = predicted
        else:
            row[NPRED] = 0.0
        self._add_extras(t, r)

    def add_run(self, times: np.ndarray, prefix: np.ndarray, er: EstimatorRun) -> None:
        """A run of frames' reports, stacked (`prefix`: a row per frame of the columns shared by the estimators)."""
        block = self.rows.reserve(len(times))
        block[:, :PREFIX] = prefix
        reports = er.reports
        block[:, X] = reports.x
        block[:, VAR] = np.diagonal(reports.P, axis1=1, axis2=2)
        block[:, ITER] = reports.iterations
        block[:, NIS] = reports.nis
        block[:, DOF] = reports.dof
        stacked = reports.plain
        if self.camera:
            lengths, predicted = stacked_predictions(er.reports) if stacked else predictions(er.reports)
            block[:, NPRED] = lengths
            if len(predicted):
                self.predicted.reserve(len(predicted))[:] = predicted
        else:
            block[:, NPRED] = 0.0
        if stacked and self.state_rows is None:
            # the batched frames report no parameters and no further states: only those reported one by one may
            reported = [(times[k], r) for k, r in sorted(er.reports.made.items())]
        else:
            reported = zip(times, er.reports)
        for t, r in reported:
            self._add_extras(t, r)

    def _add_extras(self, t: float, r: FrameReport) -> None:
        """A report's parameters (self-calibrating estimators) and states beyond the body."""
        for param, (value, sigma) in r.parameters.items():
            buffer = self.parameters.get(param)
            if buffer is None:
                buffer = self.parameters[param] = RowBuffer(3, 64)
            buffer.row()[:] = (t, value, sigma)
        if self.state_rows is not None:
            self.add_states(t, r.states)


def predictions(reports) -> tuple[list[int], np.ndarray]:
    """The predicted image points of each report, stacked, and how many each frame has."""
    predicted = [np.asarray(r.predicted_xy, dtype=float).reshape(-1, 2) for r in reports]
    lengths = [len(p) for p in predicted]
    return lengths, (np.concatenate(predicted) if sum(lengths) else np.empty((0, 2)))


def stacked_predictions(reports: FrameReports) -> tuple[np.ndarray, np.ndarray]:
    """`predictions` of stacked reports, read from their parts without a `FrameReport` per frame (the
    frames reported one by one, `FrameReports.made`, from their reports), in frame order."""
    lengths = np.zeros(len(reports), dtype=int)
    points: list[tuple[int, np.ndarray]] = []  # (first frame, its points and those of the frames after it)
    for first, bounds, _, h in reports.parts:
        frames = np.arange(first, first + len(bounds) - 1)
        seen = reports.dof[frames] != 0
        m = np.diff(bounds)
        lengths[frames[seen]] = m[seen] // 2
        if np.all(seen | (m == 0)):  # the part's points in frame order, as they are stacked
            points.append((first, np.asarray(h[int(bounds[0]):int(bounds[-1])], dtype=float).reshape(-1, 2)))
            continue
        for k in np.flatnonzero(seen & (m > 0)).tolist():
            points.append((first + k, np.asarray(h[int(bounds[k]):int(bounds[k + 1])], dtype=float).reshape(-1, 2)))
    for k, report in reports.made.items():  # outside the parts
        predicted = np.asarray(report.predicted_xy, dtype=float).reshape(-1, 2)
        lengths[k] = len(predicted)
        points.append((k, predicted))
    points.sort(key=lambda part: part[0])
    return lengths, (np.concatenate([p for _, p in points]) if points else np.empty((0, 2)))

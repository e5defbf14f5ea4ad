"""The log as `kinetic-adaptive` buffers it: each camera frame with the wheel samples before it and its
usable measurements, and the propagation schedule through them all (`estimator/core/schedule.py`), which
the calibration plan and the final pass both take; the frames with landmarks (the calibration's windows)."""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property

import numpy as np

from ridelog.estimator.core.schedule import FrameSchedule, frame_schedule


@dataclass(frozen=True)
class BufferedFrame:
    """One camera frame: the wheel samples since the previous frame, and the usable measurements."""

    t: float
    times: np.ndarray  # (n,) wheel-sample times since the previous frame
    x_w: np.ndarray  # (n, 4)
    positions: np.ndarray  # (m, 3) landmarks used
    z: np.ndarray  # (2m,) stacked X, Y
    r_diag: np.ndarray  # (2m,) R's diagonal (the filter's `measurement_noise`)
    rejected: int


@dataclass(frozen=True)
class BufferedLog:
    """The buffered frames from the start time t0."""

    frames: tuple[BufferedFrame, ...]
    t0: float

    @cached_property
    def inputs(self) -> np.ndarray:
        """(samples, 4) every frame's x_w, stacked: the rows the schedule refers to."""
        parts = [fr.x_w.reshape(-1, 4) for fr in self.frames]
        return np.ascontiguousarray(np.concatenate(parts)) if parts else np.empty((0, 4))

    @cached_property
    def schedule(self) -> FrameSchedule:
        """The propagation from t0 (no input held yet) through every frame's samples to its time."""
        sample_bounds = np.cumsum([0, *(len(fr.times) for fr in self.frames)]).astype(np.int64)
        times = np.concatenate([np.asarray(fr.times, dtype=float) for fr in self.frames]) if self.frames else np.empty(0)
        return frame_schedule(self.t0, False, times, sample_bounds, np.array([fr.t for fr in self.frames], dtype=float))

    @cached_property
    def _measurements(self) -> np.ndarray:
        """(frames,) the measurements of each frame."""
        return np.array([len(fr.z) for fr in self.frames], dtype=np.int64)

    @cached_property
    def measured(self) -> np.ndarray:
        """The indices of the frames with landmarks."""
        return np.flatnonzero(self._measurements)

    @cached_property
    def _measurement_ends(self) -> np.ndarray:
        """(frames + 1,) the measurements in the frames [0, k) for each k."""
        return np.concatenate(([0], np.cumsum(self._measurements)))

    def measurement_count(self, frames: int | None = None) -> int:
        """The measurements in the frames [0, frames) (default: up to the last with landmarks)."""
        return int(self._measurement_ends[frames or self.window(None)])

    def window(self, measured: int | None) -> int:
        """The frames up to and including the `measured`-th frame with landmarks (None: the last one)."""
        if not len(self.measured):
            return 0
        if measured is None or measured > len(self.measured):
            measured = len(self.measured)
        return int(self.measured[max(measured, 1) - 1]) + 1


__all__ = ["BufferedFrame", "BufferedLog"]

"""Runs of frames in one compiled call: the camera filters' `propagate` + `update`, frame after
frame, with the same arithmetic (`CameraFilter.track`).

A run's wheel samples and usable measurements are laid out once (`FrameBatch`: the samples, their
propagation schedule, the measurements the filter's hooks give); `track_frames` then takes every
frame whose schedule is one run of equal steps of the batch's step length (eq 21 through
`propagate_linear`, eq 28 through `camera_iterated_update`) and stops before any other frame, which
the filter takes frame by frame.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np
from numba import njit

from ridelog.estimator.base import Observation
from ridelog.estimator.core.kernels import CameraArgs, FohStep, IterationSettings, Transition, camera_iterated_update, propagate_linear
from ridelog.estimator.core.observations import UsableObservations
from ridelog.estimator.core.schedule import CARRIED, STEP_RUN, FrameSchedule, frame_schedule


class FrameMeasurements(NamedTuple):
    """Every frame's usable measurements, stacked: frame k's are z/r_diag[bounds[k]:bounds[k + 1]],
    its landmark rows (X0 − h, Y0, Z0) rows[bounds[k] // 2:bounds[k + 1] // 2], at time frame_t[k]."""

    frame_t: np.ndarray  # (frames,)
    z: np.ndarray  # (measurements,)
    r_diag: np.ndarray  # (measurements,)
    rows: np.ndarray  # (measurements / 2, 3)
    bounds: np.ndarray  # (frames + 1,)


class FrameRuns(NamedTuple):
    """Each frame's single run of equal steps (where its schedule is one): the input rows
    first:last after the input row `before` (CARRIED: the filter's input)."""

    first: np.ndarray  # (frames,)
    last: np.ndarray  # (frames,)
    before: np.ndarray  # (frames,)


class PlantTables(NamedTuple):
    """A plant's one-step matrices for the batch's step and its n-step tables Φⁿ, Σ_{i<n} Φⁱ Q_d Φⁱᵀ."""

    Phi: np.ndarray
    G0: np.ndarray
    G1: np.ndarray
    powers: np.ndarray  # (m + 1, 5, 5)
    noise_sums: np.ndarray  # (m + 1, 5, 5)


class TrackInputs(NamedTuple):
    """What `track_frames` reads of the batch: the wheel inputs (the input before the batch `carried`), each
    frame's run of them and its measurements."""

    inputs: np.ndarray  # (samples, 4) `FrameBatch.inputs`
    carried: np.ndarray  # (4,) the filter's input (FrameRuns.before CARRIED)
    runs: FrameRuns
    measurements: FrameMeasurements


class TrackModel(NamedTuple):
    """The filter `track_frames` runs: the plant's tables, the camera of eq (28) and the iterated update's
    stopping rule, and whether frames are updated at all."""

    plant: PlantTables
    camera: CameraArgs
    iteration: IterationSettings
    use_camera: bool


class TrackOutputs(NamedTuple):
    """Per frame: the posterior, the update's iterations and NIS (NaN: no update), whether P is
    positive definite; per measurement: the innovation and h at the posterior."""

    x: np.ndarray  # (frames, 5)
    P: np.ndarray  # (frames, 5, 5)
    iterations: np.ndarray  # (frames,)
    nis: np.ndarray  # (frames,)
    innovation: np.ndarray  # (measurements,)
    h: np.ndarray  # (measurements,)
    positive: np.ndarray  # (frames,)


@dataclass(frozen=True)
class FrameBatch:
    """A run of frames laid out for `track_frames`."""

    inputs: np.ndarray  # (samples, 4) every frame's x_w, stacked
    schedule: FrameSchedule  # their propagation from the filter's state time, a segment per frame
    runs: FrameRuns
    single_run: np.ndarray  # (frames,) the frame's schedule is one run of equal steps
    step_ns: np.ndarray  # (frames,) that run's step [ns] (the plant's cache key, `LinearPlant.step`)
    measurements: FrameMeasurements
    rejected: list[int]  # per frame, the observations not used


_NO_Z, _NO_ROWS = np.empty(0), np.empty((0, 3))


def frame_batch(steps: list[tuple[np.ndarray, np.ndarray, Observation]], t: float, started: bool,
                usable: Callable[[Observation], UsableObservations], noise: Callable[[int], np.ndarray],
                landmark_rows: np.ndarray, use_camera: bool) -> FrameBatch:
    """The batch of (times, x_w, frame) steps from state time t (`started`: an input is held), with the
    filter's usable observations (`usable`) and measurement noise (`noise(landmarks)`, R's diagonal)."""
    frames = len(steps)
    used_all = [usable(step[2]) for step in steps]
    rejected = [used.rejected for used in used_all]
    measurement_bounds = np.zeros(frames + 1, dtype=np.int64)
    z_parts, r_parts, index_parts = [], [], []
    if use_camera:
        for used in used_all:
            m = len(used.landmarks)
            if m:
                z_parts.append(used.z)
                r_parts.append(noise(m))
                index_parts.append(used.landmarks)
        np.cumsum([used.z.size for used in used_all], out=measurement_bounds[1:])
    inputs, schedule, runs, single, step_ns, frame_t = _laid_out(steps, t, started)
    measurements = FrameMeasurements(
        frame_t=frame_t, z=np.concatenate(z_parts) if z_parts else _NO_Z,
        r_diag=np.concatenate(r_parts) if r_parts else _NO_Z,
        rows=np.ascontiguousarray(landmark_rows[np.concatenate(index_parts)]) if index_parts else _NO_ROWS,
        bounds=measurement_bounds)
    return FrameBatch(inputs=inputs, schedule=schedule, runs=runs, single_run=single, step_ns=step_ns,
                      measurements=measurements, rejected=rejected)


_last_layout: list = []  # (steps, t, started, layout) of the last run laid out


def _laid_out(steps: list[tuple[np.ndarray, np.ndarray, Observation]], t: float, started: bool) -> tuple:
    """(inputs, schedule, runs, single_run, step_ns, frame_t) of the steps from state time t: what the
    filters tracking the same run from the same state time share, laid out once for them all."""
    if _last_layout and _last_layout[0] is steps and _last_layout[1] == (t, started, len(steps)):
        return _last_layout[2]
    frames = len(steps)
    sample_bounds = np.zeros(frames + 1, dtype=np.int64)
    np.cumsum([len(step[0]) for step in steps], out=sample_bounds[1:])
    times = np.concatenate([np.asarray(s[0], dtype=float) for s in steps])
    inputs = np.ascontiguousarray(np.concatenate([np.asarray(s[1], dtype=float).reshape(-1, 4) for s in steps]))
    frame_t = np.array([s[2].t for s in steps], dtype=float)
    schedule = frame_schedule(t, started, times, sample_bounds, frame_t)
    single = (np.diff(schedule.segment_steps) == 1)
    op = np.minimum(schedule.segment_steps[:-1], max(len(schedule.kind) - 1, 0))
    if len(schedule.kind):
        single &= schedule.kind[op] == STEP_RUN
        runs = FrameRuns(schedule.first[op], schedule.last[op], schedule.before[op])
        step_ns = np.rint(schedule.dt[op] * 1e9).astype(np.int64)
    else:
        runs = FrameRuns(*(np.zeros(frames, dtype=np.int64),) * 3)
        step_ns = np.zeros(frames, dtype=np.int64)
    layout = (inputs, schedule, runs, single, step_ns, frame_t)
    _last_layout[:] = [steps, (t, started, len(steps)), layout]
    return layout


def covered_until(batch: FrameBatch, start: int) -> int:
    """Past the last of the frames start, start + 1, ... that `track_frames` can take with the step
    of frame start: each one run of equal steps of that step length."""
    if not batch.single_run[start]:
        return start
    ok = batch.single_run[start:] & (batch.step_ns[start:] == batch.step_ns[start])
    return start + (int(np.argmin(ok)) if not ok.all() else len(ok))


@njit(cache=True)
def track_frames(start, stop, x, P, frames, model, out):
    """Frames start … stop − 1 from (x, P), each propagated through its run (`propagate_linear` on the
    `TrackModel`'s plant, the input before the batch `frames.carried`) and updated on its landmarks
    (`camera_iterated_update`), the results in `out` (`TrackOutputs`). Stops after a frame whose covariance
    is not positive definite (out.positive[k] False), for the caller to repair; returns (frames done up to, x, P)."""
    runs, measurements, inputs, plant = frames.runs, frames.measurements, frames.inputs, model.plant
    for k in range(start, stop):
        a, b = runs.first[k], runs.last[k]
        before = frames.carried if runs.before[k] == CARRIED else inputs[runs.before[k]]
        x, P = propagate_linear(FohStep(plant.Phi, plant.G0, plant.G1), Transition(plant.powers[b - a], plant.noise_sums[b - a]),
                                x, P, before, inputs[a:b])
        m0, m1 = measurements.bounds[k], measurements.bounds[k + 1]
        out.iterations[k] = 0
        out.nis[k] = np.nan
        out.positive[k] = True
        if model.use_camera and m1 > m0:
            update = camera_iterated_update(x, P, measurements.z[m0:m1], measurements.r_diag[m0:m1],
                                            measurements.rows[m0 // 2 : m1 // 2], measurements.frame_t[k], model.camera,
                                            model.iteration)
            x, P = update.x, update.P
            out.iterations[k], out.nis[k], out.positive[k] = update.iterations, update.nis, update.positive
            out.innovation[m0:m1] = update.innovation
            out.h[m0:m1] = update.h
        out.x[k] = x
        out.P[k] = P
        if not out.positive[k]:
            return k + 1, x, P
    return stop, x, P


__all__ = ["FrameBatch", "FrameMeasurements", "FrameRuns", "PlantTables", "TrackInputs", "TrackModel", "TrackOutputs",
           "covered_until", "frame_batch", "track_frames"]

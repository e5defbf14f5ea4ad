"""The propagation schedule: which steps of the plant (21) a filter takes through its wheel samples.

Every filter on the body state (the camera filters, frame by frame and batched, and `kinetic-adaptive`'s
calibration and final runs) moves its state through the wheel-motion samples x_w by the same rule,
laid out here once:

- the first sample is held back to the state time (one step with the input held at it);
- a sample at (or, within 1e-12 s, before) the state time only replaces the input;
- the later samples are split into runs of equal steps (within 1e-12 s), each a first-order-hold run
  of n steps of dt (`LinearPlant.propagate`); a run of zero steps (a repeated time stamp) only
  replaces the input;
- optionally, a camera frame after the last sample is reached by one step with the input held.

The schedule depends on times only, never on the state, so a filter computes it for a whole run of
frames at once (compiled, `frame_schedule`) and takes the steps one by one (`segment_steps`), or a
compiled kernel takes them from the arrays.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
from numba import njit

#: Times closer than this [s] are one time.
TIME_TOLERANCE = 1e-12
#: Step kinds: a run of equal first-order-hold steps, one step with the input held.
STEP_RUN, HELD_STEP = 0, 1
#: The input row of "the input the filter held before the schedule" (zero if it had none).
CARRIED = -1


class FrameSchedule(NamedTuple):
    """The steps through the samples of consecutive segments (a segment: one frame's samples).

    Step i: kind[i], dt[i]; a STEP_RUN takes the input rows first[i]:last[i] after the input row
    before[i]; a HELD_STEP holds the input row first[i]. Rows index the samples the schedule was
    built from; CARRIED is the input before the schedule."""

    kind: np.ndarray  # (steps,) STEP_RUN or HELD_STEP
    dt: np.ndarray  # (steps,) the step length [s]
    first: np.ndarray  # (steps,) a run's first input row; a held step's input row
    last: np.ndarray  # (steps,) past a run's last input row
    before: np.ndarray  # (steps,) the input row before a run
    t_end: np.ndarray  # (steps,) the state time after the step
    segment_steps: np.ndarray  # (segments + 1,) segment k's steps are [b[k], b[k + 1])
    t_after: np.ndarray  # (segments,) the state time after segment k
    input_after: np.ndarray  # (segments,) the input row after segment k (CARRIED: unchanged)
    started: bool  # the first sample was taken (an input is held) by the end


class HeldStep(NamedTuple):
    """One step of dt with the input row `input` held (CARRIED: the filter's input, zero if none)."""

    dt: float
    input: int
    t_after: float


class StepRun(NamedTuple):
    """Steps of dt through the input rows first:last, after the input row `before`."""

    dt: float
    first: int
    last: int
    before: int
    t_after: float


@njit(cache=True)
def _schedule(t, started, times, sample_bounds, frame_t, hold_to_frames):
    segments = sample_bounds.shape[0] - 1
    capacity = times.shape[0] + 2 * segments + 1
    kind = np.empty(capacity, dtype=np.int64)
    dt = np.empty(capacity)
    first = np.empty(capacity, dtype=np.int64)
    last = np.empty(capacity, dtype=np.int64)
    before = np.empty(capacity, dtype=np.int64)
    t_end = np.empty(capacity)
    segment_steps = np.empty(segments + 1, dtype=np.int64)
    t_after = np.empty(segments)
    input_after = np.empty(segments, dtype=np.int64)
    steps = 0
    u = CARRIED
    segment_steps[0] = 0
    for k in range(segments):
        s0, s1 = sample_bounds[k], sample_bounds[k + 1]
        if s1 > s0:
            if not started:  # the first sample: held back to the state time
                if times[s0] > t + TIME_TOLERANCE:
                    kind[steps], dt[steps], first[steps], last[steps], before[steps] = HELD_STEP, times[s0] - t, s0, s0, s0
                    t = t_end[steps] = times[s0]
                    steps += 1
                started = True
            a = s0
            while a < s1 and times[a] <= t + TIME_TOLERANCE:  # at the state time: only the input moves
                u = a
                a += 1
            run_start = a
            while a < s1:  # runs of equal steps
                step = times[a] - (times[a - 1] if a > run_start else t)
                previous = step
                b = a + 1
                while b < s1:
                    this = times[b] - times[b - 1]
                    if abs(this - previous) >= TIME_TOLERANCE:
                        break
                    previous = this
                    b += 1
                if step > TIME_TOLERANCE:  # a zero step (a repeated time stamp) only moves the input
                    kind[steps], dt[steps], first[steps], last[steps], before[steps] = STEP_RUN, step, a, b, u
                    t_end[steps] = times[b - 1]
                    steps += 1
                u = b - 1
                t = times[b - 1]
                a = b
        if hold_to_frames and frame_t[k] > t + TIME_TOLERANCE:  # a frame between samples: hold the input
            kind[steps], dt[steps], first[steps], last[steps], before[steps] = HELD_STEP, frame_t[k] - t, u, u, u
            t = t_end[steps] = frame_t[k]
            steps += 1
        segment_steps[k + 1] = steps
        t_after[k] = t
        input_after[k] = u
    return (kind[:steps], dt[:steps], first[:steps], last[:steps], before[:steps], t_end[:steps], segment_steps, t_after,
            input_after, started)


_NO_FRAMES = np.empty(0)


def frame_schedule(t: float, started: bool, times: np.ndarray, sample_bounds: np.ndarray,
                   frame_t: np.ndarray | None = None) -> FrameSchedule:
    """The schedule from state time t through the samples `times` (increasing), segment k being
    times[sample_bounds[k]:sample_bounds[k + 1]]; `started`: the filter already holds an input.
    With frame_t (segments,), each segment ends at its frame's time (a held step to a frame after
    its last sample), as the filter's `update` then reaches it."""
    hold = frame_t is not None
    return FrameSchedule(*_schedule(float(t), bool(started), np.asarray(times, dtype=float),
                                    np.asarray(sample_bounds, dtype=np.int64),
                                    np.asarray(frame_t, dtype=float) if hold else _NO_FRAMES, hold))


def sample_schedule(t: float, started: bool, times: np.ndarray) -> FrameSchedule:
    """The schedule through one batch of samples (one segment, no frame time)."""
    return frame_schedule(t, started, times, np.array([0, len(times)], dtype=np.int64))


def segment_steps(schedule: FrameSchedule, segment: int) -> list[HeldStep | StepRun]:
    """Segment k's steps, named, in order (each with the state time after it)."""
    a, b = int(schedule.segment_steps[segment]), int(schedule.segment_steps[segment + 1])
    out: list[HeldStep | StepRun] = []
    if a == b:
        return out
    kinds, dts, ends = schedule.kind[a:b].tolist(), schedule.dt[a:b].tolist(), schedule.t_end[a:b].tolist()
    firsts, lasts, befores = schedule.first[a:b].tolist(), schedule.last[a:b].tolist(), schedule.before[a:b].tolist()
    for i in range(b - a):
        out.append(HeldStep(dts[i], firsts[i], ends[i]) if kinds[i] == HELD_STEP
                   else StepRun(dts[i], firsts[i], lasts[i], befores[i], ends[i]))
    return out


__all__ = ["CARRIED", "HELD_STEP", "STEP_RUN", "TIME_TOLERANCE", "FrameSchedule", "HeldStep", "StepRun",
           "frame_schedule", "sample_schedule", "segment_steps"]

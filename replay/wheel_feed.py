"""Wheel samples buffered until the frames take them, as wheel motion x_w once per frame.

The accelerometer samples (front and rear, paired by time) or the wheel-state rows wait in
buffers; a frame takes those at or before its time, turned into x_w by the wheel-motion source
(`replay.wheel_motion`). A run of frames takes each buffer once and cuts it at the frame times,
exactly as one take per frame would. For an estimator that takes the wheel states beside the
accelerometers (`Estimator.wheel_states`), the two are joined on the union of their times
(`joined_samples`).
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from ridelog.logformat import topics as T
from ridelog.replay.buffers import SampleBuffer, Samples
from ridelog.replay.logfile import LogSummary
from ridelog.replay.wheel_motion import AccelerometerWheelMotion, WheelStateMotion

_NO_ACCELERATIONS = Samples.empty((2,))
_NO_TIMES, _NO_MOTION = np.empty(0), np.empty((0, 4))  # [s]; (0, 4) x_w


class WheelSpan(NamedTuple):
    """The wheel samples up to a frame (times in s)."""

    times: np.ndarray  # (n,) times of the wheel motion
    x_w: np.ndarray  # (n, 4) wheel motion
    accel_t: np.ndarray  # (k,) times of the accelerometer samples
    accel: np.ndarray  # (k, 2) front and rear accelerations
    rejected: int  # non-finite wheel samples so far, replaced by the previous one
    joined_t: np.ndarray | None = None  # (j,) times of the joined samples (with `wheel_states`)
    joined: np.ndarray | None = None  # (j, 6) front and rear accelerations, x1, ẋ1, x2, ẋ2 (`joined_samples`)


class WheelRun(NamedTuple):
    """A run of frames' wheel samples: the accelerometer samples of the whole run (times in ns), a span
    per frame, and the run's wheel motion at once (what the spans' `times` and `x_w` concatenate to)."""

    accelerations: Samples
    spans: list[WheelSpan]
    times: np.ndarray  # (n,) times of the wheel motion [s]
    x_w: np.ndarray  # (n, 4) wheel motion


def joined_samples(accelerations: Samples, states: Samples) -> Samples:
    """The accelerometer samples (k, 2) and the wheel-state rows (m, 4) as (j, 6) rows on the union of
    their times: each row's accelerations, then (x1, ẋ1, x2, ẋ2), NaN where a channel has no row at that time."""
    a_t, s_t = accelerations.times, states.times
    a = np.asarray(accelerations.values, dtype=float).reshape(-1, 2)
    s = np.asarray(states.values, dtype=float).reshape(-1, 4)
    if np.array_equal(a_t, s_t):  # recorded logs: the channels share their timestamps
        return Samples(a_t, np.hstack((a, s)))
    times = np.union1d(a_t, s_t)
    out = np.full((times.size, 6), np.nan)
    out[np.searchsorted(times, a_t), :2] = a
    out[np.searchsorted(times, s_t), 2:] = s
    return Samples(times, out)


def wheel_sample_interval(summary: LogSummary, source: str) -> float:
    """The nominal sample interval [s] of the wheel channel the source reads (1 ms if unknown)."""
    ch = summary.channels.get(T.WHEEL_FRONT_ACCEL.topic if source == "accelerometer" else T.WHEEL_STATE.topic)
    rate = float(ch.metadata.get("rate_hz", "0") or 0) if ch else 0.0
    return 1.0 / rate if rate > 0 else 1e-3


class WheelFeed:
    """The buffered wheel samples of one replay and the wheel-motion source that turns them into x_w.

    `source`: "accelerometer" or "wheel-state"; `accelerations`: keep the accelerometer samples
    (for the source, or for the sinks); `wheel_states`: keep the wheel-state rows and join them to the
    accelerometer samples (for an estimator that takes both, `Estimator.wheel_states`)."""

    def __init__(self, source: str, accelerations: bool, wheel_states: bool = False) -> None:
        self.source = source
        self.accelerations = accelerations or wheel_states
        self.wheel_states = wheel_states
        self.front, self.rear, self.states = SampleBuffer(), SampleBuffer(), SampleBuffer((4,))
        self.motion: AccelerometerWheelMotion | WheelStateMotion | None = None

    def start(self, corner_hz: float, dt: float) -> None:
        """Create the wheel-motion source (before the first frame)."""
        if self.source == "accelerometer":
            self.motion = AccelerometerWheelMotion(corner_hz, dt)
        else:
            self.motion = WheelStateMotion()

    @property
    def keeps_states(self) -> bool:
        """Whether the wheel-state rows are buffered (for the source, or to be joined)."""
        return self.source == "wheel-state" or self.wheel_states

    @property
    def rejected(self) -> int:
        """Non-finite wheel samples so far."""
        return self.motion.rejected if self.motion else 0

    def accelerations_until(self, t_ns: int) -> Samples:
        """The buffered accelerometer samples up to t_ns, front and rear (k, 2) at the front's times."""
        if not self.accelerations:
            return _NO_ACCELERATIONS
        front_t, front = self.front.take_until(t_ns)
        rear_t, rear = self.rear.take_until(t_ns)
        front, rear = np.array(front, dtype=float), np.array(rear, dtype=float)
        if rear_t.size and not np.array_equal(rear_t, front_t):
            rear = np.interp(front_t, rear_t, rear)  # pair the rear samples with the front ones
        elif not rear_t.size:
            rear = np.zeros(front_t.size)
        return Samples(front_t, np.column_stack((front, rear)))

    def take_until(self, t_ns: int) -> WheelSpan:
        """The wheel samples up to t_ns."""
        return self.take_frames([t_ns]).spans[0]

    def take_frames(self, frame_ns: list[int], accel_spans: bool = True) -> WheelRun:
        """The wheel samples of a run of frames (their times in ns, increasing), as a take per frame would
        give them; with `accel_spans` False the spans leave out the accelerometer samples (the run has them)."""
        last = max(frame_ns)
        accelerations = self.accelerations_until(last)
        accel_t, accel = accelerations
        cut_accel = self.accelerations and (accel_spans or self.source == "accelerometer")
        accel_cuts = accelerations.cuts(frame_ns) if cut_accel else [slice(0, 0)] * len(frame_ns)
        states = self.states.take_until(last) if self.keeps_states else None
        if self.source == "accelerometer":
            wheel_t, wheel, wheel_cuts = accel_t, accel, accel_cuts
        else:
            wheel_t, wheel, wheel_cuts = states.times, states.values, states.cuts(frame_ns)
        # the whole run through the wheel-motion source at once: the same x_w as frame by frame (the
        # source carries its state from batch to batch), the rejected count taken at each frame's end
        motion, rejected_before = self.motion, self.motion.rejected
        if not wheel_t.size:
            x_all, bad = np.empty((0, 4)), np.zeros(0, dtype=np.int64)
        elif self.source == "accelerometer":
            x_all = motion.process(wheel[:, 0], wheel[:, 1])
            bad = (~np.isfinite(wheel[:, 0])).astype(np.int64) + ~np.isfinite(wheel[:, 1])
        else:
            x_all = motion.process(wheel)
            bad = (~np.isfinite(np.asarray(wheel, dtype=float).reshape(-1, 4)).all(axis=1)).astype(np.int64)
        rejected = (rejected_before + np.concatenate(([0], np.cumsum(bad)))).tolist()
        wheel_s = wheel_t / 1e9
        if accel_spans:
            accel_s = accel_t / 1e9
            spans = [WheelSpan(wheel_s[w], x_all[w] if w.stop > w.start else _NO_MOTION, accel_s[a], accel[a], rejected[w.stop])
                     for w, a in zip(wheel_cuts, accel_cuts)]
        else:
            spans = [WheelSpan(wheel_s[w], x_all[w] if w.stop > w.start else _NO_MOTION, _NO_TIMES, _NO_ACCELERATIONS.values,
                               rejected[w.stop]) for w in wheel_cuts]
        if self.wheel_states:
            joined = joined_samples(accelerations, states)
            joined_s = joined.times / 1e9
            spans = [span._replace(joined_t=joined_s[c], joined=joined.values[c]) for span, c in zip(spans, joined.cuts(frame_ns))]
        return WheelRun(accelerations, spans, wheel_s, np.asarray(x_all, dtype=float).reshape(-1, 4))

"""The estimators of a replay stepped through a run of frames: each tracks them all in one call
(`Estimator.track`), each frame with the wheel samples before it, its reports stacked once
(`EstimatorRun`).

An estimator propagates through the wheel motion x_w, shared by all, or, one that declares
`wheel_input = "accelerations"`, through the accelerometer samples themselves, joined to the
/wheel/state rows if it asks for them (`Estimator.wheel_states`).
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from ridelog.estimator.base import ACCELERATIONS, CameraModel, Estimator, FrameStep, LandmarkMap, Observation
from ridelog.replay.channels import wants_wheel_states
from ridelog.replay.reports import EstimatorRun
from ridelog.replay.wheel_feed import WheelRun


class SeenFrame(NamedTuple):
    """A frame processed, kept with its truth for the offline estimators' final reports."""

    frame: Observation
    truth: np.ndarray | None


class Stepper:
    """The estimators, in order, and what each propagates through."""

    def __init__(self, estimators: list[Estimator]) -> None:
        self.estimators = estimators
        # which estimators propagate through the accelerometer samples instead of x_w
        self.on_accelerations = [getattr(e, "wheel_input", None) == ACCELERATIONS for e in estimators]
        # and which of those take the wheel-state rows beside them (`Estimator.wheel_states`)
        self.with_states = [wants_wheel_states(e) for e in estimators]
        self.offline = [e for e in estimators if getattr(e, "offline", False)]
        self.frames_seen: list[SeenFrame] = []  # kept only for offline estimators

    @property
    def takes_accelerations(self) -> bool:
        """Whether an estimator propagates through the accelerometer samples."""
        return any(self.on_accelerations)

    def start(self, landmarks: LandmarkMap, camera: CameraModel, t0: float) -> None:
        for e in self.estimators:
            e.start(landmarks, camera, t0)

    def track(self, frames: list[Observation], wheel: WheelRun) -> list[EstimatorRun]:
        """Each estimator's run over the frames, each frame with its wheel samples (`wheel.spans`)."""
        steps = [FrameStep(span.times, span.x_w, frame) for span, frame in zip(wheel.spans, frames)]
        if not self.takes_accelerations:
            return [EstimatorRun.of(e.name, e.track(steps)) for e in self.estimators]
        accel_steps = [FrameStep(span.accel_t, span.accel, frame) for span, frame in zip(wheel.spans, frames)]
        joined_steps = [FrameStep(span.joined_t, span.joined, frame) for span, frame in zip(wheel.spans, frames)] \
            if any(self.with_states) else []
        return [EstimatorRun.of(e.name, e.track(joined_steps if j else accel_steps if a else steps))
                for e, a, j in zip(self.estimators, self.on_accelerations, self.with_states)]

    def seen(self, frames: list[Observation], truths: list[np.ndarray | None]) -> None:
        """Keep the frames processed for the offline estimators' final reports (if any)."""
        if self.offline:
            self.frames_seen.extend(map(SeenFrame, frames, truths))

    def online(self, tracked: list[EstimatorRun]) -> list[EstimatorRun]:
        """The runs of the online estimators, in order."""
        return [run for e, run in zip(self.estimators, tracked) if not getattr(e, "offline", False)]

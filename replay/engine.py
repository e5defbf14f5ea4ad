"""The replay engine: one pass over a log, feeding several estimators in log-time order.

The log comes in blocks (`replay.source.MessageBlock`: a chunk group's messages in log-time order,
as columns). Per block the engine decodes each sample channel in bulk (`replay.messages`) and
appends the rows to per-channel buffers (`replay.buffers`, `replay.wheel_feed`); the few other
messages (camera frames, camera info, map) are handled one by one at their place in the order. A
camera frame is held until the stream has passed its timestamp (so messages with equal timestamps
are all in, whatever their order in the file); then the wheel samples up to the frame are turned
into wheel motion x_w once, shared by all estimators, each estimator propagates through them (or,
one that declares `wheel_input = "accelerations"`, through the accelerometer samples themselves,
joined to the /wheel/state rows if it asks for them: `wheel_states`) and
updates with the frame, and one results row per estimator is kept (`replay.results.rows`), with the truth
at the frame time where the log has it (for the states beyond the body an estimator reports,
`Estimator.reported_states`: the wheel states, the road under each tyre and the accelerometer
biases). A frame only ever takes samples at or before its own time, and the blocks come in log-time
order, so buffering the rest of a block, or of the next blocks until `RUN_FRAMES` frames are ready,
first changes nothing; the sinks are given each run as it is processed (`FrameRun`, or frame by frame).

A sample whose log time repeats or goes back from the last one kept on its channel, and a camera
frame whose time does not come after the previous frame's, is dropped before the estimators see it
and counted (`ReplayOutcome.time_rejected`): each channel reaches the filters strictly in time order.

The engine puts together one module per concern: `replay.frame_order` (a block's messages in order,
the camera frames pending and ready), `replay.intake` (the sample channels into the wheel and truth
buffers), `replay.stepping` (the estimators through a run of frames), `replay.handoff` (the results
rows and the sinks), `replay.tally` (the counts of the outcome).
"""

from __future__ import annotations

import gc
from pathlib import Path

from ridelog.errors import LogError
from ridelog.estimator.base import Estimator
from ridelog.estimator.config import EstimatorSettings
from ridelog.logformat import topics as T
from ridelog.progress import progress_bar
from ridelog.replay.channels import check_channels, read_topics, required_topics
from ridelog.replay.frame_order import BlockWalk, FrameQueue
from ridelog.replay.handoff import RowKeeper, SinkFeed
from ridelog.replay.intake import SampleIntake, TruthFeed
from ridelog.replay.logfile import LogSummary, read_summary
from ridelog.replay.outcome import ReplayOutcome
from ridelog.replay.reports import EstimatorRun
from ridelog.replay.results.rows import TRUTH_COLUMNS
from ridelog.replay.sinks import FrameRun, ReplaySink, ResultsSink
from ridelog.replay.source import StreamStatus, iter_log_blocks
from ridelog.replay.stepping import Stepper
from ridelog.replay.tally import Tally
from ridelog.replay.wheel_feed import WheelFeed, wheel_sample_interval

#: Ready frames wait for this many before they are processed in one run (the blocks come in log-time
#: order, so the samples of later blocks are all after a ready frame's time), with sinks or without.
RUN_FRAMES = 400


class _Engine:
    """One replay: the blocks read in order (`BlockWalk`), the ready frames processed in runs
    (`Stepper`), the rows and the sinks given each run (`RowKeeper`, `SinkFeed`), the counts kept (`Tally`)."""

    def __init__(self, path: Path, summary: LogSummary, estimators: list[Estimator], settings: EstimatorSettings,
                 sinks: tuple[ReplaySink, ...] = (), results: ResultsSink | None = None) -> None:
        self.path, self.summary, self.settings = path, summary, settings
        self.tally = Tally()
        self.status = StreamStatus()
        self.stepper = Stepper(estimators)
        self.watch = SinkFeed(sinks)
        self.keeper = RowKeeper(estimators, results)
        source = settings.wheel_motion.source
        self.wheel = WheelFeed(source, accelerations=source == "accelerometer" or bool(sinks) or self.stepper.takes_accelerations,
                               wheel_states=any(self.stepper.with_states))
        # the truth of the states beyond the body, wanted if an estimator reports them
        self.truth = TruthFeed(path, road=any(getattr(e, "reported_states", ()) for e in estimators),
                               every=self.watch.truth_every, run_metadata=summary.metadata.get(T.RUN_METADATA, {}))
        self.frames = FrameQueue(path, settings.replay.frame_time == "arrival", self.tally)
        self.walk = BlockWalk(self.status, SampleIntake(path, self.wheel, self.truth, self.tally), self.frames, self.tally,
                              self.process_ready)
        self.started = False

    # -- per run of frames -----------------------------------------------------------------------
    def _start(self, t0: float) -> None:
        landmarks, camera = self.frames.landmarks, self.frames.camera
        if landmarks is None or camera is None:
            missing = T.MAP_LANDMARKS.topic if landmarks is None else T.CAMERA_INFO.topic
            raise LogError(f"{self.path}: no {missing} message before the first camera frame")
        self.wheel.start(self.settings.wheel_motion.corner_hz, wheel_sample_interval(self.summary, self.wheel.source))
        self.stepper.start(landmarks, camera, t0)
        self.watch.begin(self.summary, landmarks, camera, self.stepper.estimators)
        self.started = True

    def process_ready(self) -> None:
        """`_process_ready`, the cyclic garbage collector paused meanwhile (what a run makes lives until
        its rows are kept: a collection in between would only go through the heap again)."""
        if not self.frames.ready:
            return
        collecting = gc.isenabled()
        if collecting:
            gc.disable()
        try:
            self._process_ready()
        finally:
            if collecting:
                gc.enable()

    def _process_ready(self) -> None:
        """Process the ready frames: each estimator tracks them all in one call (`Stepper.track`); then
        the rows, frame by frame, and the sinks (a `FrameRun` at once, or samples + frame per frame), as
        if each frame had been processed on its own (the samples of a frame are the same, the buffers
        holding only later samples besides)."""
        if not self.frames.ready:
            return
        frames = self.frames.take_ready()
        if not self.started:
            self._start(0.0)
        frame_ns = [round(f.t * 1e9) for f in frames]
        # each frame's own accelerometer samples only where something takes them frame by frame
        wheel = self.wheel.take_frames(frame_ns, accel_spans=self.stepper.takes_accelerations or bool(self.watch.frame_by_frame))
        truth = self.truth.at_frames(frame_ns)
        truths = truth.as_list()
        tracked = self.stepper.track(frames, wheel)
        body = truth.values[:, TRUTH_COLUMNS] if truth.found.all() else None
        states = self.truth.states_at(truths, frame_ns) if self.truth.road is not None else None
        self.keeper.keep(tracked, frames, truths, body, [span.rejected for span in wheel.spans], states)
        self.stepper.seen(frames, truths)
        if self.watch.sinks:
            samples = self.truth.sink_samples_until(max(frame_ns))
            self.watch.show(frames, frame_ns, truths, wheel, self.stepper.online(tracked), samples)

    # -- the end -------------------------------------------------------------------------------
    def _finish(self) -> None:
        """Offline estimators (smoothers) revise every frame at the end: their rows replaced, the sinks
        given their reports; then the sinks the samples after the last frame."""
        self.keeper.hand_all()
        for e in self.stepper.offline:
            reports = e.finish()
            self.keeper.offline(e.name, reports, self.stepper.frames_seen, self.wheel.rejected)
            self.watch.offline(e.name, reports, self.stepper.frames_seen)
        if self.watch.sinks and self.started:
            end = 2**63 - 1
            span = self.wheel.take_until(end)
            self.watch.drain(span, self.truth.sink_samples_until(end))

    # -- the pass ------------------------------------------------------------------------------
    def run(self, progress: bool | None) -> ReplayOutcome:
        self.keeper.begin(self.stepper.estimators, self.summary)
        run = self.summary.metadata.get(T.RUN_METADATA, {})
        total = float(run.get("duration_s", self.summary.duration_s or 0.0))
        bar = progress_bar(progress, total=round(total, 3), unit="s", desc=f"replay {self.path.name}", leave=False)
        shown = 0.0
        topics = read_topics(self.wheel.source, self.wheel.accelerations, bool(self.watch.sinks),
                             road=self.truth.road is not None, wheel_states=self.wheel.wheel_states)
        with bar:
            for block in iter_log_blocks(self.path, self.status, topics):
                self.walk.handle_block(block)
                if len(self.frames.ready) >= RUN_FRAMES:
                    self.process_ready()
                t = int(block.log_time[-1]) / 1e9
                if t - shown >= 0.5:
                    bar.update(round(t - shown, 3))
                    shown = t
            self.frames.flush_before(None)
            self.process_ready()
            if not (self.started or self.status.complete):
                raise LogError(f"{self.path}: no camera frame before the damage ({self.status.problem})")
            self._finish()
        return self.tally.outcome(self.keeper.rows, self.summary, self.status, self.wheel.rejected)


def replay_log(
    path: str | Path, estimators: list[Estimator], settings: EstimatorSettings, progress: bool | None = None,
    sinks: tuple[ReplaySink, ...] = (), results: ResultsSink | None = None,
) -> ReplayOutcome:
    """Replay one log through the estimators, in one pass; sinks watch it happen. The results rows
    are kept in the outcome, or with `results` handed to it in batches (the outcome's rows then empty)."""
    summary = read_summary(path)
    try:
        check_channels(summary, required_topics(estimators, settings))
    except LogError as exc:
        if summary.complete:
            raise
        raise LogError(f"{exc} ({summary.problem})") from None
    return _Engine(Path(path), summary, estimators, settings, tuple(sinks), results).run(progress)


# Names importers take from here; each is defined in its own module.
__all__ = ["EstimatorRun", "FrameRun", "ReplayOutcome", "ReplaySink", "ResultsSink", "check_channels", "replay_log", "required_topics"]

"""A block's messages in log-time order: its samples buffered at once, its camera frames and other
one-off messages (camera info, map) one by one at their place in the order.

A camera frame is held (`FrameQueue.pending`) until the stream has passed its timestamp (so messages
with equal timestamps are all in, whatever their order in the file), then made ready
(`FrameQueue.ready`) to be processed with the other ready frames before the next map or camera
message, or later: a frame only ever takes samples at or before its own time. A frame whose time
does not come after the previous frame's is dropped and counted (`Tally.time_rejected`).
"""

from __future__ import annotations

from bisect import bisect_left
from collections.abc import Callable
from pathlib import Path

import numpy as np

from ridelog.estimator.base import CameraModel, LandmarkMap, Observation
from ridelog.logformat import messages as pb
from ridelog.logformat import topics as T
from ridelog.replay.intake import SampleIntake
from ridelog.replay.messages import camera_model, decode_message, landmark_map, observation, parse_frames
from ridelog.replay.source import MessageBlock, StreamStatus
from ridelog.replay.tally import Tally

_ONE_BY_ONE = (T.CAMERA_LANDMARKS.topic, T.CAMERA_INFO.topic, T.MAP_LANDMARKS.topic)


class FrameQueue:
    """The camera frames decoded, waiting for their processing point (`pending`) or past it (`ready`),
    and what they are seen with: the camera model and the landmark map (the last messages of each).
    `at_arrival`: a frame's time is its log time, else its publish time (the exposure)."""

    def __init__(self, path: Path, at_arrival: bool, tally: Tally) -> None:
        self.path, self.at_arrival, self.tally = path, at_arrival, tally
        self.pending: list[Observation] = []  # frames decoded, waiting for their processing point
        self.ready: list[Observation] = []  # frames past their processing point, to process in one go
        self.last_ns = -1  # the time of the last camera frame kept
        self.landmarks: LandmarkMap | None = None
        self.camera: CameraModel | None = None

    def _time_of(self, log_time: int, publish_time: int) -> int | None:
        """The frame's time; None (the frame counted and dropped) if it does not come after the last one's."""
        t_ns = log_time if self.at_arrival else publish_time
        if t_ns <= self.last_ns:  # a frame repeated, or out of time order
            self.tally.time_rejected += 1
            return None
        self.last_ns = t_ns
        return t_ns

    def add_parsed(self, frame: tuple[np.ndarray, np.ndarray], log_time: int, publish_time: int) -> None:
        """A camera frame parsed in bulk (`parse_frames`): as `handle_message` takes it."""
        t_ns = self._time_of(log_time, publish_time)
        if t_ns is not None:
            self.pending.append(Observation(t=t_ns / 1e9, ids=frame[0], xy=frame[1]))

    def handle_message(self, topic: str, data: bytes, log_time: int, publish_time: int) -> None:
        """A camera frame, camera info or map message."""
        if topic == T.CAMERA_LANDMARKS.topic:
            t_ns = self._time_of(log_time, publish_time)
            if t_ns is not None:
                msg = decode_message(pb.LandmarkFrame, data, log_time, topic, self.path)
                self.pending.append(observation(msg, t_ns / 1e9))
        elif topic == T.CAMERA_INFO.topic:
            self.camera = camera_model(decode_message(pb.CameraInfo, data, log_time, topic, self.path), self.path)
        elif topic == T.MAP_LANDMARKS.topic:
            msg = decode_message(pb.LandmarkMap, data, log_time, topic, self.path)
            self.landmarks = landmark_map(msg)
            self.tally.map_rejected += len(msg.landmarks) - len(self.landmarks.ids)

    def flush_before(self, t_ns: int | None) -> None:
        """Make every pending frame strictly before t_ns (all of them if None) ready: it is processed,
        in order with the other ready frames, before the next one-off message or later."""
        while self.pending and (t_ns is None or self.pending[0].t * 1e9 < t_ns - 0.5):
            self.ready.append(self.pending.pop(0))

    def take_ready(self) -> list[Observation]:
        """The ready frames, in order; none are left ready."""
        frames, self.ready = self.ready, []
        return frames


class BlockWalk:
    """Takes the blocks of a log in order: the samples to the intake, the one-off messages to the frame
    queue at their place, every pending frame made ready where the message-by-message order would
    have; `process_ready` is called where the ready frames must be processed (before a map or camera
    message)."""

    def __init__(self, status: StreamStatus, intake: SampleIntake, frames: FrameQueue, tally: Tally,
                 process_ready: Callable[[], None]) -> None:
        self.status, self.intake, self.frames, self.tally = status, intake, frames, tally
        self.process_ready = process_ready
        self.channel_topics: dict[int, str] = {}

    def handle_block(self, block: MessageBlock) -> None:
        """Buffer the block's samples, then handle its frames and one-off messages in log-time order,
        making every pending frame ready where the message-by-message order would have."""
        log_time = block.log_time
        events: dict[int, str] = {}  # position -> topic, for the messages handled one by one
        counts = self.tally.counts
        for cid, rows in channel_rows(block.channel_id).items():
            topic = self._topic(cid)
            counts[topic] = counts.get(topic, 0) + rows.size
            if topic in _ONE_BY_ONE:
                events.update(dict.fromkeys(rows.tolist(), topic))
            else:
                self.intake.add(topic, block, rows)
        # A frame is made ready before the first later message past its time (`FrameQueue.flush_before`):
        # the positions where that can happen are all there is to visit besides the events.
        stops = set(events)
        pending = self.frames.pending
        if pending:
            stops.update(np.searchsorted(log_time, [_frame_ns(f) for f in pending], side="right").tolist())
        frames_at = np.sort(np.array([p for p, topic in events.items() if topic == T.CAMERA_LANDMARKS.topic], dtype=np.int64))
        if frames_at.size:
            t_ns = (log_time if self.frames.at_arrival else block.publish_time)[frames_at]
            stops.update(np.maximum(frames_at + 1, np.searchsorted(log_time, t_ns, side="right")).tolist())
        parsed = dict(zip(frames_at.tolist(), parse_frames(block, frames_at))) if frames_at.size else {}
        visits = sorted(stops)
        visits = visits[: bisect_left(visits, len(block))]
        # camera frames alone: the visits only move frames to `ready`
        if not (len(events) == frames_at.size and self._frames_alone(block, frames_at, parsed, visits[-1] if visits else None)):
            self._visit(block, events, parsed, visits)

    def _frames_alone(self, block: MessageBlock, frames_at: np.ndarray, parsed: dict, last: int | None) -> bool:
        """`_visit` of a block whose messages handled one by one are all camera frames: nothing is processed
        before the block's end, so the frames are taken in order and made ready at the last visit (the
        pending frames before the last visit's time, as the visits one after the other would). True: done."""
        positions = frames_at.tolist()
        for p, log_ns, publish_ns in zip(positions, block.log_time[frames_at].tolist(), block.publish_time[frames_at].tolist()):
            if p == last:  # a frame at the last visit comes after its flush
                break
            self._frame_at(block, p, parsed, log_ns, publish_ns)
        if last is None:
            return True
        if self.frames.pending:
            self.frames.flush_before(int(block.log_time[last]))
        if positions and positions[-1] == last:
            self._frame_at(block, last, parsed, int(block.log_time[last]), int(block.publish_time[last]))
        return True

    def _frame_at(self, block: MessageBlock, p: int, parsed: dict, log_ns: int, publish_ns: int) -> None:
        frame = parsed.get(p)
        if frame is not None:
            self.frames.add_parsed(frame, log_ns, publish_ns)
        else:
            self.frames.handle_message(T.CAMERA_LANDMARKS.topic, block.payload(p), log_ns, publish_ns)

    def _visit(self, block: MessageBlock, events: dict[int, str], parsed: dict, visits: list[int]) -> None:
        """Go through the block's visits (positions) in order: the pending frames before each one's time
        made ready, then its message handled (the ready frames processed before a map or camera message)."""
        at = np.array(visits, dtype=np.int64)
        frames = self.frames
        for p, log_ns, publish_ns in zip(visits, block.log_time[at].tolist(), block.publish_time[at].tolist()):
            if frames.pending:
                frames.flush_before(log_ns)
            topic = events.get(p)
            if topic is not None:
                if topic != T.CAMERA_LANDMARKS.topic:
                    self.process_ready()  # the frames before a map or camera message see the old ones
                frame = parsed.get(p)
                if frame is not None:
                    frames.add_parsed(frame, log_ns, publish_ns)
                else:
                    frames.handle_message(topic, block.payload(p), log_ns, publish_ns)

    def _topic(self, cid: int) -> str:
        topic = self.channel_topics.get(cid)
        if topic is None:
            ch = self.status.channels.get(cid)
            topic = self.channel_topics[cid] = ch.topic if ch else ""
        return topic


def channel_rows(channel_id: np.ndarray) -> dict[int, np.ndarray]:
    """Channel id → the positions of its messages in a block (ascending), as `MessageBlock.rows_of`
    gives them, the ids present found by one count instead of a sort."""
    ids = np.flatnonzero(np.bincount(channel_id)).tolist()
    if len(ids) == 1:
        return {ids[0]: np.arange(channel_id.size)}
    return {c: np.flatnonzero(channel_id == c) for c in ids}


def _frame_ns(frame: Observation) -> int:
    return round(frame.t * 1e9)

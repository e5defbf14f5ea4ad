"""The sample channels of the blocks, buffered until the camera frames take them.

Each sample channel's rows of a block are kept in time order (a row whose log time repeats or goes
back from the last one kept on its channel is dropped and counted, `Tally.time_rejected`), decoded
in bulk (`replay.messages`) and buffered: the wheel channels in the `WheelFeed`, the truth in the
`TruthFeed`, which finds the truth at each frame time, the road's truth under the tyres (for the
states beyond the body an estimator reports) and every n-th truth and road sample the sinks get.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ridelog.logformat import messages as pb
from ridelog.logformat import topics as T
from ridelog.logformat.blocks import BlockDecoder
from ridelog.replay.buffers import EncodedTruthBuffer, SampleBuffer, TruthBuffer, TruthRows
from ridelog.replay.messages import decode_rows, undecodable
from ridelog.replay.results.rows import StateTruth
from ridelog.replay.sinks import SinkSamples
from ridelog.replay.source import MessageBlock
from ridelog.replay.tally import Tally
from ridelog.replay.wheel_feed import WheelFeed

_ACCEL = BlockDecoder(pb.WheelAcceleration)
_TRUTH = BlockDecoder(pb.TruthState)
_ROAD = BlockDecoder(pb.RoadInput)
_WHEEL = BlockDecoder(pb.WheelState)


class TruthFeed:
    """The truth channels of one replay: /truth/state rows, decoded where a frame uses one; with
    `road`, the /truth/road rows (for the states beyond the body); with `every`, every n-th row of
    each for the sinks (0: none)."""

    def __init__(self, path: Path, road: bool, every: int, run_metadata: dict[str, str]) -> None:
        self.path = path
        self.truth = EncodedTruthBuffer(_TRUTH)
        self.road = TruthBuffer(3) if road else None
        self.every = every
        self.run_metadata = run_metadata
        self.state_truth: StateTruth | None = None  # made at its first use
        self.truth_samples, self.road_samples = SampleBuffer((len(_TRUTH.field_names),)), SampleBuffer((3,))

    def extend_truth(self, block: MessageBlock, rows: np.ndarray, before: int) -> None:
        """A block's /truth/state rows (`before`: the channel's rows kept so far)."""
        # decoded where a frame uses a row (an undecodable one fails only then)
        self.truth.extend(block.log_time[rows], block.data, block.offset[rows], block.length[rows])
        if self.every:
            kept = rows[self._decimated(rows.size, before)]
            self.truth_samples.extend(block.log_time[kept], decode_rows(_TRUTH, block, kept, T.TRUTH_STATE.topic, self.path).values)

    def extend_road(self, block: MessageBlock, rows: np.ndarray, before: int) -> None:
        """A block's /truth/road rows (`before`: the channel's rows kept so far)."""
        if self.road is not None:
            self.road.extend(block.log_time[rows], _ROAD.decode(block.data, block.offset[rows], block.length[rows]), before)
        if self.every:
            kept = rows[self._decimated(rows.size, before)]
            self.road_samples.extend(block.log_time[kept], decode_rows(_ROAD, block, kept, T.TRUTH_ROAD.topic, self.path).values)

    def _decimated(self, n: int, before: int) -> slice:
        """Which of n new samples the sinks get: every `every`-th message of the channel."""
        return slice((-before) % self.every, n, self.every)

    def at_frames(self, frame_ns: list[int]) -> TruthRows:
        """The truth at each frame time (the last at or before it: frames arrive late when the camera
        has latency); a LogError for the first frame whose truth protobuf cannot decode."""
        found = self.truth.rows_at(frame_ns)
        if found.errors:
            k = min(found.errors)
            raise undecodable(self.path, T.TRUTH_STATE.topic, int(found.log_ns[k]), found.errors[k])
        return found

    def states_at(self, truths: list[np.ndarray | None], frame_ns: list[int]) -> list[dict[str, float]]:
        """The truth of the states beyond the body at each frame (`StateTruth.at`; needs `road`)."""
        if self.state_truth is None:
            self.state_truth = StateTruth.of_run(self.run_metadata)
        out = []
        for truth, t_ns in zip(truths, frame_ns):
            road = self.road.at(t_ns)
            if road is not None and road.error is not None:
                raise undecodable(self.path, T.TRUTH_ROAD.topic, road.log_ns, road.error)
            out.append(self.state_truth.at(truth, road.row if road is not None else None))
        return out

    def sink_samples_until(self, t_ns: int) -> SinkSamples:
        """The sinks' truth and road samples up to t_ns."""
        return SinkSamples(self.truth_samples.take_until(t_ns), self.road_samples.take_until(t_ns))


class SampleIntake:
    """Takes a block's rows of each sample channel: those in time order into the wheel and truth feeds."""

    def __init__(self, path: Path, wheel: WheelFeed, truth: TruthFeed, tally: Tally) -> None:
        self.path, self.wheel, self.truth, self.tally = path, wheel, truth, tally
        self.kept: dict[str, int] = {}  # samples kept per channel
        self.last_ns: dict[str, int] = {}  # the log time of the last sample kept per channel

    def add(self, topic: str, block: MessageBlock, rows: np.ndarray) -> None:
        """The rows of a sample channel in a block (positions, ascending)."""
        self._buffer(topic, block, self._in_time_order(topic, rows, block.log_time[rows]))

    def _in_time_order(self, topic: str, rows: np.ndarray, times: np.ndarray) -> np.ndarray:
        """The rows of a sample channel whose log time comes after every earlier one kept; the others are counted."""
        last = self.last_ns.get(topic, -1)
        if times[0] > last and (times.size == 1 or bool(np.all(times[1:] > times[:-1]))):
            self.last_ns[topic] = int(times[-1])
            return rows
        keep = times > np.maximum.accumulate(np.concatenate(([last], times[:-1])))
        self.tally.time_rejected += int(keep.size - np.count_nonzero(keep))
        self.last_ns[topic] = max(last, int(times.max()))
        return rows[keep]

    def _buffer(self, topic: str, block: MessageBlock, rows: np.ndarray) -> None:
        """Decode and buffer a sample channel's rows of a block (those in time order)."""
        if not rows.size:
            return
        before = self.kept.get(topic, 0)  # the channel's samples kept so far
        self.kept[topic] = before + rows.size
        wheel = self.wheel
        if topic in (T.WHEEL_FRONT_ACCEL.topic, T.WHEEL_REAR_ACCEL.topic):
            if wheel.accelerations:
                values = decode_rows(_ACCEL, block, rows, topic, self.path).values[:, 0]
                (wheel.front if topic == T.WHEEL_FRONT_ACCEL.topic else wheel.rear).extend(block.log_time[rows], values)
        elif topic == T.WHEEL_STATE.topic:
            if wheel.keeps_states:
                wheel.states.extend(block.log_time[rows], decode_rows(_WHEEL, block, rows, topic, self.path).values)
        elif topic == T.TRUTH_STATE.topic:
            self.truth.extend_truth(block, rows, before)
        elif topic == T.TRUTH_ROAD.topic:
            self.truth.extend_road(block, rows, before)

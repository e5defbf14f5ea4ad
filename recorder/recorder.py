"""Scenario → simulation → sensors → MCAP: the recorder.

Streams in blocks of one flush interval (default one simulated second): memory stays flat
whatever the duration (the blocks are made one at a time, and the chunk indexes mcap's Writer would
hold until the end wait in a temporary file: recorder/writer.py), every block ends in a closed chunk
flushed to disk (a killed recorder leaves every closed chunk readable), and the file is written under
NAME.part and renamed when complete, so no half-written file ever carries the final name; a recording
that fails removes its NAME.part. `estimate_size` tells, from a trial recording, how much disk a
recording needs (`ridelog record` refuses one that will not fit: `check_log_fits`).
"""

from __future__ import annotations

import dataclasses
import io
import json
import math
import os
import tempfile
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import BinaryIO

import numpy as np
import tomli_w
from mcap.writer import LIBRARY_IDENTIFIER, CompressionType, Writer
from mcap_protobuf.schema import build_file_descriptor_set
from tqdm import tqdm

import ridelog
from ridelog.errors import RidelogError, RidelogFailure, UsageError
from ridelog.logformat import messages as pb
from ridelog.logformat import topics as T
from ridelog.logformat.encoding import DoubleMessageEncoder
from ridelog.logformat.integrity import seal
from ridelog.outputs import format_bytes, free_space
from ridelog.recorder.scenario import Scenario, flatten, scenario_to_dict
from ridelog.recorder.sensors import (
    BodyPose,
    Tracking,
    accelerometer_samples,
    accelerometer_sigma,
    camera_observations,
    noisy_wheel_states,
)
from ridelog.recorder.simulation import TruthBlock, block_steps_for, simulate
from ridelog.recorder.writer import SpooledIndexWriter

_COMPRESSION = {"zstd": CompressionType.ZSTD, "lz4": CompressionType.LZ4, "none": CompressionType.NONE}
_TRUTH = DoubleMessageEncoder(pb.TruthState)
_ROAD = DoubleMessageEncoder(pb.RoadInput)
_ACCEL = DoubleMessageEncoder(pb.WheelAcceleration)
_WHEEL = DoubleMessageEncoder(pb.WheelState)


@dataclass
class RecordSummary:
    """What a recording wrote."""

    path: Path
    messages: dict[str, int] = field(default_factory=dict)
    accel_bias: tuple[float, float] = (0.0, 0.0)

    @property
    def total(self) -> int:
        return sum(self.messages.values())


@dataclass(frozen=True)
class RandomStreams:
    """Independent random streams, one per source, spawned from the scenario's seed, so that
    changing one sensor's settings does not change the random numbers of the others."""

    road: np.random.Generator
    accelerometer: np.random.Generator
    wheel_state: np.random.Generator
    camera: np.random.Generator
    survey: np.random.Generator
    latency: np.random.Generator

    @classmethod
    def from_seed(cls, seed: int) -> RandomStreams:
        children = np.random.SeedSequence(seed).spawn(6)
        return cls(*(np.random.Generator(np.random.PCG64(c)) for c in children))


def channel_plan(scenario: Scenario) -> list[tuple[T.ChannelSpec, float]]:
    """The channels a scenario writes, with their rates (0 for written once)."""
    plan = [
        (T.CAMERA_INFO, 0.0),
        (T.MAP_LANDMARKS, 0.0),
        (T.TRUTH_LANDMARKS, 0.0),
        (T.TRUTH_STATE, float(scenario.internal_rate_hz)),
        (T.TRUTH_ROAD, float(scenario.internal_rate_hz)),
        (T.WHEEL_FRONT_ACCEL, float(scenario.accelerometer.rate_hz)),
        (T.WHEEL_REAR_ACCEL, float(scenario.accelerometer.rate_hz)),
    ]
    if scenario.wheel_state.enabled:
        plan.append((T.WHEEL_STATE, float(scenario.wheel_state.rate_hz)))
    plan.append((T.CAMERA_LANDMARKS, float(scenario.camera.rate_hz)))
    return plan


def scenario_metadata(scenario: Scenario) -> dict[str, str]:
    """Every scenario parameter as dotted key → JSON text (MCAP metadata is str → str)."""
    return {k: v if isinstance(v, str) else json.dumps(v) for k, v in flatten(scenario_to_dict(scenario)).items()}


class Recorder:
    """Writes one scenario to one MCAP file."""

    def __init__(self, scenario: Scenario, out: Path, progress: bool | None = None) -> None:
        self.scenario = scenario
        self.out = Path(out)
        self.progress = progress
        self.streams = RandomStreams.from_seed(scenario.seed)
        self.summary = RecordSummary(path=self.out)
        self._channel_ids: dict[str, int] = {}

    # -- public ------------------------------------------------------------------------------
    def run(self) -> RecordSummary:
        """Write the log to NAME.part, renamed to NAME when complete. A recording that fails (a write error,
        no memory) removes its NAME.part; an interrupted one (Ctrl-C) keeps it, readable up to its last
        closed chunk (docs/cli.md)."""
        self.out.parent.mkdir(parents=True, exist_ok=True)
        partial = self.out.with_name(self.out.name + ".part")
        if partial.exists():
            raise RidelogError(
                f"{partial} exists (an interrupted recording?): move or delete it, or choose another output"
            )
        try:
            with open(partial, "wb") as stream, tempfile.TemporaryFile(dir=partial.parent) as spool:
                self.write(stream, spool)
            os.replace(partial, self.out)
        except Exception:
            partial.unlink(missing_ok=True)
            raise
        return self.summary

    def write(
        self, stream: BinaryIO, spool: BinaryIO, on_block: Callable[[TruthBlock | None, int, int], None] | None = None,
    ) -> RecordSummary:
        """Write the log to `stream`; its chunk indexes wait in `spool` (a temporary file) until the end.
        `on_block(block, stream bytes, spool bytes)` is called once the set-up records are written (block None)
        and after each recorded block is flushed."""
        sc = self.scenario
        rng_a = self.streams.accelerometer
        bias = np.array(sc.accelerometer.bias) + rng_a.normal(0.0, sc.accelerometer.bias_sigma, 2)
        self.summary.accel_bias = (float(bias[0]), float(bias[1]))
        writer = SpooledIndexWriter(
            stream, spool, chunk_size=sc.log.chunk_size, compression=_COMPRESSION[sc.log.compression]
        )
        writer.start(profile=T.PROFILE, library=f"ridelog {ridelog.__version__}; {LIBRARY_IDENTIFIER}")
        self._register(writer)
        self._write_header_records(writer, bias)
        self._write_static(writer)
        writer.flush()
        if on_block is not None:
            on_block(None, stream.tell(), writer.spooled)
        with tqdm(
            total=sc.steps, unit="step", unit_scale=True, desc=f"record {sc.name}",
            disable=None if self.progress is None else not self.progress, leave=False,
        ) as bar:
            for block in simulate(sc, self.streams.road, block_steps_for(sc)):
                if block.k[-1] < 0:
                    continue  # run-in: simulated, not recorded
                self._write_block(writer, block, bias)
                writer.flush()
                bar.update(block.k.size)
                if on_block is not None:
                    on_block(block, stream.tell(), writer.spooled)
        writer.finish()
        return self.summary

    # -- set-up records ----------------------------------------------------------------------
    def _register(self, writer: Writer) -> None:
        schema_ids: dict[str, int] = {}
        for spec, rate in channel_plan(self.scenario):
            if spec.schema_name not in schema_ids:
                schema_ids[spec.schema_name] = writer.register_schema(
                    name=spec.schema_name, encoding="protobuf",
                    data=build_file_descriptor_set(spec.message).SerializeToString(),
                )
            self._channel_ids[spec.topic] = writer.register_channel(
                topic=spec.topic, message_encoding="protobuf", schema_id=schema_ids[spec.schema_name],
                metadata={"rate_hz": repr(rate), "units": spec.units, "description": spec.description},
            )
            self.summary.messages[spec.topic] = 0

    def _write_header_records(self, writer: Writer, bias: np.ndarray) -> None:
        sc = self.scenario
        writer.add_metadata(T.SCENARIO_METADATA, seal(T.SCENARIO_METADATA, scenario_metadata(sc)))
        writer.add_metadata(
            T.RUN_METADATA,
            seal(T.RUN_METADATA, {
                "scenario": sc.name,
                "seed": str(sc.seed),
                "ridelog_version": ridelog.__version__,
                "duration_s": repr(sc.duration),
                "road": sc.road.kind,
                "initial": sc.initial.mode,
                "wheel_state": "on" if sc.wheel_state.enabled else "off",
                "truth.accel_bias_front": repr(float(bias[0])),
                "truth.accel_bias_rear": repr(float(bias[1])),
            }),
        )
        toml_text = tomli_w.dumps(scenario_to_dict(sc)).encode()
        writer.add_attachment(
            create_time=0, log_time=0, name=T.SCENARIO_ATTACHMENT, media_type="application/toml", data=toml_text
        )

    def _write_static(self, writer: Writer) -> None:
        sc = self.scenario
        cam = sc.camera
        info = pb.CameraInfo(
            focal_length=cam.focal_length, d0=cam.d0, l=cam.l, image_width=cam.image_width,
            image_height=cam.image_height, columns=cam.columns, rows=cam.rows, rate_hz=cam.rate_hz,
            tracking_sigma_px=cam.tracking_sigma_px, quantized=cam.quantize, cg_height=sc.vehicle.h,
        )
        self._add(writer, T.CAMERA_INFO, 0, info.SerializeToString(), 0)
        truth = np.array([row[1:] for row in sc.landmarks.positions], dtype=float)
        ids = [row[0] for row in sc.landmarks.positions]
        surveyed = truth + sc.landmarks.survey_sigma * self.streams.survey.standard_normal(truth.shape)
        for spec, positions, sigma in (
            (T.MAP_LANDMARKS, surveyed, sc.landmarks.survey_sigma),
            (T.TRUTH_LANDMARKS, truth, 0.0),
        ):
            msg = pb.LandmarkMap(survey_sigma=sigma)
            for i, p in zip(ids, positions):
                msg.landmarks.add(id=i, x=p[0], y=p[1], z=p[2])
            self._add(writer, spec, 0, msg.SerializeToString(), 0)

    # -- the per-block hot path --------------------------------------------------------------
    def _write_block(self, writer: Writer, block: TruthBlock, bias: np.ndarray) -> None:
        sc = self.scenario
        k, step_ns = block.k, sc.step_ns
        parts: list[tuple] = []  # (channel, steps, data[, arrival delay in ns])

        v = np.full(k.size, sc.speed)
        truth = np.column_stack((block.state, v, sc.speed * block.t, block.accel))
        parts.append((T.TRUTH_STATE, k, _TRUTH.encode(truth)))
        parts.append((T.TRUTH_ROAD, k, _ROAD.encode(np.column_stack((block.road, block.s_front)))))

        acc = sc.accelerometer
        sel = k % (sc.internal_rate_hz // acc.rate_hz) == 0
        sigma = accelerometer_sigma(acc.noise_density, acc.rate_hz)
        rng = self.streams.accelerometer
        for spec, column, b in ((T.WHEEL_FRONT_ACCEL, 0, bias[0]), (T.WHEEL_REAR_ACCEL, 1, bias[1])):
            samples = accelerometer_samples(block.accel[sel, column], b, sigma, rng)
            parts.append((spec, k[sel], _ACCEL.encode(samples[:, None])))

        ws = sc.wheel_state
        if ws.enabled:
            sel = k % (sc.internal_rate_hz // ws.rate_hz) == 0
            noisy = noisy_wheel_states(block.state[sel, :4], np.array(ws.variance_ratio), self.streams.wheel_state)
            parts.append((T.WHEEL_STATE, k[sel], _WHEEL.encode(noisy)))

        parts.append(self._camera_frames(block))

        channel_order = {spec.topic: i for i, (spec, _) in enumerate(channel_plan(sc))}
        publish = np.concatenate([p[1] for p in parts]) * step_ns  # when measured (exposure)
        delay = np.concatenate([p[3] if len(p) > 3 else np.zeros(p[1].size, dtype=np.int64) for p in parts])
        arrival = publish + delay  # when it reached the recorder: MCAP log_time
        order_key = np.concatenate([np.full(p[1].size, channel_order[p[0].topic]) for p in parts])
        data = [d for p in parts for d in p[2]]
        ids = np.concatenate([np.full(p[1].size, self._channel_ids[p[0].topic]) for p in parts])
        sequence = np.concatenate([p[1] // max(1, self._decimation(p[0])) for p in parts])
        counts = {p[0].topic: p[1].size for p in parts}
        for i in np.lexsort((order_key, arrival)).tolist():
            writer.add_message(int(ids[i]), int(arrival[i]), data[i], int(publish[i]), int(sequence[i]))
        for topic, n in counts.items():
            self.summary.messages[topic] += n

    def _camera_frames(self, block: TruthBlock) -> tuple:
        sc = self.scenario
        cam = sc.camera
        decimation = sc.internal_rate_hz // cam.rate_hz
        landmarks = np.array([row[1:] for row in sc.landmarks.positions], dtype=float)
        ids = [row[0] for row in sc.landmarks.positions]
        geometry, tracking = cam.geometry, Tracking(cam.tracking_sigma_px, cam.quantize)
        steps = block.k[block.k % decimation == 0]
        data = []
        for k in steps.tolist():
            j = k - int(block.k[0])
            pose = BodyPose(block.state[j, 4], block.state[j, 6], sc.speed * block.t[j])
            visible, X, Y = camera_observations(landmarks, pose, geometry, sc.vehicle.h, tracking, self.streams.camera)
            frame = pb.LandmarkFrame(frame=k // decimation)
            for i in np.flatnonzero(visible).tolist():
                frame.observations.add(id=ids[i], x=float(X[i]), y=float(Y[i]))
            data.append(frame.SerializeToString())
        latency = cam.latency + cam.latency_jitter * self.streams.latency.uniform(0.0, 1.0, steps.size)
        return T.CAMERA_LANDMARKS, steps, data, np.round(latency * 1e9).astype(np.int64)

    def _decimation(self, spec: T.ChannelSpec) -> int:
        sc = self.scenario
        rates = {
            T.WHEEL_FRONT_ACCEL.topic: sc.accelerometer.rate_hz,
            T.WHEEL_REAR_ACCEL.topic: sc.accelerometer.rate_hz,
            T.WHEEL_STATE.topic: sc.wheel_state.rate_hz,
            T.CAMERA_LANDMARKS.topic: sc.camera.rate_hz,
        }
        return sc.internal_rate_hz // rates.get(spec.topic, sc.internal_rate_hz)

    def _add(self, writer: Writer, spec: T.ChannelSpec, t_ns: int, data: bytes, seq: int) -> None:
        writer.add_message(self._channel_ids[spec.topic], t_ns, data, t_ns, seq)
        self.summary.messages[spec.topic] += 1


#: Simulated seconds of the trial recording on which `estimate_size` measures a scenario's bytes per second.
TRIAL_SECONDS = 2.0


@dataclass(frozen=True)
class SizeEstimate:
    """The disk space a recording needs, estimated from a trial recording of the scenario's first seconds."""

    log_bytes: int  # the log
    spool_bytes: int  # its chunk indexes, in a temporary file beside it until the log is finished
    bytes_per_second: float  # needed a simulated second, log and spool (the largest of the trial's blocks)

    @property
    def total(self) -> int:
        return self.log_bytes + self.spool_bytes


def estimate_size(scenario: Scenario) -> SizeEstimate:
    """The bytes a recording of `scenario` will write, without writing anything.

    The scenario's first min(duration, TRIAL_SECONDS) seconds (its run-in included) are recorded, with
    its seed, rates and compression, to a sink that only counts bytes. Each recorded block (one flush
    interval: a chunk, its message indexes and its chunk index) gives bytes per simulated second; the
    largest of them (the first second of the bump scenario, before the bump, compresses better than the
    rest) times the seconds left is added to the trial's size, header and summary included. A log no
    longer than the trial is the trial: its size is exact.
    """
    trial = dataclasses.replace(scenario, duration=min(scenario.duration, TRIAL_SECONDS))
    sink, spool = _CountingSink(), io.BytesIO()
    marks: list[tuple[int, int]] = []  # (sink bytes, spool bytes) after the set-up records, then each block
    rates: list[tuple[float, float]] = []  # (log bytes, spool bytes) per simulated second, each block

    def on_block(block: TruthBlock | None, written: int, spooled: int) -> None:
        if block is not None:
            seconds = block.k.size * trial.dt
            (written_before, spooled_before) = marks[-1]
            spool_rate = (spooled - spooled_before) / seconds
            rates.append(((written - written_before) / seconds + spool_rate, spool_rate))
        marks.append((written, spooled))

    Recorder(trial, Path(os.devnull), progress=False).write(sink, spool, on_block)
    left = scenario.duration - trial.duration
    log_rate = max(rate for rate, _ in rates)
    spool_rate = max(rate for _, rate in rates)
    return SizeEstimate(
        log_bytes=sink.tell() + math.ceil(left * log_rate),
        spool_bytes=spool.tell() + math.ceil(left * spool_rate),
        bytes_per_second=log_rate + spool_rate,
    )


class _CountingSink:
    """A binary stream that keeps nothing: it counts what is written to it."""

    def __init__(self) -> None:
        self._count = 0

    def write(self, data: bytes) -> int:
        self._count += len(data)
        return len(data)

    def tell(self) -> int:
        return self._count

    def flush(self) -> None:
        pass


def check_log_fits(scenario: Scenario, out: Path, where: str) -> SizeEstimate:
    """A `UsageError` naming the estimated size and the free space if the log of `scenario` will not fit
    in the folder `out` goes in (checked before anything is written: `estimate_size`)."""
    estimate = estimate_size(scenario)
    folder, free = free_space(out, where)
    if estimate.total > free:
        raise UsageError(
            f"{where}: not enough free space: the log needs about {format_bytes(estimate.total)} "
            f"({scenario.duration:.10g} s at {format_bytes(estimate.bytes_per_second)}/s), "
            f"and the folder {folder} has {format_bytes(free)} free"
        )
    return estimate


def record(scenario: Scenario, out: str | Path, progress: bool | None = None) -> RecordSummary:
    """Record a scenario to an MCAP file (see Recorder)."""
    try:
        return Recorder(scenario, Path(out), progress).run()
    except OSError as exc:
        raise RidelogFailure(f"{out}: cannot write: {exc.strerror or exc}") from None

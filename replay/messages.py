"""Log messages decoded into what the estimators take, an undecodable one named in a LogError.

Camera frames, the camera info and the map are decoded one message at a time; the sample channels
in bulk (`logformat.blocks`), where only a row that is used fails.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from google.protobuf.message import DecodeError

from ridelog.errors import LogError
from ridelog.estimator.base import CameraModel, LandmarkMap, Observation
from ridelog.logformat import topics as T
from ridelog.logformat.blocks import BlockDecoder, DecodedBlock
from ridelog.replay.source import MessageBlock
from ridelog.vehicle.camera import CameraGeometry


def undecodable(path: Path, topic: str, log_ns: int, reason: str) -> LogError:
    return LogError(f"{path}: undecodable {topic} message at t = {log_ns / 1e9:.6f} s ({reason})")


def decode_message(cls, data: bytes, log_ns: int, topic: str, path: Path):
    """One protobuf message of class `cls`."""
    try:
        return cls.FromString(data)
    except DecodeError as exc:
        raise undecodable(path, topic, log_ns, str(exc)) from None


def decode_rows(decoder: BlockDecoder, block: MessageBlock, rows: np.ndarray, topic: str, path: Path) -> DecodedBlock:
    """A sample channel's rows of a block, every one of them decodable."""
    decoded = decoder.decode(block.data, block.offset[rows], block.length[rows])
    check_decoded(decoded, np.arange(rows.size), block.log_time[rows], topic, path)
    return decoded


def check_decoded(decoded: DecodedBlock, used: np.ndarray, times: np.ndarray, topic: str, path: Path) -> None:
    """A LogError naming the first used row protobuf could not decode."""
    bad = [i for i in used.tolist() if i in decoded.errors] if decoded.errors else []
    if bad:
        i = bad[0]
        raise undecodable(path, topic, int(times[i]), decoded.errors[i])


def observation(msg, t: float) -> Observation:
    """A LandmarkFrame message as the frame at time t [s]."""
    obs = msg.observations
    return Observation(
        t=t,
        ids=np.array([o.id for o in obs], dtype=np.int64),
        xy=np.array([(o.x, o.y) for o in obs], dtype=float).reshape(-1, 2),
    )


def camera_model(info, path: Path) -> CameraModel:
    """A CameraInfo message as the estimators' camera; a LogError if its geometry is not valid."""
    try:
        geometry = CameraGeometry(
            focal_length=info.focal_length, d0=info.d0, l=info.l, image_width=info.image_width,
            image_height=info.image_height, columns=info.columns, rows=info.rows,
        )
    except ValueError as exc:
        raise LogError(f"{path}: bad {T.CAMERA_INFO.topic} message: {str(exc).splitlines()[0]}") from None
    if not np.isfinite(info.cg_height):
        raise LogError(f"{path}: bad {T.CAMERA_INFO.topic} message: cg_height is not finite")
    return CameraModel(geometry=geometry, cg_height=info.cg_height)


def landmark_map(msg) -> LandmarkMap:
    """A LandmarkMap message as the estimators' map, landmarks with a non-finite position dropped."""
    landmarks = [lm for lm in msg.landmarks if np.all(np.isfinite((lm.x, lm.y, lm.z)))]
    return LandmarkMap(
        ids=tuple(lm.id for lm in landmarks),
        positions=np.array([(lm.x, lm.y, lm.z) for lm in landmarks], dtype=float).reshape(-1, 3),
    )

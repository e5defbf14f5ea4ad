"""Log messages decoded into what the estimators take, an undecodable one named in a LogError.

Camera frames, the camera info and the map are decoded one message at a time; the sample channels
in bulk (`logformat.blocks`), where only a row that is used fails.
"""

from __future__ import annotations

from pathlib import Path
from typing import NamedTuple

import numpy as np
from google.protobuf.message import DecodeError
from numba import njit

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


@njit(cache=True)
def _varint(data: np.ndarray, p: int, end: int) -> tuple[int, int]:
    """(value, position after) of the varint at p; value -1 if it runs past end or past 63 bits."""
    v = 0
    shift = 0
    while p < end and shift < 63:
        b = np.int64(data[p])
        p += 1
        v |= (b & 0x7F) << shift
        if b < 0x80:
            return v, p
        shift += 7
    return -1, p


class Payloads(NamedTuple):
    """Message payloads: payload i is data[offset[i] : offset[i] + length[i]]."""

    data: np.ndarray  # uint8
    offset: np.ndarray  # int64
    length: np.ndarray  # int64


class ParsedFrames(NamedTuple):
    """What `_parse_frames` fills: the observations of the payloads one after the other, and how many each has."""

    ids: np.ndarray  # (n,) int64 landmark ids
    raw: np.ndarray  # (n, 16) uint8: the bytes of each observation's x and y doubles
    counts: np.ndarray  # (payloads,) int64: observations per payload, -1 for one in another layout


@njit(cache=True)
def _parse_frames(payloads: Payloads, out: ParsedFrames) -> int:
    """The observations of LandmarkFrame payloads (fields 1 `frame`, 2 `observations`; in each, 1 `id`,
    2 `x`, 3 `y`, a field missing being 0, a repeated one the last) into out.ids and out.raw (n, 16:
    the doubles' bytes); out.counts[i] the payload's observations, -1 where it holds anything else
    (for protobuf to decode). Returns the observations written."""
    data, offset, length = payloads
    ids, raw, counts = out
    n = 0
    for i in range(offset.size):
        p, end = offset[i], offset[i] + length[i]
        start_n = n
        ok = True
        while p < end:
            tag = data[p]
            p += 1
            if tag == 0x08:  # frame
                v, p = _varint(data, p, end)
                if v < 0:
                    ok = False
                    break
            elif tag == 0x12:  # an observation
                size, p = _varint(data, p, end)
                if size < 0 or size > end - p:
                    ok = False
                    break
                q, stop = p, p + size
                p = stop
                ident = 0
                for b in range(16):
                    raw[n, b] = 0
                while q < stop:
                    field = data[q]
                    q += 1
                    if field == 0x08:
                        ident, q = _varint(data, q, stop)
                        if ident < 0 or ident > 0xFFFFFFFF:
                            ok = False
                            break
                    elif (field == 0x11 or field == 0x19) and stop - q >= 8:
                        at = 0 if field == 0x11 else 8
                        for b in range(8):
                            raw[n, at + b] = data[q + b]
                        q += 8
                    else:
                        ok = False
                        break
                if not ok:
                    break
                ids[n] = ident
                n += 1
            else:
                ok = False
                break
        if ok:
            counts[i] = n - start_n
        else:
            counts[i] = -1
            n = start_n
    return n


def parse_frames(block: MessageBlock, positions: np.ndarray) -> list[tuple[np.ndarray, np.ndarray] | None]:
    """The (ids, xy) of the LandmarkFrame messages at these positions of the block, as `observation`
    makes them from the decoded message; None for a payload in another layout (decode it with protobuf)."""
    offset, length = block.offset[positions], block.length[positions]
    capacity = int(length.sum()) // 2 + 1
    ids = np.empty(capacity, dtype=np.int64)
    raw = np.empty((capacity, 16), dtype=np.uint8)
    counts = np.empty(positions.size, dtype=np.int64)
    _parse_frames(Payloads(block.data, offset, length), ParsedFrames(ids, raw, counts))
    xy = raw.view("<f8")
    out: list[tuple[np.ndarray, np.ndarray] | None] = []
    n = 0
    for count in counts.tolist():
        if count < 0:
            out.append(None)
            continue
        out.append((ids[n:n + count], xy[n:n + count]))
        n += count
    return out

"""Buffers of time-stamped rows waiting for the next camera frames (log time in ns)."""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from ridelog.logformat.blocks import DecodedBlock


class Samples(NamedTuple):
    """Time-stamped rows: times (n,) int64 ns and values (n, ...)."""

    times: np.ndarray
    values: np.ndarray

    @classmethod
    def empty(cls, shape: tuple[int, ...] = ()) -> Samples:
        return cls(np.empty(0, dtype=np.int64), np.empty((0, *shape)))

    def split_at(self, frame_ns: list[int]) -> list[Samples]:
        """The rows cut as successive `SampleBuffer.take_until(t)` calls at the frame times would."""
        times, values = self.times, self.values
        return [Samples(times[cut], values[cut]) for cut in self.cuts(frame_ns)]

    def cuts(self, frame_ns: list[int]) -> list[slice]:
        """The rows of each frame in `split_at`, as slices."""
        ends = np.maximum.accumulate(np.searchsorted(self.times, frame_ns, side="right")).tolist()
        return [slice(a, b) for a, b in zip([0, *ends[:-1]], ends)]


class SampleBuffer:
    """Time-stamped sample rows waiting for the next frame, in log-time order.

    Rows are never changed in place: what `take_until` returns stays valid."""

    def __init__(self, shape: tuple[int, ...] = ()) -> None:
        self._times, self._values = Samples.empty(shape)
        self._parts: list[tuple[np.ndarray, np.ndarray]] = []  # extended, joined at the next use

    def extend(self, times: np.ndarray, values: np.ndarray) -> None:
        if times.size:
            self._parts.append((times, values))

    def _joined(self) -> None:
        if self._parts:
            parts = ([(self._times, self._values)] if self._times.size else []) + self._parts
            self._parts = []
            if len(parts) == 1:
                self._times, self._values = parts[0]
            else:
                self._times = np.concatenate([p[0] for p in parts])
                self._values = np.concatenate([p[1] for p in parts])

    @property
    def times(self) -> np.ndarray:
        self._joined()
        return self._times

    @property
    def values(self) -> np.ndarray:
        self._joined()
        return self._values

    def take_until(self, t_ns: int) -> Samples:
        """Remove and return the samples at or before t_ns."""
        self._joined()
        n = int(np.searchsorted(self._times, t_ns, side="right"))
        taken = Samples(self._times[:n], self._values[:n])
        self._times, self._values = self._times[n:], self._values[n:]
        return taken


def last_at_or_before(times: np.ndarray, head: int, times_ns: list[int]) -> tuple[np.ndarray, np.ndarray]:
    """For increasing query times: the index of the last sample at or before each, never before `head`
    (a buffer's read position only moves forward), and whether that sample exists and is not later."""
    last = np.searchsorted(times, times_ns, side="right") - 1
    heads = np.maximum.accumulate(np.maximum(last, head))
    found = np.flatnonzero(heads < times.size)
    ok = np.zeros(len(times_ns), dtype=bool)
    ok[found] = times[heads[found]] <= np.asarray(times_ns, dtype=np.int64)[found]
    return heads, ok


class TruthSample(NamedTuple):
    """The truth message found for a time: its log time, and its row or why protobuf could not decode it."""

    log_ns: int
    row: np.ndarray | None  # TruthState fields, None if undecodable
    error: str | None = None


class TruthRows(NamedTuple):
    """The truth found for each of a run's frame times, stacked: TruthState rows (NaN where none was
    found), whether one was, its log time (-1 where none) and the rows protobuf could not decode
    (frame index → reason)."""

    values: np.ndarray  # (k, fields)
    found: np.ndarray  # (k,) bool
    log_ns: np.ndarray  # (k,) int64
    errors: dict[int, str]

    def as_list(self) -> list[np.ndarray | None]:
        """Each frame's row (a view), None where none was found."""
        return [row if ok else None for row, ok in zip(self.values, self.found.tolist())]


class TruthBuffer:
    """Truth rows since the last frame processed; rows protobuf could not decode fail when used."""

    def __init__(self, fields: int) -> None:
        self.times = np.empty(0, dtype=np.int64)
        self.values = np.empty((0, fields))
        self.errors: dict[int, str] = {}  # row (counted from the first truth message) -> reason
        self.base = 0  # row number of times[0]
        self.head = 0  # the oldest row still wanted
        self._parts: list[tuple[np.ndarray, DecodedBlock, int]] = []  # extended, joined at the next `at`

    def extend(self, times: np.ndarray, block: DecodedBlock, first_row: int) -> None:
        self._parts.append((times, block, first_row))  # joined at the next `at`

    def _joined(self) -> None:
        parts, self._parts = self._parts, []
        keep = slice(self.head, None)
        self.base += self.head
        self.errors = {r: e for r, e in self.errors.items() if r >= self.base}
        for _, block, first_row in parts:
            self.errors.update({first_row + i: e for i, e in block.errors.items()})
        self.times = np.concatenate((self.times[keep], *(p[0] for p in parts)))
        self.values = np.concatenate((self.values[keep], *(p[1].values for p in parts)))
        self.head = 0

    def at_each(self, times_ns: list[int]) -> list[TruthSample | None]:
        """`at` of each time, in order (as many calls would give)."""
        if self._parts:
            self._joined()
        if not times_ns:
            return []
        heads, ok = last_at_or_before(self.times, self.head, times_ns)
        self.head = int(heads[-1])
        rows = list(self.values[heads[ok]])
        log_ns = self.times[heads[ok]].tolist()
        out: list[TruthSample | None] = []
        j = 0
        for is_ok, head in zip(ok.tolist(), heads.tolist()):
            if not is_ok:
                out.append(None)
                continue
            error = self.errors.get(self.base + head) if self.errors else None
            out.append(TruthSample(log_ns[j], None, error) if error is not None else TruthSample(log_ns[j], rows[j]))
            j += 1
        return out

    def at(self, t_ns: int) -> TruthSample | None:
        """The last truth at or before t_ns; None if none."""
        if self._parts:
            self._joined()
        last = int(np.searchsorted(self.times, t_ns, side="right")) - 1
        self.head = max(self.head, last)
        if self.head >= self.times.size or self.times[self.head] > t_ns:
            return None
        log_ns = int(self.times[self.head])
        error = self.errors.get(self.base + self.head)
        if error is not None:
            return TruthSample(log_ns, None, error)
        return TruthSample(log_ns, self.values[self.head].copy())


class EncodedTruthBuffer:
    """Truth messages since the last frame processed, kept encoded (their payloads in their blocks'
    bytes); a row is decoded by `decoder` (`logformat.blocks.BlockDecoder`) when a frame uses it, and
    one that protobuf cannot decode fails then. `rows_at` finds what `TruthBuffer.at_each` finds."""

    def __init__(self, decoder) -> None:
        self.decoder = decoder
        empty = np.empty(0, dtype=np.int64)
        self.times, self.part, self.offset, self.length = empty, empty, empty, empty
        self.data: dict[int, np.ndarray] = {}  # part number -> the bytes its rows are in
        self.head = 0  # the oldest row still wanted
        self._next = 0
        self._parts: list[tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]] = []

    def extend(self, times: np.ndarray, data: np.ndarray, offset: np.ndarray, length: np.ndarray) -> None:
        if times.size:
            self._parts.append((times, data, offset, length))

    def _joined(self) -> None:
        parts, self._parts = self._parts, []
        keep = slice(self.head, None)
        times, part, offset, length = [self.times[keep]], [self.part[keep]], [self.offset[keep]], [self.length[keep]]
        for t, data, o, n in parts:
            self.data[self._next] = data
            times.append(t)
            part.append(np.full(t.size, self._next, dtype=np.int64))
            offset.append(o)
            length.append(n)
            self._next += 1
        self.times, self.part = np.concatenate(times), np.concatenate(part)
        self.offset, self.length = np.concatenate(offset), np.concatenate(length)
        self.head = 0
        # the part numbers go up along the rows, each part with rows: those from the first row's on are live
        first = int(self.part[0]) if self.part.size else self._next
        self.data = {k: v for k, v in self.data.items() if k >= first}

    def rows_at(self, times_ns: list[int]) -> TruthRows:
        """The last truth at or before each of the increasing times, decoded at once (`TruthRows`)."""
        if self._parts:
            self._joined()
        fields = len(self.decoder.field_names)
        if not times_ns:
            return TruthRows(np.empty((0, fields)), np.zeros(0, dtype=bool), np.empty(0, dtype=np.int64), {})
        heads, ok = last_at_or_before(self.times, self.head, times_ns)
        self.head = int(heads[-1])
        found = np.flatnonzero(ok)
        used = heads[found]
        values = np.full((len(times_ns), fields), np.nan)
        log_ns = np.full(len(times_ns), -1, dtype=np.int64)
        log_ns[found] = self.times[used]
        errors: dict[int, str] = {}
        parts = self.part[used]  # non-decreasing, as `used` is: each part's rows are one run
        bounds = [0, *(np.flatnonzero(parts[1:] != parts[:-1]) + 1).tolist(), parts.size] if parts.size else [0]
        for a, b in zip(bounds[:-1], bounds[1:]):
            rows = used[a:b]
            decoded = self.decoder.decode(self.data[int(parts[a])], self.offset[rows], self.length[rows])
            values[found[a:b]] = decoded.values
            errors.update({int(found[a + i]): e for i, e in decoded.errors.items()})
        return TruthRows(values, ok, log_ns, errors)

    def at(self, t_ns: int) -> TruthSample | None:
        """The last truth at or before t_ns; None if none."""
        rows = self.rows_at([t_ns])
        if not rows.found[0]:
            return None
        error = rows.errors.get(0)
        return TruthSample(int(rows.log_ns[0]), None if error is not None else rows.values[0], error)

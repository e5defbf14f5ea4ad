"""Whole columns to a Rerun recording stream: one `send_columns` per entity and flush, never one call
per sample, on the recording's one timeline (`time`, exact nanoseconds of the log)."""

from __future__ import annotations

import numpy as np
import rerun as rr

TIMELINE = "time"
_SCALARS = rr.Scalars.descriptor_scalars()


def time_column(seconds) -> rr.TimeColumn:
    """A `time` column from seconds, converted to exact nanoseconds in one numpy step (a list of
    floats would be converted one element at a time)."""
    nanos = np.round(np.asarray(seconds, dtype=float) * 1e9).astype(np.int64)
    return rr.TimeColumn(TIMELINE, duration=nanos.astype("timedelta64[ns]"))


class Sender:
    """Sends to one recording stream: static archetypes, and columns of scalars, points or transforms."""

    def __init__(self, rec: rr.RecordingStream) -> None:
        self.rec = rec

    def static(self, path: str, archetype) -> None:
        rr.log(path, archetype, static=True, recording=self.rec)

    def scalars(self, path: str, times: rr.TimeColumn, values: np.ndarray) -> None:
        """One scalar a row, or with (n, k) values k scalars a row, i.e. k lines of one entity (the
        bands: one row for both sides costs the SDK half the rows). The column is a fresh contiguous
        copy: Rerun may keep the memory."""
        values = np.array(values, dtype=float)
        column = rr.ComponentColumn(_SCALARS, rr.components.ScalarBatch(values.reshape(-1)))
        if values.ndim == 2:
            column = column.partition(np.full(len(values), values.shape[1]))
        rr.send_columns(path, indexes=[times], columns=[column], recording=self.rec)

    def band(self, path: str, times: rr.TimeColumn, upper: np.ndarray, lower: np.ndarray) -> None:
        """A band entity: two scalars a row, its upper and lower sides."""
        self.scalars(path, times, np.column_stack((upper, lower)))

    def points(self, path: str, times: rr.TimeColumn, positions: np.ndarray, lengths: np.ndarray,
               class_ids: np.ndarray | None) -> None:
        """Variable-length point batches: row i holds the next lengths[i] positions (and class ids:
        the landmark ids, labelled by the annotation context of `RerunRecording.begin`)."""
        kwargs = {"positions": positions} if class_ids is None else {"positions": positions, "class_ids": class_ids}
        column = (rr.Points3D if positions.shape[1] == 3 else rr.Points2D).columns(**kwargs).partition(lengths)
        rr.send_columns(path, indexes=[times], columns=column, recording=self.rec)

    def transforms(self, path: str, times: rr.TimeColumn, translation: np.ndarray, quaternion: np.ndarray) -> None:
        rr.send_columns(path, indexes=[times], columns=rr.Transform3D.columns(translation=translation, quaternion=quaternion),
                        recording=self.rec)

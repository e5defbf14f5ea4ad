"""The usable observations of a camera frame: the landmarks the map knows, with finite image
coordinates (the rest are rejected and counted; docs/estimators.md, "Bad measurements")."""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from ridelog.estimator.base import LandmarkMap, Observation


class UsableObservations(NamedTuple):
    """A frame's observations the update uses: z = (X1, Y1, X2, Y2, ...) of eq (28) and the map
    indices of their landmarks; `rejected` counts the others."""

    z: np.ndarray  # (2m,)
    landmarks: np.ndarray  # (m,) indices into the map's positions
    rejected: int


class LandmarkSelector:
    """Picks a frame's usable observations (in the map, finite), the map lookup cached by the frame's ids."""

    def __init__(self, landmarks: LandmarkMap) -> None:
        self._index = landmarks.index()
        self._cache: dict[bytes, tuple[np.ndarray, np.ndarray, bool]] = {}

    def usable(self, frame: Observation) -> UsableObservations:
        """The observations of the frame whose id is in the map and whose X, Y are finite."""
        xy = frame.xy
        known, landmarks, all_known = self._known(frame.ids)
        if np.isfinite(xy).all():
            return UsableObservations(xy.reshape(-1) if all_known else xy[known].reshape(-1), landmarks,
                                      len(frame.ids) - len(landmarks))
        keep = known & np.isfinite(xy).all(axis=1)
        index = np.array([self._index[i] for i in frame.ids[keep].tolist()], dtype=np.int64)
        return UsableObservations(xy[keep].reshape(-1), index, len(frame.ids) - len(index))

    def _known(self, ids: np.ndarray) -> tuple[np.ndarray, np.ndarray, bool]:
        """(mask of the ids in the map, their map indices, all known)."""
        key = ids.tobytes()
        hit = self._cache.get(key)
        if hit is None:
            known = np.fromiter((i in self._index for i in ids.tolist()), dtype=bool, count=len(ids))
            index = np.array([self._index[i] for i in ids[known].tolist()], dtype=np.int64)
            hit = (known, index, bool(known.all()))
            if len(self._cache) < 4096:
                self._cache[key] = hit
        return hit


__all__ = ["LandmarkSelector", "UsableObservations"]

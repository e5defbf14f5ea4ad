"""A camera estimator's consistency: its NIS against the 95 % χ² band of its degrees of freedom,
and its iterations per frame."""

from __future__ import annotations

from functools import lru_cache

import numpy as np
import rerun as rr

from ridelog.viewer.fields import DOF, ITER, NIS
from ridelog.viewer.send import Sender, time_column


@lru_cache(maxsize=64)
def nis_band(dof: int) -> tuple[float, float]:
    """The 95 % band of a χ²(dof) NIS."""
    from ridelog.estimator.core.divergence import chi2_quantile

    return chi2_quantile(0.025, dof), chi2_quantile(0.975, dof)


def send_consistency(send: Sender, name: str, rows: np.ndarray, t: np.ndarray, times: rr.TimeColumn) -> None:
    """/iterations/<name> of every frame, and /nis/<name> with /nis/<name>/chi2_band of the frames that
    had observations (a dof)."""
    send.scalars(f"/iterations/{name}", times, rows[:, ITER])
    dof = rows[:, DOF]
    used = dof != 0
    if used.any():
        nis_times = times if used.all() else time_column(t[used])
        dofs, which = np.unique(dof[used].astype(np.int64), return_inverse=True)
        bands = np.array([nis_band(int(d)) for d in dofs]).reshape(-1, 2)[which]
        send.scalars(f"/nis/{name}", nis_times, rows[used, NIS])
        send.scalars(f"/nis/{name}/chi2_band", nis_times, bands)

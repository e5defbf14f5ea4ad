"""The results rows of a replay: one per (frame, estimator), with the errors and NEES where the log has truth."""

from __future__ import annotations

import numpy as np

from ridelog.estimator.base import Observation
from ridelog.estimator.kernels import normalized_squared_errors
from ridelog.logformat import messages as pb
from ridelog.logformat.blocks import BlockDecoder
from ridelog.replay.reports import EstimatorRun
from ridelog.vehicle.halfcar import BODY_STATE

#: The columns of BODY_STATE in a TruthState row.
TRUTH_COLUMNS = np.array([BlockDecoder(pb.TruthState).field_names.index(name) for name in BODY_STATE])
_ROW_KEYS = ("t", "estimator", *BODY_STATE, *(f"sd_{name}" for name in BODY_STATE), "nis", "dof", "iterations",
             "landmarks", "observed", "rejected", "diverged", "wheel_rejected")
_TRUE_NAMES = tuple(f"true_{name}" for name in BODY_STATE)
_ERR_NAMES = tuple(f"err_{name}" for name in BODY_STATE)


def result_rows(run: EstimatorRun, frames: list[Observation], truths: list[np.ndarray | None],
                wheel_rejected: list[int]) -> list[dict]:
    """The rows of one estimator's reports on these frames, given the truth at each frame (TruthState
    fields, None where none) and the wheel samples rejected so far; computed for all frames at once."""
    reports, X = run.reports, run.x
    SD = np.sqrt(np.maximum(np.diagonal(run.P, axis1=1, axis2=2), 0.0))
    rows = [
        dict(zip(_ROW_KEYS, (r.t, run.name, *x, *sd, r.nis, r.dof, r.iterations, r.landmarks, len(frame.ids),
                             r.rejected, r.diverged, w)))
        for r, frame, x, sd, w in zip(reports, frames, X.tolist(), SD.tolist(), wheel_rejected)
    ]
    for row, r in zip(rows, reports):
        for name, (value, sigma) in r.parameters.items():  # self-calibrating estimators
            row[f"param_{name}"], row[f"sd_param_{name}"] = value, sigma
    known = [k for k, truth in enumerate(truths) if truth is not None]
    if known:
        true = np.array([truths[k][TRUTH_COLUMNS] for k in known])
        errors = X[known] - true
        # normalised estimation error squared (NaN where P is not positive definite)
        nees = normalized_squared_errors(errors, np.ascontiguousarray(run.P[known]))
        for k, t_row, e_row, value in zip(known, true.tolist(), errors.tolist(), nees.tolist()):
            row = rows[k]
            for true_name, err_name, t_value, error in zip(_TRUE_NAMES, _ERR_NAMES, t_row, e_row):
                row[true_name], row[err_name] = t_value, error
            row["nees"] = value
    return rows

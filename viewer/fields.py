"""Where the recording finds its numbers, in one place: the TruthState fields of a truth row, and
the columns of an estimator's buffered frames (`viewer.buffers.EstimatorBuffer.rows`)."""

from __future__ import annotations

from ridelog.vehicle.halfcar import BODY_STATE

#: TruthState fields, in field-number order (the engine passes rows in this order).
TRUTH_FIELDS = ("x1", "x1_dot", "x2", "x2_dot", "x_c", "x_c_dot", "theta", "theta_dot", "v", "z",
                "x1_ddot", "x2_ddot", "x_c_ddot", "theta_ddot")
#: Columns of BODY_STATE in a TruthState row (contiguous: x_c ... v).
TRUTH_BODY = slice(TRUTH_FIELDS.index(BODY_STATE[0]), TRUTH_FIELDS.index(BODY_STATE[-1]) + 1)
assert TRUTH_FIELDS[TRUTH_BODY] == BODY_STATE, "BODY_STATE is no longer a contiguous run of TruthState"
#: The wheel states whose truth is plotted beside an estimator's (TruthState fields).
WHEEL_TRUTH = ("x1", "x1_dot", "x2", "x2_dot")

# Columns of an estimator's buffered frames (one row per report).
TIME, BODY_TRUTH, HAS_TRUTH = 0, slice(1, 6), 6  # frame time, truth of BODY_STATE (NaN if none), 1.0 if truth
PREFIX = 7  # the columns above, shared by every estimator of a frame
X, VAR, ITER, NIS, DOF, NPRED, WIDTH = slice(7, 12), slice(12, 17), 17, 18, 19, 20, 21

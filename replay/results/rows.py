"""The results rows of a replay: one per (frame, estimator), with the errors and NEES where the log has truth.

An estimator that reports states beyond the body (`Estimator.reported_states`: `kinetic-full`'s wheels,
accelerometer biases and roads) gets columns `<state>`, `sd_<state>` and, where the log has the
state's truth (`StateTruth`), `true_<state>`, `err_<state>`; the other estimators' rows have none of
them (NaN in a table that mixes both).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from functools import cache

import numpy as np

from ridelog.estimator.base import Observation
from ridelog.estimator.core.kernels import normalized_squared_errors
from ridelog.logformat import messages as pb
from ridelog.logformat.blocks import BlockDecoder
from ridelog.replay.reports import EstimatorRun
from ridelog.vehicle.halfcar import BODY_STATE

#: The columns of BODY_STATE in a TruthState row.
TRUTH_COLUMNS = np.array([BlockDecoder(pb.TruthState).field_names.index(name) for name in BODY_STATE])
#: The keys of every row, in order (`replay.results.schema` declares their dtypes), and the truth's and errors' of the body.
ROW_KEYS = ("t", "estimator", *BODY_STATE, *(f"sd_{name}" for name in BODY_STATE), "nis", "dof", "iterations",
            "landmarks", "observed", "rejected", "diverged", "wheel_rejected")
TRUE_NAMES = tuple(f"true_{name}" for name in BODY_STATE)
ERR_NAMES = tuple(f"err_{name}" for name in BODY_STATE)
_TRUTH_FIELDS = BlockDecoder(pb.TruthState).field_names
#: The wheel states of eq (17) in a TruthState row, and the road under each tyre in a RoadInput row.
WHEEL_TRUTH = {name: _TRUTH_FIELDS.index(name) for name in ("x1", "x1_dot", "x2", "x2_dot")}
ROAD_TRUTH = {"road_front": BlockDecoder(pb.RoadInput).field_names.index("x01"),
              "road_rear": BlockDecoder(pb.RoadInput).field_names.index("x02")}
#: The accelerometers' constant biases, in the log's run metadata (the recorder's draw).
BIAS_TRUTH = {"bias_front": "truth.accel_bias_front", "bias_rear": "truth.accel_bias_rear"}


@dataclass(frozen=True)
class StateTruth:
    """The truth of the states beyond the body a log has: the wheel states (/truth/state), the road
    under each tyre (/truth/road) and the accelerometer biases (run metadata)."""

    biases: dict[str, float]

    @classmethod
    def of_run(cls, run_metadata: dict[str, str]) -> StateTruth:
        biases = {}
        for name, key in BIAS_TRUTH.items():
            try:
                biases[name] = float(run_metadata[key])
            except (KeyError, ValueError):
                continue
        return cls(biases)

    def at(self, truth: np.ndarray | None, road: np.ndarray | None) -> dict[str, float]:
        """The true values at a frame, given its TruthState and RoadInput rows (None where none)."""
        out = dict(self.biases)
        if truth is not None:
            out.update({name: float(truth[i]) for name, i in WHEEL_TRUTH.items()})
        if road is not None:
            out.update({name: float(road[i]) for name, i in ROAD_TRUTH.items()})
        return out


def body_truth(truths: list[np.ndarray | None]) -> np.ndarray | None:
    """The body states (k, 5) of a run's TruthState rows, stacked once for its estimators; None unless
    every frame has its truth."""
    if not truths or any(truth is None for truth in truths):
        return None
    return np.array(truths, dtype=float)[:, TRUTH_COLUMNS]


def result_rows(run: EstimatorRun, frames: list[Observation], truths: list[np.ndarray | None],
                wheel_rejected: list[int], state_truths: list[dict[str, float]] | None = None,
                body: np.ndarray | None = None) -> list[dict]:
    """The rows of one estimator's reports on these frames, given the truth at each frame (TruthState
    fields, None where none), the wheel samples rejected so far and, for an estimator reporting states
    beyond the body, their truth at each frame (`StateTruth.at`); computed for all frames at once.
    `body`: the truths' body states (`body_truth`), where the caller has them for every frame."""
    X, P = run.reports.x, run.reports.P
    SD = np.sqrt(np.maximum(np.diagonal(P, axis1=1, axis2=2), 0.0))
    reports = list(run.reports)
    if reports and len(truths) == len(reports) == len(frames) == len(wheel_rejected) \
            and not any(r.parameters for r in reports) and getattr(reports[0], "states", None) is None:
        if body is None:
            body = body_truth(truths)
        if body is not None:
            return _rows_with_truth(run, frames, body, wheel_rejected, SD)
    rows = [
        dict(zip(ROW_KEYS, (r.t, run.name, *x, *sd, r.nis, r.dof, r.iterations, r.landmarks, len(frame.ids),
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
        nees = normalized_squared_errors(errors, np.ascontiguousarray(P[known]))
        for k, t_row, e_row, value in zip(known, true.tolist(), errors.tolist(), nees.tolist()):
            row = rows[k]
            for true_name, err_name, t_value, error in zip(TRUE_NAMES, ERR_NAMES, t_row, e_row):
                row[true_name], row[err_name] = t_value, error
            row["nees"] = value
    if reports and getattr(reports[0], "states", None) is not None:  # states beyond the body
        for k, (row, r) in enumerate(zip(rows, reports)):
            true = state_truths[k] if state_truths is not None else {}
            for name, (value, sigma) in r.states.items():
                row[name], row[f"sd_{name}"] = value, sigma
                if name in true:
                    row[f"true_{name}"], row[f"err_{name}"] = true[name], value - true[name]
    return rows


_WITH_TRUTH_KEYS = (*ROW_KEYS, *(name for pair in zip(TRUE_NAMES, ERR_NAMES) for name in pair), "nees")
#: The dtypes of the numpy columns of rows (`RowColumns`): those pandas infers for float, int, bool and str values.
_FLOAT, _INT, _BOOL, TEXT = np.dtype(float), np.dtype(np.int64), np.dtype(bool), np.dtype(object)


@cache
def _dicts_of(keys: tuple[str, ...]):
    """A function of columns (one list per key) giving the rows {keys[i]: columns[i][j]} as dicts, each
    made by one dict display of constant keys (its table sized once, not grown key by key as
    `dict(zip(keys, values))` grows it: ~10 % of the rows' cost)."""
    names = [f"v{i}" for i in range(len(keys))]
    display = ", ".join(f"{key!r}: {name}" for key, name in zip(keys, names))
    return eval(f"lambda columns: [{{{display}}} for {', '.join(names)} in zip(*columns)]")  # noqa: S307 (keys are ours)


@dataclass(frozen=True)
class RowColumns:
    """Results rows that all have the same keys, as numpy columns (in key order), each in the dtype pandas
    infers for its values: float64, int64, bool, or an object array of str (`TEXT`)."""

    columns: dict[str, np.ndarray]

    def __len__(self) -> int:
        return len(next(iter(self.columns.values()))) if self.columns else 0

    @property
    def keys(self) -> tuple[str, ...]:
        return tuple(self.columns)

    def dicts(self) -> list[dict]:
        """The rows as dicts (the values as Python floats, ints, bools and str)."""
        return _dicts_of(self.keys)([col.tolist() for col in self.columns.values()])

    def cut(self, start: int, stop: int) -> RowColumns:
        return RowColumns({key: col[start:stop] for key, col in self.columns.items()})

    @staticmethod
    def joined(parts: list[RowColumns]) -> RowColumns | None:
        """The parts one after the other, if they have the same keys and dtypes (else None)."""
        if len(parts) == 1:
            return parts[0]
        first = parts[0].columns
        if any(p.keys != parts[0].keys or any(p.columns[k].dtype != c.dtype for k, c in first.items()) for p in parts[1:]):
            return None
        return RowColumns({key: np.concatenate([p.columns[key] for p in parts]) for key in first})

    @staticmethod
    def interleaved(parts: list[RowColumns]) -> RowColumns | None:
        """Rows k of every part in turn, k = 0, 1, ... (frame by frame, the estimators in order within a
        frame), if the parts have the same keys, dtypes and lengths (else None)."""
        if len(parts) == 1:
            return parts[0]
        first = parts[0].columns
        n = len(parts[0])
        if any(p.keys != parts[0].keys or len(p) != n or any(p.columns[k].dtype != c.dtype for k, c in first.items())
               for p in parts[1:]):
            return None
        return RowColumns({key: np.stack([p.columns[key] for p in parts], axis=1).reshape(-1) for key in first})


def value_column(values: list) -> np.ndarray | None:
    """Python values as the numpy column pandas infers for them (all floats, all bools, all ints or all
    str), else None."""
    kinds = set(map(type, values))
    if kinds <= {float, np.float64}:
        return np.array(values, dtype=float)
    if kinds <= {bool, np.bool_}:
        return np.array(values, dtype=bool)
    if kinds <= {int, np.int64}:
        try:
            return np.array(values, dtype=np.int64)
        except OverflowError:
            return None
    if kinds == {str}:
        return np.array(values, dtype=object)
    return None


def result_columns(run: EstimatorRun, frames: list[Observation], truths: list[np.ndarray | None],
                   wheel_rejected: list[int], body: np.ndarray | None = None,
                   observed: np.ndarray | None = None) -> RowColumns | None:
    """`result_rows` as columns, where every frame has its truth (`body`: its body states, if the caller
    has them) and the reports have no parameters or states beyond the body (else None): the same rows,
    the same keys in the same order. `observed`: the frames' observation counts, if the caller has them."""
    reports = run.reports
    stacked = reports.plain  # no parameters, no states beyond the body
    if not (reports and len(truths) == len(reports) == len(frames) == len(wheel_rejected)) \
            or not stacked and (any(r.parameters for r in reports) or getattr(reports[0], "states", None) is not None):
        return None
    if body is None:
        body = body_truth(truths)
        if body is None:
            return None
    n = len(reports)
    if observed is None:
        observed = np.array([len(frame.ids) for frame in frames], dtype=np.int64)
    if stacked:
        of_reports = {"t": reports.t, "nis": reports.nis, "dof": reports.dof, "iterations": reports.iterations,
                      "landmarks": reports.landmarks, "rejected": reports.rejected, "diverged": reports.diverged,
                      "wheel_rejected": value_column(list(wheel_rejected))}
    else:
        values = {"t": [r.t for r in reports], "nis": [r.nis for r in reports], "dof": [r.dof for r in reports],
                  "iterations": [r.iterations for r in reports], "landmarks": [r.landmarks for r in reports],
                  "rejected": [r.rejected for r in reports], "diverged": [r.diverged for r in reports],
                  "wheel_rejected": list(wheel_rejected)}
        of_reports = {key: value_column(column) for key, column in values.items()}
    if any(col is None for col in of_reports.values()):
        return None
    X, P = run.reports.x, run.reports.P
    SD = np.sqrt(np.maximum(np.diagonal(P, axis1=1, axis2=2), 0.0))
    errors = X - body
    nees = normalized_squared_errors(errors, np.ascontiguousarray(P))
    columns = {"t": of_reports["t"], "estimator": np.full(n, run.name, dtype=object)}
    columns.update({name: X[:, i] for i, name in enumerate(BODY_STATE)})
    columns.update({f"sd_{name}": SD[:, i] for i, name in enumerate(BODY_STATE)})
    for key in ("nis", "dof", "iterations", "landmarks"):
        columns[key] = of_reports[key]
    columns["observed"] = observed
    for key in ("rejected", "diverged", "wheel_rejected"):
        columns[key] = of_reports[key]
    for i, (true_name, err_name) in enumerate(zip(TRUE_NAMES, ERR_NAMES)):
        columns[true_name], columns[err_name] = body[:, i], errors[:, i]
    columns["nees"] = np.asarray(nees, dtype=float)
    return RowColumns(columns)


def _rows_with_truth(run: EstimatorRun, frames: list[Observation], true: np.ndarray,
                     wheel_rejected: list[int], SD: np.ndarray) -> list[dict]:
    """`result_rows` where every frame has its truth (its body states `true`) and the reports have no
    parameters or states beyond the body: the same rows, the same keys in the same order, built column
    by column."""
    reports, X = list(run.reports), run.reports.x
    errors = X - true
    nees = normalized_squared_errors(errors, np.ascontiguousarray(run.reports.P))
    n = len(reports)
    columns = [
        [r.t for r in reports], [run.name] * n, *X.T.tolist(), *SD.T.tolist(), [r.nis for r in reports],
        [r.dof for r in reports], [r.iterations for r in reports], [r.landmarks for r in reports],
        [len(frame.ids) for frame in frames], [r.rejected for r in reports], [r.diverged for r in reports],
        list(wheel_rejected),
    ]
    for t_column, e_column in zip(true.T.tolist(), errors.T.tolist()):
        columns += (t_column, e_column)
    columns.append(nees.tolist())
    return _dicts_of(_WITH_TRUTH_KEYS)(columns)


class ResultRows(Sequence):
    """A replay's results rows as they are kept, run after run (`RowColumns`, or lists of dicts where a
    run's rows are not all alike), read as the list of dicts they stand for (made once, when first read)."""

    def __init__(self, rows: list[dict] | None = None) -> None:
        self._parts: list[RowColumns | list[dict]] = [rows] if rows else []
        self._length = len(rows) if rows else 0

    def add(self, part: RowColumns | list[dict]) -> None:
        if len(part):
            self._parts.append(part)
            self._length += len(part)

    def take(self, n: int | None = None) -> RowColumns | list[dict]:
        """The first n rows (all of them if None), taken out: as columns where they all are alike, else as dicts."""
        n = self._length if n is None else min(n, self._length)
        taken, got = [], 0
        while got < n:
            part = self._parts[0]
            want = n - got
            if len(part) <= want:
                taken.append(self._parts.pop(0))
            else:
                taken.append(part.cut(0, want) if isinstance(part, RowColumns) else part[:want])
                self._parts[0] = part.cut(want, len(part)) if isinstance(part, RowColumns) else part[want:]
            got += len(taken[-1])
        self._length -= n
        if taken and all(isinstance(p, RowColumns) for p in taken):
            joined = RowColumns.joined(taken)
            if joined is not None:
                return joined
        return [row for p in taken for row in (p.dicts() if isinstance(p, RowColumns) else p)]

    def _dicts(self) -> list[dict]:
        if len(self._parts) != 1 or not isinstance(self._parts[0], list):
            rows = [row for p in self._parts for row in (p.dicts() if isinstance(p, RowColumns) else p)]
            self._parts = [rows] if rows else []
        return self._parts[0] if self._parts else []

    def __len__(self) -> int:
        return self._length

    def __getitem__(self, index):
        return self._dicts()[index]

    def __iter__(self):
        return iter(self._dicts())

    def __eq__(self, other: object) -> bool:
        if isinstance(other, (ResultRows, list)):
            return self._dicts() == list(other)
        return NotImplemented

    __hash__ = None

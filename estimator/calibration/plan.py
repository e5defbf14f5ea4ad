"""`kinetic-adaptive`'s calibration plan: the buffered log's propagation schedule and measurements laid
out once as the operations of `calibration_residuals` (estimator/calibration/kernels.py), and one
calibration run through it at the plant of λ(p) (docs/estimators.md, "Compiled calibration runs")."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ridelog.estimator.calibration.buffered_log import BufferedLog
from ridelog.estimator.calibration.kernels import CAMERA_UPDATE, FOH_RUN, HELD_STEP, PlanOps, PlanRun, PlantSteps, calibration_residuals
from ridelog.estimator.camera.frame_batch import FrameMeasurements
from ridelog.estimator.core.kernels import CameraArgs, IterationSettings
from ridelog.estimator.core.plant import LinearPlant
from ridelog.estimator.core.schedule import STEP_RUN


@dataclass(frozen=True)
class CalibrationPlan:
    """The calibration runs' structure over the buffered frames, which does not depend on the parameters."""

    ops: PlanOps
    inputs: np.ndarray  # (rows, 4): row 0 the zero input (before any sample), then the log's samples
    step_ns: tuple[int, ...]  # the distinct step lengths [ns] (the plant's cache key: `LinearPlant.step`)
    transitions: tuple[tuple[int, int], ...]  # the distinct (step index, steps) of the FOH runs
    measurements: FrameMeasurements
    op_end: np.ndarray  # (frames + 1,) the operations of the frames [0, k) are [0, op_end[k])


def calibration_plan(log: BufferedLog, frames: int, cg_height: float) -> CalibrationPlan:
    """The plan of the log's first `frames` frames: the schedule's steps, each frame's update after them."""
    schedule, buffered = log.schedule, log.frames[:frames]
    kind, step, transition, first, last, before = ([] for _ in range(6))
    step_index: dict[int, int] = {}
    transition_index: dict[tuple[int, int], int] = {}
    op_end = [0]
    bounds = schedule.segment_steps.tolist()
    kinds, dts = schedule.kind.tolist(), schedule.dt.tolist()
    firsts, lasts, befores = schedule.first.tolist(), schedule.last.tolist(), schedule.before.tolist()
    for k, fr in enumerate(buffered):
        for i in range(bounds[k], bounds[k + 1]):  # input row r of the log is plan row r + 1 (CARRIED: row 0, zero)
            s = step_index.setdefault(round(dts[i] * 1e9), len(step_index))
            if kinds[i] == STEP_RUN:
                j = transition_index.setdefault((s, lasts[i] - firsts[i]), len(transition_index))
                row = (FOH_RUN, s, j, firsts[i] + 1, lasts[i] + 1, befores[i] + 1)
            else:
                row = (HELD_STEP, s, 0, 0, 0, firsts[i] + 1)
            for column, value in zip((kind, step, transition, first, last, before), row):
                column.append(value)
        if len(fr.z):
            for column, value in zip((kind, step, transition, first, last, before), (CAMERA_UPDATE, 0, 0, k, 0, 0)):
                column.append(value)
        op_end.append(len(kind))
    cg = np.array([cg_height, 0.0, 0.0])
    as_int = lambda v: np.array(v, dtype=np.int64)  # noqa: E731
    measurements = FrameMeasurements(
        frame_t=np.array([fr.t for fr in buffered], dtype=float),
        z=np.concatenate([fr.z for fr in buffered]).astype(float),
        r_diag=np.concatenate([fr.r_diag for fr in buffered]),
        rows=np.ascontiguousarray(np.concatenate([fr.positions.reshape(-1, 3) - cg for fr in buffered])),
        bounds=as_int(np.cumsum([0, *(len(fr.z) for fr in buffered)])))
    return CalibrationPlan(
        ops=PlanOps(*(as_int(c) for c in (kind, step, transition, first, last, before))),
        inputs=np.ascontiguousarray(np.concatenate((np.zeros((1, 4)), log.inputs))),
        step_ns=tuple(step_index), transitions=tuple(transition_index), measurements=measurements,
        op_end=as_int(op_end))


def plant_steps(plan: CalibrationPlan, plant: LinearPlant) -> PlantSteps:
    """The plant's one-step matrices for the plan's step lengths and its n-step tables for its runs."""
    steps = [plant.step(ns / 1e9) for ns in plan.step_ns] or [(np.eye(5), np.zeros((5, 4)), np.zeros((5, 4)), np.zeros((5, 5)))]
    Phi, G0, G1, Qd = (np.ascontiguousarray(np.stack(m)) for m in zip(*steps))
    tables = [plant.transition(plan.step_ns[i] / 1e9, n) for i, n in plan.transitions] or [(np.eye(5), np.zeros((5, 5)))]
    Phi_n, Q_n = (np.ascontiguousarray(np.stack(m)) for m in zip(*tables))
    return PlantSteps(Phi, G0, G1, Qd, Phi_n, Q_n)


def plan_residuals(plan: CalibrationPlan, plant: LinearPlant, frames: int, x0: np.ndarray, P0: np.ndarray,
                   camera: CameraArgs, iteration: IterationSettings) -> np.ndarray:
    """The whitened innovations L_k⁻¹ ν_k of the frames [0, frames) of one calibration run of `plant`
    from (x0, P0); LinAlgError where an S_k is not positive definite (or an update fails)."""
    ops = int(plan.op_end[frames])
    out = np.empty(int(plan.measurements.bounds[frames]))
    run = PlanOps(plan.ops.kind[:ops], *plan.ops[1:])
    try:
        ok, _, _ = calibration_residuals(x0, P0, PlanRun(run, plan.inputs, plan.measurements), plant_steps(plan, plant),
                                         camera, iteration, out)
    except (ValueError, ZeroDivisionError):  # a failed update (its matrices not positive definite)
        ok = False
    if not ok:
        raise np.linalg.LinAlgError("the filter failed at this parameter vector")
    return out


__all__ = ["CalibrationPlan", "calibration_plan", "plan_residuals", "plant_steps"]

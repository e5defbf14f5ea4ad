"""Compiled (numba) kernel of `kinetic-adaptive`'s calibration runs: the kinetic IEKF over the buffered
log at one parameter vector, giving the whitened innovations the filter-error cost is made of.

A calibration evaluates the filter at 150-500 parameter vectors, each over up to `calibration_frames`
frames; frame by frame in Python that is most of the adaptive replay's time. The run's structure (the
propagation schedule, `estimator/core/schedule.py`, and which frames have landmarks) does not depend on the
parameters, so it is laid out once as a plan (`estimator/calibration/plan.py`); for each parameter
vector only the plant's tables at λ(p) change, and the whole run is one call of
`calibration_residuals`, built from the camera filters' own kernels (`estimator/core/kernels.py`:
`propagate_linear`, `camera_measurement`, `cholesky_into`, `camera_iterated_update`), i.e. the same
arithmetic as the Python pass (`estimator/calibration/consider.py`; a test compares the residuals to 1e-9).
"""

from __future__ import annotations

from typing import TYPE_CHECKING, NamedTuple

import numpy as np
from numba import njit

from ridelog.estimator.core.kernels import FohStep, Transition, camera_iterated_update, camera_measurement, cholesky_into, propagate_linear
from ridelog.estimator.core.schedule import HELD_STEP, STEP_RUN

if TYPE_CHECKING:
    from ridelog.estimator.camera.frame_batch import FrameMeasurements

#: Plan operations (`PlanOps.kind`): n equal steps with a first-order-hold input (eq 21 discretised
#: exactly), one step with the input held (the schedule's kinds), a camera frame's update (eq 28).
FOH_RUN, CAMERA_UPDATE = STEP_RUN, 2


class PlanOps(NamedTuple):
    """The operations of a calibration run, in order. Operation i: kind[i]; an FOH_RUN takes the
    input rows first[i]:last[i] after the row before[i], with the one-step matrices of step[i] and
    the n-step transition and noise of transition[i]; a HELD_STEP one step of step[i] with the row
    before[i] held; a CAMERA_UPDATE the frame first[i]."""

    kind: np.ndarray
    step: np.ndarray
    transition: np.ndarray
    first: np.ndarray
    last: np.ndarray
    before: np.ndarray


class PlantSteps(NamedTuple):
    """The plant at λ(p): per step length (Φ, Γ0, Γ1, Q_d), stacked; per transition (Φⁿ, Σ_{i<n} Φⁱ Q_d Φⁱᵀ)."""

    Phi: np.ndarray
    G0: np.ndarray
    G1: np.ndarray
    Qd: np.ndarray
    Phi_n: np.ndarray
    Q_n: np.ndarray


class PlanRun(NamedTuple):
    """A calibration run's structure (`estimator/calibration/plan.py`, the same at every parameter vector): its
    operations (`PlanOps`), the input rows they read and the frames' measurements (`FrameMeasurements`)."""

    ops: PlanOps
    inputs: np.ndarray  # (rows, 4)
    measurements: FrameMeasurements


@njit(cache=True)
def calibration_residuals(x, P, run, plant, camera, iteration, out):
    """Run the plan's operations (`PlanRun`: `PlanOps` on its input rows) in order from (x, P), the plant's
    matrices from `plant` (`PlantSteps`); fill out[m0:m1] with frame k's whitened innovation L_k⁻¹ ν_k,
    ν_k = z_k − h(x̄_k), S_k = H_k P̄_k H_kᵀ + R = L_k L_kᵀ at the prior, then update on it
    (`camera_iterated_update`). Frame k's measurements (`FrameMeasurements`) are
    z[m0:m1], m0, m1 = bounds[k], bounds[k + 1], landmark rows rows[m0 // 2:m1 // 2], at time frame_t[k].

    Returns (True, x, P), or (False, x, P) at the first S_k that is not positive definite (the
    caller treats the parameters as infeasible, as the Python pass does).
    """
    ops, inputs = run.ops, run.inputs
    for i in range(ops.kind.shape[0]):
        kind = ops.kind[i]
        if kind == FOH_RUN:
            s, j = ops.step[i], ops.transition[i]
            x, P = propagate_linear(FohStep(plant.Phi[s], plant.G0[s], plant.G1[s]), Transition(plant.Phi_n[j], plant.Q_n[j]), x, P,
                                    inputs[ops.before[i]], inputs[ops.first[i]:ops.last[i]])
        elif kind == HELD_STEP:
            x, P = _held_step(plant, ops.step[i], inputs[ops.before[i]], x, P)
        else:
            k = ops.first[i]
            if not _whitened_innovation(x, P, run.measurements, k, camera, out):
                return False, x, P
            m0, m1 = run.measurements.bounds[k], run.measurements.bounds[k + 1]
            update = camera_iterated_update(x, P, run.measurements.z[m0:m1], run.measurements.r_diag[m0:m1],
                                            run.measurements.rows[m0 // 2 : m1 // 2], run.measurements.frame_t[k], camera,
                                            iteration)
            x, P = update.x, update.P
    return True, x, P


@njit(cache=True)
def _held_step(plant, s, u, x, P):
    """One step of step length s (`PlantSteps`) with the input held at u."""
    x = plant.Phi[s] @ x + (plant.G0[s] + plant.G1[s]) @ u
    P_next = plant.Phi[s] @ P @ plant.Phi[s].T + plant.Qd[s]
    return x, 0.5 * (P_next + P_next.T)


@njit(cache=True)
def _whitened_innovation(x, P, measurements, k, camera, out):
    """out[m0:m1] ← frame k's L_k⁻¹ ν_k at the prior (x, P) (`calibration_residuals`); False if S_k is not
    positive definite."""
    n = x.shape[0]
    m0, m1 = measurements.bounds[k], measurements.bounds[k + 1]
    m = m1 - m0
    z, r_diag = measurements.z[m0:m1], measurements.r_diag[m0:m1]
    h = np.empty(m)
    H = np.empty((m, n))
    camera_measurement(x, measurements.frame_t[k], measurements.rows[m0 // 2 : m1 // 2], camera.focal_length, camera.d0,
                       camera.l, h, H)
    S = H @ P @ H.T
    for a in range(m):
        S[a, a] += r_diag[a]
    L = np.empty((m, m))
    if not cholesky_into(S, L):
        return False
    for a in range(m):  # forward substitution: L r = ν
        v = z[a] - h[a]
        for b in range(a):
            v -= L[a, b] * out[m0 + b]
        out[m0 + a] = v / L[a, a]
    return True


__all__ = ["CAMERA_UPDATE", "FOH_RUN", "HELD_STEP", "PlanOps", "PlanRun", "PlantSteps", "calibration_residuals"]

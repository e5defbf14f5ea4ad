"""Compiled (numba) kernel of `kinetic-adaptive`'s calibration runs: the kinetic IEKF over the buffered
log at one parameter vector, giving the whitened innovations the filter-error cost is made of.

A calibration evaluates the filter at 150-500 parameter vectors, each over up to `calibration_frames`
frames; frame by frame in Python that is most of the adaptive replay's time. The run's structure (which
wheel samples go into which runs of equal steps, where the input is held, which frames have
landmarks) does not depend on the parameters, so it is laid out once as a plan (`KineticAdaptive`'s
`_plan`); for each parameter vector only the plant's tables at λ(p) change, and the whole run is one
call of `calibration_residuals`, built from the camera filters' own kernels (`estimator/kernels.py`:
`propagate_linear`, `camera_measurement`, `cholesky_into`, `camera_iterated_update`), i.e. the same
arithmetic as the Python path (`KineticAdaptive._run`; a test compares the residuals to 1e-9).
"""

from __future__ import annotations

import numpy as np
from numba import njit

from ridelog.estimator.kernels import camera_iterated_update, camera_measurement, cholesky_into, propagate_linear

#: Plan operations (`kinds`): n equal steps with a first-order-hold input (eq 21 discretised exactly),
#: one step with the input held, a camera frame's update (eq 28).
FOH_RUN, HELD_STEP, CAMERA_UPDATE = 0, 1, 2


@njit(cache=True)
def calibration_residuals(x, P, kinds, op_step, op_transition, op_first, op_last, op_input, inputs,
                          Phi, G0, G1, Qd, Phi_n, Q_n, frame_t, z, r_diag, rows, measurement_bounds,
                          f, d0, l_, max_iterations, tolerance, out):
    """Run the plan's operations in order from (x, P); fill out[m0:m1] with frame k's whitened
    innovation L_k⁻¹ ν_k, ν_k = z_k − h(x̄_k), S_k = H_k P̄_k H_kᵀ + R = L_k L_kᵀ at the prior, then
    update on it (`camera_iterated_update`).

    Operation i: kinds[i]; for FOH_RUN the inputs inputs[op_first[i]:op_last[i]] after the input
    inputs[op_input[i]], with the one-step matrices Phi/G0/G1[op_step[i]] and the n-step transition
    and noise Phi_n/Q_n[op_transition[i]] (`propagate_linear`); for HELD_STEP one step of
    Phi/G0/G1/Qd[op_step[i]] with the input inputs[op_input[i]] held; for CAMERA_UPDATE the frame
    k = op_first[i], its measurements z[m0:m1], m0, m1 = measurement_bounds[k], [k + 1] (landmark rows
    rows[m0 // 2:m1 // 2], at time frame_t[k]).

    Returns (True, x, P), or (False, x, P) at the first S_k that is not positive definite (the
    caller treats the parameters as infeasible, as the Python path does).
    """
    n = x.shape[0]
    for i in range(kinds.shape[0]):
        kind = kinds[i]
        if kind == FOH_RUN:
            s, j = op_step[i], op_transition[i]
            x, P = propagate_linear(Phi[s], G0[s], G1[s], Phi_n[j], Q_n[j], x, P, inputs[op_input[i]],
                                    inputs[op_first[i]:op_last[i]])
        elif kind == HELD_STEP:
            s = op_step[i]
            x = Phi[s] @ x + (G0[s] + G1[s]) @ inputs[op_input[i]]
            P_next = Phi[s] @ P @ Phi[s].T + Qd[s]
            P = 0.5 * (P_next + P_next.T)
        else:
            k = op_first[i]
            m0, m1 = measurement_bounds[k], measurement_bounds[k + 1]
            m = m1 - m0
            landmarks = rows[m0 // 2 : m1 // 2]
            h = np.empty(m)
            H = np.empty((m, n))
            camera_measurement(x, frame_t[k], landmarks, f, d0, l_, h, H)
            S = H @ P @ H.T
            for a in range(m):
                S[a, a] += r_diag[m0 + a]
            L = np.empty((m, m))
            if not cholesky_into(S, L):
                return False, x, P
            for a in range(m):  # forward substitution: L r = ν
                v = z[m0 + a] - h[a]
                for b in range(a):
                    v -= L[a, b] * out[m0 + b]
                out[m0 + a] = v / L[a, a]
            x, P, _, _, _, _, _ = camera_iterated_update(x, P, z[m0:m1], r_diag[m0:m1], landmarks, frame_t[k],
                                                         f, d0, l_, max_iterations, tolerance)
    return True, x, P


__all__ = ["CAMERA_UPDATE", "FOH_RUN", "HELD_STEP", "calibration_residuals"]

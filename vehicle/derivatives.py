"""Derivatives of the body matrices A, B of eqs (23)-(24) with respect to the parameters of eq (34).

Complex-step differentiation of the model's own construction (HalfCarModel works on complex
numbers): exact to rounding, with no formula typed twice. W_A moves with W_B = L − W_A (the wheelbase
is fixed, Section 5).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from types import SimpleNamespace

import numpy as np

from ridelog.vehicle.halfcar import HalfCarModel
from ridelog.vehicle.parameters import VehicleParameters

PARAMETERS = ("K_f", "K_r", "C_f", "C_r", "W_A", "M_B", "I_yy")  # eq (34)
_STEP = 1e-30


def complex_step(
    params: VehicleParameters, names: tuple[str, ...], matrices: Callable[[HalfCarModel], tuple[np.ndarray, ...]],
) -> tuple[np.ndarray, ...]:
    """∂M/∂λ of each matrix the model gives (`matrices(model)`), for each parameter of `names`, stacked
    (len(names), *M.shape): complex step on the model's own construction (W_B moves with W_A)."""
    base = dataclasses.asdict(params)
    out = []
    for name in names:
        values = {k: complex(v) for k, v in base.items()}
        step = _STEP * abs(base[name])
        values[name] += 1j * step
        if name == "W_A":
            values["W_B"] -= 1j * step
        out.append([M.imag / step for M in matrices(HalfCarModel(SimpleNamespace(**values)))])
    if not out:  # no parameter: empty stacks of the matrices' shapes
        return tuple(np.zeros((0, *np.shape(M))) for M in matrices(HalfCarModel(params)))
    return tuple(np.array(parts) for parts in zip(*out))


def matrix_derivatives(params: VehicleParameters) -> tuple[np.ndarray, np.ndarray]:
    """(∂A/∂λ (7, 5, 5), ∂B/∂λ (7, 5, 4)) of eqs (23)-(24) by complex step."""
    return complex_step(params, PARAMETERS, lambda model: model.body_matrices)


def sensitivity_system(
    params: VehicleParameters, names: tuple[str, ...] = PARAMETERS, relative: bool = False
) -> tuple[np.ndarray, np.ndarray]:
    """(A_aug, B_aug) of eq (38) beside eq (35): z = [x; ∂x/∂λ_1; ...; ∂x/∂λ_p], ż = A_aug z + B_aug x_w.

    Each sensitivity block obeys Ṡ_i = A S_i + (∂A/∂λ_i) x + (∂B/∂λ_i) x_w. With `relative` the
    derivatives are with respect to log λ (λ ∂/∂λ), as a self-calibrating filter estimating log scale
    factors needs.
    """
    A, B = HalfCarModel(params).body_matrices
    dA, dB = matrix_derivatives(params)
    p = len(names)
    n = 5 * (p + 1)
    A_aug = np.zeros((n, n))
    B_aug = np.zeros((n, 4))
    A_aug[:5, :5], B_aug[:5] = A, B
    for j, name in enumerate(names):
        i = PARAMETERS.index(name)
        scale = getattr(params, name) if relative else 1.0
        rows = slice(5 * (j + 1), 5 * (j + 2))
        A_aug[rows, :5] = scale * dA[i]
        A_aug[rows, rows] = A
        B_aug[rows] = scale * dB[i]
    return A_aug, B_aug

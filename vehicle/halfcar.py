"""The four-degree-of-freedom half-car model of Section 2, built from its energies.

Generalized coordinates q = (x1, x2, x_c, θ), eq (3), each measured from static equilibrium.
With the small-angle approximation (16) every deformation of eqs (10)-(11) is linear in q and the
road input x0 = (x01, x02), eq (18):

    d = E q - G x0,      d = (d1, d2, d3, d4)   (tyre front, spring front, tyre rear, spring rear)

so the energies (8)-(9), (12)-(14) and (15) are quadratic forms

    T = ½ q̇ᵀ M q̇,   U = ½ dᵀ diag(K_T, K_f, K_T, K_r) d,   D = ½ ḋᵀ diag(0, C_f, 0, C_r) ḋ

and Lagrange's equations (4) give  M q̈ + C q̇ + K q = F x0 + Q  with  C = Eᵀ C_s E,
K = Eᵀ K_s E and F = Eᵀ K_s G. Dividing by M gives the paper's form (17).
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property

import numpy as np

from ridelog.vehicle.parameters import VehicleParameters

#: Names of the generalized coordinates, eq (3).
COORDINATES = ("x1", "x2", "x_c", "theta")
#: Names of the full 8-state vector used for the truth: each coordinate followed by its rate.
FULL_STATE = ("x1", "x1_dot", "x2", "x2_dot", "x_c", "x_c_dot", "theta", "theta_dot")
#: The estimators' body state, eq (20).
BODY_STATE = ("x_c", "x_c_dot", "theta", "theta_dot", "v")
#: The wheel motion used as a control input, eq (22).
WHEEL_INPUT = ("x1", "x1_dot", "x2", "x2_dot")


@dataclass(frozen=True)
class HalfCarModel:
    """Linear (small-angle) half-car model of eqs (3)-(17) and its body sub-model (21)-(24)."""

    params: VehicleParameters

    # -- deformation geometry, eqs (10)-(11) with sin θ ≈ θ (16) ------------------------------
    @cached_property
    def deformation_jacobian(self) -> np.ndarray:
        """E = ∂d/∂q, rows d1..d4, columns x1, x2, x_c, θ."""
        p = self.params
        return np.array(
            [
                [1.0, 0.0, 0.0, 0.0],  # d1 = x1 - x01
                [-1.0, 0.0, 1.0, p.W_A],  # d2 = x_c + W_A θ - x1
                [0.0, 1.0, 0.0, 0.0],  # d3 = x2 - x02
                [0.0, -1.0, 1.0, -p.W_B],  # d4 = x_c - W_B θ - x2
            ]
        )

    @cached_property
    def road_jacobian(self) -> np.ndarray:
        """G = -∂d/∂x0, rows d1..d4, columns x01, x02."""
        return np.array([[1.0, 0.0], [0.0, 0.0], [0.0, 1.0], [0.0, 0.0]])

    # -- quadratic forms of the energies ------------------------------------------------------
    @cached_property
    def mass_matrix(self) -> np.ndarray:
        """M with T = ½ q̇ᵀ M q̇, eqs (7)-(9)."""
        p = self.params
        return np.diag([p.M_wf, p.M_wr, p.M_B, p.I_yy])

    @cached_property
    def damping_matrix(self) -> np.ndarray:
        """C = Eᵀ C_s E with D = ½ ḋᵀ C_s ḋ, eq (15)."""
        p = self.params
        E = self.deformation_jacobian
        return E.T @ np.diag([0.0, p.C_f, 0.0, p.C_r]) @ E

    @cached_property
    def stiffness_matrix(self) -> np.ndarray:
        """K = Eᵀ K_s E with U = ½ dᵀ K_s d, eqs (12)-(14)."""
        E = self.deformation_jacobian
        return E.T @ self._spring_rates @ E

    @cached_property
    def road_input_matrix(self) -> np.ndarray:
        """F = Eᵀ K_s G: generalized force per unit road displacement."""
        return self.deformation_jacobian.T @ self._spring_rates @ self.road_jacobian

    @cached_property
    def _spring_rates(self) -> np.ndarray:
        p = self.params
        return np.diag([p.K_T, p.K_f, p.K_T, p.K_r])

    # -- eq (17):  q̈ + K q̇ + L q = M x0 + N Q -------------------------------------------------
    @cached_property
    def eq17_matrices(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """The paper's (K, L, M, N) of eq (17): M⁻¹C, M⁻¹K, M⁻¹F, M⁻¹ (M the mass matrix)."""
        Minv = np.diag(1.0 / np.diag(self.mass_matrix))
        return (
            Minv @ self.damping_matrix,
            Minv @ self.stiffness_matrix,
            Minv @ self.road_input_matrix,
            Minv,
        )

    def accelerations(self, q: np.ndarray, q_dot: np.ndarray, x0: np.ndarray) -> np.ndarray:
        """q̈ from eq (17) with Q = 0; q, q_dot shaped (..., 4), x0 shaped (..., 2)."""
        Kd, Ls, Mr, _ = self.eq17_matrices
        return x0 @ Mr.T - q_dot @ Kd.T - q @ Ls.T

    # -- full 8-state form used for the truth ------------------------------------------------
    @cached_property
    def full_state_space(self) -> tuple[np.ndarray, np.ndarray]:
        """(A8, B8) with ṡ = A8 s + B8 x0, s ordered as FULL_STATE."""
        Kd, Ls, Mr, _ = self.eq17_matrices
        dtype = np.result_type(Kd, Ls, Mr)  # complex for complex-step derivatives (vehicle.derivatives)
        A = np.zeros((8, 8), dtype=dtype)
        B = np.zeros((8, 2), dtype=dtype)
        for i in range(4):
            A[2 * i, 2 * i + 1] = 1.0
            A[2 * i + 1, 0::2] = -Ls[i]
            A[2 * i + 1, 1::2] = -Kd[i]
            B[2 * i + 1] = Mr[i]
        return A, B

    def static_deflection(self, x0: np.ndarray) -> np.ndarray:
        """q at rest on a road displaced by constant x0 (K q = F x0)."""
        return np.linalg.solve(self.stiffness_matrix, self.road_input_matrix @ np.asarray(x0))

    # -- body sub-model, eqs (20)-(24) --------------------------------------------------------
    @cached_property
    def body_matrices(self) -> tuple[np.ndarray, np.ndarray]:
        """(A, B) of eq (21): ẋ = A x + B x_w, x = BODY_STATE, x_w = WHEEL_INPUT.

        Rows 2 and 4 are the x_c and θ rows of eq (17); the wheel coordinates move to the input
        side. v is constant (row 5 zero).
        """
        Kd, Ls, _, _ = self.eq17_matrices
        dtype = np.result_type(Kd, Ls)  # complex when differentiated by complex step (studies/sensitivity.py)
        A = np.zeros((5, 5), dtype=dtype)
        B = np.zeros((5, 4), dtype=dtype)
        A[0, 1] = 1.0
        A[2, 3] = 1.0
        for row, i in ((1, 2), (3, 3)):  # ẍ_c is coordinate 2, θ̈ is coordinate 3
            A[row, [0, 2]] = -Ls[i, [2, 3]]
            A[row, [1, 3]] = -Kd[i, [2, 3]]
            B[row, [0, 2]] = -Ls[i, [0, 1]]
            B[row, [1, 3]] = -Kd[i, [0, 1]]
        return A, B

    # -- energy, for physical checks ----------------------------------------------------------
    def energy(self, s: np.ndarray, x0: np.ndarray | None = None) -> np.ndarray:
        """T + U for full states s (..., 8) over road x0 (..., 2) (default flat road)."""
        s = np.asarray(s)
        q, q_dot = s[..., 0::2], s[..., 1::2]
        x0 = np.zeros(s.shape[:-1] + (2,)) if x0 is None else np.asarray(x0)
        d = q @ self.deformation_jacobian.T - x0 @ self.road_jacobian.T
        kinetic = 0.5 * np.einsum("...i,ij,...j->...", q_dot, self.mass_matrix, q_dot)
        potential = 0.5 * np.einsum("...i,ij,...j->...", d, self._spring_rates, d)
        return kinetic + potential

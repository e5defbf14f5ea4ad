"""Modal analysis of the half-car model: natural frequencies, damping ratios, mode shapes."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ridelog.vehicle.halfcar import COORDINATES, HalfCarModel

_MODE_NAMES = {"x1": "front wheel hop", "x2": "rear wheel hop", "x_c": "bounce", "theta": "pitch"}


@dataclass(frozen=True)
class Mode:
    """One damped mode of ṡ = A8 s: a complex-conjugate eigenvalue pair."""

    name: str
    natural_frequency_hz: float  # |λ| / 2π
    damped_frequency_hz: float  # Im λ / 2π
    damping_ratio: float  # -Re λ / |λ|
    shape: tuple[float, float, float, float]  # |q| per coordinate (x1, x2, x_c, W·θ), max = 1
    phase_deg: tuple[float, float, float, float]  # phase of each coordinate relative to the largest


def modal_analysis(model: HalfCarModel) -> list[Mode]:
    """The four modes of the 8-state model, sorted by natural frequency.

    Shapes are compared in displacement units: θ is multiplied by the mean axle distance
    (W_A + W_B)/2 so a pitch mode is not hidden by radians being small numbers.
    """
    A, _ = model.full_state_space
    eigenvalues, eigenvectors = np.linalg.eig(A)
    lever = model.params.wheelbase / 2.0
    modes = []
    for lam, vec in zip(eigenvalues, eigenvectors.T):
        if lam.imag <= 0.0:
            continue  # keep one of each conjugate pair (all modes are underdamped here)
        q = vec[0::2] * np.array([1.0, 1.0, 1.0, lever])
        k = int(np.argmax(np.abs(q)))
        q = q / q[k]
        modes.append(
            Mode(
                name=_MODE_NAMES[COORDINATES[k]],
                natural_frequency_hz=float(abs(lam) / (2 * np.pi)),
                damped_frequency_hz=float(lam.imag / (2 * np.pi)),
                damping_ratio=float(-lam.real / abs(lam)),
                shape=tuple(float(x) for x in np.abs(q)),
                phase_deg=tuple(float(x) for x in np.degrees(np.angle(q))),
            )
        )
    return sorted(modes, key=lambda m: m.natural_frequency_hz)

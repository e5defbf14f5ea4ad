"""The rear road as the front's delayed by τ = L / v (eq 30), through a rational (Padé) approximation
of e^(−sτ) in a well-conditioned real modal form, and the residual it leaves.

The [M/N] Padé approximant of e^(−σ) (unit delay) is realised once as ż = Â z + B̂ u, y = Ĉ z + D̂ u
(partial fractions; a real 1 × 1 block per real pole, a 2 × 2 block per complex pair). For the delay
τ = L / v it is time-scaled: ż = (v / L)(Â z + B̂ u), linear in v, so its Jacobian with respect to v is
(Â z + B̂ u) / L.

The approximant is exact at low frequencies and wrong above ω_N ≈ N / τ; there the rear road's own
content is independent of the front's as far as the approximant can tell. The residual r = x02 −
Padé(x01) is modelled as an Ornstein-Uhlenbeck process with rate β = ω_N and the white-noise density
that matches the error spectrum above ω_N: the road's density 2σ² a v times the mean of
|P(jω) − e^(−jωτ)|² there, 1 + D̂² (2 for the all-pass [N/N], 1 for the strictly proper [N−1/N]).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import lru_cache

import numpy as np


def pade_coefficients(numerator: int, denominator: int) -> tuple[np.ndarray, np.ndarray]:
    """(num, den) of the [M/N] Padé approximant of e^(−σ), ascending powers of σ, den[0] = 1."""
    M, N = numerator, denominator
    num = [math.factorial(M + N - k) * math.factorial(M) / (math.factorial(M + N) * math.factorial(k) * math.factorial(M - k)) * (-1.0) ** k
           for k in range(M + 1)]
    den = [math.factorial(M + N - k) * math.factorial(N) / (math.factorial(M + N) * math.factorial(k) * math.factorial(N - k))
           for k in range(N + 1)]
    return np.array(num), np.array(den)


@lru_cache(maxsize=32)
def unit_realisation(numerator_order: int, order: int) -> tuple[np.ndarray, np.ndarray, np.ndarray, float]:
    """(Â, B̂, Ĉ, D̂) of the [M/N] approximant of a unit delay in real modal form (read-only arrays):
    poles from the denominator, residues num(p)/den'(p) of the strictly proper part."""
    num, den = pade_coefficients(numerator_order, order)
    p = np.roots(den[::-1])
    d = num[-1] / den[-1] if num.size == den.size else 0.0  # the feed-through of an all-pass
    proper_num = (num - d * den)[:-1] if num.size == den.size else num
    r = np.polyval(proper_num[::-1], p) / np.polyval(np.polyder(den[::-1]), p)  # simple poles
    A, B, C = np.zeros((order, order)), np.zeros(order), np.zeros(order)
    i, used = 0, np.zeros(len(p), dtype=bool)
    ranked = np.argsort(p.imag)  # conjugates in pairs: negative imaginary part first
    for j in ranked:
        if used[j]:
            continue
        used[j] = True
        if abs(p[j].imag) < 1e-9 * max(1.0, abs(p[j])):
            A[i, i], B[i], C[i] = p[j].real, 1.0, r[j].real
            i += 1
            continue
        mate = next(m for m in ranked if not used[m] and abs(p[m] - np.conj(p[j])) < 1e-6 * abs(p[j]))
        used[mate] = True
        pole, res = p[j], r[j]
        # z = zr + i zi with ż = p z + u; its contribution to y is 2 Re(r z)
        A[i, i], A[i, i + 1], A[i + 1, i], A[i + 1, i + 1] = pole.real, -pole.imag, pole.imag, pole.real
        B[i], C[i], C[i + 1] = 1.0, 2.0 * res.real, -2.0 * res.imag
        i += 2
    for a in (A, B, C):
        a.setflags(write=False)
    return A, B, C, float(d)


@dataclass(frozen=True)
class PadeDelay:
    """The [order − 1 / order] (strictly proper) or [order / order] (all-pass) approximant of a unit delay."""

    order: int
    proper: bool = True  # strictly proper [N−1/N]: no feed-through, |P| → 0 above the band
    #: the residual's noise density relative to the error spectrum above the band (tuned, docs/kinetic-full.md)
    residual_scale: float = 1.0
    #: its rate β relative to the band edge ω_N
    residual_rate: float = 1.0
    #: the corner γ of a high-pass on the residual, relative to β (0: none, the residual is the OU process)
    residual_highpass: float = 0.0

    @property
    def numerator_order(self) -> int:
        return self.order - 1 if self.proper else self.order

    @property
    def unit_realisation(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, float]:
        """(Â, B̂, Ĉ, D̂) of the unit-delay approximant (`unit_realisation`)."""
        return unit_realisation(self.numerator_order, self.order)

    def response(self, omega: np.ndarray, tau: float) -> np.ndarray:
        """P(jω) of the approximant of e^(−jωτ), from the realisation (its eigen-decomposition)."""
        A, B, C, D = self.unit_realisation
        lam, V = np.linalg.eig(A)
        c, b = C @ V, np.linalg.solve(V, B)
        s = 1j * np.atleast_1d(np.asarray(omega, dtype=float)) * tau
        return (c * b / (s[:, None] - lam[None, :])).sum(axis=1) + D

    @property
    def band_edge(self) -> float:
        """ω_N τ: the normalised frequency where |P(jω) − e^(−jωτ)| first reaches 1/2."""
        return _band_edge(self)

    @property
    def residual_factor(self) -> float:
        """The residual's density relative to the road's: the mean of |P − e^(−jωτ)|² above the band,
        1 + D̂², times `residual_scale`."""
        return (1.0 + self.unit_realisation[3] ** 2) * self.residual_scale

    @property
    def residual_band(self) -> float:
        """β τ: the residual's rate (normalised as `band_edge`), `residual_rate` · ω_N τ."""
        return self.band_edge * self.residual_rate


@lru_cache(maxsize=32)
def _band_edge(delay: PadeDelay) -> float:
    w = np.linspace(1e-3, 4.0 * delay.order + 8.0, 4000)
    err = np.abs(delay.response(w, 1.0) - np.exp(-1j * w))
    return float(w[np.argmax(err >= 0.5)])


__all__ = ["PadeDelay", "pade_coefficients", "unit_realisation"]

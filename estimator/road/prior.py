"""The road prior of the whole-model filter: the first-order Markov road of eq (33), given directly
(σ, a) or as an ISO 8608 class through the recorder's own shaping filter (`ridelog.recorder.roads`).

In distance the road is an Ornstein-Uhlenbeck process with rate a per metre and variance σ²; at speed
v it is, in time, ẋ01 = −a v x01 + n(t) with E[n(t) n(t+τ)] = 2σ² a v δ(τ), eq (33).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ridelog.recorder.roads import iso8608_markov_parameters, markov_psd


@dataclass(frozen=True)
class RoadPrior:
    """σ [m] and a [1/m] of the Markov road (33)."""

    sigma: float
    a: float

    @classmethod
    def iso8608(cls, road_class: str, cutoff: float) -> RoadPrior:
        """The recorder's first-order equivalent of an ISO 8608 class (docs/roads.md)."""
        sigma, a = iso8608_markov_parameters(road_class, cutoff)
        return cls(sigma, a)

    def rate(self, v: float) -> float:
        """a v [1/s]: the road's rate in time at speed v."""
        return self.a * v

    def noise_density(self, v: float) -> float:
        """2σ² a v [m²/s]: the spectral density of n(t) in eq (33)."""
        return 2.0 * self.sigma**2 * self.a * v

    def spatial_psd(self, n: np.ndarray) -> np.ndarray:
        """One-sided PSD [m³] at n cycles/m (the recorder's `markov_psd`)."""
        return markov_psd(n, self.sigma, self.a)

    def temporal_psd(self, f: np.ndarray, v: float) -> np.ndarray:
        """One-sided PSD [m²/Hz] at f Hz, for the road seen at speed v (n = f / v)."""
        return self.spatial_psd(np.asarray(f) / v) / v


__all__ = ["RoadPrior"]

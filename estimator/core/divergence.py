"""The divergence rule of the camera filters: NIS beyond the 1 − 10⁻⁹ quantile of χ²(dof) on 3
consecutive frames with landmarks (docs/estimators.md, "Bad measurements and divergence")."""

from __future__ import annotations

from functools import lru_cache

#: NIS beyond this quantile of χ²(dof) on this many consecutive frames flags divergence.
DIVERGENCE_QUANTILE = 1.0 - 1e-9
DIVERGENCE_FRAMES = 3


@lru_cache(maxsize=256)
def divergence_threshold(dof: int) -> float:
    """NIS above which a frame counts towards divergence: the `DIVERGENCE_QUANTILE` quantile of χ²(dof)."""
    from scipy.stats import chi2

    return float(chi2.ppf(DIVERGENCE_QUANTILE, dof))


class NisWatch:
    """Counts the consecutive frames whose NIS is over `divergence_threshold`."""

    def __init__(self) -> None:
        self.over = 0

    def exceeded(self, nis: float, dof: int) -> bool:
        """Take one frame's NIS (dof measurements); whether DIVERGENCE_FRAMES in a row are now over."""
        self.over = self.over + 1 if nis > divergence_threshold(dof) else 0
        return self.over >= DIVERGENCE_FRAMES


__all__ = ["DIVERGENCE_FRAMES", "DIVERGENCE_QUANTILE", "NisWatch", "divergence_threshold"]

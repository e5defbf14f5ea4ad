"""The divergence rule of the camera filters: NIS beyond the 1 − 10⁻⁹ quantile of χ²(dof) on 3
consecutive frames with landmarks (docs/estimators.md, "Bad measurements and divergence")."""

from __future__ import annotations

from functools import lru_cache

#: NIS beyond this quantile of χ²(dof) on this many consecutive frames flags divergence.
DIVERGENCE_QUANTILE = 1.0 - 1e-9
DIVERGENCE_FRAMES = 3


def chi2_quantile(q: float, dof: int) -> float:
    """The q quantile of χ²(dof): 2 P⁻¹(dof/2, q), P the regularised lower incomplete gamma function (what
    ``scipy.stats.chi2.ppf`` computes, through scipy.special alone, a fraction of scipy.stats' import)."""
    from scipy.special import gammaincinv

    return float(2.0 * gammaincinv(dof / 2.0, q))


@lru_cache(maxsize=256)
def divergence_threshold(dof: int) -> float:
    """NIS above which a frame counts towards divergence: the `DIVERGENCE_QUANTILE` quantile of χ²(dof)."""
    return chi2_quantile(DIVERGENCE_QUANTILE, dof)


class NisWatch:
    """Counts the consecutive frames whose NIS is over `divergence_threshold`."""

    def __init__(self) -> None:
        self.over = 0

    def exceeded(self, nis: float, dof: int) -> bool:
        """Take one frame's NIS (dof measurements); whether DIVERGENCE_FRAMES in a row are now over."""
        self.over = self.over + 1 if nis > divergence_threshold(dof) else 0
        return self.over >= DIVERGENCE_FRAMES


__all__ = ["DIVERGENCE_FRAMES", "DIVERGENCE_QUANTILE", "NisWatch", "chi2_quantile", "divergence_threshold"]

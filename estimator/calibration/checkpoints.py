"""`kinetic-adaptive`'s parameter history: the expanding windows the calibration is repeated on, and
what each gives (docs/estimators.md, "Self-calibration", step 2)."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class Checkpoint:
    """The calibration on the frames up to one checkpoint (the expanding window of `calibration_history`)."""

    end: int  # the window is the frames [0, end); frame end − 1 (a frame with landmarks) and later report it
    measured: int  # frames with landmarks in the window
    log_scale: np.ndarray  # p̂
    log_scale_cov: np.ndarray  # Σ_p = (JᵀJ)⁻¹ at p̂ (Gauss-Newton)
    evaluations: int  # filter runs it took


def checkpoint_schedule(measured: int, every: int, growth: float, limit: int) -> list[int]:
    """How many frames with landmarks each checkpoint's window holds: every `every`, the spacing growing
    to (growth − 1) × the window once that is larger (n_{j+1} = max(n_j + every, ⌈growth · n_j⌉)),
    and the last frame with landmarks, all up to `limit` (`calibration_frames`; after it the estimate stays).

    With growing spacing the windows' sizes sum to about growth / (growth − 1) times the last one, so
    the history costs a bounded multiple of one calibration on a long log."""
    last = min(measured, limit)
    out: list[int] = []
    n = every
    while n < last:
        out.append(n)
        n = max(n + every, math.ceil(growth * n))
    if last > 0:
        out.append(last)
    return out


__all__ = ["Checkpoint", "checkpoint_schedule"]

"""The knot register's layout (`delay = "register"`, `estimator.full.register`): how many knots, where each state
sits, and the rear road as a linear interpolation on the knots (eq 30)."""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import cached_property

import numpy as np

from ridelog.estimator.full.indices import (
    BIAS_FRONT,
    BIAS_REAR,
    BODY,
    BRIDGE,
    CORE,
    HALFCAR,
    ROAD_FRONT,
    V,
)
from ridelog.vehicle.halfcar import FULL_STATE

#: The largest register the filter builds (its covariance is (CORE + K)² doubles; CORE = 13, `indices`: the dense
#: core, the half-car's eight states, v, two biases, x01, the bridge b).
MAX_KNOTS = 4096
#: Knots read by a step's half-car rows (two at each end of the step) and by an accelerometer row.
STEP_KNOTS, ROW_KNOTS = 4, 2
#: Columns a row's derivative in v reads (the interpolations at D + h and D − h, at both ends of a step).
SPEED_TERMS = 8


def knot_count(wheelbase: float, min_speed: float, dt: float, spacing: int) -> int:
    """K: enough knots for the delay L / (v Δt) at every v ≥ min_speed, at any phase, plus the pair
    the interpolation reads."""
    return int(math.ceil((wheelbase / (min_speed * dt) + spacing) / spacing)) + 2


@dataclass(frozen=True)
class RegisterLayout:
    """The state: the core (FULL_STATE, v, biases, x01, b) then the K knots (in the filter, a ring)."""

    knots: int

    halfcar = HALFCAR
    v = V
    bias = slice(BIAS_FRONT, BIAS_REAR + 1)
    road_front = ROAD_FRONT
    bridge = BRIDGE

    @property
    def size(self) -> int:
        return CORE + self.knots

    @cached_property
    def body(self) -> np.ndarray:
        """Indices of (x_c, ẋ_c, θ, θ̇, v)."""
        return np.array(BODY)

    @property
    def names(self) -> tuple[str, ...]:
        return (*FULL_STATE, "v", "bias_front", "bias_rear", "road_front", "road_rear_bridge",
                *(f"knot_{i}" for i in range(self.knots)))


def interpolation(delay: float, phase: int, spacing: int, knots: int) -> tuple[np.ndarray, np.ndarray]:
    """(columns, weights) of the rear road at `delay` samples behind the current sample, by linear
    interpolation on the points x01 (lag 0) and g_i (lag phase + i·spacing); columns in the state."""
    if delay <= phase:  # between the current sample and the last knot
        f = delay / phase if phase > 0 else 0.0
        return np.array([ROAD_FRONT, CORE]), np.array([1.0 - f, f])
    u = (delay - phase) / spacing
    i = min(int(math.floor(u)), knots - 2)
    f = u - i
    return np.array([CORE + i, CORE + i + 1]), np.array([1.0 - f, f])


__all__ = ["MAX_KNOTS", "ROW_KNOTS", "SPEED_TERMS", "STEP_KNOTS", "RegisterLayout", "interpolation", "knot_count"]

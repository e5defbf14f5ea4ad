"""Estimator settings (data/estimators/*.toml): Q, R, P0, the initial estimate, iterations.

One file per scenario (chosen by the log's scenario name, `default.toml` otherwise); each has a
`[wheel_motion]` table shared by all estimators, one table per estimator (`[kinetic_full]`: the
whole-model filter's, `estimator.full.config`) and `[calibration]`, how `kinetic-adaptive` calibrates
its parameters (it filters with `[kinetic]`'s tuning). The paper gives no Q, R or P0:
docs/estimators.md and docs/kinetic-full.md say how the values were chosen.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Literal

import numpy as np
import pydantic
from pydantic import ConfigDict, Field, field_validator, model_validator
from pydantic.dataclasses import dataclass

from ridelog.errors import ConfigError
from ridelog.estimator.full.config import KineticFullConfig
from ridelog.paths import DATA_DIR
from ridelog.toml_files import read_toml
from ridelog.validation import describe_validation_error
from ridelog.vehicle.parameters import VehicleParameters

ESTIMATOR_DIR = DATA_DIR / "estimators"
_STRICT = ConfigDict(extra="forbid", allow_inf_nan=False)

Vector5 = tuple[float, float, float, float, float]


@dataclass(frozen=True, config=_STRICT)
class WheelMotionConfig:
    """Where the wheel motion x_w (eq 22) comes from, and how accelerometer drift is controlled."""

    source: Literal["accelerometer", "wheel-state"] = "accelerometer"
    corner_hz: float = Field(0.1, gt=0.0, description="high-pass corner of the drift-free integrator")


@dataclass(frozen=True, config=_STRICT)
class ReplayConfig:
    """How the replay engine presents frames: at their exposure time (publish_time, the default) or,
    to see what ignoring camera latency costs, at their arrival time (log_time)."""

    frame_time: Literal["exposure", "arrival"] = "exposure"


@dataclass(frozen=True, config=_STRICT)
class FilterConfig:
    """One estimator's tuning. Vectors are ordered as the state (x_c, ẋ_c, θ, θ̇, v)."""

    initial_state: Vector5 = (0.0, 0.0, 0.0, 0.0, 1.0)
    initial_sigma: Vector5 = (0.01, 0.1, 0.01, 0.1, 0.5)
    process_noise: Vector5 = (0.0, 0.01, 0.0, 0.05, 1e-6)
    pixel_sigma: float = Field(0.58, gt=0.0, description="camera noise per coordinate [pixels]")
    max_iterations: int = Field(10, ge=1)
    tolerance: float = Field(1e-3, gt=0.0, description="stop when every |Δx_i| < tolerance · σ_i")
    vehicle: VehicleParameters = VehicleParameters()

    @model_validator(mode="after")
    def _signs(self) -> FilterConfig:
        return check_tuning_signs(self)


def check_tuning_signs(tuning):
    """The signs of a filter's tuning (`FilterConfig`, `KineticFullConfig`): every initial σ of P0 > 0,
    every process-noise density of Q ≥ 0. Returns the tuning (a pydantic "after" model validator)."""
    if any(s <= 0 for s in tuning.initial_sigma):
        raise ValueError("initial_sigma values must be > 0")
    if any(q < 0 for q in tuning.process_noise):
        raise ValueError("process_noise values must be >= 0")
    return tuning


#: The parameters `kinetic-adaptive` can calibrate: those the paper's Section 5 found the filter most
#: sensitive to (a grid of 3^k starts per calibration keeps k small).
CALIBRATED_PARAMETERS = ("W_A", "M_B", "I_yy")


@dataclass(frozen=True, config=_STRICT)
class CalibrationSettings:
    """How `kinetic-adaptive` calibrates its parameters (the `[calibration]` table; docs/estimators.md,
    "Self-calibration"): log scale factors p, λ = λ_nominal e^p, with the prior N(0, σ_p²), by the
    filter-error method on the kinetic IEKF of eqs (21)-(24), (28)."""

    parameters: tuple[str, ...] = Field(CALIBRATED_PARAMETERS, description="which of W_A, M_B, I_yy to calibrate")
    prior_sigma: float = Field(0.5, gt=0.0, description="σ_p of each log scale factor's prior: λ within ×/÷ e^(2σ_p) ≈ 2.7 at 2σ")
    bound: float = Field(3.0, gt=0.0, description="|p| ≤ bound (λ within ×/÷ 20)")
    diff_step: float = Field(1e-3, gt=0.0, description="finite-difference step of the Jacobian, in p")
    tolerance: float = Field(1e-8, gt=0.0, description="iterated-update tolerance of the calibration runs (smooth residuals)")
    max_evaluations: int = Field(200, ge=1, description="filter runs of each optimisation, at most")
    step_tolerance: float = Field(1e-4, gt=0.0, description="stop when p moves by less (relative; σ_p̂ is 10⁻² or more)")
    cost_tolerance: float = Field(1e-6, gt=0.0, description="or when the cost falls by less (relative)")
    starts: int = Field(2, ge=1, description="optimisations, from the best points of the start grid")
    grid_frames: int = Field(100, ge=1, description="the grid, its optimisations and the solutions followed use "
                                                    "the first frames with landmarks, so many")
    calibration_frames: int = Field(400, ge=1, description="the last calibration uses the first frames with landmarks, so many; "
                                                              "after it the estimate stays")
    consider: bool = Field(True, strict=True, description="the final pass a consider filter over Σ_p (else the plain filter at p̂)")
    checkpoint_every: int = Field(10, ge=1, description="the parameters over time: a calibration every so many frames with landmarks")
    checkpoint_growth: float = Field(1.25, ge=1.0, description="or, later, when the window has grown by this factor (whichever is later)")
    smoother_noise: Literal["filter", "wheel-states"] = Field(
        "filter", description="the whole-log pass's noise: the [kinetic] table's process noise, or the wheel states' errors "
                              "(Var ε_i = c_i |x̃_w,i|, Section 4.1; wheel_motion.source = \"wheel-state\" only)")
    wheel_state_variance_ratio: tuple[float, float, float, float] = Field(
        (1e-5, 1e-4, 1e-5, 1e-4), description="c_i of the wheel-state errors for x1 [m], ẋ1 [m/s], x2 [m], ẋ2 [m/s]")
    smoother_initial_sigma: tuple[float, float, float, float, float] | None = Field(
        None, description="kinetic-adaptive's whole-log pass: σ of the initial state (x_c, ẋ_c, θ, θ̇, v), if not the "
                          "[kinetic] table's (a log known to start at rest)")
    initial_law: Literal["settings", "stationary"] = Field(
        "settings", description="kinetic-adaptive's prior on the body state at the log start, in the calibration and the final "
                                "pass: the [kinetic] table's initial state and σ, or the body's stationary law on the "
                                "[kinetic_full] table's road prior at λ(p) and the online pass's speed (a log that starts mid-drive)")
    smoother_lag: int = Field(0, ge=0, description="kinetic-full-adaptive's final pass: each frame's body state smoothed over "
                                                  "the next so many frames (0: the whole log)")
    smoother_constant_speed: bool = Field(False, strict=True, description="the whole-log pass holds v constant (no process "
                                                                          "noise on v; always so with the wheel-state noise)")
    speed_from_delay: bool = Field(False, strict=True, description="kinetic-full-adaptive: calibrate the constant speed v (eq 20) "
                                                                   "with the parameters, from the delay L/v between the wheels' roads")
    speed_diff_step: float = Field(1e-4, gt=0.0, description="kinetic-full-adaptive with speed_from_delay: the Jacobian's step in v [m/s]")
    speed_bound: float = Field(0.5, gt=0.0, description="kinetic-full-adaptive with speed_from_delay: v within this of the "
                                                        "forward pass's estimate [m/s]")
    register_knot_samples: int | None = Field(None, ge=1, le=1000, strict=True,
                                              description="kinetic-full-adaptive: the calibration's and the final pass's knot "
                                                          "spacing, if not the [kinetic_full] table's (1: the exact register)")

    def log_scale_bounds(self, nominal: VehicleParameters) -> tuple[np.ndarray, np.ndarray]:
        """(lower, upper) of the log scale factors p, in `parameters`' order: |p| ≤ `bound`, and W_B = L − W_A
        kept at 1 % of L or more."""
        b = self.bound
        lower, upper = np.full(len(self.parameters), -b), np.full(len(self.parameters), b)
        if "W_A" in self.parameters:
            i = self.parameters.index("W_A")
            upper[i] = min(b, math.log(0.99 * nominal.wheelbase / nominal.W_A))
        return lower, upper

    @field_validator("parameters")
    @classmethod
    def _known(cls, names: tuple[str, ...]) -> tuple[str, ...]:
        known = ", ".join(CALIBRATED_PARAMETERS)
        for name in names:
            if name not in CALIBRATED_PARAMETERS:
                raise ValueError(f"unknown parameter {name!r} (known: {known})")
        if not names:
            raise ValueError(f"no parameter to calibrate (choose from {known})")
        if len(set(names)) != len(names):
            raise ValueError(f"a parameter named twice in {list(names)}")
        return names

    @model_validator(mode="after")
    def _one_initial_law(self) -> CalibrationSettings:
        if self.initial_law == "stationary" and self.smoother_initial_sigma is not None:
            raise ValueError('initial_law = "stationary" gives the body\'s prior: smoother_initial_sigma cannot be set as well')
        return self

    @field_validator("wheel_state_variance_ratio")
    @classmethod
    def _non_negative(cls, c: tuple[float, ...]) -> tuple[float, ...]:
        if any(v < 0 for v in c):
            raise ValueError("wheel_state_variance_ratio values must be >= 0")
        return c


@dataclass(frozen=True, config=_STRICT)
class EstimatorSettings:
    wheel_motion: WheelMotionConfig = WheelMotionConfig()
    replay: ReplayConfig = ReplayConfig()
    kinetic: FilterConfig = FilterConfig()
    kinematic: FilterConfig = FilterConfig()
    direct: FilterConfig = FilterConfig()
    kinetic_full: KineticFullConfig = KineticFullConfig()
    calibration: CalibrationSettings = CalibrationSettings()
    description: str = ""


def settings_path_for(scenario_name: str | None) -> Path:
    """data/estimators/<scenario>.toml if it exists, else default.toml."""
    if scenario_name:
        candidate = ESTIMATOR_DIR / f"{scenario_name}.toml"
        if candidate.is_file():
            return candidate
    return ESTIMATOR_DIR / "default.toml"


def load_settings(path: str | Path) -> EstimatorSettings:
    path = Path(path)
    data = read_toml(path, "estimator settings file")
    try:
        return EstimatorSettings(**data)
    except pydantic.ValidationError as exc:
        raise ConfigError(f"{path}: {describe_validation_error(exc)}") from None
    except TypeError as exc:
        raise ConfigError(f"{path}: {exc}") from None

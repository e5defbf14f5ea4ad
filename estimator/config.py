"""Estimator settings (data/estimators/*.toml): Q, R, P0, the initial estimate, iterations.

One file per scenario (chosen by the log's scenario name, `default.toml` otherwise); each has a
`[wheel_motion]` table shared by all estimators and one table per estimator. The paper gives no
Q, R or P0: docs/estimators.md says how the values were chosen.
"""

from __future__ import annotations

import tomllib
from pathlib import Path
from typing import Literal

import pydantic
from pydantic import ConfigDict, Field, model_validator
from pydantic.dataclasses import dataclass

from ridelog.errors import ConfigError
from ridelog.paths import DATA_DIR
from ridelog.validation import describe_validation_error
from vehicle.parameters import VehicleParameters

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
    def _signs(self) -> "FilterConfig":
        if any(s <= 0 for s in self.initial_sigma):
            raise ValueError("initial_sigma values must be > 0")
        if any(q < 0 for q in self.process_noise):
            raise ValueError("process_noise values must be >= 0")
        return self


@dataclass(frozen=True, config=_STRICT)
class EstimatorSettings:
    wheel_motion: WheelMotionConfig = WheelMotionConfig()
    replay: ReplayConfig = ReplayConfig()
    kinetic: FilterConfig = FilterConfig()
    kinematic: FilterConfig = FilterConfig()
    direct: FilterConfig = FilterConfig()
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
    try:
        data = tomllib.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise ConfigError(f"{path}: estimator settings file not found") from None
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{path}: not valid TOML: {exc}") from None
    try:
        return EstimatorSettings(**data)
    except pydantic.ValidationError as exc:
        raise ConfigError(f"{path}: {describe_validation_error(exc)}") from None
    except TypeError as exc:
        raise ConfigError(f"{path}: {exc}") from None

"""Settings of the `kinetic-full` filter: the `[kinetic_full]` table of an estimator settings file.

The road prior, the delay model, the accelerometers' and the wheel states' noise and the process
noise are the filter's own assumptions, written in the settings (never read from the log's truth). docs/kinetic-full.md
says how each default was chosen. The table is read with the others (`estimator.config.load_settings`:
`EstimatorSettings.kinetic_full`). The filter's model is imported only when built (`model()`), so
loading settings does not load the compiled filters.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Annotated, Literal

from pydantic import ConfigDict, Field, model_validator
from pydantic.dataclasses import dataclass

from ridelog.vehicle.parameters import VehicleParameters

if TYPE_CHECKING:
    from ridelog.estimator.full.model import FullModel
    from ridelog.estimator.full.register import RegisterModel
    from ridelog.estimator.road.prior import RoadPrior

_STRICT = ConfigDict(extra="forbid", allow_inf_nan=False)
Vector4 = tuple[float, float, float, float]
Vector5 = tuple[float, float, float, float, float]


@dataclass(frozen=True, config=_STRICT)
class MarkovRoadPrior:
    """The first-order Markov road of eq (33)."""

    kind: Literal["markov"] = "markov"
    sigma: float = Field(0.012, gt=0.0, description="σ [m]")
    a: float = Field(0.40, gt=0.0, description="a [1/m]")

    def prior(self) -> RoadPrior:
        from ridelog.estimator.road.prior import RoadPrior

        return RoadPrior(self.sigma, self.a)


@dataclass(frozen=True, config=_STRICT)
class Iso8608RoadPrior:
    """An ISO 8608 class through the recorder's first-order shaping filter."""

    kind: Literal["iso8608"] = "iso8608"
    iso_class: Literal["A", "B", "C", "D", "E", "F", "G", "H"] = "C"
    cutoff: float = Field(0.011, gt=0.0, description="n_c [cycles/m]")

    def prior(self) -> RoadPrior:
        from ridelog.estimator.road.prior import RoadPrior

        return RoadPrior.iso8608(self.iso_class, self.cutoff)


RoadPriorSettings = Annotated[MarkovRoadPrior | Iso8608RoadPrior, Field(discriminator="kind")]


@dataclass(frozen=True, config=_STRICT)
class KineticFullConfig:
    """The `[kinetic_full]` table. Body vectors are ordered as the state (x_c, ẋ_c, θ, θ̇, v)."""

    initial_state: Vector5 = (0.0, 0.0, 0.0, 0.0, 1.0)
    initial_sigma: Vector5 = (0.01, 0.1, 0.01, 0.1, 0.5)
    road: RoadPriorSettings = MarkovRoadPrior()
    delay: Literal["pade", "none", "register"] = Field(
        "pade", description="the rear road: the front's through a Padé delay, its own road, or a register of front-road samples")
    road_hold: Literal["linear", "diffusion"] = Field(
        "linear", description="the road between samples: joined linearly (the recorder's), or the continuous diffusion of eq (33)")
    delay_order: int = Field(8, ge=1, le=10, description="order N of the [N-1/N] Padé approximant of e^(-sL/v)")
    delay_residual_scale: float = Field(1.0, gt=0.0,
                                        description="the Padé residual's noise density, relative to the error spectrum above the band")
    delay_residual_rate: float = Field(1.0, gt=0.0, description="the Padé residual's rate β, relative to the band edge ω_N")
    delay_residual_highpass: float = Field(
        0.0, ge=0.0, description="corner of a high-pass on the Padé residual, relative to its rate (0: none)")
    register_knot_samples: int = Field(1, ge=1, le=1000, strict=True,
                                       description="delay = register: samples between the register's knots (1: every sample, exact)")
    register_min_speed: float = Field(8.0, gt=0.0, description="delay = register: the register covers L/v for every v ≥ this [m/s]")
    register_bridge_scale: float = Field(1.0, ge=0.0, description="delay = register: scale of the bridge's between-knot variance")
    register_speed_scale: float = Field(1.0, ge=0.0, description="delay = register: scale of the bridge's delay-uncertainty variance")
    register_bridge_rate: float = Field(3.0, gt=0.0, description="delay = register: the bridge's decorrelation rate per knot interval")
    register_speed_jacobian: float = Field(
        0.0, ge=0.0, description="delay = register: carry the delay's dependence on v (∂x02/∂v, linearised over the delay's "
                                 "uncertainty, so the rear wheel's accelerometer measures v) once the delay is known to fewer "
                                 "samples than this (D σ_v / v; 0: never, the δ term instead)")
    register_secant_width: float = Field(3.0, ge=1.0, description="delay = register with register_speed_jacobian: the secant's "
                                         "half-width over the delay, in σ of the delay (k: D ± k D σ_v / v)")
    accel_noise_density: float = Field(0.002, gt=0.0, description="N of the accelerometers [m/s^2/sqrt(Hz)]")
    bias_sigma: float = Field(0.005, gt=0.0, description="prior σ of each accelerometer's constant bias [m/s^2]")
    bias_drift: float = Field(1e-8, ge=0.0, description="density of the biases' random walk [(m/s^2)^2/s]")
    wheel_state: bool = Field(False, strict=True,
                              description="also the log's /wheel/state rows as measurements of (x1, x1_dot, x2, x2_dot)")
    wheel_state_variance_ratio: Vector4 = Field(
        (1e-5, 1e-4, 1e-5, 1e-4), description="c of the wheel states' variance c |x| (Section 4.1): x1, x2 [m]; x1_dot, x2_dot [m/s]")
    process_noise: Vector4 = Field((1e-4, 1e-4, 1e-6, 1e-6), description="white-noise density on x1_ddot, x2_ddot, x_c_ddot, theta_ddot")
    speed_noise: float = Field(1e-6, ge=0.0, description="density on v_dot [(m/s^2)^2/Hz]")
    speed_step: float = Field(0.01, gt=0.0, description="the model's v is the estimate rounded to this step [m/s]")
    pixel_sigma: float = Field(0.58, gt=0.0, description="camera noise per coordinate [pixels]")
    max_iterations: int = Field(10, ge=1)
    tolerance: float = Field(1e-3, gt=0.0, description="stop when every |Δx_i| < tolerance · σ_i")
    vehicle: VehicleParameters = VehicleParameters()

    @model_validator(mode="after")
    def _signs(self) -> KineticFullConfig:
        # the settings' own check (estimator.config imports this module, so it is looked up here)
        from ridelog.estimator.config import check_tuning_signs

        if any(c <= 0 for c in self.wheel_state_variance_ratio):
            raise ValueError("wheel_state_variance_ratio values must be > 0")
        if self.delay == "register":
            from ridelog.estimator.full.register import MAX_KNOTS, knot_count

            if self.wheel_state:
                raise ValueError("wheel_state needs delay = pade or none (the register path takes the accelerometers alone)")
            K = knot_count(self.vehicle.wheelbase, self.register_min_speed, 1e-3, self.register_knot_samples)
            if K > MAX_KNOTS:
                raise ValueError(f"register_min_speed {self.register_min_speed} m/s at {self.register_knot_samples} samples a knot "
                                 f"needs {K} knots at 1 kHz (at most {MAX_KNOTS}): raise it or the knot spacing")
        return check_tuning_signs(self)

    def model(self) -> FullModel | RegisterModel:
        """The filter's whole model (`estimator.full.model`; `estimator.full.register` for delay = register)."""
        from ridelog.estimator.full.model import FullModel, NoiseSettings
        from ridelog.estimator.road.delay import PadeDelay

        noise = NoiseSettings(self.accel_noise_density, tuple(self.process_noise), self.speed_noise, self.bias_drift)
        if self.delay == "register":
            from ridelog.estimator.full.register import RegisterModel

            return RegisterModel(self.vehicle, self.road.prior(), noise, self.register_knot_samples, self.register_min_speed,
                                 self.register_bridge_scale, self.register_speed_scale, self.register_bridge_rate,
                                 self.register_speed_jacobian, self.register_secant_width)
        delay = None
        if self.delay == "pade":
            delay = PadeDelay(self.delay_order, residual_scale=self.delay_residual_scale, residual_rate=self.delay_residual_rate,
                               residual_highpass=self.delay_residual_highpass)
        return FullModel(self.vehicle, self.road.prior(), noise, delay, self.road_hold)


__all__ = ["Iso8608RoadPrior", "KineticFullConfig", "MarkovRoadPrior"]

"""Scenario files (data/scenarios/*.toml): every parameter of a recording, validated.

A scenario is a frozen tree of dataclasses. Unknown keys and bad values are rejected with a
message naming the file and the dotted key; `--set key=value` overrides are applied before
validation, so they are checked the same way.
"""

from __future__ import annotations

import dataclasses
import math
import tomllib
from pathlib import Path
from typing import Annotated, Any, Literal

import pydantic
from pydantic import ConfigDict, Field, model_validator
from pydantic.dataclasses import dataclass

from ridelog.errors import ConfigError
from ridelog.paths import SCENARIO_DIR
from ridelog.toml_files import read_toml
from ridelog.validation import describe_validation_error, validation_error_key
from ridelog.vehicle.camera import CameraGeometry
from ridelog.vehicle.parameters import VehicleParameters

_STRICT = ConfigDict(extra="forbid", allow_inf_nan=False)


@dataclass(frozen=True, config=_STRICT)
class BumpRoad:
    """Half-sine bump, eq (29), hit by the front tyre at distance `start`."""

    kind: Literal["bump"] = "bump"
    height: float = Field(0.1, gt=0.0, description="b_h [m]")
    width: float = Field(0.2, gt=0.0, description="b_w [m]")
    start: float = Field(1.345, description="z0 [m]")


@dataclass(frozen=True, config=_STRICT)
class MarkovRoad:
    """First-order Markov road, eq (33)."""

    kind: Literal["markov"] = "markov"
    sigma: float = Field(0.012, gt=0.0, description="σ, stationary standard deviation [m]")
    a: float = Field(0.40, gt=0.0, description="a, inverse correlation length [1/m]")


@dataclass(frozen=True, config=_STRICT)
class Iso8608Road:
    """ISO 8608 roughness class through its equivalent first-order shaping filter."""

    kind: Literal["iso8608"] = "iso8608"
    iso_class: Literal["A", "B", "C", "D", "E", "F", "G", "H"] = "C"
    cutoff: float = Field(0.011, gt=0.0, description="n_c, lower cut-off [cycles/m]")


@dataclass(frozen=True, config=_STRICT)
class FlatRoad:
    kind: Literal["flat"] = "flat"


Road = Annotated[BumpRoad | MarkovRoad | Iso8608Road | FlatRoad, Field(discriminator="kind")]


@dataclass(frozen=True, config=_STRICT)
class InitialCondition:
    """How the truth starts: static equilibrium, after a run-in on the road, or a given state."""

    mode: Literal["equilibrium", "run-in", "state"] = "equilibrium"
    run_in: float = Field(2.0, ge=0.0, description="seconds driven before the log starts (run-in)")
    state: tuple[float, float, float, float, float, float, float, float] | None = Field(
        None, description="x1, ẋ1, x2, ẋ2, x_c, ẋ_c, θ, θ̇ (mode = 'state')"
    )

    @model_validator(mode="after")
    def _state_given(self) -> InitialCondition:
        if self.mode == "state" and self.state is None:
            raise ValueError("mode = 'state' needs initial.state = [8 values]")
        return self


@dataclass(frozen=True, config=_STRICT)
class AccelerometerConfig:
    """Vertical accelerometers on both unsprung masses."""

    rate_hz: int = Field(1000, gt=0)
    noise_density: float = Field(0.002, ge=0.0, description="white noise [m/s²/√Hz]")
    bias_sigma: float = Field(0.005, ge=0.0, description="per-run constant bias ~ N(0, σ²) [m/s²]")
    bias: tuple[float, float] = Field((0.0, 0.0), description="fixed bias added, front, rear [m/s²]")


@dataclass(frozen=True, config=_STRICT)
class WheelStateConfig:
    """The paper's wheel-motion error model (Section 4.1): uniform errors, Var(e_i) = c_i |x_i|."""

    enabled: bool = False
    rate_hz: int = Field(1000, gt=0)
    variance_ratio: tuple[float, float, float, float] = Field(
        (1e-5, 1e-4, 1e-5, 1e-4), description="c_i for x1 [m], ẋ1 [m/s], x2 [m], ẋ2 [m/s]"
    )

    @model_validator(mode="after")
    def _non_negative(self) -> WheelStateConfig:
        if any(c < 0 for c in self.variance_ratio):
            raise ValueError("variance_ratio values must be >= 0")
        return self


@dataclass(frozen=True, config=_STRICT)
class CameraConfig:
    """Camera of Section 3.2/4.1: mount, focal length, image plane, rate and tracking noise."""

    rate_hz: int = Field(10, gt=0)
    focal_length: float = Field(0.7, gt=0.0)
    d0: float = 0.6
    l: float = 1.35
    image_width: float = Field(2.0, gt=0.0)
    image_height: float = Field(2.0, gt=0.0)
    columns: int = Field(2000, gt=0)
    rows: int = Field(2000, gt=0)
    tracking_sigma_px: float = Field(0.5, ge=0.0, description="Gaussian tracking noise [pixels]")
    quantize: bool = True
    latency: float = Field(0.0, ge=0.0, description="delay from exposure to arrival [s]")
    latency_jitter: float = Field(0.0, ge=0.0, description="extra delay, uniform on [0, jitter) [s]")

    @model_validator(mode="after")
    def _frames_arrive_in_order(self) -> CameraConfig:
        if self.latency_jitter >= 1.0 / self.rate_hz:
            raise ValueError(
                f"camera.latency_jitter = {self.latency_jitter} s must be below one frame interval "
                f"({1.0 / self.rate_hz:g} s) so frames arrive in order"
            )
        return self

    @property
    def geometry(self) -> CameraGeometry:
        return CameraGeometry(
            focal_length=self.focal_length, d0=self.d0, l=self.l,
            image_width=self.image_width, image_height=self.image_height,
            columns=self.columns, rows=self.rows,
        )


@dataclass(frozen=True, config=_STRICT)
class LandmarkConfig:
    """Landmarks with known 3-D positions (Table 2): rows of [id, X, Y, Z]."""

    positions: tuple[tuple[int, float, float, float], ...] = Field(min_length=1)
    survey_sigma: float = Field(0.0, ge=0.0, description="noise on the map given to estimators [m]")

    @model_validator(mode="after")
    def _unique_ids(self) -> LandmarkConfig:
        ids = [row[0] for row in self.positions]
        if len(set(ids)) != len(ids):
            raise ValueError(f"landmark ids must be unique, got {ids}")
        return self


@dataclass(frozen=True, config=_STRICT)
class LogConfig:
    """MCAP output settings."""

    compression: Literal["zstd", "lz4", "none"] = "zstd"
    chunk_size: int = Field(1 << 20, gt=0, description="bytes before a chunk is closed")
    flush_interval: float = Field(1.0, gt=0.0, le=1.0, description="simulated seconds between flushes")


#: The most internal steps a log holds: a message's sequence number, its sample index on its channel
#: (docs/log-format.md), is 32 bits in MCAP, and the truth channels have one sample per step.
MAX_STEPS = 2**32
#: The latest time an MCAP message can carry as the recorder computes it: int64 nanoseconds.
MAX_TIME_NS = 2**63 - 1
_MAX_STEPS_REASON = {
    True: "a channel's sample index is its messages' sequence number, 32-bit in MCAP",
    False: "the log times, the camera's latency included, are int64 nanoseconds",
}


def max_steps(scenario: Scenario) -> int:
    """The most internal steps a log of `scenario` can hold (`MAX_STEPS`, fewer if its times in ns would not fit
    in int64: a camera frame arrives up to latency + latency_jitter after its exposure)."""
    latency_ns = min(MAX_TIME_NS, math.ceil((scenario.camera.latency + scenario.camera.latency_jitter) * 1e9))
    return max(0, min(MAX_STEPS, (MAX_TIME_NS - latency_ns) // scenario.step_ns))


@dataclass(frozen=True, config=_STRICT)
class Scenario:
    """Everything that determines a recording, with the seed."""

    name: str
    landmarks: LandmarkConfig
    description: str = ""
    seed: int = Field(0, ge=0)
    duration: float = Field(5.0, gt=0.0, description="seconds of log")
    speed: float = Field(1.345, gt=0.0, description="constant forward speed v [m/s]")
    internal_rate_hz: int = Field(1000, gt=0, description="truth simulation rate")
    vehicle: VehicleParameters = VehicleParameters()
    road: Road = BumpRoad()
    initial: InitialCondition = InitialCondition()
    accelerometer: AccelerometerConfig = AccelerometerConfig()
    wheel_state: WheelStateConfig = WheelStateConfig()
    camera: CameraConfig = CameraConfig()
    log: LogConfig = LogConfig()

    @model_validator(mode="after")
    def _rates_fit(self) -> Scenario:
        if 10**9 % self.internal_rate_hz:
            raise ValueError(f"internal_rate_hz = {self.internal_rate_hz} must divide 10^9 (ns timestamps)")
        for key, rate in (
            ("accelerometer.rate_hz", self.accelerometer.rate_hz),
            ("wheel_state.rate_hz", self.wheel_state.rate_hz),
            ("camera.rate_hz", self.camera.rate_hz),
        ):
            if self.internal_rate_hz % rate:
                raise ValueError(f"{key} = {rate} must divide internal_rate_hz = {self.internal_rate_hz}")
        steps = self.duration * self.internal_rate_hz  # a float, inf for an absurd duration: compared, not rounded
        latency = self.camera.latency + self.camera.latency_jitter
        if latency * 1e9 >= MAX_TIME_NS:
            raise ValueError(f"camera.latency + camera.latency_jitter = {latency:.10g} s is more than a log's times "
                             f"can hold (int64 nanoseconds: at most {MAX_TIME_NS / 1e9:.4g} s)")
        limit = max_steps(self)
        if steps > limit + 0.5:  # less than half a step beyond: the whole-number check below
            raise ValueError(
                f"duration = {self.duration:.10g} s is more than a log can hold: at most {limit * self.dt:.10g} s at "
                f"internal_rate_hz = {self.internal_rate_hz} ({limit} steps: {_MAX_STEPS_REASON[limit == MAX_STEPS]})"
            )
        if abs(steps - round(steps)) > 1e-6:
            raise ValueError(f"duration = {self.duration} s is not a whole number of internal steps")
        return self

    @property
    def steps(self) -> int:
        """Number of internal steps (truth samples) in the log: duration × internal rate."""
        return round(self.duration * self.internal_rate_hz)

    @property
    def dt(self) -> float:
        return 1.0 / self.internal_rate_hz

    @property
    def step_ns(self) -> int:
        return 10**9 // self.internal_rate_hz


def builtin_scenarios() -> list[str]:
    """Names of the scenarios shipped in data/scenarios."""
    return sorted(p.stem for p in SCENARIO_DIR.glob("*.toml"))


def resolve_scenario_path(name_or_path: str | Path) -> Path:
    """A built-in scenario name or a path to a TOML file."""
    path = Path(name_or_path)
    if path.suffix == ".toml" or path.exists():
        if not path.exists():
            raise ConfigError(f"{path}: scenario file not found")
        return path  # a directory or an unreadable file: read_toml says which
    builtin = SCENARIO_DIR / f"{name_or_path}.toml"
    if not builtin.is_file():
        raise ConfigError(
            f"unknown scenario '{name_or_path}' (built-in: {', '.join(builtin_scenarios())}; or give a .toml path)"
        )
    return builtin


def parse_override(item: str) -> tuple[list[str], Any]:
    """'camera.rate_hz=20' -> (['camera', 'rate_hz'], 20); the value is read as TOML, else a string."""
    key, sep, text = item.partition("=")
    key = key.strip()
    if not sep or not key:
        raise ConfigError(f"--set {item}: expected key=value")
    try:
        value = tomllib.loads(f"v = {text.strip()}")["v"]
    except tomllib.TOMLDecodeError:
        value = text.strip()
    return key.split("."), value


def apply_overrides(data: dict, overrides: list[str]) -> dict:
    """Set dotted keys in a nested dict (a copy), creating tables as needed."""
    data = _deep_copy(data)
    for item in overrides:
        keys, value = parse_override(item)
        node = data
        for k in keys[:-1]:
            child = node.setdefault(k, {})
            if not isinstance(child, dict):
                raise ConfigError(f"--set {item}: '{k}' is not a table")
            node = child
        node[keys[-1]] = value
    return data


def scenario_from_dict(data: dict, source: str) -> Scenario:
    """Validate a scenario dict; errors name `source` and the dotted key."""
    try:
        return Scenario(**data)
    except pydantic.ValidationError as exc:
        raise ConfigError(f"{source}: {describe_validation_error(exc)}") from None
    except TypeError as exc:  # a missing required top-level key, or a non-table value
        raise ConfigError(f"{source}: {exc}") from None


def scenario_with_overrides(data: dict, overrides: dict[str, str], source: str) -> Scenario:
    """Validate `data` with `overrides` ({item: how the user gave it}) applied; an error the overrides
    cause names the option that gave it (`--set camera.rate_hz=abc: ...`), not the file."""
    merged = apply_overrides(data, list(overrides))
    try:
        return Scenario(**merged)
    except (pydantic.ValidationError, TypeError) as exc:
        error = exc
    message = describe_validation_error(error) if isinstance(error, pydantic.ValidationError) else str(error)
    key = validation_error_key(error) if isinstance(error, pydantic.ValidationError) else ""
    culprits = [label for item, label in overrides.items() if key and _related(key, parse_override(item)[0])]
    if not culprits and overrides and _valid(data):
        culprits = list(overrides.values())  # the file alone is valid: the options together are not
    raise ConfigError(f"{', '.join(culprits) if culprits else source}: {message}") from None


def _related(key: str, override: list[str]) -> bool:
    """Whether an error at dotted `key` concerns the override of the dotted key `override`."""
    a, b = key.split("."), override
    n = min(len(a), len(b))
    return a[:n] == b[:n]


def _valid(data: dict) -> bool:
    try:
        Scenario(**data)
    except (pydantic.ValidationError, TypeError):
        return False
    return True


def load_scenario(
    name_or_path: str | Path, overrides: list[str] = (), seed: int | None = None,
    duration: float | None = None,
) -> Scenario:
    """Read, override and validate a scenario."""
    path = resolve_scenario_path(name_or_path)
    data = read_toml(path, "scenario file")
    extra = {item: f"--set {item}" for item in overrides}
    if seed is not None:
        extra[f"seed={seed}"] = f"--seed {seed}"
    if duration is not None:
        extra[f"duration={duration!r}"] = f"--duration {duration:.10g}"
    return scenario_with_overrides(data, extra, str(path))


def scenario_to_dict(scenario: Scenario) -> dict:
    """Plain nested dict of every parameter (None values dropped), e.g. for TOML output."""
    return _drop_none(dataclasses.asdict(scenario))


def flatten(data: dict, prefix: str = "") -> dict[str, Any]:
    """{'a': {'b': 1}} -> {'a.b': 1}."""
    out: dict[str, Any] = {}
    for key, value in data.items():
        name = f"{prefix}{key}"
        if isinstance(value, dict):
            out.update(flatten(value, name + "."))
        else:
            out[name] = value
    return out


def _deep_copy(data: Any) -> Any:
    if isinstance(data, dict):
        return {k: _deep_copy(v) for k, v in data.items()}
    if isinstance(data, list):
        return [_deep_copy(v) for v in data]
    return data


def _drop_none(data: Any) -> Any:
    if isinstance(data, dict):
        return {k: _drop_none(v) for k, v in data.items() if v is not None}
    if isinstance(data, (list, tuple)):
        return [_drop_none(v) for v in data]
    return data



"""Which channels a replay needs and reads, and the check that a log has them."""

from __future__ import annotations

from ridelog.errors import LogError
from ridelog.estimator.base import ACCELERATIONS, Estimator
from ridelog.estimator.config import EstimatorSettings
from ridelog.logformat import topics as T
from ridelog.replay.logfile import LogSummary


def required_topics(estimators: list[Estimator], settings: EstimatorSettings) -> list[T.ChannelSpec]:
    """The channels the estimators cannot do without: the wheel ones by the wheel-motion source, the
    accelerometers for an estimator that takes them (`Estimator.wheel_input` "accelerations"), and
    /wheel/state for one that takes the wheel states beside them (`Estimator.wheel_states`)."""
    specs = [T.CAMERA_INFO, T.MAP_LANDMARKS, T.CAMERA_LANDMARKS]
    wheel = [e for e in estimators if e.uses_wheel_motion]
    on_accelerations = [getattr(e, "wheel_input", None) == ACCELERATIONS for e in wheel]
    accelerometers = any(on_accelerations)
    if not all(on_accelerations):  # an estimator of x_w
        if settings.wheel_motion.source == "accelerometer":
            accelerometers = True
        else:
            specs += [T.WHEEL_STATE]
    if accelerometers:
        specs += [T.WHEEL_FRONT_ACCEL, T.WHEEL_REAR_ACCEL]
    if T.WHEEL_STATE not in specs and any(on and wants_wheel_states(e) for e, on in zip(wheel, on_accelerations)):
        specs += [T.WHEEL_STATE]
    return specs


def wants_wheel_states(estimator: Estimator) -> bool:
    """Whether an estimator fed the accelerometers also takes the /wheel/state rows (`Estimator.wheel_states`)."""
    return getattr(estimator, "wheel_input", None) == ACCELERATIONS and bool(getattr(estimator, "wheel_states", False))


def check_channels(summary: LogSummary, specs: list[T.ChannelSpec]) -> None:
    """Every needed channel present, with the expected schema and encoding; else name it."""
    for spec in specs:
        ch = summary.channels.get(spec.topic)
        if ch is None:
            raise LogError(
                f"{summary.path}: missing channel {spec.topic} ({spec.schema_name}); "
                f"the log has {', '.join(summary.channels) or 'no channels'}"
            )
        if ch.schema != spec.schema_name or ch.encoding != "protobuf":
            raise LogError(
                f"{summary.path}: channel {spec.topic} has schema '{ch.schema}' ({ch.encoding}), "
                f"expected {spec.schema_name} (protobuf)"
            )


def read_topics(wheel_source: str, accelerations: bool, sinks: bool, road: bool = False, wheel_states: bool = False) -> set[str]:
    """The topics a replay reads; the others are skipped without being decoded. `accelerations`: the
    accelerometer samples are wanted (by the wheel-motion source, an estimator or the sinks); `sinks`:
    someone watches; `road`: the road's truth is wanted (for an estimator that reports the road);
    `wheel_states`: the wheel-state rows are wanted by an estimator whatever the wheel-motion source."""
    wanted = {T.CAMERA_INFO.topic, T.MAP_LANDMARKS.topic, T.CAMERA_LANDMARKS.topic, T.TRUTH_STATE.topic}
    if accelerations:
        wanted |= {T.WHEEL_FRONT_ACCEL.topic, T.WHEEL_REAR_ACCEL.topic}
    if wheel_source == "wheel-state" or wheel_states:
        wanted.add(T.WHEEL_STATE.topic)
    if sinks or road:
        wanted.add(T.TRUTH_ROAD.topic)
    return wanted

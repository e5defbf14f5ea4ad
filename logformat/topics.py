"""Topics of a ridelog log, their message types and units. Documented in docs/log-format.md."""

from __future__ import annotations

from dataclasses import dataclass

from ridelog.logformat import ridelog_pb2 as pb

#: Profile string written in the MCAP header.
PROFILE = ""
#: Name of the metadata record holding the scenario parameters.
SCENARIO_METADATA = "ridelog.scenario"
#: Name of the metadata record describing the run (seed, version, modes).
RUN_METADATA = "ridelog.run"
#: Name of the attachment holding the resolved scenario file.
SCENARIO_ATTACHMENT = "scenario.toml"


@dataclass(frozen=True)
class ChannelSpec:
    """A topic, its protobuf message class, and what it means."""

    topic: str
    message: type
    units: str
    description: str

    @property
    def schema_name(self) -> str:
        return self.message.DESCRIPTOR.full_name


WHEEL_FRONT_ACCEL = ChannelSpec(
    "/wheel/front/accel", pb.WheelAcceleration, "m/s^2",
    "front unsprung-mass vertical acceleration, noise and bias included",
)
WHEEL_REAR_ACCEL = ChannelSpec(
    "/wheel/rear/accel", pb.WheelAcceleration, "m/s^2",
    "rear unsprung-mass vertical acceleration, noise and bias included",
)
WHEEL_STATE = ChannelSpec(
    "/wheel/state", pb.WheelState, "m, m/s",
    "noisy wheel motion x_w (paper's uniform error model, Section 4.1); optional",
)
CAMERA_LANDMARKS = ChannelSpec(
    "/camera/landmarks", pb.LandmarkFrame, "image-plane units",
    "landmarks visible in each frame, eq (28), noisy and quantized",
)
CAMERA_INFO = ChannelSpec(
    "/camera/info", pb.CameraInfo, "m, image-plane units", "camera model, written once"
)
MAP_LANDMARKS = ChannelSpec(
    "/map/landmarks", pb.LandmarkMap, "m", "landmark map given to estimators (survey noise), once"
)
TRUTH_LANDMARKS = ChannelSpec(
    "/truth/landmarks", pb.LandmarkMap, "m", "exact landmark positions (Table 2), once"
)
TRUTH_STATE = ChannelSpec(
    "/truth/state", pb.TruthState, "m, m/s, rad, rad/s, m/s^2", "ground truth at every step"
)
TRUTH_ROAD = ChannelSpec(
    "/truth/road", pb.RoadInput, "m", "road heights under both tyres at every step"
)

#: Every channel, in the order they are registered (and written when timestamps tie).
CHANNELS: tuple[ChannelSpec, ...] = (
    CAMERA_INFO,
    MAP_LANDMARKS,
    TRUTH_LANDMARKS,
    TRUTH_STATE,
    TRUTH_ROAD,
    WHEEL_FRONT_ACCEL,
    WHEEL_REAR_ACCEL,
    WHEEL_STATE,
    CAMERA_LANDMARKS,
)

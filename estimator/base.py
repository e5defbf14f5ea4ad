"""The estimator interface: what an estimator is given, and what it reports at each frame."""

from __future__ import annotations

from abc import ABC, abstractmethod
from bisect import bisect_right
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import ClassVar, NamedTuple

import numpy as np

from ridelog.vehicle.camera import CameraGeometry
from ridelog.vehicle.halfcar import BODY_STATE

STATE_NAMES = BODY_STATE  # ("x_c", "x_c_dot", "theta", "theta_dot", "v")


@dataclass(frozen=True)
class LandmarkMap:
    """Known 3-D landmark positions (Table 2) by id."""

    ids: tuple[int, ...]
    positions: np.ndarray  # (n, 3): X (up), Y, Z (forward) [m]

    def index(self) -> dict[int, int]:
        return {i: k for k, i in enumerate(self.ids)}


@dataclass(frozen=True)
class CameraModel:
    """What an estimator knows of the camera: geometry (25)-(28) and the CG height h of (26)."""

    geometry: CameraGeometry
    cg_height: float


@dataclass(frozen=True)
class Observation:
    """One camera frame: the landmarks seen, by id, and their image coordinates (X, Y)."""

    t: float  # exposure time [s]
    ids: np.ndarray  # (m,) int
    xy: np.ndarray  # (m, 2)


#: What an estimator's `propagate` takes (`Estimator.wheel_input`): the wheel motion x_w (n, 4) of
#: eq (22), from the wheel-motion source of the settings; or the raw wheel accelerometer samples (n, 2),
#: front and rear [m/s²], for an estimator with the accelerometers in its model (eq 17).
WHEEL_MOTION, ACCELERATIONS = "x_w", "accelerations"
WHEEL_INPUTS = (WHEEL_MOTION, ACCELERATIONS)


class FrameStep(NamedTuple):
    """One step of `Estimator.track`: the wheel samples at their times (n,) [s], then the frame. The
    samples are the estimator's `wheel_input`: x_w (n, 4), or the accelerations (n, 2)."""

    times: np.ndarray
    x_w: np.ndarray
    frame: Observation


@dataclass
class FrameReport:
    """What an estimator reports after a camera frame (or after predicting to it)."""

    t: float
    x: np.ndarray  # (5,)
    P: np.ndarray  # (5, 5)
    innovation: np.ndarray = field(default_factory=lambda: np.empty(0))  # z - h(x̄), stacked (X, Y) per landmark
    nis: float = float("nan")  # νᵀ S⁻¹ ν at the prior
    dof: int = 0  # measurements used (2 per landmark)
    iterations: int = 0
    landmarks: int = 0  # landmarks used in the update
    rejected: int = 0  # observations rejected (unknown id, NaN, gated)
    diverged: bool = False  # covariance lost positive definiteness or NIS exploded
    predicted_xy: np.ndarray = field(default_factory=lambda: np.empty((0, 2)))  # h(x̂) for the used ids
    parameters: dict[str, tuple[float, float]] = field(default_factory=dict)  # estimated (value, σ), if any


_NO_INNOVATION, _NO_PREDICTED = np.empty(0), np.empty((0, 2))


class ReportNumbers(NamedTuple):
    """The numbers of a run of frames' reports, one row a frame: the body state (k, 5), its covariance
    (k, 5, 5), and NIS, dof, iterations, landmarks used, observations rejected, divergence (k,)."""

    x: np.ndarray
    P: np.ndarray
    nis: np.ndarray
    dof: np.ndarray
    iterations: np.ndarray
    landmarks: np.ndarray
    rejected: np.ndarray
    diverged: np.ndarray


class BatchUpdate(NamedTuple):
    """A run of frames updated in one compiled call (`FrameReports.fill`): their numbers, and the bounds of
    their measurements in the stacked innovation and h."""

    x: np.ndarray
    P: np.ndarray
    nis: np.ndarray
    dof: np.ndarray
    iterations: np.ndarray
    diverged: np.ndarray
    bounds: np.ndarray
    innovation: np.ndarray
    h: np.ndarray


class FrameReports(Sequence):
    """An estimator's reports on a run of frames, their numbers stacked (`ReportNumbers`, also attributes:
    `x`, `P`, `nis`, ...): the one stacked form of reports, for the results rows and the sinks alike.

    Made two ways. `stack` of a list of `FrameReport`s (any estimator's `track`): every frame's report kept
    as it is (`made`), `plain` False. Or filled by the batched camera filters (`allocate`, then `fill` for
    the frames updated in one compiled call and `put` for those reported one by one): `plain` True (body
    states only, no parameters), each `FrameReport` made only when asked for. A filled frame's innovation
    and predicted points are `innovation[m0:m1]` and `h[m0:m1]` of its part (`parts`: the first frame, the
    measurement bounds of its frames, the stacked innovation and h), none where `dof` is 0."""

    def __init__(self, t: np.ndarray, numbers: ReportNumbers, made: dict[int, FrameReport], plain: bool) -> None:
        self.t, self.numbers, self.made, self.plain = t, numbers, made, plain
        self.x, self.P, self.nis, self.dof, self.iterations, self.landmarks, self.rejected, self.diverged = numbers
        self.parts: list[tuple[int, np.ndarray, np.ndarray, np.ndarray]] = []
        self._starts: list[int] = []

    @classmethod
    def stack(cls, reports: Sequence[FrameReport]) -> FrameReports:
        """The reports' numbers stacked (x and P cut to the body state), each report kept."""
        n = len(BODY_STATE)
        try:  # every report's x (m,) and P (m, m) of one size m >= n: stacked at once, then cut
            x = np.array([r.x for r in reports], dtype=float)
            P = np.array([r.P for r in reports], dtype=float)
            whole = x.ndim == 2 and P.ndim == 3 and x.shape[1] >= n and P.shape[1] >= n and P.shape[2] >= n
        except ValueError:
            whole = False
        if whole:
            x, P = np.ascontiguousarray(x[:, :n]), np.ascontiguousarray(P[:, :n, :n])
        else:
            x = np.array([np.asarray(r.x, dtype=float)[:n] for r in reports], dtype=float).reshape(-1, n)
            P = np.array([np.asarray(r.P, dtype=float)[:n, :n] for r in reports], dtype=float).reshape(-1, n, n)

        def column(name: str, dtype) -> np.ndarray:
            return np.array([getattr(r, name) for r in reports], dtype=dtype)

        numbers = ReportNumbers(x, P, column("nis", float), column("dof", np.int64), column("iterations", np.int64),
                                column("landmarks", np.int64), column("rejected", np.int64), column("diverged", bool))
        return cls(column("t", float), numbers, dict(enumerate(reports)), plain=False)

    @classmethod
    def allocate(cls, t: np.ndarray, rejected: Sequence[int]) -> FrameReports:
        """Room for the reports of the frames at times t, to `fill` and `put` (`plain`)."""
        k, n = len(t), len(BODY_STATE)
        numbers = ReportNumbers(np.empty((k, n)), np.empty((k, n, n)), np.full(k, np.nan), np.zeros(k, dtype=np.int64),
                                np.zeros(k, dtype=np.int64), np.zeros(k, dtype=np.int64), np.array(rejected, dtype=np.int64),
                                np.zeros(k, dtype=bool))
        return cls(t, numbers, {}, plain=True)

    def fill(self, start: int, update: BatchUpdate) -> None:
        """Frames start, ... updated in one compiled call."""
        stop = start + len(update.x)
        self.x[start:stop], self.P[start:stop], self.nis[start:stop] = update.x, update.P, update.nis
        self.dof[start:stop], self.iterations[start:stop], self.diverged[start:stop] = update.dof, update.iterations, update.diverged
        self.landmarks[start:stop] = update.dof // 2
        self.parts.append((start, update.bounds, update.innovation, update.h))
        self._starts.append(start)

    def put(self, k: int, report: FrameReport) -> None:
        """Frame k reported one by one (its x and P the body state's)."""
        self.made[k] = report
        self.x[k], self.P[k] = np.asarray(report.x)[:5], np.asarray(report.P)[:5, :5]
        self.nis[k], self.dof[k], self.iterations[k] = report.nis, report.dof, report.iterations
        self.landmarks[k], self.rejected[k], self.diverged[k] = report.landmarks, report.rejected, report.diverged

    def __len__(self) -> int:
        return len(self.t)

    def __iter__(self):
        return iter(self.made.values()) if not self.plain else (self[k] for k in range(len(self)))

    def __getitem__(self, index):
        if isinstance(index, slice):
            return [self[k] for k in range(*index.indices(len(self)))]
        k = index + len(self) if index < 0 else index
        if not 0 <= k < len(self):
            raise IndexError(index)
        report = self.made.get(k)
        if report is not None:
            return report
        innovation, predicted = _NO_INNOVATION, _NO_PREDICTED
        if self.dof[k]:
            first, bounds, nu, h = self.parts[bisect_right(self._starts, k) - 1]
            m0, m1 = int(bounds[k - first]), int(bounds[k - first + 1])
            innovation, predicted = nu[m0:m1], h[m0:m1].reshape(-1, 2)
        return FrameReport(t=float(self.t[k]), x=self.x[k], P=self.P[k], innovation=innovation, nis=float(self.nis[k]),
                           dof=int(self.dof[k]), iterations=int(self.iterations[k]), landmarks=int(self.landmarks[k]),
                           rejected=int(self.rejected[k]), diverged=bool(self.diverged[k]), predicted_xy=predicted)


class Estimator(ABC):
    """One estimator of the body state. Subclasses are one class each (kinetic, kinematic, ...).

    The replay engine calls, in order: `start` once, then `track` with runs of frames, each with
    the wheel samples before it (x_w, or the accelerations: `wheel_input`); `track` calls
    `propagate` (the samples, in time order) and `update` (the frame) in turn, so a new estimator
    implements those two.
    """

    #: Name used on the command line and in result tables.
    name: str = "estimator"
    #: Whether the estimator uses camera frames (direct integration does not).
    uses_camera: bool = True
    #: Whether the estimator needs the wheel motion x_w (or, with `wheel_input` "accelerations", the
    #: accelerometers).
    uses_wheel_motion: bool = True
    #: What `propagate` is given (`WHEEL_INPUTS`): "x_w", the wheel motion (n, 4) of eq (22) from the
    #: settings' wheel-motion source (the default: the paper's filters); or "accelerations", the raw
    #: front and rear accelerometer samples (n, 2) [m/s²] at their own times, whatever the wheel-motion
    #: source (the engine then reads the accelerometer channels for it).
    wheel_input: ClassVar[str] = WHEEL_MOTION
    #: With `wheel_input` "accelerations": also the log's /wheel/state rows (the paper's noisy wheel motion,
    #: Section 4.1), which the log must then have. `propagate` is given (n, 6): the front and rear
    #: accelerations, then (x1, ẋ1, x2, ẋ2), on the union of the two channels' times, NaN where one has no row
    #: at a time. A class or instance attribute (an estimator may set it from its settings).
    wheel_states: bool = False
    #: States beyond the body the estimator reports with their σ, by name: its reports then carry
    #: `states` (name → (value, σ), `kinetic_full.FullFrameReport`), which become results columns
    #: (with truth and error where the log has them) and Rerun series.
    reported_states: ClassVar[tuple[str, ...]] = ()
    #: The vehicle parameters a self-calibrating estimator estimates, by name, in the order its reports
    #: carry them (`FrameReport.parameters`: name → (value, σ)): results columns `param_<name>` and
    #: `sd_param_<name>` (`replay.results.schema`). A class or instance attribute (`kinetic-adaptive` sets it from
    #: its `[calibration]` settings).
    parameters: tuple[str, ...] = ()
    #: An offline estimator (a smoother) revises its estimates at the end: the engine then calls
    #: `finish()`, which returns one FrameReport per frame, replacing those of `update`.
    offline: bool = False
    #: The table of the settings file that configures the class (`from_settings`), inherited by its
    #: subclasses: `KineticIEKF` → `[kinetic]`, so a variant of it takes `[kinetic]` too. None: no table.
    settings_table: ClassVar[str | None] = None

    @classmethod
    def from_settings(cls, settings) -> Estimator:
        """The estimator configured from the replay's `EstimatorSettings`: `cls(settings.<settings_table>)`,
        or `cls()` for a class without a settings table. A class with other arguments overrides this."""
        if cls.settings_table is None:
            return cls()
        return cls(getattr(settings, cls.settings_table))

    @abstractmethod
    def start(self, landmarks: LandmarkMap, camera: CameraModel, t0: float) -> None:
        """Set the map and camera, and the initial estimate at time t0."""

    @abstractmethod
    def propagate(self, times: np.ndarray, x_w: np.ndarray) -> None:
        """Advance through the wheel samples at increasing times (n,): x_w (n, 4), or with
        `wheel_input` "accelerations" the accelerometer samples (n, 2) (with `wheel_states`, (n, 6))."""

    @abstractmethod
    def update(self, frame: Observation) -> FrameReport:
        """Process one camera frame at frame.t (after the samples up to frame.t were propagated)."""

    def track(self, steps: list[tuple[np.ndarray, np.ndarray, Observation]]) -> Sequence[FrameReport]:
        """For each (wheel times, wheel samples, frame) in order: `propagate` through the samples, then `update`
        on the frame; one report per frame. The engine hands over every frame it can process in one
        go; an estimator may override this with a batched equivalent (the camera filters do, giving
        `FrameReports`)."""
        reports = []
        for times, x_w, frame in steps:
            self.propagate(times, x_w)
            reports.append(self.update(frame))
        return reports

    def finish(self) -> list[FrameReport]:
        """Offline estimators only: the revised report of every frame, in order."""
        return []

"""The bound of the model that generated a log: what no estimator fed that log's data can beat.

The Monte Carlo study's bound (studies/montecarlo.py) is computed here for the model the recorder
used, read from the scenario every log carries (recorder/scenario.py), not for an estimator's tuned
model. Two set-ups, by the wheel motion the estimators use (`wheel_motion.source`):

- **Accelerometers only**: a posterior Cramér-Rao bound (PCRLB) of the recorder's linear-Gaussian
  model at its internal rate, the camera linearised at the truth (`accelerometer.AccelerometerModel`;
  on a random road with the delay L/v of the estimated speed, `accelerometer_parameters`);
- **Wheel states, the paper's set-up**: the best linear estimator's covariance (no Cramér-Rao bound
  holds for the uniform errors of the wheel states; `wheel_state.wheel_state_bound`).

Both are reported as √ of the body-state block (x_c, ẋ_c, θ, θ̇, v) after each frame (`GeneratingBound`):
causal (`generating_bound`), for an estimator that uses the whole log (`generating_bound_whole_log`), and
with vehicle parameters unknown (`generating_bound_with_parameters`, the mismatch study's).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ridelog.recorder.scenario import Scenario
from ridelog.studies.bounds.accelerometer import AccelerometerModel, markov_road
from ridelog.studies.bounds.accelerometer_parameters import accelerometer_parameter_bound
from ridelog.studies.bounds.common import CameraInformation, body_states, standard_deviations, truth_of
from ridelog.studies.bounds.wheel_state import body_prior, wheel_state_bound, wheel_state_parameter_bound

#: Kinds of generating-model bound.
PCRLB, BEST_LINEAR = "PCRLB", "best linear"

_WHEEL_STATES = "best linear estimator given the wheel states (uniform errors, Var = c·|x_w|)"


@dataclass(frozen=True)
class GeneratingBound:
    """√ of the body-state block of the generating model's bound after each frame.

    t (frames,), sd (frames, 5); kind: PCRLB (accelerometer logs, a Cramér-Rao bound) or
    "best linear" (wheel-state logs, the best linear estimator's covariance); what: one line on the
    model the bound is for.
    """

    t: np.ndarray
    sd: np.ndarray
    kind: str
    what: str
    causal_sd: np.ndarray | None = None  # a whole-log bound's causal counterpart (the data up to each frame), if computed
    no_bound: dict[str, str] = field(default_factory=dict)  # state → why no Cramér-Rao bound holds for it


@dataclass(frozen=True)
class UnknownParameters:
    """Vehicle parameters a bound takes as unknown: their log scale factors p (λ = λ_true e^p), prior
    N(0, prior_sigma²)."""

    names: tuple[str, ...]
    prior_sigma: float

    @property
    def label(self) -> str:
        return f"{', '.join(self.names)} unknown (log scale factors, prior N(0, {self.prior_sigma:g}²)), whole log"


#: One parameter known to 10⁻⁹ (its prior), which leaves the model as it is: the bounds with unknown
#: parameters, used for their recursions (the delay's dependence on v, the whole-log bound).
_KNOWN = UnknownParameters(("M_B",), 1e-9)


def states_without_bound(scenario: Scenario, wheel_source: str, speed_in_delay: bool = True) -> dict[str, str]:
    """The body states for which the data's model admits no Cramér-Rao bound: v when the rear wheel's road
    is the front's a whole number of samples earlier, D = L/(v Δt) ∈ ℕ (the paper's rough road, 2.69 m at
    13.45 m/s, 200 samples). The recorder joins the road's samples linearly, so the rear road then has a kink
    in v at the true speed: the likelihood is not differentiable there, the bound (the kink's two sides
    averaged) is not a bound, and an estimator that times the delay can land on the kink (docs/kinetic-full.md,
    "The bound's delay")."""
    if wheel_source != "accelerometer" or not speed_in_delay or markov_road(scenario) is None:
        return {}
    D = scenario.vehicle.wheelbase / (scenario.speed * scenario.dt)
    if abs(D - round(D)) > 1e-6:
        return {}
    return {"v": f"no bound for v: the delay L/(v Δt) is {round(D)} samples, a whole number, and the rear road has a kink "
                 "in v at the true speed"}


def generating_bound(
    scenarios: list[Scenario], wheel_source: str, frame_times: np.ndarray, body_truth: np.ndarray, v_sigma: float,
    speed_in_delay: bool = True,
) -> GeneratingBound:
    """The bound of the model that generated the runs' logs (one scenario per run, the same but for
    the seed), for estimators fed `wheel_source` ("accelerometer" or "wheel-state").

    frame_times (frames,) the frames reported; body_truth (runs, frames, 5) the true body state there
    (the camera's linearisation, and its average over runs for the accelerometer PCRLB of a known road).

    On a random road the rear wheel's road is the front's L/v earlier, so the accelerometers time the
    delay and measure v: the bound is then per run, through `accelerometer_parameter_bound` with the
    delay's dependence on v linearised at the truth (`speed_in_delay`; False: the delay held at the true
    speed, a reference for estimators that take v from the camera alone, labelled so).
    """
    sc = scenarios[0]
    steps = np.round(np.asarray(frame_times) / sc.dt).astype(int)
    if wheel_source == "accelerometer" and markov_road(sc) is not None:
        bound = generating_bound_with_parameters(scenarios, wheel_source, frame_times, body_truth, v_sigma, _KNOWN,
                                                 speed_in_delay=speed_in_delay, smoothed=False)
        what = bound.what.split(", M_B unknown")[0]
        return GeneratingBound(t=bound.t, sd=bound.causal_sd, kind=bound.kind, what=what, no_bound=bound.no_bound)
    if wheel_source == "wheel-state":
        cov = wheel_state_bound(sc, _wheel_states(scenarios), body_truth, steps, body_prior(sc, v_sigma))
        kind, what = BEST_LINEAR, _WHEEL_STATES
    else:
        cov, road = _riccati_bound(sc, steps, body_truth, v_sigma)
        kind, what = PCRLB, f"accelerometers only: half-car, {road}, biases, camera linearised at the truth"
    return GeneratingBound(t=np.asarray(frame_times, dtype=float), sd=standard_deviations(cov), kind=kind, what=what)


def _riccati_bound(sc: Scenario, steps: np.ndarray, body_truth: np.ndarray, v_sigma: float) -> tuple[np.ndarray, str]:
    """(body-state covariance (frames, 5, 5) at the internal steps `steps`, the road's label) of
    `AccelerometerModel.riccati`, the camera's information averaged over the runs' true body states."""
    model = AccelerometerModel(sc, v_sigma)
    camera = CameraInformation.of(sc)
    frame_of = {int(k): i for i, k in enumerate(steps)}

    def info(k: int) -> np.ndarray:
        i = frame_of.get(k)
        if i is None:  # a frame the replay did not report: its information is still the data's
            return np.zeros((5, 5))
        return camera(body_truth[:, i], k * sc.dt)

    full = model.riccati(int(steps.max()) + 1, info)
    road = "known road" if model.road is None else f"{type(sc.road).__name__} with its delay register"
    return full[steps // model.frame_every], road


def _wheel_states(scenarios: list[Scenario]) -> np.ndarray:
    """The runs' true wheel motion x_w (runs, steps, 4), for estimators fed /wheel/state."""
    sc = scenarios[0]
    if not sc.wheel_state.enabled:
        raise ValueError(f"{sc.name}: the estimators use /wheel/state, which the scenario does not write")
    return np.stack([truth_of(s)[:, :4] for s in scenarios])


def _accelerometer_road(sc: Scenario, speed_in_delay: bool) -> str:
    """The road's part of an accelerometer bound's label."""
    if markov_road(sc) is None:
        return "known road"
    if speed_in_delay:
        return f"{type(sc.road).__name__} with its delay register (the delay L/v of the estimated speed)"
    return f"{type(sc.road).__name__} with its delay register held at the true speed (a reference, not the data's model)"


def generating_bound_with_parameters(
    scenarios: list[Scenario], wheel_source: str, frame_times: np.ndarray, body_truth: np.ndarray, v_sigma: float,
    unknown: UnknownParameters, speed_in_delay: bool = True, smoothed: bool = True,
) -> GeneratingBound:
    """The whole-log bound of the model that generated the runs' logs with the parameters `unknown`
    (their log scale factors, prior N(0, unknown.prior_sigma²)), its smoothed body block: for
    wheel-state logs `generating_bound`'s best linear estimator through `wheel_state_parameter_bound`,
    for accelerometer logs the PCRLB of `AccelerometerModel` with p in the state
    (`accelerometer_parameter_bound`, the camera linearised at each run's truth; on a random road the
    delay L/v depends on v, `speed_in_delay`). `smoothed` False: the causal bound alone (sd = causal_sd)."""
    sc = scenarios[0]
    steps = np.round(np.asarray(frame_times) / sc.dt).astype(int)
    t = np.asarray(frame_times, dtype=float)
    names, prior_sigma = unknown.names, unknown.prior_sigma
    if wheel_source == "accelerometer":
        bound = accelerometer_parameter_bound(scenarios, steps, v_sigma, names, prior_sigma, smoothed, speed_in_delay)
        causal = standard_deviations(bound.x)
        sd = standard_deviations(bound.smoothed_x) if smoothed else causal
        what = (f"accelerometers only: half-car, {_accelerometer_road(sc, speed_in_delay)}, biases, camera linearised "
                f"at the truth, {unknown.label}")
        return GeneratingBound(t=t, sd=sd, kind=PCRLB, what=what, causal_sd=causal,
                               no_bound=states_without_bound(sc, wheel_source, speed_in_delay))
    if wheel_source != "wheel-state":
        raise ValueError(f"no bound with unknown parameters for wheel motion from {wheel_source}")
    bound = wheel_state_parameter_bound(sc, _wheel_states(scenarios), body_truth, steps, body_prior(sc, v_sigma), names,
                                        prior_sigma)
    return GeneratingBound(t=t, sd=standard_deviations(bound.smoothed_x), kind=BEST_LINEAR,
                           what=f"{_WHEEL_STATES}, {unknown.label}", causal_sd=standard_deviations(bound.x))


def generating_bound_whole_log(
    scenarios: list[Scenario], wheel_source: str, frame_times: np.ndarray, body_truth: np.ndarray, v_sigma: float,
    speed_in_delay: bool = True,
) -> GeneratingBound:
    """`generating_bound`'s counterpart for an estimator that uses the whole log (a smoother): the
    fixed-interval bound of the same model, through `generating_bound_with_parameters` with one parameter
    known to 10⁻⁹ (its prior), which leaves the model as it is."""
    bound = generating_bound_with_parameters(scenarios, wheel_source, frame_times, body_truth, v_sigma, _KNOWN,
                                             speed_in_delay=speed_in_delay)
    what = bound.what.split(", M_B unknown")[0] + ", whole log"
    return GeneratingBound(t=bound.t, sd=bound.sd, kind=bound.kind, what=what, causal_sd=bound.causal_sd, no_bound=bound.no_bound)


def bound_of_log(path, wheel_source: str | None = None, v_sigma: float = 5.0) -> GeneratingBound:
    """The generating model's bound for one recorded log, from the scenario it carries (its
    `scenario.toml` attachment) and its truth (the scenario's seed); the frames are the log's
    camera frames. wheel_source: default /wheel/state if the log has it, else the accelerometers."""
    import tomllib

    from ridelog.logformat import topics as T
    from ridelog.recorder.scenario import scenario_from_dict
    from ridelog.replay.logfile import read_summary

    summary = read_summary(path)
    sc = scenario_from_dict(tomllib.loads(summary.attachments[T.SCENARIO_ATTACHMENT].decode()), str(path))
    if wheel_source is None:
        wheel_source = "wheel-state" if sc.wheel_state.enabled else "accelerometer"
    truth = truth_of(sc)
    every = sc.internal_rate_hz // sc.camera.rate_hz
    steps = np.arange(0, sc.steps, every)
    return generating_bound([sc], wheel_source, steps * sc.dt, body_states(truth[steps], sc.speed)[None], v_sigma)


__all__ = ["BEST_LINEAR", "PCRLB", "GeneratingBound", "UnknownParameters", "bound_of_log", "generating_bound",
           "generating_bound_whole_log", "generating_bound_with_parameters", "states_without_bound"]

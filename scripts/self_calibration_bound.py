"""What the information in the logs allows a self-calibrating kinetic filter (docs/estimators.md,
"What the information bound allows": the p-unknown bound against the p-known one).

    .venv/bin/python scripts/self_calibration_bound.py [--runs 20] [--seed 0] [--case SCENARIO[:SETTINGS] ...]
    .venv/bin/python scripts/self_calibration_bound.py --noise wheel-states    # the data's own process noise

For each case (default: the rough road and the bump with their default settings, the paper's wheel
states, and the rough road with data/estimators/accelerometer.toml), over the runs
`ridelog study mismatch SCENARIO --runs N` replays (the same seeds, `spawn_seeds`, and logs,
`RunSpec` → `record`), it prints per state the steady-window ratio

    √(bound with p unknown) / √(bound with p known)

p the log scale factors of W_A, M_B, I_yy (jointly and each alone) with the kinetic-adaptive prior
N(0, σ_p²) (the settings' `[calibration] prior_sigma`), and the bound's σ of p at the last frame.

The bounds (studies/bounds/pcrlb.py): per run, along that run's truth (the true body state at each frame,
the camera information E[HᵀR⁻¹H] there, ∂x/∂p over each frame interval by eq (38) from the true
state through the wheel motion the filter was fed), the kinetic filter's own plant, Q, R and P0;
the run's bound covariances are averaged over the runs (as the squared errors are for the RMSE),
√ of the average per frame, and averaged over the steady window (the last half of the frames), as
the studies average RMSE.

Process noise: by default the kinetic filter's Q (the bound of the filter's model, as the Monte
Carlo study's PCRLB). The recorded truth is not drawn from that model: on wheel-state logs the only
thing that moves the body off the plant's prediction is the error of the wheel states fed to it.
`--noise wheel-states` uses that instead (`wheel_state_noise`: Var e = c ⊙ |x_w| per sample, Section
4.1, through the plant's first-order hold), a bound on these logs themselves (up to the Gaussian
stand-in for the uniform errors and the plant's discretisation of the true wheel motion, ~10 % of the
wheel-state errors' effect per step): the kinetic filter's RMSE is then at or above its p-known
bound, and the script also prints √bound(p unknown) over the correct filter's RMSE, below which the
ratio of an estimator with p unknown to the correct filter cannot go (the goal itself, the
whole-log bound with p unknown of the generating model, is `ridelog study mismatch`'s).

- *causal*: from the frames up to each frame (`pcrlb_with_parameters`): what any filter (an
  estimator using the data up to frame k) can reach with p unknown; *p known* is `pcrlb`, the bound of
  the correctly parameterised kinetic filter.
- *offline*: the fixed-interval bound (every frame of the log, for p and for x_k): a bound for any
  estimator that uses the whole log, kinetic-adaptive as it is (p̂ from the whole log) included,
  still divided by the causal p-known bound (the correctly parameterised filter it is held against).
- *p handed over*: the causal bound with p's prior replaced by the whole log's bound on p, as if an
  independent source gave p that precisely (it double counts the information of the frames up to
  k): kinetic-adaptive's design in the ideal, a reference, not a bound on it.
"""

from __future__ import annotations

import argparse
import tempfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from threadpoolctl import threadpool_limits

from ridelog.estimator.core.plant import LinearPlant
from ridelog.estimator.registry import make_estimator
from ridelog.logformat import messages as pb
from ridelog.logformat.blocks import BlockDecoder
from ridelog.recorder.recorder import record
from ridelog.recorder.scenario import load_scenario
from ridelog.replay.engine import FrameRun, replay_log
from ridelog.replay.results.table import results_frame
from ridelog.studies.bounds.common import camera_information
from ridelog.studies.bounds.pcrlb import ParameterBoundOptions, ParameterSensitivity, pcrlb, pcrlb_with_parameters
from ridelog.studies.consistency import steady_window
from ridelog.studies.matched import scenario_geometry
from ridelog.studies.montecarlo import spawn_seeds
from ridelog.studies.runs import RunSpec, default_settings_path, settings_for
from ridelog.vehicle.halfcar import BODY_STATE, WHEEL_INPUT

ROOT = Path(__file__).resolve().parents[1]
NAMES = ("W_A", "M_B", "I_yy")
SETS: tuple[tuple[str, ...], ...] = (NAMES, ("W_A",), ("M_B",), ("I_yy",))
_TRUTH_FIELDS = BlockDecoder(pb.TruthState).field_names
_TRUTH_COLUMNS = [_TRUTH_FIELDS.index(name) for name in BODY_STATE]
_WHEEL_COLUMNS = [_TRUTH_FIELDS.index(name) for name in WHEEL_INPUT]


class _Capture:
    """A replay sink keeping what the bound needs: the frames' times and truth, the wheel motion x_w
    exactly as the engine fed it to the estimators, and the true wheel motion at every sample."""

    truth_decimation = 1

    def __init__(self) -> None:
        self.times: list[float] = []
        self.truth: list[np.ndarray] = []
        self.wheel_t: list[np.ndarray] = []
        self.x_w: list[np.ndarray] = []
        self.truth_t: list[np.ndarray] = []
        self.true_x_w: list[np.ndarray] = []

    def begin(self, *args) -> None:
        pass

    def samples(self, *args) -> None:  # (frame_run is used instead)
        pass

    def frame(self, *args) -> None:
        pass

    def frame_run(self, run: FrameRun) -> None:
        self.times += [f.t for f in run.frames]
        self.truth += [np.asarray(t)[_TRUTH_COLUMNS] for t in run.truths]
        self.wheel_t.append(run.wheel_t)
        self.x_w.append(run.x_w)
        self.truth_t.append(run.truth_t)
        self.true_x_w.append(run.truth[:, _WHEEL_COLUMNS])


def wheel_state_noise(plant: LinearPlant, dt: float, variance_ratio: np.ndarray, true_x_w: np.ndarray) -> np.ndarray:
    """Covariance of what the wheel-state errors e (Var e_i = c ⊙ |x_w,i|, Section 4.1; uniform,
    independent per sample) add to the state over one frame interval: the plant's first-order hold
    x_n = Φⁿ x_0 + Σ_j Φ^(n−j)(Γ0 u_{j−1} + Γ1 u_j) fed u = x_w + e adds Σ_i M_i e_i with
    M_i = Φ^(n−i) Γ1 [i ≥ 1] + Φ^(n−i−1) Γ0 [i < n]; true_x_w holds the interval's n + 1 samples.
    (The end samples are shared with the neighbouring intervals; that correlation is left out.)"""
    n = len(true_x_w) - 1
    _, G0, G1, _ = plant.step(dt)
    powers = plant.stacked_tables(dt, n)[0][n - 1 :: -1] if n > 0 else np.empty((0, 5, 5))  # Φ^(n−1) … Φ⁰
    M = np.zeros((n + 1, 5, 4))
    M[1:] += powers @ G1
    M[:-1] += powers @ G0
    var = np.asarray(variance_ratio, dtype=float) * np.abs(true_x_w)
    Q = np.einsum("iak,ik,ibk->ab", M, var, M)
    return 0.5 * (Q + Q.T)


@dataclass
class RunBounds:
    times: np.ndarray
    known: np.ndarray  # (frames, 5, 5)
    causal: dict[tuple[str, ...], tuple[np.ndarray, np.ndarray]]  # names -> (x bound, p bound), per frame
    offline: dict[tuple[str, ...], np.ndarray]  # names -> smoothed x bound
    handed: dict[tuple[str, ...], np.ndarray]  # names -> causal x bound with the whole log's p bound as prior
    kinetic_sq_err: np.ndarray  # (frames, 5) the kinetic filter's squared errors


def run_bounds(spec: RunSpec, directory: Path, noise: str = "filter") -> RunBounds:
    """Record the spec's log (as `studies.runs.run_one`), replay it through the kinetic filter, and
    compute the bounds along its truth; `noise` "filter" (the plant's Q) or "wheel-states" (the
    data's: the wheel-state errors through the plant)."""
    scenario = load_scenario(spec.scenario, list(spec.overrides), seed=spec.seed)
    settings = settings_for(spec)
    log = directory / f"{scenario.name}-seed{spec.seed}.mcap"
    record(scenario, log, progress=False)
    kinetic = make_estimator("kinetic", settings)
    capture = _Capture()
    outcome = replay_log(log, [kinetic], settings, progress=False, sinks=(capture,))
    log.unlink()
    rows = results_frame(outcome.rows)
    sq_err = rows[[f"err_{s}" for s in BODY_STATE]].to_numpy() ** 2

    cfg = settings.kinetic
    times, truth = np.array(capture.times), np.array(capture.truth)
    if abs(times[0]) > 1e-9:  # the bounds start at t0 = 0 (as the study's); ∂x/∂p needs the truth there
        raise SystemExit(f"{log.name}: the first frame is at {times[0]:g} s, not at the start of the log")
    wheel_t, x_w = np.concatenate(capture.wheel_t), np.concatenate(capture.x_w)
    wheel_rate = (scenario.wheel_state.rate_hz if settings.wheel_motion.source == "wheel-state"
                  else scenario.accelerometer.rate_hz)  # as studies.montecarlo.filter_model_pcrlb
    dt = 1.0 / wheel_rate
    landmarks, camera = scenario_geometry(scenario)
    px, py = camera.geometry.pixel_pitch
    r_xy = np.array([(cfg.pixel_sigma * px) ** 2, (cfg.pixel_sigma * py) ** 2])
    info = [camera_information(truth[k][None], times[k], landmarks.positions, camera, r_xy) for k in range(len(times))]
    P0 = np.diag(np.square(cfg.initial_sigma))
    plant = kinetic.plant
    S = ParameterSensitivity(cfg.vehicle, NAMES, dt).frames(times, truth, wheel_t, x_w)
    Q = None
    if noise == "wheel-states":
        if settings.wheel_motion.source != "wheel-state":
            raise SystemExit(f"{spec.settings_path}: --noise wheel-states needs wheel-state wheel motion")
        truth_t, true_x_w = np.concatenate(capture.truth_t), np.concatenate(capture.true_x_w)
        at = np.searchsorted(truth_t, wheel_t - 1e-6 * dt)
        assert np.allclose(truth_t[at], wheel_t, atol=1e-6 * dt), "truth and wheel samples not aligned"
        frame_at = np.searchsorted(wheel_t, times - 1e-6 * dt)
        ratio = np.asarray(scenario.wheel_state.variance_ratio, dtype=float)
        Q = [None] + [wheel_state_noise(plant, dt, ratio, true_x_w[at[frame_at[k - 1] : frame_at[k] + 1]])
                      for k in range(1, len(times))]
        noise_of = lambda k: Q[k]  # noqa: E731
        known = pcrlb_with_parameters(times, P0, plant, dt, lambda k: info[k], lambda k: np.zeros((5, 1)),
                                      np.zeros((1, 1)), ParameterBoundOptions(process_noise=noise_of)).x
    else:
        noise_of = None
        known = pcrlb(times, P0, plant, dt, lambda k: info[k])
    sigma_p = settings.calibration.prior_sigma
    causal, offline, handed = {}, {}, {}
    for names in SETS:
        cols = [NAMES.index(n) for n in names]
        prior = np.eye(len(names)) * sigma_p**2
        b = pcrlb_with_parameters(times, P0, plant, dt, lambda k: info[k], lambda k: S[k][:, cols], prior,
                                  ParameterBoundOptions(smoothed=True, process_noise=noise_of))
        causal[names], offline[names] = (b.x, b.p), b.smoothed_x
        handed[names] = pcrlb_with_parameters(times, P0, plant, dt, lambda k: info[k], lambda k: S[k][:, cols], b.p[-1],
                                              ParameterBoundOptions(process_noise=noise_of)).x
    return RunBounds(times, known, causal, offline, handed, sq_err)


def _sd(bounds: list[np.ndarray]) -> np.ndarray:
    """√ of the run-averaged bound's diagonal per frame (frames, 5)."""
    return np.sqrt(np.diagonal(np.mean(bounds, axis=0), axis1=1, axis2=2))


def summarize(case: str, settings_path: str, noise: str, runs: list[RunBounds]) -> str:
    """The table for one case: steady-window means over the frames of √(run-averaged bound)."""
    times = runs[0].times
    steady = times >= steady_window(times)
    mean = lambda sd: sd[steady].mean(axis=0)  # noqa: E731
    known = mean(_sd([r.known for r in runs]))
    rmse = mean(np.sqrt(np.mean([r.kinetic_sq_err for r in runs], axis=0)))
    path = Path(settings_path).resolve()
    shown = path.relative_to(ROOT) if path.is_relative_to(ROOT) else path
    fmt = lambda values: "".join(f"{v:10.3g}" for v in values)  # noqa: E731
    lines = [
        f"{case}, {shown}, {len(runs)} runs, process noise of the bounds: "
        f"{'the filter’s Q' if noise == 'filter' else 'the wheel-state errors through the plant'}; "
        f"steady window t >= {times[steady][0]:g} s",
        f"{'':36}" + "".join(f"{s:>10}" for s in BODY_STATE),
        f"{'√bound, p known':36}" + fmt(known),
        f"{'kinetic filter RMSE / √bound':36}" + fmt(rmse / known),
        "√bound(p unknown) / √bound(p known):",
    ]
    for kind in ("causal", "offline", "p handed over"):
        for names in SETS:
            label = f"  {kind}: {', '.join(names)}"
            if kind == "causal":
                sd = _sd([r.causal[names][0] for r in runs])
                p_end = np.sqrt(np.diag(np.mean([r.causal[names][1][-1] for r in runs], axis=0)))
                extra = "   σ_p at the end: " + ", ".join(f"{n} {100 * v:.2g} %" for n, v in zip(names, p_end))
            else:
                sd = _sd([(r.offline if kind == "offline" else r.handed)[names] for r in runs])
                extra = ""
            lines.append(f"{label:36}" + fmt(mean(sd) / known) + extra)
    if noise == "wheel-states":  # a bound on these logs: set beside what the correct filter reaches
        lines.append("√bound(p unknown) / kinetic filter RMSE (no estimator with p unknown is closer to that filter), "
                     "W_A, M_B, I_yy jointly:")
        lines.append(f"{'  causal':36}" + fmt(mean(_sd([r.causal[NAMES][0] for r in runs])) / rmse))
        lines.append(f"{'  offline':36}" + fmt(mean(_sd([r.offline[NAMES] for r in runs])) / rmse))
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--runs", type=int, default=20, help="Monte Carlo runs (default 20, as the mismatch study)")
    parser.add_argument("--seed", type=int, default=0, help="root seed the run seeds are spawned from (default 0)")
    parser.add_argument("--case", action="append", metavar="SCENARIO[:SETTINGS]",
                        help="scenario and estimator settings (default: rough-road, bump, "
                             "rough-road:data/estimators/accelerometer.toml)")
    parser.add_argument("--noise", choices=("filter", "wheel-states"), default="filter",
                        help="process noise of the bounds: the kinetic filter's Q (default) or the data's own, the "
                             "wheel-state errors through the plant (wheel-state settings only)")
    args = parser.parse_args(argv)
    cases = args.case or ["rough-road", "bump"] + (
        [f"rough-road:{ROOT / 'data/estimators/accelerometer.toml'}"] if args.noise == "filter" else [])
    for i, case in enumerate(cases):
        scenario, _, settings_path = case.partition(":")
        settings_path = settings_path or default_settings_path(scenario)
        runs = []
        with tempfile.TemporaryDirectory() as tmp, threadpool_limits(limits=1, user_api="blas"):  # small matrices
            for seed in spawn_seeds(args.seed, args.runs):
                spec = RunSpec(scenario=scenario, seed=seed, estimators=("kinetic",), settings_path=str(settings_path))
                runs.append(run_bounds(spec, Path(tmp), args.noise))
        print(("\n" if i else "") + summarize(scenario, str(settings_path), args.noise, runs), flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

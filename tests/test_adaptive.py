"""kinetic-adaptive: offline calibration of W_A, M_B, I_yy (filter-error method) and the kinetic filter at
the calibrated values (docs/estimators.md, "Self-calibration")."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from ridelog.estimator.calibration.adaptive import KineticAdaptive
from ridelog.estimator.calibration.checkpoints import Checkpoint, checkpoint_schedule
from ridelog.estimator.config import load_settings
from ridelog.estimator.registry import make_estimator
from ridelog.replay.engine import replay_log
from ridelog.replay.results.table import results_frame
from ridelog.studies.consistency import steady_window
from ridelog.vehicle import HalfCarModel, VehicleParameters
from ridelog.vehicle.derivatives import PARAMETERS, matrix_derivatives
from tests.logtools import rewrite

ROOT = Path(__file__).resolve().parents[1]
STATES = ("x_c", "x_c_dot", "theta", "theta_dot", "v")
TRUTH = VehicleParameters()


def test_complex_step_derivatives_match_finite_differences():
    p = VehicleParameters()
    dA, dB = matrix_derivatives(p)
    for i, name in enumerate(PARAMETERS):
        h = 1e-6 * getattr(p, name)
        up, down = (HalfCarModel(p.scaled(**{name: 1 + s * 1e-6})).body_matrices for s in (1, -1))
        np.testing.assert_allclose(dA[i], (up[0] - down[0]) / (2 * h), rtol=1e-6, atol=1e-9)
        np.testing.assert_allclose(dB[i], (up[1] - down[1]) / (2 * h), rtol=1e-6, atol=1e-9)


def _mismatch_replay(log: Path, settings_file: str) -> tuple[pd.DataFrame, dict[str, KineticAdaptive]]:
    """One pass: the correct kinetic filter, and the plain and adaptive filters with W_A, M_B, I_yy at −50 %
    (the truth nominal), and the adaptive filter at the nominal values; the results and the adaptive
    estimators by name."""
    settings = load_settings(ROOT / "data/estimators" / settings_file)
    estimators = [make_estimator("kinetic", settings), make_estimator("kinetic-adaptive", settings)]
    estimators[1].name = "adaptive nominal"
    for param in ("W_A", "M_B", "I_yy"):
        kinetic = dataclasses.replace(settings.kinetic, vehicle=settings.kinetic.vehicle.scaled(**{param: 0.5}))
        wrong = dataclasses.replace(settings, kinetic=kinetic)
        for name in ("kinetic", "kinetic-adaptive"):
            e = make_estimator(name, wrong)
            e.name = f"{name} {param}"
            estimators.append(e)
    rows = results_frame(replay_log(log, estimators, settings, progress=False).rows)
    return rows, {e.name: e for e in estimators if isinstance(e, KineticAdaptive)}


def _steady_rmse(df: pd.DataFrame) -> pd.DataFrame:
    """RMSE per estimator and state over the steady window (the last half of the frames, Section 5.2)."""
    steady = df[df["t"] >= steady_window(df["t"].to_numpy())]
    return steady.groupby("estimator")[[f"err_{s}" for s in STATES]].apply(lambda g: np.sqrt((g**2).mean())).rename(
        columns=lambda c: c[4:])


@pytest.fixture(scope="module")
def rough_mismatch_run(rough_log) -> tuple[pd.DataFrame, dict[str, KineticAdaptive]]:
    return _mismatch_replay(rough_log, "rough-road.toml")


@pytest.fixture(scope="module")
def bump_mismatch_run(bump_log) -> tuple[pd.DataFrame, dict[str, KineticAdaptive]]:
    return _mismatch_replay(bump_log, "bump.toml")


@pytest.fixture(scope="module")
def rough_mismatch(rough_mismatch_run) -> pd.DataFrame:
    return rough_mismatch_run[0]


@pytest.fixture(scope="module")
def bump_mismatch(bump_mismatch_run) -> pd.DataFrame:
    return bump_mismatch_run[0]


@pytest.mark.parametrize("case", ["rough", "bump"])
@pytest.mark.parametrize("param", ["W_A", "M_B", "I_yy"])
@pytest.mark.slow
def test_recovers_a_mismatched_parameter_within_two_sigma(case, param, request):
    """The adaptive filter recovers a mismatched parameter within its reported 2σ (the paper's
    wheel states; the filter's parameter −50 %, the truth nominal), and it learned: σ well below the prior's."""
    df = request.getfixturevalue(f"{case}_mismatch")
    last = df[df["estimator"] == f"kinetic-adaptive {param}"].iloc[-1]
    value, sd = last[f"param_{param}"], last[f"sd_param_{param}"]
    truth = getattr(TRUTH, param)
    assert abs(value - truth) <= 2 * sd, (param, value, sd, truth)
    assert sd / value < 0.2 * KineticAdaptive.calibration.prior_sigma, (param, value, sd)
    for other in ("W_A", "M_B", "I_yy"):  # the parameters that were not mismatched stay within their 2σ too
        assert abs(last[f"param_{other}"] - getattr(TRUTH, other)) <= 2 * last[f"sd_param_{other}"], (param, other)


@pytest.mark.slow
@pytest.mark.parametrize("case", ["rough", "bump"])
def test_calibration_does_not_depend_on_the_mismatch(case, request):
    """From the nominal values or from any one of them at −50 %, the calibration lands on the same
    parameters (well within their σ): the prior's pull is small next to the data's."""
    df = request.getfixturevalue(f"{case}_mismatch")
    last = df[df["t"] == df["t"].max()].set_index("estimator")
    for param in ("W_A", "M_B", "I_yy"):
        for other in ("W_A", "M_B", "I_yy"):
            a, b = last.loc[f"kinetic-adaptive {param}"], last.loc["adaptive nominal"]
            assert abs(a[f"param_{other}"] - b[f"param_{other}"]) < 0.5 * b[f"sd_param_{other}"], (param, other)


@pytest.mark.slow
@pytest.mark.parametrize(("case", "within"), [("rough", 2.0), ("bump", 8.0)])
def test_adaptive_filter_against_the_plain_and_the_correct_kinetic_filter(case, within, request):
    """Against the plain and the correctly parameterised kinetic filter (docs/estimators.md, "Results"):
    with W_A, M_B or I_yy at −50 % the plain kinetic filter degrades by one to two orders of magnitude
    on the paper's wheel states; the adaptive filter's steady-window RMSE is at least 4× smaller than
    the plain filter's on every state, and within 2× (rough road) and 8× (bump) of the correct filter:
    50-60 frames pin the parameters to 0.5-5 %, and the correct filter, fed the paper's nearly exact
    wheel states, is that sensitive to them. (The goal itself is the whole-log bound with the
    parameters unknown: `ridelog study mismatch`, tests/test_studies.py.)"""
    rmse = _steady_rmse(request.getfixturevalue(f"{case}_mismatch"))
    correct = rmse.loc["kinetic"]
    for param in ("W_A", "M_B", "I_yy"):
        adaptive, plain = rmse.loc[f"kinetic-adaptive {param}"], rmse.loc[f"kinetic {param}"]
        assert (plain > 5 * correct).any(), (param, (plain / correct).round(2).to_dict())  # the mismatch hurts
        assert (adaptive * 4 < plain).all(), (param, (adaptive / plain).round(3).to_dict())
        assert (adaptive < within * correct).all(), (param, (adaptive / correct).round(2).to_dict())


def _smoothed_at(e: KineticAdaptive, prior_mean: np.ndarray, prior_cov: np.ndarray):
    """`smoothed_pass` over e's buffered log at its calibration p̂, with the given prior on p."""
    from ridelog.estimator.calibration.consider import FilterRun
    from ridelog.estimator.calibration.whole_log import EstimatedParameters, smoothed_pass
    from ridelog.estimator.core.kernels import IterationSettings

    run = FilterRun(e._log(), len(e._frames), e.calibration_plant(e.log_scale), e.camera,
                    np.array(e.config.initial_state, dtype=float), np.diag(np.square(e.config.initial_sigma)),
                    IterationSettings(int(e.config.max_iterations), float(e.config.tolerance)))
    return smoothed_pass(run, EstimatedParameters(prior_mean, prior_cov, e._sensitivity(e.log_scale), np.asarray(e.log_scale, dtype=float)))


@pytest.mark.slow
def test_states_sigma_includes_the_parameters_share(rough_mismatch_run):
    """The states come from the smoother with p estimated (`smoothed_pass`): their σ exceeds that of
    the same smoother with p known at p̂ (its prior σ 10⁻⁹) at every steady frame, and the errors stay
    within it (mean NEES over the steady window below the 99 % χ²(5) quantile)."""
    df, estimators = rough_mismatch_run
    e = estimators["kinetic-adaptive M_B"]
    steady = df[df["t"] >= steady_window(df["t"].to_numpy())]
    adaptive = steady[steady["estimator"] == "kinetic-adaptive M_B"]
    known = _smoothed_at(e, np.asarray(e.log_scale, dtype=float), np.eye(3) * 1e-18)
    sd_known = np.array([np.sqrt(r.P[1, 1]) for r in known if r.t >= adaptive["t"].min() - 1e-9])
    assert (adaptive["sd_x_c_dot"].to_numpy() > sd_known).all()
    assert adaptive["nees"].mean() < 15.1, adaptive["nees"].mean()


def test_smoothed_pass_with_p_known_is_the_kinetic_smoother(rough_mismatch_run, rough_log):
    """With p known (its prior σ 10⁻⁹, at p̂) the smoothed pass is the RTS smoother of the kinetic IEKF
    at λ(p̂): `kinetic-smoother` (estimator/camera/smoother.py, one pass) replayed on the log with that vehicle
    gives the same states (to 10⁻⁴ σ: the IEKF's tolerance) and σ."""
    from ridelog.estimator.camera.smoother import KineticSmoother

    df, estimators = rough_mismatch_run
    e = estimators["kinetic-adaptive M_B"]
    ours = _smoothed_at(e, np.asarray(e.log_scale, dtype=float), np.eye(3) * 1e-18)
    settings = load_settings(ROOT / "data/estimators/rough-road.toml")
    smoother = KineticSmoother(dataclasses.replace(settings.kinetic, vehicle=e.vehicle(e.log_scale)))
    smoother.passes = 1
    theirs = results_frame(replay_log(rough_log, [smoother], settings, progress=False).rows)
    x = np.array([r.x for r in ours])
    sd = np.sqrt(np.array([np.diag(r.P) for r in ours]))
    their_x, their_sd = theirs[list(STATES)].to_numpy(), theirs[[f"sd_{s}" for s in STATES]].to_numpy()
    assert (np.abs(x - their_x) <= 1e-4 * their_sd).all(), (np.abs(x - their_x) / their_sd).max(axis=0)  # measured ≤ 1.2e-5
    np.testing.assert_allclose(sd, their_sd, rtol=1e-5)


def test_wheel_state_noise_of_a_run_is_the_bounds_sample_by_sample_model():
    """`_wheel_state_noise` over N samples against the wheel-state bound's model stepped sample by
    sample (studies/bounds/wheel_state.py): y = (x, ε), y[j+1] = [[Φ, −Γ0], [0, 0]] y[j] + [−Γ1; I] ε[j+1],
    its transition's x ← ε block and noise, with two parameters between x and ε (their rows zero)."""
    from ridelog.estimator.calibration.whole_log import _wheel_state_noise
    from ridelog.estimator.core.plant import LinearPlant

    A, B = HalfCarModel(TRUTH).body_matrices
    plant, dt = LinearPlant(A, B, np.zeros((5, 5))), 1e-3
    Phi, G0, G1, _ = plant.step(dt)
    F = np.zeros((9, 9))
    F[:5, :5], F[:5, 5:] = Phi, -G0
    Gn = np.vstack((-G1, np.eye(4)))
    rng = np.random.default_rng(3)
    for N in (1, 2, 37):
        D = np.array([1e-5, 1e-4, 1e-5, 1e-4]) * np.abs(rng.normal(0.0, 0.02, (N, 4)))
        Q = np.zeros((9, 9))
        for j in range(N):
            Q = F @ Q @ F.T + (Gn * D[j]) @ Gn.T
        block, ours = _wheel_state_noise(plant, dt, D, 11, slice(7, 11))
        np.testing.assert_allclose(block, np.linalg.matrix_power(F, N)[:5, 5:], rtol=1e-12, atol=1e-18)
        keep = np.r_[0:5, 7:11]
        np.testing.assert_allclose(ours[np.ix_(keep, keep)], Q, rtol=1e-10, atol=1e-22)
        assert not ours[5:7].any() and not ours[:, 5:7].any()


def _smoothed_with(e: KineticAdaptive, **calibration):
    """e's whole-log pass with the `[calibration]` keys changed (its calibration p̂ kept)."""
    shipped = e.calibration
    e.calibration = dataclasses.replace(shipped, **calibration)
    try:
        return e._smoothed()
    finally:
        e.calibration = shipped


@pytest.mark.parametrize("noise", [{"smoother_noise": "wheel-states"}, {"smoother_noise": "filter", "smoother_constant_speed": True}])
def test_whole_log_pass_with_a_constant_speed_gives_one_speed(noise, rough_mismatch_run):
    """With the wheel states' errors as the noise (whose dynamics leave v alone, eq 21) or v's process
    noise off, the smoother estimates v as a constant: one value at every frame (to 10⁻¹⁰ of its σ),
    its σ the same at every frame; the states stay consistent (mean NEES over the steady window below
    the 99 % χ²(5) quantile)."""
    df, estimators = rough_mismatch_run
    e = estimators["kinetic-adaptive M_B"]
    reports = _smoothed_with(e, **noise)
    v = np.array([r.x[4] for r in reports])
    sd_v = np.sqrt(np.array([r.P[4, 4] for r in reports]))
    assert np.ptp(v) <= 1e-10 * sd_v.min(), np.ptp(v) / sd_v.min()
    np.testing.assert_allclose(sd_v, sd_v[0], rtol=1e-6)
    truth = df[df["estimator"] == "kinetic-adaptive M_B"]
    t0 = steady_window(truth["t"].to_numpy())
    true_x = truth[[f"true_{s}" for s in STATES]].to_numpy()
    nees = [float(d @ np.linalg.solve(r.P, d)) for r, d in zip(reports, np.array([r.x for r in reports]) - true_x) if r.t >= t0]
    assert np.mean(nees) < 15.1, np.mean(nees)


def test_whole_log_pass_with_the_filters_noise_is_unchanged_by_the_new_keys(rough_mismatch_run):
    """The wheel-state ratios matter only with the wheel-state noise: with the filter's the states are
    the same, bit for bit."""
    e = rough_mismatch_run[1]["kinetic-adaptive M_B"]
    ours = _smoothed_with(e, smoother_noise="filter", wheel_state_variance_ratio=(1.0, 1.0, 1.0, 1.0))
    theirs = _smoothed_with(e, smoother_noise="filter")
    assert all((a.x == b.x).all() and (a.P == b.P).all() for a, b in zip(ours, theirs))


def test_rts_gain_ignores_components_known_exactly():
    """A predicted covariance with a zero row (a wheel-state error of a sample at x̃_w = 0): the gain is
    P Fᵀ P̄⁺ (the pseudo-inverse), and without the zero row the equilibrated solve."""
    from ridelog.estimator.calibration.whole_log import _gain

    rng = np.random.default_rng(5)
    L = rng.normal(size=(6, 6))
    P = L @ L.T
    F = rng.normal(size=(6, 6))
    F[3] = 0.0
    P_next = F @ P @ F.T + np.diag([1e-3, 1e-6, 1.0, 0.0, 1e-9, 1e2])
    np.testing.assert_allclose(_gain(P, F, P_next), P @ F.T @ np.linalg.pinv(P_next), rtol=1e-8, atol=1e-12)
    P_next[3, 3] = 1.0
    np.testing.assert_allclose(_gain(P, F, P_next), P @ F.T @ np.linalg.inv(P_next), rtol=1e-8)


@pytest.mark.slow
def test_recovers_parameters_mismatched_the_other_way(rough_log):
    """Not tuned to −50 %: from W_A or M_B at +50 % and I_yy at −25 % the calibration lands within 2σ too."""
    settings = load_settings(ROOT / "data/estimators/rough-road.toml")
    estimators = []
    for param, scale in (("W_A", 1.5), ("M_B", 1.5), ("I_yy", 0.75)):
        kinetic = dataclasses.replace(settings.kinetic, vehicle=settings.kinetic.vehicle.scaled(**{param: scale}))
        e = make_estimator("kinetic-adaptive", dataclasses.replace(settings, kinetic=kinetic))
        e.name = param
        estimators.append(e)
    df = results_frame(replay_log(rough_log, estimators, settings, progress=False).rows)
    last = df[df["t"] == df["t"].max()].set_index("estimator")
    for param in ("W_A", "M_B", "I_yy"):
        row = last.loc[param]
        assert abs(row[f"param_{param}"] - getattr(TRUTH, param)) <= 2 * row[f"sd_param_{param}"], (param, row[f"param_{param}"])


# -- the parameters over time (the calibration on an expanding window) -----------------------------

def _history(df: pd.DataFrame, name: str) -> tuple[np.ndarray, np.ndarray]:
    """(values, σ) per frame of one estimator's parameters, W_A, M_B, I_yy in columns."""
    rows = df[df["estimator"] == name]
    return (rows[[f"param_{p}" for p in PARAMS]].to_numpy(), rows[[f"sd_param_{p}" for p in PARAMS]].to_numpy())


PARAMS = ("W_A", "M_B", "I_yy")


def _direct_calibration(e: KineticAdaptive) -> Checkpoint:
    """The whole-log calibration directly from the grid (no warm start through the earlier checkpoints):
    p̂ and Σ_p on the frames with landmarks, up to `calibration_frames`."""
    calibration = e._calibration()
    measured = min(len(e._log().measured), e.calibration.calibration_frames)
    return calibration.checkpoint(calibration.from_grid(measured), measured)


def test_checkpoint_schedule():
    """Every 10 frames with landmarks, the spacing growing by 25 % later; the last frame always; capped."""
    assert checkpoint_schedule(50, 10, 1.25, 400) == [10, 20, 30, 40, 50]
    assert checkpoint_schedule(58, 10, 1.25, 400) == [10, 20, 30, 40, 50, 58]
    assert checkpoint_schedule(7, 10, 1.25, 400) == [7]
    assert checkpoint_schedule(0, 10, 1.25, 400) == []
    long = checkpoint_schedule(10_000, 10, 1.25, 400)
    assert long[:6] == [10, 20, 30, 40, 50, 63] and long[-1] == 400 and len(long) == 15
    assert sum(long) < 6 * 400  # the history costs a bounded multiple of one calibration on the window


@pytest.mark.parametrize("case", ["rough", pytest.param("bump", marks=pytest.mark.slow)])
def test_parameter_history_starts_at_the_prior_and_sharpens(case, request):
    """Each frame reports the latest checkpoint at or before it: the prior (the filter's nominal value,
    σ = λ σ_p) before the first, a step at every checkpoint. σ is below the prior's at every
    checkpoint and the last is the smallest, a tenth of the prior's or less."""
    df, adaptive = request.getfixturevalue(f"{case}_mismatch_run")
    sigma_p = KineticAdaptive.calibration.prior_sigma
    for name, e in adaptive.items():
        values, sds = _history(df, name)
        nominal = np.array([getattr(e.nominal, p) for p in PARAMS])
        first = e.history[0].end - 1
        assert first == KineticAdaptive.calibration.checkpoint_every - 1  # every frame of these logs has landmarks
        np.testing.assert_array_equal(values[:first], np.tile(nominal, (first, 1)))
        np.testing.assert_array_equal(sds[:first], np.tile(nominal * sigma_p, (first, 1)))
        ends = [c.end - 1 for c in e.history]
        assert ends[-1] == len(values) - 1
        for c, start, stop in zip(e.history, ends, [*ends[1:], len(values)]):
            expected = np.array([e.parameter_estimates(c)[p] for p in PARAMS])  # (value, σ) per parameter
            np.testing.assert_array_equal(values[start:stop], np.tile(expected[:, 0], (stop - start, 1)))
            np.testing.assert_array_equal(sds[start:stop], np.tile(expected[:, 1], (stop - start, 1)))
        relative = np.array([sds[c.end - 1] / values[c.end - 1] for c in e.history])  # σ_λ / λ = σ_p
        assert (relative < sigma_p).all(), (name, relative.round(3))
        assert (relative[-1] == relative.min(axis=0)).all(), (name, relative.round(3))
        assert (relative[-1] < sigma_p / 10).all(), (name, relative.round(3))


@pytest.mark.parametrize("case", ["rough", "bump"])
@pytest.mark.slow
def test_last_value_is_the_whole_log_calibration(case, request):
    """The history's last value is the calibration from the grid on the whole log (`_direct_calibration`, an
    independent path: no warm start), to within the optimiser's tolerance, and the states' value."""
    df, adaptive = request.getfixturevalue(f"{case}_mismatch_run")
    for name in ("adaptive nominal", "kinetic-adaptive M_B"):
        e = adaptive[name]
        last = e.history[-1]
        np.testing.assert_array_equal(e.log_scale, last.log_scale)  # the consider pass used it
        direct = _direct_calibration(e)
        sd = np.sqrt(np.diag(last.log_scale_cov))
        assert (np.abs(direct.log_scale - last.log_scale) < 0.02 * sd).all(), (name, (direct.log_scale - last.log_scale) / sd)
        np.testing.assert_allclose(np.sqrt(np.diag(direct.log_scale_cov)), sd, rtol=0.01)
        values, sds = _history(df, name)
        expected = np.array([e.parameter_estimates(last)[p] for p in PARAMS])
        np.testing.assert_array_equal(values[-1], expected[:, 0])


@pytest.mark.slow
def test_a_checkpoint_equals_a_calibration_on_that_prefix_of_the_log(rough_mismatch_run, rough_log, tmp_path):
    """Independent check of a middle checkpoint (30 frames with landmarks, M_B −50 %): the log cut after
    that frame and replayed, calibrated from the grid once at its end, gives the value and σ the whole
    log's history reports from that frame on (to within the optimiser's tolerance)."""
    df, adaptive = rough_mismatch_run
    e = adaptive["kinetic-adaptive M_B"]
    checkpoint = next(c for c in e.history if c.measured == 30)
    t_ns = round(e._frames[checkpoint.end - 1].t * 1e9)

    def cut(messages):  # everything logged up to the arrival of that frame
        arrival = max(m.log_time for m in messages if m.publish_time == t_ns)
        return [m for m in messages if m.log_time <= arrival]

    prefix = rewrite(rough_log, tmp_path / "prefix.mcap", messages=cut)
    settings = load_settings(ROOT / "data/estimators/rough-road.toml")
    kinetic = dataclasses.replace(settings.kinetic, vehicle=settings.kinetic.vehicle.scaled(M_B=0.5))
    once = dataclasses.replace(settings.calibration, checkpoint_every=10**6)  # one checkpoint: at the end
    again = make_estimator("kinetic-adaptive", dataclasses.replace(settings, kinetic=kinetic, calibration=once))
    rows = results_frame(replay_log(prefix, [again], settings, progress=False).rows)
    assert len(rows) == checkpoint.end and len(again.history) == 1 and again.history[0].measured == 30
    direct = again.history[0]
    sd = np.sqrt(np.diag(checkpoint.log_scale_cov))
    assert (np.abs(direct.log_scale - checkpoint.log_scale) < 0.02 * sd).all(), (direct.log_scale - checkpoint.log_scale) / sd
    np.testing.assert_allclose(np.sqrt(np.diag(direct.log_scale_cov)), sd, rtol=0.01)
    values, sds = _history(df, "kinetic-adaptive M_B")
    for i, p in enumerate(PARAMS):
        np.testing.assert_allclose(rows[f"param_{p}"].iloc[-1], values[checkpoint.end - 1, i], rtol=0.02 * sd[i])
        np.testing.assert_allclose(rows[f"sd_param_{p}"].iloc[-1], sds[checkpoint.end - 1, i], rtol=0.01)


def test_calibrates_only_the_parameters_the_settings_select(rough_log, tmp_path):
    """`[calibration] parameters = ["M_B"]`: M_B alone is calibrated (a grid of 3 starts), recovered within
    2σ from −50 %, and the results carry no other parameter columns."""
    text = (ROOT / "data/estimators/rough-road.toml").read_text()
    text = text.replace('parameters = ["W_A", "M_B", "I_yy"]', 'parameters = ["M_B"]')
    path = tmp_path / "m_b.toml"
    path.write_text(text)
    settings = load_settings(path)
    kinetic = dataclasses.replace(settings.kinetic, vehicle=settings.kinetic.vehicle.scaled(M_B=0.5))
    e = make_estimator("kinetic-adaptive", dataclasses.replace(settings, kinetic=kinetic))
    assert e.parameters == ("M_B",) and e.calibration == settings.calibration
    df = results_frame(replay_log(rough_log, [e], settings, progress=False).rows)
    assert not [c for c in df.columns if c.startswith("param_") and c != "param_M_B"]
    last = df.iloc[-1]
    assert abs(last["param_M_B"] - TRUTH.M_B) <= 2 * last["sd_param_M_B"], (last["param_M_B"], last["sd_param_M_B"])
    assert df["param_M_B"].iloc[0] == 0.5 * TRUTH.M_B and len(e.history) == 5


# -- the compiled calibration runs (estimator/calibration/kernels.py) -------------------------------

@pytest.fixture(scope="module")
def late_log(tmp_path_factory) -> Path:
    """Late, jittered frames: replayed at their arrival times they fall between wheel samples (held steps)."""
    from ridelog.recorder.recorder import record
    from ridelog.recorder.scenario import load_scenario
    scenario = load_scenario("rough-road", ["camera.latency=0.05", "camera.latency_jitter=0.02"], seed=21)
    return record(scenario, tmp_path_factory.mktemp("late") / "late.mcap", progress=False).path


def _buffered(log: Path, settings) -> KineticAdaptive:
    """A kinetic-adaptive filter that has read the log (its frames buffered), not yet calibrated."""
    e = make_estimator("kinetic-adaptive", settings)
    e.offline = False  # the engine does not call finish(): no calibration
    replay_log(log, [e], settings, progress=False)
    return e


@pytest.mark.parametrize("case", ["rough", "rough accelerometers", "bump", pytest.param("late arrival", marks=pytest.mark.slow)])
def test_compiled_calibration_runs_equal_the_python_path(case, request):
    """The calibration's filter runs in one compiled call (`compiled_residuals`) give the whitened
    innovations of the Python pass (`python_residuals`, `estimator/calibration/consider.py`) to 1e-9
    (measured: ~1e-12), at the nominal values, at grid points and far off, on windows of 10, 30 frames
    and the whole log; and they fail where it fails."""
    log = request.getfixturevalue({"rough": "rough_log", "rough accelerometers": "rough_log", "bump": "bump_log",
                                   "late arrival": "late_log"}[case])
    settings = load_settings(ROOT / "data/estimators" / {"rough": "rough-road.toml", "rough accelerometers": "accelerometer.toml",
                                                        "bump": "bump.toml", "late arrival": "rough-road.toml"}[case])
    if case == "late arrival":
        settings = dataclasses.replace(settings, replay=dataclasses.replace(settings.replay, frame_time="arrival"))
    e = _buffered(log, settings)
    plan = e._plan()
    if case == "late arrival":  # frames between samples, and runs of unequal steps: every operation is used
        from ridelog.estimator.calibration.kernels import HELD_STEP
        assert (plan.ops.kind == HELD_STEP).sum() > 10 and len(plan.step_ns) > 10
    lower, upper = e._bounds()
    points = [np.zeros(3), np.array([0.5, -0.5, 0.5]), np.array([-0.5, 0.5, -0.5]), np.array([0.6, 0.0, -0.3]),
              np.clip(np.array([-1.5, 1.2, 2.0]), lower, upper), np.array([-3.0, -3.0, -3.0])]
    compared = 0
    for p in points:
        for frames in (e._log().window(10), e._log().window(30), None):
            try:
                python = e.python_residuals(p, frames)
            except np.linalg.LinAlgError:
                with pytest.raises(np.linalg.LinAlgError):
                    e.compiled_residuals(p, frames)
                continue
            compiled = e.compiled_residuals(p, frames)
            assert compiled.shape == python.shape == (e._log().measurement_count(frames),)
            np.testing.assert_allclose(compiled, python, rtol=0, atol=1e-9, err_msg=f"{case} p={p} frames={frames}")
            compared += 1
    assert compared >= 12


@pytest.mark.slow
def test_compiled_calibration_gives_the_python_paths_history(rough_log):
    """The whole history (M_B −50 %) through the compiled runs and through the Python path: the same
    checkpoints, p̂ to 10⁻⁴ σ and σ to 10⁻⁵ (the residuals differ by ~1e-12; the optimiser, whose step
    tolerance is 10⁻⁴, follows to 10⁻⁵ σ)."""
    settings = load_settings(ROOT / "data/estimators/rough-road.toml")
    kinetic = dataclasses.replace(settings.kinetic, vehicle=settings.kinetic.vehicle.scaled(M_B=0.5))
    e = _buffered(rough_log, dataclasses.replace(settings, kinetic=kinetic))
    compiled = e.calibration_history()
    e.compiled_calibration = False
    python = e.calibration_history()
    assert [(c.end, c.measured) for c in compiled] == [(c.end, c.measured) for c in python]
    for a, b in zip(compiled, python):
        sd = np.sqrt(np.diag(b.log_scale_cov))
        assert (np.abs(a.log_scale - b.log_scale) < 1e-4 * sd).all(), ((a.log_scale - b.log_scale) / sd, a.measured)
        np.testing.assert_allclose(np.sqrt(np.diag(a.log_scale_cov)), sd, rtol=1e-5)


@pytest.mark.slow
def test_whole_log_calibration_does_not_depend_on_the_checkpoints_path(tmp_path):
    """On this seed of the mismatch study the warm start through the early checkpoints ends in a wrong
    basin (M_B at e^-0.97, a local minimum where W_A is traded against M_B); the last checkpoint, which
    the states use, is still the direct whole-log calibration's solution, and near the truth."""
    from ridelog.recorder.recorder import record
    from ridelog.recorder.scenario import load_scenario

    log = tmp_path / "seed.mcap"
    record(load_scenario("rough-road", [], seed=4118645239), log, progress=False)
    settings = load_settings(ROOT / "data/estimators/rough-road.toml")
    adaptive = make_estimator("kinetic-adaptive", settings)
    replay_log(log, [adaptive], settings, progress=False)
    last = adaptive.history[-1]
    sd = np.sqrt(np.diag(last.log_scale_cov))
    assert (np.abs(last.log_scale) < 3 * sd).all(), (last.log_scale, sd)  # the truth is nominal: p = 0
    direct = _direct_calibration(adaptive)
    np.testing.assert_allclose(last.log_scale, direct.log_scale, atol=0.02 * sd.min())


def test_stationary_body_law_is_the_generating_models_after_a_long_run_in():
    """`initial_law = "stationary"`: the body's stationary law on the Markov road (`stationary_body_covariance`,
    a Lyapunov equation on the continuous road and a Padé delay) is the covariance the generating model
    reaches after a long run-in (studies/bounds/accelerometer.py: the recorder's sampled road and exact
    delay register, propagated from the car at rest), to 2 % on each σ and 3 % of the largest entry;
    after the scenario's 2 s run-in it is still ≤ 7 % larger on each σ (measured 1.4-6.5 %)."""
    from ridelog.estimator.full.model import stationary_body_covariance
    from ridelog.estimator.road.prior import RoadPrior
    from ridelog.recorder.scenario import load_scenario
    from ridelog.studies.bounds.wheel_state import body_prior

    ours = stationary_body_covariance(TRUTH, RoadPrior(0.012, 0.40), 13.45)
    long_run_in = body_prior(load_scenario("rough-road", ["initial.run_in=10"]), 0.5)[:4, :4]
    np.testing.assert_allclose(np.sqrt(np.diag(ours)), np.sqrt(np.diag(long_run_in)), rtol=0.02)
    assert np.abs(ours - long_run_in).max() <= 0.03 * np.abs(ours).max()
    ratio = np.sqrt(np.diag(ours) / np.diag(body_prior(load_scenario("rough-road"), 0.5)[:4, :4]))
    assert (ratio >= 1.0).all() and (ratio <= 1.07).all(), ratio


def test_stationary_prior_is_the_calibrations_and_the_whole_log_passs(rough_mismatch_run):
    """With `initial_law = "stationary"` (rough-road.toml) every pass starts the body at mean zero with
    the stationary law at λ(p) and the online pass's speed, v as `[kinetic]`; the whole-log pass's at
    λ(p̂) and the last frame's speed (the online pass: the filter with M_B −50 %), within 0.1 m/s of the
    log's 13.45."""
    from ridelog.estimator.full.model import stationary_body_covariance

    e = rough_mismatch_run[1]["kinetic-adaptive M_B"]
    assert e.calibration.initial_law == "stationary"
    p = np.array([0.1, -0.2, 0.05])
    x0, P0 = e.initial_prior(p, 20)
    assert (x0[:4] == 0.0).all() and x0[4] == e.config.initial_state[4] and P0[4, 4] == e.config.initial_sigma[4] ** 2
    np.testing.assert_array_equal(P0[:4, :4], stationary_body_covariance(e.vehicle(p), e.road, e._online_speed[19]))
    assert not P0[:4, 4].any()
    x0, P0 = e.smoother_prior()
    assert abs(e._online_speed[-1] - 13.45) < 0.1
    np.testing.assert_array_equal(P0[:4, :4], stationary_body_covariance(e.vehicle(e.log_scale), e.road, e._online_speed[-1]))

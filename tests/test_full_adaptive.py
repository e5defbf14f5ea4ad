"""kinetic-full-adaptive: the filter-error calibration of W_A, M_B, I_yy on kinetic-full, from an
accelerometer-only log (estimator/calibration/full_adaptive.py, docs/kinetic-full.md "Self-calibration")."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest

from ridelog.estimator.calibration.full_adaptive import KineticFullAdaptive
from ridelog.estimator.config import load_settings
from ridelog.estimator.full.kinetic_full import KineticFull
from ridelog.recorder.recorder import record
from ridelog.recorder.scenario import load_scenario
from ridelog.replay.engine import replay_log
from ridelog.replay.results.table import results_frame
from ridelog.vehicle import VehicleParameters

ROOT = Path(__file__).resolve().parents[1]
TRUTH = VehicleParameters()
NAMES = ("W_A", "M_B", "I_yy")


@pytest.fixture(scope="module")
def mismatch_run(tmp_path_factory):
    """A 1.5 s accelerometer-only rough-road log; kinetic-full at the truth, and kinetic-full-adaptive
    with W_A at −50 % (the truth nominal), its speed from the camera."""
    log = tmp_path_factory.mktemp("full-adaptive") / "rough.mcap"
    record(load_scenario("rough-road", ["wheel_state.enabled=false", "duration=1.5"], seed=4242), log, progress=False)
    settings = load_settings(ROOT / "data/estimators/accelerometer.toml")
    wrong = dataclasses.replace(settings.kinetic_full, vehicle=settings.kinetic_full.vehicle.scaled(W_A=0.5))
    camera_speed = dataclasses.replace(settings.calibration, speed_from_delay=False, register_knot_samples=None)
    adaptive = KineticFullAdaptive(wrong, camera_speed)  # v from the camera (`speed_run` below: from the delay)
    plain = KineticFull(wrong)
    plain.name = "kinetic-full W_A"
    correct = KineticFull(settings.kinetic_full)
    df = results_frame(replay_log(log, [correct, plain, adaptive], settings, progress=False).rows)
    return df, adaptive


def test_recovers_the_mismatched_parameter(mismatch_run):
    """W_A from −50 % back to the truth within 3σ and 10 %, its σ a fifth of the prior's; the others stay
    within 3σ of theirs, their σ below the prior's (30 frames of the camera's innovations)."""
    df, adaptive = mismatch_run
    last = df[df["estimator"] == adaptive.name].iloc[-1]
    for name in NAMES:
        value, sd, truth = last[f"param_{name}"], last[f"sd_param_{name}"], getattr(TRUTH, name)
        assert abs(value - truth) <= 3 * sd, (name, value, sd, truth)
        assert sd / value < adaptive.calibration.prior_sigma, (name, value, sd)
    assert last["sd_param_W_A"] / last["param_W_A"] < 0.2 * adaptive.calibration.prior_sigma
    assert abs(last["param_W_A"] / TRUTH.W_A - 1) < 0.1


def test_states_are_the_whole_log_states_at_the_calibrated_parameters(mismatch_run):
    """The reported states are kinetic-full's at λ(p̂), replayed on the same calls, smoothed over the whole
    log: their σ at most the forward pass's at every frame (equal at the last frame but for the samples
    after it), below it on average; with W_A at −50 % the plain filter is worse than the calibrated one."""
    df, adaptive = mismatch_run
    forward = adaptive.filter_at(adaptive.log_scale)
    again = adaptive.smoother_at(adaptive.log_scale).states()
    rows = df[df["estimator"] == adaptive.name]
    np.testing.assert_array_equal(rows["x_c"].to_numpy(), [r.x[0] for r in again])
    sd = np.array([np.sqrt(np.diag(r.P)) for r in again])
    sd_forward = np.array([np.sqrt(np.diag(r.P)) for r in forward.reports])
    assert (sd <= sd_forward * (1 + 1e-9)).all()
    assert (sd[:-1].mean(axis=0) < 0.9 * sd_forward[:-1].mean(axis=0)).all()
    steady = df[df["t"] >= 0.75]
    rmse = steady.groupby("estimator")[["err_x_c", "err_theta", "err_theta_dot"]].apply(lambda g: np.sqrt((g**2).mean()))
    assert (rmse.loc["kinetic-full W_A"] > rmse.loc[adaptive.name]).all(), rmse
    # the reported σ add p̂'s share (`consider`): above the smoother's own, by a positive semidefinite term
    reported = rows[["sd_x_c", "sd_x_c_dot", "sd_theta", "sd_theta_dot", "sd_v"]].to_numpy()
    assert (reported >= sd * (1 - 1e-12)).all() and (reported > sd * 1.001).any()


def test_whitened_innovations_at_the_truth_are_unit_variance(mismatch_run):
    """At the true parameters (p = log of the truth over the filter's nominal) the run's whitened camera
    innovations have a mean square near one (the filter consistent: its S the innovations' covariance)."""
    _, adaptive = mismatch_run
    run = adaptive.filter_at(np.array([np.log(2.0), 0.0, 0.0]))
    r = run.residuals()
    assert r.size > 100
    assert 0.6 < float(np.mean(r**2)) < 1.6, float(np.mean(r**2))


def test_smoothing_by_copies_is_the_rts_smoother_on_the_register_model():
    """The final pass's smoother (a static copy of the body state at chosen times, carried by
    `register_pass` to the end) against a dense Rauch-Tung-Striebel smoother on the same periodic model
    (`PhaseSet.dense`): accelerometer samples only (a linear-Gaussian model), copies after samples 30 and 70
    of 110, a missing channel between them."""
    from ridelog.estimator.calibration.whitened_run import SmoothedRun
    from tests.test_kinetic_full import DT, _camera, _landmarks, _register

    run = SmoothedRun(_register(3, min_speed=12.0, register_speed_scale=0.0))
    run.start(_landmarks(), _camera(), 0.0)
    order = run.logical_order()
    x, P, phase = run.x[order].copy(), run.P[np.ix_(order, order)].copy(), 0
    phases, K = run._register_phases(), run.layout.knots
    r = run.model.noise.accel_density**2 / DT
    rng = np.random.default_rng(12)
    times = DT * np.arange(1, 111)
    y = rng.normal(scale=2.0, size=(times.size, 2))
    y[50, 1] = np.nan
    for chunk in (slice(0, 30), slice(30, 70), slice(70, 110)):
        run.propagate(times[chunk], y[chunk])
        if chunk.stop < 110:
            run._copy_body()
    filtered, predicted, transitions = [], [], []
    for row in y:  # the dense forward pass, one step then the sample's update
        Phi, Q, _ = phases.dense(phase, K)
        x, P = Phi @ x, Phi @ P @ Phi.T + Q
        transitions.append(Phi)
        predicted.append((x, P))
        phase = (phase + 1) % phases.spacing
        _, _, H = phases.dense(phase, K)
        ok = np.isfinite(row)
        Hk = H[ok]
        S = Hk @ P @ Hk.T + r * np.eye(ok.sum())
        G = np.linalg.solve(S, Hk @ P).T
        x, P = x + G @ (row[ok] - Hk @ x), P - G @ S @ G.T
        filtered.append((x, 0.5 * (P + P.T)))
    xs, Ps = filtered[-1]
    smoothed = {len(y) - 1: (xs, Ps)}
    for k in range(len(y) - 2, -1, -1):  # RTS; the predicted covariance is singular after a shift (g_0 = x01)
        (xf, Pf), (xp, Pp) = filtered[k], predicted[k + 1]
        C = Pf @ transitions[k + 1].T @ np.linalg.pinv(Pp, rcond=1e-13, hermitian=True)
        xs, Ps = xf + C @ (xs - xp), Pf + C @ (Ps - Pp) @ C.T
        smoothed[k] = (xs, Ps)
    body = np.arange(4, 9)  # x_c, ẋ_c, θ, θ̇, v in the core
    for j, k in enumerate((29, 69)):
        idx = run._static_start() + 5 * j + np.arange(5)
        xs, Ps = smoothed[k]
        np.testing.assert_allclose(run.x[idx], xs[body], rtol=1e-6, atol=1e-9)
        np.testing.assert_allclose(run.P[np.ix_(idx, idx)], Ps[np.ix_(body, body)], rtol=1e-5, atol=1e-12)
        assert (np.diag(Ps[np.ix_(body, body)]) < np.diag(filtered[k][1][np.ix_(body, body)])).any()


def test_a_lag_keeps_each_copy_so_many_frames(mismatch_run):
    """With `smoother_lag` = 3 a frame's state is the whole-log pass's over the log cut just after the frame
    three later (its copy leaves the state there); the last frames keep theirs to the end of the log."""
    _, adaptive = mismatch_run
    cal, calls = adaptive.calibration, adaptive._calls
    adaptive.calibration = dataclasses.replace(cal, smoother_lag=3)
    try:
        run = adaptive.smoother_at(adaptive.log_scale)
        reports = run.states()
        frames = [i for i, c in enumerate(calls) if c.frame is not None]
        adaptive.calibration = cal
        for k in (0, 7):
            adaptive._calls = calls[: frames[k + 3] + 1]
            cut = adaptive.smoother_at(adaptive.log_scale).states()
            np.testing.assert_allclose(reports[k].x, cut[k].x, rtol=1e-9, atol=1e-12)
            np.testing.assert_allclose(reports[k].P, cut[k].P, rtol=1e-7, atol=1e-15)
        adaptive._calls = calls
        whole = adaptive.smoother_at(adaptive.log_scale).states()
        np.testing.assert_allclose(reports[-1].x, whole[-1].x, rtol=1e-9, atol=1e-12)
        assert run.x.size == run._static_start() + 3 * 5
    finally:
        adaptive.calibration, adaptive._calls = cal, calls


@pytest.fixture(scope="module")
def speed_run(tmp_path_factory):
    """The same kind of log (1.5 s, accelerometers only), kinetic-full-adaptive with the speed calibrated
    from the delay (`speed_from_delay`, the exact register) from W_A −50 %, beside the plain one with v from the
    camera alone (its runs' register at v̂, `register_speed_jacobian` off)."""
    log = tmp_path_factory.mktemp("full-adaptive-speed") / "rough.mcap"
    record(load_scenario("rough-road", ["wheel_state.enabled=false", "duration=1.5"], seed=4243), log, progress=False)
    settings = load_settings(ROOT / "data/estimators/accelerometer.toml")
    wrong = dataclasses.replace(settings.kinetic_full, vehicle=settings.kinetic_full.vehicle.scaled(W_A=0.5))
    speed = KineticFullAdaptive(wrong, dataclasses.replace(settings.calibration, speed_from_delay=True, register_knot_samples=1))
    camera_speed = dataclasses.replace(wrong, register_speed_jacobian=0.0)  # v from the camera alone
    plain = KineticFullAdaptive(camera_speed, dataclasses.replace(settings.calibration, speed_from_delay=False,
                                                                  register_knot_samples=None))
    plain.name = "kinetic-full-adaptive camera speed"
    df = results_frame(replay_log(log, [speed, plain], settings, progress=False).rows)
    return df, speed, plain


def _calibrated_speed(e: KineticFullAdaptive) -> tuple[float, float] | None:
    """(v̂, σ_v) of e's calibration with `speed_from_delay` (θ's last entry, v − v_ref), else None."""
    if not e.speed_from_delay:
        return None
    return e._v_ref + float(e.theta[-1]), float(np.sqrt(e.theta_cov[-1, -1]))


def test_the_delay_between_the_wheels_roads_measures_the_speed(speed_run):
    """v̂ within 3σ of the truth (13.45 m/s), its σ a twentieth of what the camera leaves (the same
    calibration with v from the camera); W_A recovered within 3σ; the reported v and its σ are the
    calibration's, each frame."""
    df, speed, plain = speed_run
    v, sd = _calibrated_speed(speed)
    assert abs(v - 13.45) <= 3 * sd, (v, sd)
    rows, camera = df[df["estimator"] == speed.name], df[df["estimator"] == plain.name]
    assert sd < 0.05 * camera["sd_v"].iloc[-1], (sd, camera["sd_v"].iloc[-1])
    np.testing.assert_allclose(rows["v"].to_numpy(), v, rtol=0, atol=1e-9)
    np.testing.assert_allclose(rows["sd_v"].to_numpy(), sd, rtol=1e-3)
    p, p_sd = speed.log_scale[0], np.sqrt(speed.log_scale_cov[0, 0])
    assert abs(p - np.log(2.0)) <= 3 * p_sd and p_sd < np.sqrt(plain.log_scale_cov[0, 0]), (p, p_sd)
    assert _calibrated_speed(plain) is None


def test_with_the_speed_held_the_rear_wheels_innovations_are_unit_variance(speed_run):
    """At the true parameters and speed, held (the exact register, no delay uncertainty), each channel's
    whitened accelerometer innovations have a mean square inside the 99.9 % band of a χ² mean: the rear
    channel, which reads the front road through the register, as well as the front."""
    from scipy.stats import chi2

    _, speed, _ = speed_run
    theta = np.array([np.log(2.0), 0.0, 0.0, 13.45 - speed._v_ref])
    run = speed.filter_at(theta)
    white = np.concatenate(run._accelerometer_residuals)
    assert np.isfinite(white).all()
    n = white.shape[0]
    low, high = chi2.ppf([0.0005, 0.9995], n) / n
    for channel in (0, 1):
        ms = float(np.mean(white[:, channel] ** 2))
        assert low < ms < high, (channel, ms, low, high)

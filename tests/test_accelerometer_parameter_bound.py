"""The accelerometer-only bound with vehicle parameters unknown (studies/bounds/accelerometer_parameters.py):
its derivatives against finite differences of the recorder's step, its recursions against a plain Kalman
filter and Rauch-Tung-Striebel smoother on dense matrices, and its limits."""

from __future__ import annotations

import numpy as np
import pytest

from ridelog.recorder.scenario import load_scenario
from ridelog.studies.bounds.accelerometer import S_IN_Y, AccelerometerModel
from ridelog.studies.bounds.accelerometer_parameters import (
    FullSensitivity,
    ParameterAccelerometerModel,
    accelerometer_parameter_bound,
    full_matrix_derivatives,
)
from ridelog.studies.bounds.common import (
    camera_information,
    camera_variance,
    recorded_truth,
    scenario_camera,
    scenario_landmarks,
    truth_of,
)
from ridelog.studies.bounds.generating import generating_bound
from ridelog.vehicle.discretize import foh_discretize
from ridelog.vehicle.halfcar import HalfCarModel

NAMES = ("W_A", "M_B", "I_yy")
COARSE = ["internal_rate_hz=100", "accelerometer.rate_hz=100", "wheel_state.rate_hz=100", "wheel_state.enabled=false"]


def test_matrix_derivatives_are_the_models_finite_differences():
    params = load_scenario("rough-road").vehicle
    dA, dB = full_matrix_derivatives(params, NAMES)
    h = 1e-6
    for i, name in enumerate(NAMES):
        up, down = HalfCarModel(params.scaled(**{name: np.exp(h)})), HalfCarModel(params.scaled(**{name: np.exp(-h)}))
        assert abs(params.scaled(**{name: np.exp(h)}).wheelbase - params.wheelbase) < 1e-12  # W_B moves with W_A
        fd_A = (up.full_state_space[0] - down.full_state_space[0]) / (2 * h)
        fd_B = (up.full_state_space[1] - down.full_state_space[1]) / (2 * h)
        np.testing.assert_allclose(dA[i], fd_A, rtol=1e-6, atol=1e-6 * np.abs(fd_A).max())
        np.testing.assert_allclose(dB[i], fd_B, rtol=1e-6, atol=1e-6 * np.abs(fd_B).max() + 1e-12)
        assert np.abs(dA[i]).max() > 0


def test_step_and_accelerometer_derivatives_along_the_recorders_truth():
    """∂s[k+1]/∂p and ∂(ẍ1, ẍ2)/∂p against central differences of the FOH step (eq 17, as the recorder
    steps it) and of eq (17)'s accelerations, along a recorded trajectory; the rows ẍ1, ẍ2 of the
    eight-state model are the recorder's accelerometer truth."""
    sc = load_scenario("rough-road", ["wheel_state.enabled=false", "duration=0.3"], seed=8)
    s, x0, _ = recorded_truth(sc)
    sens = FullSensitivity.of(sc.vehicle, NAMES, sc.dt)
    S = sens.transition_columns(s, x0)
    Hp = sens.accelerometer_columns(s, x0)
    A8, B8 = HalfCarModel(sc.vehicle).full_state_space
    Phi, G0, G1 = foh_discretize(A8, B8, sc.dt)
    np.testing.assert_allclose(s[1:], s[:-1] @ Phi.T + x0[:-1] @ G0.T + x0[1:] @ G1.T, rtol=0, atol=1e-9 * np.abs(s).max())
    model = HalfCarModel(sc.vehicle)
    truth_accel = model.accelerations(s[:, 0::2], s[:, 1::2], x0)[:, :2]
    np.testing.assert_allclose((s @ A8.T + x0 @ B8.T)[:, [1, 3]], truth_accel, rtol=1e-12, atol=1e-12)
    h = 1e-5
    for i, name in enumerate(NAMES):
        steps, accels = [], []
        for sign in (1, -1):
            m = HalfCarModel(sc.vehicle.scaled(**{name: np.exp(sign * h)}))
            P, g0, g1 = foh_discretize(*m.full_state_space, sc.dt)
            steps.append(s[:-1] @ P.T + x0[:-1] @ g0.T + x0[1:] @ g1.T)
            accels.append(m.accelerations(s[:, 0::2], s[:, 1::2], x0)[:, :2])
        fd = (steps[0] - steps[1]) / (2 * h)
        np.testing.assert_allclose(S[:, :, i], fd, rtol=1e-5, atol=1e-6 * np.abs(fd).max())
        fd = (accels[0] - accels[1]) / (2 * h)
        np.testing.assert_allclose(Hp[:, :, i], fd, rtol=1e-5, atol=1e-6 * np.abs(fd).max())
        assert np.abs(fd).max() > 0 or name != "W_A"


def _dense_kalman_and_smoother(model: ParameterAccelerometerModel, sc, s, x0, info):
    """A plain Kalman filter and RTS smoother on the dense augmented model, covariances after each frame."""
    b, n, N = model.base, model.n, model.N
    F, g = b.dense()
    Q = np.zeros((N, N))
    Q[:n, :n] = b.road.q * np.outer(g, g)
    S_all, Hp = model.static_columns(sc, s, x0)
    P = model.start()
    filtered, predicted, transitions = [], [], []
    for k in range(len(s)):
        Fa = np.eye(N)
        Fa[:n, :n] = F
        if k:
            Fa[np.ix_(S_IN_Y, model.static)] += S_all[k - 1]
            P = Fa @ P @ Fa.T + Q
        transitions.append(Fa)
        predicted.append(P.copy())
        if k % b.accel_every == 0:
            H = np.zeros((2, N))
            H[:, :n] = b.H
            H[:, model.static] += Hp[k]
            P = P - P @ H.T @ np.linalg.solve(H @ P @ H.T + b.R, H @ P)
        if k % b.frame_every == 0:
            w, V = np.linalg.eigh(info(k))
            keep = w > w.max() * 1e-15
            Hc = np.zeros((int(keep.sum()), N))
            Hc[:, :5] = (V[:, keep] * np.sqrt(w[keep])).T
            P = P - P @ Hc.T @ np.linalg.solve(Hc @ P @ Hc.T + np.eye(len(Hc)), Hc @ P)
        P = 0.5 * (P + P.T)
        filtered.append(P.copy())
    smoothed = [None] * len(s)
    smoothed[-1] = filtered[-1]
    for k in range(len(s) - 2, -1, -1):
        G = np.linalg.solve(predicted[k + 1], transitions[k + 1] @ filtered[k]).T
        smoothed[k] = filtered[k] + G @ (smoothed[k + 1] - predicted[k + 1]) @ G.T
    frames = range(0, len(s), b.frame_every)
    return np.array([filtered[k] for k in frames]), np.array([smoothed[k] for k in frames])


def test_the_rear_roads_speed_slope_is_the_delay_lines_difference():
    """∂x02/∂v of `rear_road_speed_slope` against a central difference of the recorder's `DelayLine` in the
    speed, on the same front samples (the run-in's included), and x02 itself as the recorder's."""
    from ridelog.recorder.roads import DelayLine
    from ridelog.studies.bounds.accelerometer_parameters import rear_road_speed_slope

    sc = load_scenario("rough-road", ["wheel_state.enabled=false", "duration=0.4"], seed=9)
    _, x0, front = recorded_truth(sc)

    def rear(v):
        line = DelayLine(sc.vehicle.wheelbase / (v * sc.dt))
        line.prime(np.full(line.whole + 1, front[0]))
        return line.process(front)[-sc.steps :]

    np.testing.assert_allclose(rear(sc.speed), x0[:, 1], rtol=0, atol=1e-15)
    h = 1e-4
    fd = (rear(sc.speed + h) - rear(sc.speed - h)) / (2 * h)
    slope = rear_road_speed_slope(sc)
    np.testing.assert_allclose(slope, fd, rtol=1e-3, atol=1e-6 * np.abs(fd).max())
    assert np.abs(slope).max() > 1e-4


def test_structured_recursions_are_the_dense_kalman_filter_and_smoother():
    sc = load_scenario("rough-road", COARSE + ["duration=0.5"], seed=3)
    model = ParameterAccelerometerModel(sc, 0.5, NAMES, 0.5, speed_in_delay=True)
    s, x0, _ = recorded_truth(sc)
    landmarks, r_xy, camera = scenario_landmarks(sc), camera_variance(sc), scenario_camera(sc)
    body = np.column_stack((s[:, 4:8], np.full(len(s), sc.speed)))

    def info(k):
        return camera_information(body[k][None], k * sc.dt, landmarks, camera, r_xy)

    assert list(model.static) == [4, model.n, model.n + 1, model.n + 2]  # v, then p
    bound = model.run(sc, s, x0, info)
    filtered, smoothed = _dense_kalman_and_smoother(model, sc, s, x0, info)
    n = model.n
    diag = lambda X: np.einsum("kii->ki", X)  # noqa: E731
    np.testing.assert_allclose(diag(bound.x), diag(filtered[:, :5, :5]), rtol=1e-8)
    np.testing.assert_allclose(diag(bound.p), diag(filtered[:, n:, n:]), rtol=1e-8)
    np.testing.assert_allclose(diag(bound.smoothed_x), diag(smoothed[:, :5, :5]), rtol=1e-5)
    np.testing.assert_allclose(diag(bound.smoothed_p), diag(smoothed[:, n:, n:]), rtol=1e-5)
    assert (diag(bound.smoothed_p)[0] < 0.5 * 0.5**2).all()  # the data inform every parameter


@pytest.fixture(scope="module")
def runs():
    scenarios = [load_scenario("rough-road", ["wheel_state.enabled=false", "duration=0.6"], seed=seed) for seed in (31, 32)]
    sc = scenarios[0]
    steps = np.arange(0, sc.steps, sc.internal_rate_hz // sc.camera.rate_hz)
    return scenarios, steps


def test_a_vanishing_prior_gives_the_known_parameter_bound(runs):
    scenarios, steps = runs
    sc = scenarios[0]
    tiny = accelerometer_parameter_bound(scenarios[:1], steps, 5.0, NAMES, 1e-9, smoothed=False, speed_in_delay=False)
    truth = truth_of(sc)
    landmarks, r_xy, camera = scenario_landmarks(sc), camera_variance(sc), scenario_camera(sc)

    def info(k):
        return camera_information(np.r_[truth[k, 4:8], sc.speed][None], k * sc.dt, landmarks, camera, r_xy)

    model = AccelerometerModel(sc, 5.0)  # the known-parameter Riccati recursion, the delay at the true speed
    known = np.sqrt(np.einsum("kii->ki", model.riccati(sc.steps, info)))[steps // model.frame_every]
    np.testing.assert_allclose(np.sqrt(np.einsum("kii->ki", tiny.x)), known, rtol=1e-7)
    coupled = accelerometer_parameter_bound(scenarios[:1], steps, 5.0, NAMES, 1e-9, smoothed=False, speed_in_delay=True)
    ratio = np.sqrt(np.einsum("kii->ki", coupled.x))[-5:] / known[-5:]
    assert (ratio[:, 4] < 0.01).all()  # the delay between the wheels' roads measures v
    body = np.column_stack((truth[steps, 4:8], np.full(len(steps), sc.speed)))[None]
    generating = generating_bound(scenarios[:1], "accelerometer", steps * sc.dt, body, 5.0)  # the data's model: coupled
    np.testing.assert_allclose(generating.sd, np.sqrt(np.einsum("kii->ki", coupled.x)), rtol=1e-6)
    assert "the delay L/v of the estimated speed" in generating.what
    reference = generating_bound(scenarios[:1], "accelerometer", steps * sc.dt, body, 5.0, speed_in_delay=False)
    np.testing.assert_allclose(reference.sd, known, rtol=1e-6)
    assert "held at the true speed" in reference.what


def test_unknown_parameters_raise_the_causal_bound_and_the_whole_log_lowers_it(runs):
    scenarios, steps = runs
    wide = accelerometer_parameter_bound(scenarios, steps, 5.0, NAMES, 0.5)
    tiny = accelerometer_parameter_bound(scenarios, steps, 5.0, NAMES, 1e-9, smoothed=False)
    for k in range(1, len(steps)):
        scale = np.abs(wide.x[k]).max()
        assert np.linalg.eigvalsh(wide.x[k] - tiny.x[k]).min() > -1e-9 * scale
        assert np.linalg.eigvalsh(wide.x[k] - wide.smoothed_x[k]).min() > -1e-9 * scale
    np.testing.assert_allclose(wide.smoothed_p[0], wide.smoothed_p[-1], rtol=1e-6)  # p is constant
    assert (np.diag(wide.smoothed_p[0]) <= np.diag(wide.p[-1]) * (1 + 1e-9)).all()


def test_the_whole_log_bound_of_the_generating_model(runs):
    """`generating_bound_whole_log` (the Monte Carlo study's bound for smoothers): at every frame at most the
    causal `generating_bound` (a known parameter's prior leaves the model as it is), below it mid-log."""
    from ridelog.studies.bounds.generating import generating_bound_whole_log

    scenarios, steps = runs
    sc = scenarios[0]
    body = np.stack([np.column_stack((truth_of(s)[steps, 4:8], np.full(len(steps), sc.speed))) for s in scenarios])
    causal = generating_bound(scenarios, "accelerometer", steps * sc.dt, body, 5.0)
    whole = generating_bound_whole_log(scenarios, "accelerometer", steps * sc.dt, body, 5.0)
    assert (whole.sd <= causal.sd * (1 + 1e-6)).all()
    assert (whole.sd[len(steps) // 2] < 0.95 * causal.sd[len(steps) // 2]).any()
    assert "whole log" in whole.what and "unknown" not in whole.what

"""Estimator building blocks against independent references: finite-difference Jacobians, the
per-step recursion, closed forms, and filterpy's EKF on the same data."""

from __future__ import annotations

import numpy as np
import pytest
from filterpy.kalman import ExtendedKalmanFilter

from ridelog.estimator.base import CameraModel, LandmarkMap, Observation
from ridelog.estimator.camera.iekf import KineticIEKF, kinematic_matrix
from ridelog.estimator.config import FilterConfig
from ridelog.estimator.core.measurement import landmark_measurement
from ridelog.estimator.core.plant import LinearPlant, van_loan_noise
from ridelog.vehicle import CameraGeometry, HalfCarModel, VehicleParameters
from ridelog.vehicle.camera import project_landmarks
from tests.oracles import iterated_update, reference_measurement

TABLE2 = np.loadtxt("data/paper/table2_landmarks.csv", delimiter=",", skiprows=1)
CAMERA = CameraModel(CameraGeometry(focal_length=0.18), cg_height=2.0)


@pytest.mark.parametrize("x,t", [
    (np.array([0.01, 0.1, 0.01, 0.1, 13.45]), 0.7),
    (np.array([-0.03, -0.2, -0.02, 0.3, 10.0]), 2.1),
    (np.array([0.0, 0.0, 0.0, 0.0, 1.345]), 0.0),
])
def test_measurement_jacobian_matches_finite_differences(x, t):
    landmarks = TABLE2[4:, 1:]
    h, H = landmark_measurement(x, t, landmarks, CAMERA)
    eps = 1e-6
    H_fd = np.column_stack([
        (landmark_measurement(x + eps * e, t, landmarks, CAMERA)[0]
         - landmark_measurement(x - eps * e, t, landmarks, CAMERA)[0]) / (2 * eps)
        for e in np.eye(5)
    ])
    np.testing.assert_allclose(H, H_fd, rtol=1e-6, atol=1e-9)
    # and h itself is the camera model of eq (28)
    X, Y, _ = project_landmarks(landmarks, x[0], x[2], x[4] * t, CAMERA.geometry, 2.0)
    np.testing.assert_allclose(h[0::2], X[0], rtol=1e-13)
    np.testing.assert_allclose(h[1::2], Y[0], rtol=1e-13)


def test_batched_propagation_equals_step_by_step():
    A, B = HalfCarModel(VehicleParameters()).body_matrices
    plant = LinearPlant(A, B, np.diag([0, 0.01, 0, 0.05, 1e-6]))
    rng = np.random.default_rng(0)
    u = rng.normal(size=(50, 4)) * [0.01, 0.3, 0.01, 0.3]
    u_prev = rng.normal(size=4) * 0.01
    x0, P0 = rng.normal(size=5), np.diag([1e-4, 1e-2, 1e-4, 1e-2, 1.0])
    x_b, P_b = plant.propagate(x0, P0, u_prev, u, 1e-3)
    Phi, G0, G1, Qd = plant.step(1e-3)
    x, P, prev = x0, P0, u_prev
    for uj in u:
        x = Phi @ x + G0 @ prev + G1 @ uj
        P = Phi @ P @ Phi.T + Qd
        prev = uj
    np.testing.assert_allclose(x_b, x, rtol=1e-12, atol=1e-15)
    np.testing.assert_allclose(P_b, P, rtol=1e-12, atol=1e-18)


def test_kinematic_plant_is_constant_velocity_in_closed_form():
    q = np.array([0.0, 0.2, 0.0, 1.0, 0.0])
    plant = LinearPlant(kinematic_matrix(), np.zeros((5, 4)), np.diag(q))
    dt = 0.05
    Phi, _, _, Qd = plant.step(dt)
    expected_Phi = np.eye(5)
    expected_Phi[0, 1] = expected_Phi[2, 3] = dt
    np.testing.assert_allclose(Phi, expected_Phi, atol=1e-15)
    # white-acceleration noise: [[dt³/3, dt²/2], [dt²/2, dt]] q
    for i, qi in ((0, q[1]), (2, q[3])):
        block = Qd[i : i + 2, i : i + 2]
        np.testing.assert_allclose(block, qi * np.array([[dt**3 / 3, dt**2 / 2], [dt**2 / 2, dt]]), rtol=1e-12)


@pytest.mark.slow
def test_van_loan_noise_is_integral():
    A, _ = HalfCarModel(VehicleParameters()).body_matrices
    Qc = np.diag([0, 0.01, 0, 0.05, 1e-6])
    from scipy.integrate import quad_vec
    from scipy.linalg import expm

    ref, _ = quad_vec(lambda s: expm(A * s) @ Qc @ expm(A * s).T, 0, 0.05, epsabs=1e-14)
    np.testing.assert_allclose(van_loan_noise(A, Qc, 0.05), ref, rtol=1e-8, atol=1e-14)


def _setup():
    cfg = FilterConfig(initial_state=(0.01, 0.1, 0.01, 0.1, 10.0), initial_sigma=(0.02, 0.2, 0.02, 0.2, 5.0),
                       process_noise=(0.0, 0.01, 0.0, 0.05, 1e-6), max_iterations=1)
    landmarks = LandmarkMap(ids=(5, 6, 7, 8), positions=TABLE2[4:, 1:].copy())
    rng = np.random.default_rng(3)
    frames = []
    for i in range(1, 6):
        t = 0.05 * i
        x_true = np.array([0.005 * np.sin(3 * t), 0.0, 0.004 * np.cos(5 * t), 0.0, 13.45])
        h, _ = landmark_measurement(x_true, t, landmarks.positions, CAMERA)
        frames.append(Observation(t=t, ids=np.array(landmarks.ids), xy=(h + 1e-3 * rng.normal(size=h.size)).reshape(-1, 2)))
    wheel_t = np.arange(0.0, 0.2501, 0.001)
    x_w = np.column_stack([0.01 * np.sin(50 * wheel_t), 0.5 * np.cos(50 * wheel_t),
                           0.01 * np.sin(40 * wheel_t), 0.4 * np.cos(40 * wheel_t)])
    return cfg, landmarks, frames, wheel_t, x_w


def test_single_iteration_equals_filterpy_ekf():
    cfg, landmarks, frames, wheel_t, x_w = _setup()
    ours = KineticIEKF(cfg)
    ours.start(landmarks, CAMERA, 0.0)

    ekf = ExtendedKalmanFilter(dim_x=5, dim_z=8)
    ekf.x = np.array(cfg.initial_state, dtype=float)
    ekf.P = np.diag(np.square(cfg.initial_sigma))
    Phi, G0, G1, Qd = ours.plant.step(1e-3)
    ekf.F, ekf.Q, ekf.B = Phi, Qd, np.hstack((G0, G1))
    px = CAMERA.geometry.pixel_pitch[0]
    R = np.eye(8) * (cfg.pixel_sigma * px) ** 2

    k = 0
    for frame in frames:
        sel = (wheel_t <= frame.t + 1e-12) & (wheel_t > (frame.t - 0.05) + 1e-12 if k else wheel_t <= frame.t + 1e-12)
        idx = np.flatnonzero(sel)
        ours.propagate(wheel_t[idx], x_w[idx])
        for j in idx:
            if j == 0:
                continue
            ekf.predict(u=np.concatenate((x_w[j - 1], x_w[j])))
        report = ours.update(frame)
        z = frame.xy.reshape(-1)
        ekf.update(z, HJacobian=lambda x: landmark_measurement(x, frame.t, landmarks.positions, CAMERA)[1],
                   Hx=lambda x: landmark_measurement(x, frame.t, landmarks.positions, CAMERA)[0], R=R)
        np.testing.assert_allclose(report.x, ekf.x, rtol=0, atol=1e-9)
        np.testing.assert_allclose(report.P, ekf.P, rtol=0, atol=1e-9)
        assert report.iterations == 1
        k += 1


def test_iterations_converge_to_the_map_estimate():
    """The iterated update minimises the MAP cost: its gradient vanishes at the result."""
    cfg, landmarks, frames, _, _ = _setup()
    frame = frames[-1]
    x_prior = np.array([0.02, 0.0, -0.01, 0.0, 11.0])
    P_prior = np.diag([0.02, 0.2, 0.02, 0.2, 3.0]) ** 2
    R = np.eye(8) * (0.58e-3) ** 2
    h_fn = lambda x: landmark_measurement(x, frame.t, landmarks.positions, CAMERA)  # noqa: E731
    x, _, iterations, _, _, _ = iterated_update(x_prior, P_prior, frame.xy.reshape(-1), np.diag(R), h_fn, 50, 1e-10)
    h, H = h_fn(x)
    gradient = np.linalg.solve(P_prior, x - x_prior) - H.T @ np.linalg.solve(R, frame.xy.reshape(-1) - h)
    assert 1 < iterations < 50
    assert np.linalg.norm(gradient) < 1e-6 * np.linalg.norm(np.linalg.solve(P_prior, x - x_prior))


# -- the compiled kernels (estimator/core/kernels.py) against the plain-Python references (tests/oracles.py)
def _rows(landmarks: np.ndarray) -> np.ndarray:
    return np.ascontiguousarray(landmarks - np.array([CAMERA.cg_height, 0.0, 0.0]))


@pytest.mark.parametrize("x,t", [
    (np.array([0.01, 0.1, 0.01, 0.1, 13.45]), 0.7),
    (np.array([-0.03, -0.2, -0.02, 0.3, 10.0]), 2.1),
])
def test_compiled_measurement_equals_reference(x, t):
    from ridelog.estimator.core.kernels import camera_measurement

    landmarks = TABLE2[:, 1:]
    h_ref, H_ref = reference_measurement(landmarks, CAMERA, t, x)
    h, H = np.empty(h_ref.size), np.full(H_ref.shape, np.nan)
    g = CAMERA.geometry
    camera_measurement(x, t, _rows(landmarks), g.focal_length, g.d0, g.l, h, H)
    np.testing.assert_allclose(h, h_ref, rtol=1e-14, atol=1e-15)
    np.testing.assert_allclose(H, H_ref, rtol=1e-13, atol=1e-15)


@pytest.mark.parametrize("max_iterations", [1, 2, 50])
def test_compiled_iterated_update_equals_reference(max_iterations):
    from ridelog.estimator.core.kernels import CameraArgs, IterationSettings, camera_iterated_update

    _, landmarks, frames, _, _ = _setup()
    frame = frames[-1]
    x_prior = np.array([0.02, 0.05, -0.01, 0.1, 11.0])
    P_prior = np.diag([0.02, 0.2, 0.02, 0.2, 3.0]) ** 2 + 1e-6  # correlated
    r_diag = np.full(8, 0.58e-3 ** 2)
    z = frame.xy.reshape(-1)
    h_fn = lambda x: reference_measurement(landmarks.positions, CAMERA, frame.t, x)  # noqa: E731
    ref = iterated_update(x_prior, P_prior, z, r_diag, h_fn, max_iterations, 1e-6)
    g = CAMERA.geometry
    got = camera_iterated_update(x_prior, P_prior, z, r_diag, _rows(landmarks.positions), frame.t,
                                 CameraArgs(g.focal_length, g.d0, g.l), IterationSettings(max_iterations, 1e-6))
    assert got.iterations == ref[2]
    assert (ref[2] == max_iterations) == (max_iterations < 50)
    for a, b in zip((got.x, got.P), ref[:2]):
        np.testing.assert_allclose(a, b, rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(got.innovation, ref[3], rtol=1e-12, atol=1e-15)
    np.testing.assert_allclose(got.nis, ref[4], rtol=1e-8)
    np.testing.assert_allclose(got.h, ref[5], rtol=1e-12, atol=1e-15)  # h at the result
    assert got.positive  # P positive definite


@pytest.mark.parametrize("max_iterations,tolerance", [(1, 1e-6), (2, 1e-6), (50, 1e-12)])
def test_lifted_marginal_update_equals_the_update_of_the_whole_state(max_iterations, tolerance):
    """The iterated update on the body marginal, lifted through the cross-covariance
    (`lift_marginal_update`), against the generic update of the whole state with h̃(x) = h(x_b),
    H̃ = [H 0] (the body scattered through a 9-state, correlated with the rest)."""
    from ridelog.estimator.core.kernels import CameraArgs, IterationSettings, camera_iterated_update, lift_marginal_update

    _, landmarks, frames, _, _ = _setup()
    frame = frames[-1]
    body = np.array([1, 3, 4, 6, 8])
    rng = np.random.default_rng(7)
    A = rng.normal(size=(9, 9)) * 0.05
    P_prior = A @ A.T + np.diag(np.full(9, 1e-4))
    P_prior[np.ix_(body, body)] += np.diag([0.02, 0.2, 0.02, 0.2, 3.0]) ** 2
    x_prior = rng.normal(size=9)
    x_prior[body] = [0.02, 0.05, -0.01, 0.1, 11.0]
    r_diag = np.full(8, 0.58e-3 ** 2)
    z = frame.xy.reshape(-1)

    def h_fn(x):
        h, H_b = reference_measurement(landmarks.positions, CAMERA, frame.t, x[body])
        H = np.zeros((h.size, 9))
        H[:, body] = H_b
        return h, H

    ref = iterated_update(x_prior, P_prior, z, r_diag, h_fn, max_iterations, tolerance)
    g = CAMERA.geometry
    update = camera_iterated_update(x_prior[body], P_prior[np.ix_(body, body)], z, r_diag, _rows(landmarks.positions), frame.t,
                                    CameraArgs(g.focal_length, g.d0, g.l), IterationSettings(max_iterations, tolerance))
    x, P = lift_marginal_update(x_prior, P_prior, body, update)
    np.testing.assert_allclose(x, ref[0], rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(P, ref[1], rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(update.nis, ref[4], rtol=1e-8)
    assert np.array_equal(P, P.T)


@pytest.mark.parametrize("P,expected", [
    (np.diag([1.0, 2.0, 3.0]), True),
    (np.array([[1.0, 2.0], [2.0, 1.0]]), False),  # eigenvalues 3, -1
    (np.array([[1.0, 0.0], [0.0, 0.0]]), False),  # singular
    (np.array([[1.0, np.nan], [np.nan, 1.0]]), False),
    (np.array([[np.inf, 0.0], [0.0, 1.0]]), False),
])
def test_positive_definite_check_agrees_with_cholesky(P, expected):
    from ridelog.estimator.core.kernels import is_positive_definite

    assert is_positive_definite(P) is expected
    if np.all(np.isfinite(P)):
        try:
            np.linalg.cholesky(P)
            numpy_says = bool(np.all(np.linalg.eigvalsh(P) > 0))
        except np.linalg.LinAlgError:
            numpy_says = False
        assert numpy_says is expected


def test_positive_definite_check_on_random_covariances():
    from ridelog.estimator.core.kernels import is_positive_definite

    rng = np.random.default_rng(7)
    for _ in range(50):
        A = rng.normal(size=(5, 5))
        P = A @ A.T + 1e-3 * np.eye(5)
        assert is_positive_definite(P)
        w, V = np.linalg.eigh(P)
        w[rng.integers(5)] = -abs(w[0]) - 1e-3
        assert not is_positive_definite((V * w) @ V.T)


def test_schedule_splits_runs_where_the_step_changes():
    from ridelog.estimator.core.schedule import StepRun, sample_schedule, segment_steps

    times = np.concatenate((0.001 * np.arange(1, 6), 0.005 + 0.002 * np.arange(1, 4), [0.0115]))
    # steps: 0.001 x5 (the first from t0 = 0), then 0.002 x3, then 0.0005
    def runs(t0, t):
        steps = segment_steps(sample_schedule(t0, True, t), 0)
        assert all(isinstance(s, StepRun) for s in steps)
        return [(s.first, s.last) for s in steps]
    assert runs(0.0, times) == [(0, 5), (5, 8), (8, 9)]
    assert runs(0.0, times[:5]) == [(0, 5)]
    assert runs(0.0005, times[:5]) == [(0, 1), (1, 5)]  # first step 0.0005


def test_schedule_equals_the_plain_python_reference():
    """`frame_schedule` (compiled) against the rule written out in Python (tests/oracles.py), on
    random sample times with repeated stamps, samples at the state time, uneven steps and frames
    between samples, from a started and an unstarted filter."""
    from ridelog.estimator.core.schedule import frame_schedule, segment_steps
    from tests.oracles import reference_schedule

    rng = np.random.default_rng(11)
    for trial in range(40):
        steps = rng.choice([0.001, 0.001, 0.001, 0.002, 0.0005, 0.0], size=rng.integers(1, 60))
        times = 0.003 * trial + np.cumsum(steps)
        bounds = np.unique(np.concatenate(([0, len(times)], rng.integers(0, len(times), size=4))))
        frame_t = np.array([times[b - 1] + rng.choice([0.0, 0.0004]) if b else 0.0 for b in bounds[1:]])
        t0 = float(times[0] - rng.choice([0.0, 0.001]))
        for started in (False, True):
            schedule = frame_schedule(t0, started, times, bounds, frame_t)
            expected = reference_schedule(t0, started, times, bounds, frame_t)
            got = [[tuple(s) for s in segment_steps(schedule, k)] for k in range(len(bounds) - 1)]
            assert got == [[tuple(s) for s in seg] for seg in expected[0]], (trial, started)
            assert schedule.t_after.tolist() == expected[1] and schedule.input_after.tolist() == expected[2]


def test_propagation_through_uneven_samples_equals_step_by_step():
    """CameraFilter.propagate splits uneven sample times into runs; the result is the FOH recursion."""
    cfg, landmarks, _, _, _ = _setup()
    f = KineticIEKF(cfg)
    f.start(landmarks, CAMERA, 0.0)
    times = np.concatenate((0.001 * np.arange(0, 6), 0.005 + 0.002 * np.arange(1, 4)))
    u = np.column_stack([np.sin(40 * times), np.cos(30 * times), 0.1 * times, times ** 2])
    f.propagate(times, u)
    x, P = np.array(cfg.initial_state, dtype=float), np.diag(np.square(cfg.initial_sigma))
    for j in range(1, times.size):
        Phi, G0, G1, Qd = f.plant.step(times[j] - times[j - 1])
        x, P = Phi @ x + G0 @ u[j - 1] + G1 @ u[j], Phi @ P @ Phi.T + Qd
    np.testing.assert_allclose(f.x, x, rtol=1e-12, atol=1e-15)
    np.testing.assert_allclose(f.P, P, rtol=1e-10, atol=1e-18)
    assert f.t == times[-1]


def test_normalized_squared_error_equals_solve():
    from ridelog.estimator.core.kernels import normalized_squared_error

    rng = np.random.default_rng(11)
    for _ in range(20):
        A = rng.normal(size=(5, 5))
        P, e = A @ A.T + 0.1 * np.eye(5), rng.normal(size=5)
        assert normalized_squared_error(e, P) == pytest.approx(float(e @ np.linalg.solve(P, e)), rel=1e-10)
    assert np.isnan(normalized_squared_error(np.ones(2), np.array([[1.0, 2.0], [2.0, 1.0]])))


def test_spd_inverse_equals_numpy_and_refuses_indefinite():
    from ridelog.estimator.core.kernels import spd_inverse

    rng = np.random.default_rng(5)
    for n in (1, 3, 5, 7):
        A = rng.normal(size=(n, n))
        S = A @ A.T + 0.1 * np.eye(n)
        np.testing.assert_allclose(spd_inverse(S), np.linalg.inv(S), rtol=1e-9, atol=1e-12)
    with pytest.raises(ValueError):
        spd_inverse(np.array([[1.0, 2.0], [2.0, 1.0]]))


def test_divergence_needs_three_consecutive_frames_over_the_quantile():
    from scipy.stats import chi2

    from ridelog.estimator.core.divergence import DIVERGENCE_QUANTILE, NisWatch, chi2_quantile, divergence_threshold

    assert chi2.sf(divergence_threshold(8), 8) == pytest.approx(1 - DIVERGENCE_QUANTILE, rel=1e-6)
    for dof in (1, 2, 7, 40, 400):  # scipy.stats' quantile, computed the other way round
        for q in (0.025, 0.975, DIVERGENCE_QUANTILE):
            assert chi2_quantile(q, dof) == pytest.approx(chi2.ppf(q, dof), rel=1e-12)
    watch, over, under = NisWatch(), divergence_threshold(8) * 1.01, divergence_threshold(8) * 0.99
    assert [watch.exceeded(nis, 8) for nis in (over, over, under, over, over, over)] == [False, False, False, False, False, True]

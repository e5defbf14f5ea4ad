"""The bound of the generating model (studies/bounds/: generating.py, accelerometer.py, wheel_state.py): the model is the recorder's (its
transition reproduces the recorder's truth, its delay register /truth/road), the structured Riccati
is the brute-force Kalman covariance, the optimal filters on the data reach it, and the study's
filters stay above it."""

from __future__ import annotations

import numpy as np
import pytest
from mcap.reader import make_reader

from ridelog.logformat import messages as pb
from ridelog.logformat import topics as T
from ridelog.recorder.recorder import RandomStreams, record
from ridelog.recorder.scenario import load_scenario
from ridelog.recorder.sensors import BodyPose, Tracking, camera_observations, noisy_wheel_states
from ridelog.recorder.simulation import simulate
from ridelog.studies.bounds.accelerometer import DENSE, S_IN_Y, AccelerometerModel
from ridelog.studies.bounds.common import camera_variance, scenario_camera, scenario_landmarks, truth_of
from ridelog.studies.bounds.generating import bound_of_log, generating_bound
from ridelog.studies.bounds.wheel_state import body_prior, wheel_state_bound, wheel_state_parameter_bound
from ridelog.vehicle.discretize import foh_discretize
from ridelog.vehicle.halfcar import HalfCarModel

#: The rough road at 100 Hz: a register of 22 samples, small enough for dense matrices.
COARSE = ["internal_rate_hz=100", "accelerometer.rate_hz=100", "wheel_state.rate_hz=100"]


def _truth_and_road(sc):
    blocks = list(simulate(sc, RandomStreams.from_seed(sc.seed).road, 1000))
    return np.vstack([b.state for b in blocks]), np.vstack([b.road for b in blocks])


def test_transition_is_the_recorders_truth():
    """y[k+1] = F y[k] + g e[k] along the recorder's own trajectory, e the road's innovation."""
    sc = load_scenario("rough-road", seed=5, duration=0.5)
    s, road = _truth_and_road(sc)
    model = AccelerometerModel(sc, 5.0)
    F, g = model.dense()
    m = model.road.size

    def y(i):
        out = np.zeros(model.n)
        out[S_IN_Y], out[4], out[DENSE:] = s[i], sc.speed, road[i - np.arange(m), 0]
        return out

    for i in range(m, len(s) - 1, 37):
        e = road[i + 1, 0] - model.road.rho * road[i, 0]
        np.testing.assert_allclose(y(i + 1), F @ y(i) + g * e, rtol=0, atol=1e-12 * np.abs(s).max())


def _read(path):
    """(truth (steps, 12), road (steps, 3), accel (steps, 2), frames [(step, ids, xy)]) of a log."""
    out = {T.TRUTH_STATE.topic: [], T.TRUTH_ROAD.topic: [], T.WHEEL_FRONT_ACCEL.topic: [], T.WHEEL_REAR_ACCEL.topic: []}
    frames = []
    classes = {T.TRUTH_STATE.topic: pb.TruthState, T.TRUTH_ROAD.topic: pb.RoadInput,
               T.WHEEL_FRONT_ACCEL.topic: pb.WheelAcceleration, T.WHEEL_REAR_ACCEL.topic: pb.WheelAcceleration}
    with open(path, "rb") as f:
        for _, channel, message in make_reader(f).iter_messages(log_time_order=False):
            step = message.publish_time // 1_000_000
            if channel.topic in out:
                msg = classes[channel.topic].FromString(message.data)
                out[channel.topic].append((step, [getattr(msg, d.name) for d in msg.DESCRIPTOR.fields]))
            elif channel.topic == T.CAMERA_LANDMARKS.topic:
                msg = pb.LandmarkFrame.FromString(message.data)
                frames.append((step, [o.id for o in msg.observations], np.array([[o.x, o.y] for o in msg.observations])))

    def table(topic):
        rows = sorted(out[topic], key=lambda r: r[0])
        return np.array([r[1] for r in rows])

    accel = np.column_stack((table(T.WHEEL_FRONT_ACCEL.topic)[:, 0], table(T.WHEEL_REAR_ACCEL.topic)[:, 0]))
    return table(T.TRUTH_STATE.topic), table(T.TRUTH_ROAD.topic), accel, sorted(frames, key=lambda f: f[0])


@pytest.fixture(scope="module")
def accel_logs(tmp_path_factory):
    """Six 1 s rough-road logs with accelerometers only."""
    directory = tmp_path_factory.mktemp("generating")
    logs = []
    for seed in range(21, 27):
        path = directory / f"rough-{seed}.mcap"
        record(load_scenario("rough-road", ["wheel_state.enabled=false"], seed=seed, duration=1.0), path, progress=False)
        logs.append(path)
    return logs


def test_delay_register_is_truth_road(accel_logs):
    """The register's rear input, built from /truth/road's front samples, is /truth/road's rear."""
    _, road, _, _ = _read(accel_logs[0])
    model = AccelerometerModel(load_scenario("rough-road", seed=21), 5.0)
    C = model.road.inputs
    m = model.road.size
    front = road[:, 0]
    rear = np.array([C[1] @ front[k - np.arange(m)] for k in range(m, len(front))])
    np.testing.assert_allclose(rear, road[m:, 1], rtol=0, atol=1e-15)
    assert np.abs(np.diff(front)).max() > 0 and np.abs(rear - front[m:]).max() > 1e-3  # a real delay


def test_structured_riccati_is_the_kalman_covariance():
    """A linear-Gaussian model is its own bound: the structured recursion equals a plain Kalman
    filter's covariance on dense matrices (run-in, accelerometers every step, camera information)."""
    sc = load_scenario("rough-road", COARSE, seed=3)
    model = AccelerometerModel(sc, 5.0)
    F, g = model.dense()
    Q = model.road.q * np.outer(g, g)
    P = model.start()
    for _ in range(round(sc.initial.run_in * sc.internal_rate_hz)):
        P = F @ P @ F.T + Q
    np.testing.assert_allclose(model.log_start(), P, rtol=1e-9, atol=1e-18)
    rng = np.random.default_rng(4)
    L = rng.normal(size=(5, 3)) * np.array([300.0, 3.0, 3000.0, 30.0, 1.0])[:, None]
    info = L @ L.T
    frame_every = model.frame_every
    steps = 120
    bound = model.riccati(steps, lambda k: info * (1 + k % 3))
    H_cam = np.zeros((3, model.n))
    expected = []
    for k in range(steps):
        if k:
            P = F @ P @ F.T + Q
        S = model.H @ P @ model.H.T + model.R
        P = P - P @ model.H.T @ np.linalg.solve(S, model.H @ P)
        if k % frame_every == 0:
            H_cam[:, :5] = L.T * np.sqrt(1 + k % 3)
            S = H_cam @ P @ H_cam.T + np.eye(3)
            P = P - P @ H_cam.T @ np.linalg.solve(S, H_cam @ P)
            expected.append(P[:5, :5])
    expected = np.array(expected)
    scale = np.sqrt(np.einsum("kii,kjj->kij", expected, expected))
    assert np.abs(bound - expected).max() / 1.0 < 1e-7 * scale.max()
    np.testing.assert_allclose(np.diagonal(bound, axis1=1, axis2=2), np.diagonal(expected, axis1=1, axis2=2), rtol=1e-6)


def _camera_update(x, P, z, ids, t, sc, landmarks, camera, r_xy, iterations=3):
    """Iterated EKF update of the camera (eq 28) on the first five components of x."""
    from ridelog.estimator.core.measurement import landmark_measurement

    if not len(ids):
        return x, P
    rows = landmarks[ids]
    r = np.tile(r_xy, len(ids))
    xi = x.copy()
    for _ in range(iterations):
        h, H5 = landmark_measurement(xi[:5], t, rows, camera)
        H = np.zeros((len(h), len(x)))
        H[:, :5] = H5
        S = H @ P @ H.T + np.diag(r)
        K = P @ H.T @ np.linalg.inv(S)
        xi = x + K @ (z.ravel() - h - H @ (x - xi))
    P = P - K @ H @ P
    return xi, 0.5 * (P + P.T)


@pytest.mark.slow
def test_kalman_filter_on_the_generating_model_reaches_the_bound(accel_logs):
    """On recorded accelerometer logs, the Kalman filter of the exact generating model (true v,
    the camera iterated at the estimate) has errors consistent with the bound: mean NEES of the
    body state near 4 (x_c, ẋ_c, θ, θ̇), RMSE / √bound near 1."""
    sc = load_scenario("rough-road", ["wheel_state.enabled=false"], seed=21, duration=1.0)
    model = AccelerometerModel(sc, 1e-4)
    F, _ = model.dense()
    P0 = model.log_start()
    landmarks, r_xy = scenario_landmarks(sc), camera_variance(sc)
    camera = scenario_camera(sc)
    index = {int(row[0]): i for i, row in enumerate(sc.landmarks.positions)}
    errors, covariances, truths = [], [], []
    for path in accel_logs:
        truth, _, accel, frames = _read(path)
        y = np.zeros(model.n)
        y[4] = sc.speed
        P = P0.copy()
        frame_of = {f[0]: f for f in frames}
        run_err, run_truth = [], []
        for k in range(sc.steps):
            if k:
                y = F @ y
                P = model.predict(P)
            K = P[:, model.H_cols] @ model.H[:, model.H_cols].T
            S = model.H[:, model.H_cols] @ K[model.H_cols] + model.R
            gain = K @ np.linalg.inv(S)
            y = y + gain @ (accel[k] - model.H @ y)
            P = model.accelerometer_update(P)
            if k in frame_of:
                _, ids, xy = frame_of[k]
                y, P = _camera_update(y, P, xy, [index[i] for i in ids], k * sc.dt, sc, landmarks, camera, r_xy)
                body = np.r_[truth[k, 4:8], sc.speed]
                run_err.append(y[:5] - body)
                run_truth.append(body)
                covariances.append(P[:4, :4])
        errors.append(run_err)
        truths.append(run_truth)
    errors = np.array(errors)  # (runs, frames, 5)
    truths = np.array(truths)
    steps = np.arange(0, sc.steps, model.frame_every)
    bound = generating_bound([sc], "accelerometer", steps * sc.dt, truths, 1e-4)
    half = len(steps) // 2
    ratio = np.sqrt((errors[:, half:, :4] ** 2).mean(axis=(0, 1))) / bound.sd[half:, :4].mean(axis=0)
    assert np.all(ratio > 0.6) and np.all(ratio < 1.5), ratio
    e = errors[:, :, :4].reshape(-1, 4)
    nees = np.einsum("ki,kij,kj->k", e, np.linalg.inv(np.array(covariances)), e)
    assert 2.8 < nees.mean() < 5.5, nees.mean()


def _wheel_state_runs(sc, seeds, every_frame):
    """Truth, the recorder's noisy wheel states and camera frames, for each seed."""
    landmarks, camera = scenario_landmarks(sc), scenario_camera(sc)
    c = np.array(sc.wheel_state.variance_ratio)
    for seed in seeds:
        run = load_scenario("rough-road", seed=seed)
        truth = truth_of(run)
        streams = RandomStreams.from_seed(seed)
        noisy = noisy_wheel_states(truth[:, :4], c, streams.wheel_state)
        frames = {}
        for k in range(0, run.steps, every_frame):
            pose = BodyPose(truth[k, 4], truth[k, 6], run.speed * k * run.dt)
            tracking = Tracking(run.camera.tracking_sigma_px, run.camera.quantize)
            seen, X, Y = camera_observations(landmarks, pose, camera.geometry, run.vehicle.h, tracking, streams.camera)
            frames[k] = (np.flatnonzero(seen), np.column_stack((X, Y))[seen])
        yield truth, noisy, frames


@pytest.mark.slow
def test_wheel_state_bound_is_reached_by_the_optimal_linear_filter():
    """The best linear bound against a Monte Carlo of the Kalman filter it is the covariance of:
    state (x, ε[k]), input errors of variance c·|x_w| from the truth, the camera iterated at the
    estimate. Its covariance is the bound (linearised at the truth), and its errors are consistent
    with it (NEES of x_c, ẋ_c, θ, θ̇ near 4; the errors are slow, so 20 runs have few degrees of freedom)."""
    sc = load_scenario("rough-road")
    seeds = list(range(31, 51))
    A, B = HalfCarModel(sc.vehicle).body_matrices
    Phi, G0, G1 = foh_discretize(A, B, sc.dt)
    F = np.zeros((9, 9))
    F[:5, :5], F[:5, 5:] = Phi, -G0
    Gn = np.vstack((-G1, np.eye(4)))
    c = np.array(sc.wheel_state.variance_ratio)
    every = sc.internal_rate_hz // sc.camera.rate_hz
    P_body = body_prior(sc, 1e-4)
    landmarks, r_xy, camera = scenario_landmarks(sc), camera_variance(sc), scenario_camera(sc)
    errors, covariances, x_w, truths = [], [], [], []
    steps = np.arange(0, sc.steps, every)
    for truth, noisy, frames in _wheel_state_runs(sc, seeds, every):
        D = c * np.abs(truth[:, :4])
        y = np.zeros(9)
        y[4] = sc.speed  # the prior mean: the body at its zero mean, v known
        P = np.zeros((9, 9))
        P[:5, :5], P[5:, 5:] = P_body, np.diag(D[0])
        run_err, run_cov = [], []
        for k in range(sc.steps):
            if k:
                y = F @ y
                y[:5] += G0 @ noisy[k - 1] + G1 @ noisy[k]
                P = F @ P @ F.T + (Gn * D[k]) @ Gn.T
            if k in frames:
                ids, xy = frames[k]
                y, P = _camera_update(y, P, xy, ids, k * sc.dt, sc, landmarks, camera, r_xy)
                run_err.append(y[:5] - np.r_[truth[k, 4:8], sc.speed])
                run_cov.append(P[:5, :5])
        errors.append(run_err)
        covariances.append(run_cov)
        x_w.append(truth[:, :4])
        truths.append(np.column_stack((truth[steps, 4:8], np.full(len(steps), sc.speed))))
    errors, covariances = np.array(errors), np.array(covariances)
    bound = wheel_state_bound(sc, np.array(x_w), np.array(truths), steps, P_body)
    half = len(steps) // 2
    sd = np.sqrt(np.diagonal(bound, axis1=1, axis2=2))[half:, :4]
    filter_sd = np.sqrt(np.diagonal(covariances.mean(axis=0), axis1=1, axis2=2))[half:, :4]
    np.testing.assert_allclose(filter_sd, sd, rtol=0.05)
    e = errors[:, 2:, :4]
    nees = np.einsum("rki,rkij,rkj->rk", e, np.linalg.inv(covariances[:, 2:, :4, :4]), e)
    assert 3.0 < nees.mean() < 5.5, nees.mean()
    ratio = np.sqrt((errors[:, half:, :4] ** 2).mean(axis=(0, 1))) / sd.mean(axis=0)
    assert np.all(ratio > 0.7) and np.all(ratio < 1.5), ratio


@pytest.mark.slow
def test_bound_is_below_the_kinetic_filters_rmse_and_reported(tmp_path):
    """A bound must bound: on the rough road with accelerometers only, the kinetic filter's steady
    RMSE is above the generating model's √PCRLB on every state; the report labels both bounds, and
    a ratio below 0.9 is flagged as a modelling error."""
    import dataclasses

    from ridelog.paths import DATA_DIR
    from ridelog.studies import StudyOptions, montecarlo_study
    from ridelog.studies.montecarlo import format_summary, write_report

    result = montecarlo_study("rough-road", 2, ("kinetic", "direct"),
                              options=StudyOptions(settings=DATA_DIR / "estimators" / "accelerometer.toml", seed=4),
                              overrides=("duration=1.5", "wheel_state.enabled=false"))
    assert result.bound_kind == "PCRLB" and set(result.ratios["estimator"]) == {"kinetic"}  # direct: no camera
    steady = result.steady_ratios()
    assert (steady.loc["kinetic", ["x_c", "x_c_dot", "theta", "theta_dot", "v"]] > 1.0).all(), steady
    text = format_summary(result)
    assert "RMSE / √bound (generating model: PCRLB)" in text and "filter-model PCRLB" in text
    assert "below the bound" not in text.replace("below the bound\n", "")
    ratios = result.ratios.copy()
    ratios.loc[ratios["estimator"] == "kinetic", "ratio_x_c"] *= 0.5 / steady.loc["kinetic", "x_c"]
    low = dataclasses.replace(result, ratios=ratios)
    assert "kinetic: x_c 0.5 < 0.9: below the bound — a modelling error, not a result" in format_summary(low)
    kinked = dataclasses.replace(low, no_bound={"x_c": "no bound for x_c: a kink"})
    assert "kinetic: x_c 0.5 < 0.9: no bound for x_c: a kink (not a modelling error)" in format_summary(kinked)
    assert "x_c" not in kinked.steady_ratios().loc["kinetic", "below the bound"]
    report = write_report(low, tmp_path).read_text(encoding="utf-8")
    assert "x_c 0.5 < 0.9: below the bound" in report and (tmp_path / "filter_pcrlb_ratio.png").stat().st_size > 0


def test_bound_of_a_recorded_log(accel_logs):
    """From the scenario a log carries: the same bound as from the scenario itself."""
    sc = load_scenario("rough-road", ["wheel_state.enabled=false"], seed=21, duration=1.0)
    from_log = bound_of_log(accel_logs[0])
    truth = truth_of(sc)
    steps = np.arange(0, sc.steps, sc.internal_rate_hz // sc.camera.rate_hz)
    body = np.column_stack((truth[steps, 4:8], np.full(len(steps), sc.speed)))
    direct = generating_bound([sc], "accelerometer", steps * sc.dt, body[None], 5.0)
    np.testing.assert_array_equal(from_log.sd, direct.sd)
    assert from_log.kind == "PCRLB" and np.all(np.diff(from_log.sd[:, 4]) <= 1e-12)  # v only learns


def _wheel_state_case(overrides, seeds):
    """Runs of a wheel-state scenario: the truth's wheel motion at every step, the body at the frames."""
    scenarios = [load_scenario("rough-road", overrides, seed=seed) for seed in seeds]
    sc = scenarios[0]
    steps = np.arange(0, sc.steps, sc.internal_rate_hz // sc.camera.rate_hz)
    truths = [truth_of(s) for s in scenarios]
    x_w = np.stack([t[:, :4] for t in truths])
    body = np.stack([np.column_stack((t[steps, 4:8], np.full(len(steps), sc.speed))) for t in truths])
    return sc, x_w, body, steps


def test_parameter_bound_with_a_vanishing_prior_is_the_wheel_state_bound():
    """`wheel_state_parameter_bound` with σ_p → 0: its causal body block is `wheel_state_bound`'s
    (the same model stepped per sample there, per frame interval through `pcrlb_with_parameters`
    here); with σ_p = 0.5 it is above it at every frame, and the whole-log bound below the causal one."""
    sc, x_w, body, steps = _wheel_state_case(["duration=0.8"], [3, 4])
    P0 = body_prior(sc, 0.5)
    known = wheel_state_bound(sc, x_w, body, steps, P0)
    tiny = wheel_state_parameter_bound(sc, x_w, body, steps, P0, ("W_A", "M_B", "I_yy"), 1e-9)
    np.testing.assert_allclose(np.einsum("kii->ki", tiny.x), np.einsum("kii->ki", known), rtol=1e-6, atol=1e-18)
    np.testing.assert_allclose(tiny.x, known, rtol=1e-5, atol=1e-6 * np.abs(known).max())
    wide = wheel_state_parameter_bound(sc, x_w, body, steps, P0, ("W_A", "M_B", "I_yy"), 0.5)
    for k in range(1, len(steps)):
        assert np.linalg.eigvalsh(wide.x[k] - known[k]).min() > -1e-9 * np.abs(known[k]).max()
        assert np.linalg.eigvalsh(wide.x[k] - wide.smoothed_x[k]).min() > -1e-9 * np.abs(wide.x[k]).max()
    assert (np.diag(wide.smoothed_p[0]) < 0.5**2).all()


def test_whole_log_parameter_bound_is_the_joint_gaussian_posterior():
    """The whole-log bound against a brute-force posterior: every sample's state (x, ε) and p stacked,
    their joint prior covariance built by stepping the model sample by sample (the body's FOH step,
    the error carried, p entering through each frame interval's ∂x/∂p at the interval's last sample),
    conditioned on every frame's camera information at once (covariance form, no smoother)."""
    from ridelog.studies.bounds.common import camera_information
    from ridelog.studies.bounds.pcrlb import ParameterSensitivity

    sc, x_w, body, steps = _wheel_state_case(COARSE + ["duration=0.4"], [6])
    names, sigma_p = ("W_A", "M_B"), 0.5
    P0 = body_prior(sc, 0.5)
    b = wheel_state_parameter_bound(sc, x_w, body, steps, P0, names, sigma_p)
    A, B = HalfCarModel(sc.vehicle).body_matrices
    Phi, G0, G1 = foh_discretize(A, B, sc.dt)
    F = np.zeros((9, 9))
    F[:5, :5], F[:5, 5:] = Phi, -G0
    Gn = np.vstack((-G1, np.eye(4)))
    D = np.array(sc.wheel_state.variance_ratio) * np.abs(x_w[0])
    sens = ParameterSensitivity(sc.vehicle, names, sc.dt)
    m, n_steps = len(names), steps[-1] + 1
    # sources: y0 (9), e_1 … e_N (4 each), p (m); the states as linear maps of the sources
    n_src = 9 + 4 * (n_steps - 1) + m
    cov_src = np.zeros((n_src, n_src))
    cov_src[:9, :9] = np.block([[P0, np.zeros((5, 4))], [np.zeros((4, 5)), np.diag(D[0])]])
    for j in range(1, n_steps):
        cov_src[9 + 4 * (j - 1) : 9 + 4 * j, 9 + 4 * (j - 1) : 9 + 4 * j] = np.diag(D[j])
    cov_src[-m:, -m:] = np.eye(m) * sigma_p**2
    M = np.zeros((9, n_src))
    M[:, :9] = np.eye(9)
    frame_maps = {0: M.copy()}
    for j in range(1, n_steps):
        M = F @ M
        M[:, 9 + 4 * (j - 1) : 9 + 4 * j] += Gn
        if j in steps:
            k = int(np.flatnonzero(steps == j)[0])
            M[:5, -m:] += sens.interval(body[0, k - 1], x_w[0][steps[k - 1] : j + 1])
            frame_maps[j] = M.copy()
    landmarks, r_xy, camera = scenario_landmarks(sc), camera_variance(sc), scenario_camera(sc)
    H_rows = []
    for k, s in enumerate(steps):
        info = camera_information(body[0, k][None], s * sc.dt, landmarks, camera, r_xy)
        w, V = np.linalg.eigh(info)
        keep = w > w.max() * 1e-15
        H_rows.append((V[:, keep] * np.sqrt(w[keep])).T @ frame_maps[s][:5])
    H = np.vstack(H_rows)
    S = H @ cov_src @ H.T + np.eye(len(H))
    for k, s in enumerate(steps):
        Mk = frame_maps[s][:5]
        prior_k = Mk @ cov_src @ Mk.T
        cross = Mk @ cov_src @ H.T
        post = prior_k - cross @ np.linalg.solve(S, cross.T)
        np.testing.assert_allclose(b.smoothed_x[k], post, rtol=1e-6, atol=1e-7 * np.abs(post).max())
    Mp = np.zeros((m, n_src))
    Mp[:, -m:] = np.eye(m)
    cross = Mp @ cov_src @ H.T
    np.testing.assert_allclose(b.smoothed_p[0], Mp @ cov_src @ Mp.T - cross @ np.linalg.solve(S, cross.T), rtol=1e-6)

"""kinetic-full: the whole model against the half-car's own matrices and finite differences, the road
prior against the recorder's road, the delay against /truth/road, the filter against a plain Kalman
filter, and NEES on a matched model."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
from filterpy.kalman import KalmanFilter
from scipy.signal import welch
from scipy.stats import chi2

from ridelog.estimator.base import CameraModel, LandmarkMap, Observation
from ridelog.estimator.config import load_settings
from ridelog.estimator.core.kernels import camera_measurement
from ridelog.estimator.full.config import KineticFullConfig
from ridelog.estimator.full.kinetic_full import REPORTED, KineticFull
from ridelog.estimator.road.delay import PadeDelay, pade_coefficients
from ridelog.estimator.road.prior import RoadPrior
from ridelog.paths import ESTIMATOR_DIR
from ridelog.recorder.roads import MarkovRoadGenerator, iso8608_markov_parameters
from ridelog.vehicle.camera import CameraGeometry
from ridelog.vehicle.discretize import foh_discretize
from ridelog.vehicle.halfcar import HalfCarModel
from ridelog.vehicle.parameters import VehicleParameters

V = 13.45
DT = 1e-3
CORE_STATES = 13  # estimator.full.register.CORE


@pytest.fixture(scope="module")
def model():
    return KineticFullConfig().model()


def test_body_block_reduces_to_the_papers_A_and_B(model):
    """With the wheel motion known, the x_c and θ rows are eq (21) with A, B of (23)-(24)."""
    for params in (VehicleParameters(), VehicleParameters().scaled(W_A=0.7, M_B=1.3, I_yy=0.6)):
        m = dataclasses.replace(model, vehicle=params)
        A = m.A(V)
        A_body, B_body = HalfCarModel(params).body_matrices
        body, wheels = [4, 5, 6, 7], [0, 1, 2, 3]
        np.testing.assert_allclose(A[np.ix_(body, body)], A_body[:4, :4], rtol=1e-14, atol=1e-12)
        np.testing.assert_allclose(A[np.ix_(body, wheels)], B_body[:4, :], rtol=1e-14, atol=1e-12)
        A8, B8 = HalfCarModel(params).full_state_space
        np.testing.assert_allclose(A[:8, :8], A8, rtol=1e-14, atol=1e-12)
        np.testing.assert_allclose(A[:8, :] @ np.eye(m.layout.size)[:, [11]], B8[:, [0]] + 0.0 * A[:8, [11]],
                                   rtol=1e-14, atol=1e-12)  # the front road enters as B8's first column (no feed-through)


def test_the_state_indices_name_the_states_of_both_layouts():
    """`estimator.full.indices`, the one place the indices are written (the models', the filter's and the compiled
    kernels', which keep them as constants), names the same states in the Padé layout and the register's."""
    from ridelog.estimator.full import indices as ix
    from ridelog.estimator.full.model import StateLayout
    from ridelog.estimator.full.register import RegisterLayout
    from ridelog.vehicle.halfcar import BODY_STATE, FULL_STATE, WHEEL_INPUT

    for names in (StateLayout(8, True).names, StateLayout(0).names, RegisterLayout(4).names):
        assert names[ix.HALFCAR] == FULL_STATE
        assert tuple(names[i] for i in ix.WHEEL) == WHEEL_INPUT and tuple(names[i] for i in ix.BODY) == BODY_STATE
        assert tuple(names[i] for i in ix.VELOCITIES) == ("x1_dot", "x2_dot", "x_c_dot", "theta_dot")
        assert tuple(names[i] for i in ix.WHEEL_ACCELERATIONS) == ("x1_dot", "x2_dot")  # the rows of ẍ1, ẍ2
        assert tuple(names[i] for i in (ix.V, ix.BIAS_FRONT, ix.BIAS_REAR, ix.ROAD_FRONT)) == (
            "v", "bias_front", "bias_rear", "road_front")
    register = RegisterLayout(4).names
    assert register[ix.BRIDGE] == "road_rear_bridge" and register[ix.CORE] == "knot_0" and ix.CORE == CORE_STATES
    assert StateLayout(8, True).names[StateLayout(8, True).road_rear] == "road_rear_residual"


def test_accelerometer_rows_are_eq17_plus_bias(model):
    rng = np.random.default_rng(1)
    hc, lay = HalfCarModel(VehicleParameters()), model.layout
    for _ in range(5):
        x = rng.normal(size=lay.size)
        x0 = model.road_rows @ x
        qdd = hc.accelerations(x[[0, 2, 4, 6]], x[[1, 3, 5, 7]], x0)
        np.testing.assert_allclose(model.accelerometer_rows @ x, qdd[:2] + x[lay.bias], rtol=1e-12)


def test_velocity_jacobian_against_finite_differences(model):
    rng = np.random.default_rng(2)
    x = rng.normal(size=model.layout.size)
    h = 1e-4
    numeric = (model.A(V + h) @ x - model.A(V - h) @ x) / (2 * h)
    np.testing.assert_allclose(model.velocity_jacobian(x), numeric, rtol=1e-8, atol=1e-10)
    np.testing.assert_allclose((model.Qc(V + h) - model.Qc(V - h)) / (2 * h), model.Qc(1.0) - model.Qc(0.0), atol=1e-12)


def test_discrete_road_is_the_recorders_ar1_and_the_stationary_law_is_invariant(model):
    lay = model.layout
    Phi, Qd = model.discretize(V, DT)
    gen = MarkovRoadGenerator(0.012, 0.4, V * DT, np.random.default_rng(0))
    assert Phi[lay.road_front, lay.road_front] == pytest.approx(gen.rho, rel=1e-12)
    assert math.sqrt(Qd[lay.road_front, lay.road_front]) == pytest.approx(gen.innovation_sigma, rel=1e-9)
    P = model.stationary_covariance(V)
    keep = np.r_[0:8, lay.road_front:lay.size]
    Qd_road = Qd.copy()
    Qd_road[[1, 3, 5, 7], [1, 3, 5, 7]] = 0.0
    # driven by the road alone, the stationary law is left unchanged by one step (up to the tiny halfcar noise)
    model_road = dataclasses.replace(model, noise=dataclasses.replace(model.noise, halfcar=(0.0,) * 4))
    Phi, Qd = model_road.discretize(V, DT)
    np.testing.assert_allclose((Phi @ P @ Phi.T + Qd)[np.ix_(keep, keep)], P[np.ix_(keep, keep)], rtol=1e-6, atol=1e-12)


def test_road_prior_spectrum_matches_the_recorders_road():
    """Welch's PSD of a long road from the recorder's generator against the prior's PSD (and the ISO class)."""
    for prior in (RoadPrior(0.012, 0.4), RoadPrior.iso8608("C", 0.011)):
        ds = 0.05
        road = MarkovRoadGenerator(prior.sigma, prior.a, ds, np.random.default_rng(5)).next(2_000_000)
        n, G = welch(road, fs=1.0 / ds, nperseg=1 << 14)
        band = (n > 0.05) & (n < 2.0)
        ratio = G[band] / prior.spatial_psd(n[band])
        assert abs(np.median(ratio) - 1.0) < 0.08
        f = n[band] * V
        np.testing.assert_allclose(prior.temporal_psd(f, V) * V, prior.spatial_psd(n[band]), rtol=1e-12)
    assert RoadPrior.iso8608("E", 0.011) == RoadPrior(*iso8608_markov_parameters("E", 0.011))


def test_pade_realisation_is_the_rational_function():
    w = np.array([0.1, 0.5, 1.0, 3.0])
    previous = np.inf
    for order in (2, 4, 6, 8, 10):
        for proper in (True, False):
            d = PadeDelay(order, proper)
            num, den = pade_coefficients(d.numerator_order, order)
            s = 1j * w
            rational = np.polyval(num[::-1], s) / np.polyval(den[::-1], s)
            np.testing.assert_allclose(d.response(w, 1.0), rational, rtol=1e-6, atol=1e-9)
            assert np.all(np.linalg.eigvals(d.unit_realisation[0]).real < 0)
        err = abs(PadeDelay(order).response(np.array([3.0]), 1.0)[0] - np.exp(-3j))
        assert err < previous or err < 1e-6  # better with the order, to the realisation's rounding
        previous = err


@pytest.fixture(scope="module")
def rough_log(tmp_path_factory):
    from ridelog.recorder.recorder import record
    from ridelog.recorder.scenario import load_scenario

    path = tmp_path_factory.mktemp("kf") / "rough.mcap"
    record(load_scenario("rough-road", seed=11), path, progress=False)
    import sys
    from pathlib import Path

    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "scripts"))
    from kinetic_full_replay import read_log

    return read_log(path)


def test_delay_against_truth_road(rough_log):
    """The Padé delay of /truth/road's front input predicts its rear input: error within the spectral
    estimate (the residual the model carries), exact at low frequency."""
    road = rough_log.road
    x01, x02 = road[:, 0], road[:, 1]
    prior = RoadPrior(0.012, 0.4)
    rms = {}
    for order in (4, 8):
        d = PadeDelay(order)
        A, B, C, D = d.unit_realisation
        k = V / VehicleParameters().wheelbase
        Phi, G0, G1 = foh_discretize(A * k, (B * k)[:, None], DT)
        z = np.linalg.solve(-A, B) * x01[0]  # at rest on the first sample
        pred = np.empty_like(x01)
        for j in range(x01.size):
            if j:
                z = Phi @ z + G0[:, 0] * x01[j - 1] + G1[:, 0] * x01[j]
            pred[j] = C @ z + D * x01[j]
        err = (pred - x02)[500:]  # after the approximant's start-up
        rms[order] = np.sqrt(np.mean(err**2))
        # the residual model's variance q_r / (2 β) covers it
        beta = d.band_edge * k
        assert rms[order] < math.sqrt(d.residual_factor * prior.noise_density(V) / (2 * beta))
        # below 2 Hz the error is small against the road
        spec_e = welch(err, fs=1 / DT, nperseg=1024)
        spec_r = welch(x02[500:], fs=1 / DT, nperseg=1024)
        low = (spec_e[0] > 0) & (spec_e[0] < 2.0)
        assert np.all(spec_e[1][low] < 0.05 * spec_r[1][low])
    assert rms[8] < 0.85 * rms[4] < 0.85 * 0.012


def _camera():
    geometry = CameraGeometry(focal_length=0.18)
    return CameraModel(geometry=geometry, cg_height=2.0)


def _landmarks():
    return LandmarkMap(ids=(5, 6, 7, 8), positions=np.array([[-29.5, -31.5, 45.0], [-31.6, -16.8, 42.0],
                                                              [-32.5, 23.0, 46.0], [-23.95, 34.6, 43.25]]))


def _started(config=None):
    est = KineticFull(config or KineticFullConfig(initial_state=(0.0, 0.0, 0.0, 0.0, V)))
    est.start(_landmarks(), _camera(), 0.0)
    return est


def test_interval_tables_equal_the_sample_by_sample_filter():
    rng = np.random.default_rng(3)
    fast, slow = _started(), _started()
    t = 0.0
    for _ in range(3):
        times = t + DT * np.arange(1, 51)
        accel = rng.normal(scale=2.0, size=(50, 2))
        fast.propagate(times, accel)
        slow.propagate(times[:1], accel[:1])
        for j in range(1, 50):  # one sample a call: the generic path
            slow._predict(times[j] - slow.t)
            slow.t = times[j]
            slow._update_sample(accel[j])
        t = times[-1]
    np.testing.assert_allclose(fast.x, slow.x, rtol=1e-6, atol=1e-8)  # the information form of the combination: rounding ~1e-6
    np.testing.assert_allclose(fast.P, slow.P, rtol=1e-6, atol=1e-12)


def test_filter_equals_a_plain_kalman_filter():
    """Accelerometer samples then one camera frame (one iteration: the EKF), against filterpy's
    KalmanFilter on the whole state with the camera linearised at the prior."""
    cfg = KineticFullConfig(initial_state=(0.0, 0.0, 0.0, 0.0, V), max_iterations=1)
    est = _started(cfg)
    kf = KalmanFilter(dim_x=est.layout.size, dim_z=2)
    kf.x, kf.P = est.x.copy(), est.P.copy()
    Phi, Qd = est.discrete(DT)
    kf.F, kf.Q, kf.H = Phi, Qd, est.model.accelerometer_rows
    kf.R = np.eye(2) * est.model.accelerometer_variance(DT)
    rng = np.random.default_rng(4)
    times = DT * np.arange(1, 51)
    accel = rng.normal(scale=2.0, size=(50, 2))
    est.propagate(times, accel)
    for y in accel:
        kf.predict()
        kf.update(y)
    # the accelerometers pin the tyre deflections to micrometres: the two formulas round differently
    np.testing.assert_allclose(est.x, kf.x, rtol=1e-5, atol=1e-8)
    np.testing.assert_allclose(est.P, kf.P, rtol=1e-5, atol=1e-12)
    kf.x, kf.P = est.x.copy(), est.P.copy()  # the camera update from the same prior
    # a camera frame: z from a slightly different body state
    t = times[-1]
    body = est.layout.body
    rows = _landmarks().positions - np.array([2.0, 0.0, 0.0])
    g = _camera().geometry
    h, H = np.empty(8), np.empty((8, 5))
    true_body = est.x[body] + np.array([0.003, 0.0, 0.001, 0.0, 0.01])
    camera_measurement(true_body, t, rows, g.focal_length, g.d0, g.l, h, H)
    frame = Observation(t=t, ids=np.array([5, 6, 7, 8]), xy=h.reshape(-1, 2))
    report = est.update(frame)
    camera_measurement(kf.x[body].copy(), t, rows, g.focal_length, g.d0, g.l, h_prior := np.empty(8), H)
    H_full = H @ est.model.body_selection
    px, py = g.pixel_pitch
    R = np.diag(np.tile([(0.58 * px) ** 2, (0.58 * py) ** 2], 4))
    kf.update(frame.xy.reshape(-1) - h_prior + H_full @ kf.x, R=R, H=H_full)
    np.testing.assert_allclose(est.x, kf.x, rtol=1e-7, atol=1e-10)
    np.testing.assert_allclose(est.P, kf.P, rtol=1e-6, atol=1e-14)
    np.testing.assert_allclose(report.x, kf.x[body], rtol=1e-7, atol=1e-10)
    assert report.states["road_front"][0] == pytest.approx(kf.x[est.layout.road_front])


def test_nees_on_a_matched_model_is_inside_its_band():
    """Simulated from the filter's own discrete model (accelerometers only), the whole state's NEES
    averaged over the runs lies inside its 95 % χ² band."""
    runs, frames = 40, 8
    est0 = _started()
    n = est0.layout.size
    Phi, Qd = est0.discrete(DT)
    H, r = est0.model.accelerometer_rows, est0.model.accelerometer_variance(DT)
    rng = np.random.default_rng(6)
    w, V_ = np.linalg.eigh(Qd)
    L0, Lq = np.linalg.cholesky(est0.P), V_ * np.sqrt(np.maximum(w, 0.0))
    nees = np.zeros(frames)
    for _ in range(runs):
        est = _started()
        x = est.x + L0 @ rng.standard_normal(n)
        t = 0.0
        for k in range(frames):
            ys = np.empty((50, 2))
            for j in range(50):
                x = Phi @ x + Lq @ rng.standard_normal(n)
                ys[j] = H @ x + math.sqrt(r) * rng.standard_normal(2)
            times = t + DT * np.arange(1, 51)
            est.propagate(times, ys)
            t = times[-1]
            e = est.x - x
            nees[k] += e @ np.linalg.solve(est.P, e) / runs
    lo, hi = chi2.ppf(0.025, runs * n) / runs, chi2.ppf(0.975, runs * n) / runs
    assert np.mean((nees >= lo) & (nees <= hi)) >= 0.75, nees
    assert 0.8 * n < nees.mean() < 1.2 * n


def _assert_config_error(path, text: str, expected: str) -> None:
    """The settings `text` written to `path` is refused in one line starting with the file and `expected`."""
    from ridelog.errors import ConfigError

    path.write_text(text)
    with pytest.raises(ConfigError) as info:
        load_settings(path)
    assert str(info.value).startswith(f"{path}: {expected}"), str(info.value)
    assert "\n" not in str(info.value)


def test_settings_files_load_and_reject_unknown_keys(tmp_path):
    """The `[kinetic_full]` tables of the accelerometer settings files, read with the others; bad
    values named by their dotted key, in one line."""

    rough, bump = (load_settings(ESTIMATOR_DIR / name).kinetic_full for name in ("accelerometer.toml", "bump-accelerometer.toml"))
    assert (rough.delay, rough.register_knot_samples, rough.road.a, bump.delay, bump.road.a) == ("register", 1, 0.4, "register", 10.0)
    assert (rough.register_speed_jacobian, rough.register_secant_width, bump.register_speed_jacobian) == (1.0, 3.0, 0.0)
    assert load_settings(ESTIMATOR_DIR / "default.toml").kinetic_full == KineticFullConfig()  # no table: the defaults
    bad = tmp_path / "bad.toml"
    for text, expected in (
        ("[kinetic_full]\ndelay_order = 0\n", "kinetic_full.delay_order: Input should be greater than or equal to 1 (got 0)"),
        ("[kinetic_full]\nroad = { kind = 'iso8608', iso_class = 'E' }\nunknown = 1\n", "kinetic_full.unknown: unknown key"),
        ("[kinetic_full]\ninitial_sigma = [0.1, 0.1, 0.0, 0.1, 0.1]\n", "kinetic_full: initial_sigma values must be > 0"),
        ("[kinetic_full.road]\nkind = 'iso8608'\niso_class = 'Z'\n", "kinetic_full.road.iso_class: "),
        ("[kinetic_full]\ndelay = 'register'\nregister_min_speed = 0.2\n", "kinetic_full: register_min_speed 0.2 m/s"),
    ):
        _assert_config_error(bad, text, expected)


def test_same_log_same_result(rough_log):
    import sys
    from pathlib import Path

    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "scripts"))
    from kinetic_full_replay import run_kinetic_full

    cfg = load_settings(ESTIMATOR_DIR / "accelerometer.toml").kinetic_full
    a, _ = run_kinetic_full(rough_log, cfg)
    b, _ = run_kinetic_full(rough_log, cfg)
    assert np.array_equal(a.err, b.err)
    steady = slice(len(a.t) // 2, None)
    rmse = np.sqrt(np.mean(a.err[steady] ** 2, axis=0))
    # one log: far better than the kinetic filter with accelerometer.toml (0.011 m, 0.024 m/s, 0.00078, 0.0145)
    assert np.all(rmse[:4] < np.array([0.006, 0.012, 0.0008, 0.009]))


def test_linear_road_hold_is_the_recorders_first_order_hold():
    """With the "linear" hold the half-car is stepped as the recorder steps it: Φ8 s + Γ0 x0[k] + Γ1 x0[k+1],
    the road samples AR(1); the diffusion hold differs (its road moves between the samples)."""
    cfg = KineticFullConfig(delay="none", process_noise=(0.0,) * 4, speed_noise=0.0, bias_drift=0.0)
    model = cfg.model()
    lay = model.layout
    Phi, Qd = model.discretize(V, DT)
    A8, B8 = model.halfcar.full_state_space
    Phi8, G0, G1 = foh_discretize(A8, B8, DT)
    w = model.road_states
    rho = np.exp(-0.4 * V * DT)
    np.testing.assert_allclose(Phi[lay.halfcar, lay.halfcar], Phi8, rtol=1e-10, atol=1e-14)
    np.testing.assert_allclose(Phi[lay.halfcar][:, w], G0 + G1 * rho, rtol=1e-10, atol=1e-14)
    q = 0.012**2 * (1.0 - rho**2)
    np.testing.assert_allclose(Qd[lay.halfcar, lay.halfcar], q * G1 @ G1.T, rtol=1e-10, atol=1e-18)
    np.testing.assert_allclose(Qd[np.ix_(w, w)], q * np.eye(2), rtol=1e-10)
    diffusion = dataclasses.replace(model, road_hold="diffusion")
    assert not np.allclose(diffusion.discretize(V, DT)[1][lay.halfcar, lay.halfcar], Qd[lay.halfcar, lay.halfcar], rtol=0.1)


def test_high_passed_residual():
    """`delay_residual_highpass` γ/β adds the residual's low-pass s as the last state and the rear road
    takes r − s: the residual's variance falls to β/(β + γ) of the OU's (its PSD by ω²/(ω² + γ²)),
    the rest of the model unchanged; 0 (the default) is the plain OU residual."""
    base = KineticFullConfig(road_hold="diffusion").model()
    hp = KineticFullConfig(road_hold="diffusion", delay_residual_highpass=0.5).model()
    lay0, lay = base.layout, hp.layout
    assert lay.size == lay0.size + 1 and lay.names[-1] == "road_rear_residual_lowpass"
    assert lay.names[:-1] == lay0.names
    np.testing.assert_allclose(hp.road_rows[:, :-1], base.road_rows)
    assert hp.road_rows[1, -1] == -1.0
    np.testing.assert_allclose(hp.A(V)[:-1, :-1], base.A(V))
    beta = -base.A(V)[lay0.road_rear, lay0.road_rear]
    P0, P = base.stationary_covariance(V), hp.stationary_covariance(V)
    r, s = lay.road_rear, lay.residual_low
    var0 = P0[r, r]
    var = P[r, r] - 2.0 * P[r, s] + P[s, s]
    assert var == pytest.approx(var0 * beta / (beta + 0.5 * beta), rel=1e-8)
    linear = KineticFullConfig(delay_residual_highpass=0.5).model()
    Phi, Qd = linear.discretize(V, DT)
    assert Phi.shape == (lay.size, lay.size) and np.all(np.linalg.eigvalsh(Qd) > -1e-15)


# -- the wheel states (/wheel/state) as measurements --------------------------------------------


def _wheel_samples(est, rng, steps=50):
    """Accelerometer and wheel-state samples of the filter's own model (steps, 6) from a state drawn
    from its prior: the wheel states with the paper's uniform errors, Var = c |x|."""
    Phi, Qd = est.discrete(DT)
    x = est.x + np.linalg.cholesky(est.P + 1e-18 * np.eye(est.layout.size)) @ rng.standard_normal(est.layout.size)
    c = np.array(est.config.wheel_state_variance_ratio)
    out = np.empty((steps, 6))
    for j in range(steps):
        x = Phi @ x
        out[j, :2] = est.model.accelerometer_rows @ x + math.sqrt(est.model.accelerometer_variance(DT)) * rng.standard_normal(2)
        x_w = x[:4]
        out[j, 2:] = x_w + np.sqrt(3.0 * c * np.abs(x_w)) * rng.uniform(-1.0, 1.0, 4)
    return out


def test_wheel_state_settings():
    """Off by default with the paper's c; c ≤ 0 rejected; the shipped wheel-state files turn it on."""
    cfg = KineticFullConfig()
    assert cfg.wheel_state is False and cfg.wheel_state_variance_ratio == (1e-5, 1e-4, 1e-5, 1e-4)
    assert KineticFull(cfg).wheel_states is False
    for name in ("kinetic-full-wheel-state.toml", "bump-kinetic-full-wheel-state.toml"):
        settings = load_settings(ESTIMATOR_DIR / name)
        assert settings.kinetic_full.wheel_state and KineticFull(settings.kinetic_full).wheel_states
        assert settings.wheel_motion.source == "wheel-state"
    for name in ("accelerometer.toml", "bump-accelerometer.toml"):
        assert not load_settings(ESTIMATOR_DIR / name).kinetic_full.wheel_state
    with pytest.raises(ValueError, match="wheel_state_variance_ratio values must be > 0"):
        KineticFullConfig(wheel_state_variance_ratio=(1e-5, 0.0, 1e-5, 1e-4))


def test_wheel_state_settings_file_errors(tmp_path):

    bad = tmp_path / "bad.toml"
    for text, expected in (
        ("[kinetic_full]\nwheel_state_variance_ratio = [1e-5, -1e-4, 1e-5, 1e-4]\n",
         "kinetic_full: wheel_state_variance_ratio values must be > 0"),
        ("[kinetic_full]\nwheel_state_variance_ratio = [1e-5, 1e-4, 1e-5]\n", "kinetic_full.wheel_state_variance_ratio"),
        ("[kinetic_full]\nwheel_state = 'yes'\n", "kinetic_full.wheel_state"),
    ):
        _assert_config_error(bad, text, expected)


def test_wheel_state_update_equals_a_plain_kalman_filter():
    """Accelerometers and wheel states in one sample update, through the compiled sample filter, against
    filterpy's KalmanFilter on the whole state: H the accelerometer rows of eq (17) and the selection of
    (x1, ẋ1, x2, ẋ2), R = diag(N²/Δt, N²/Δt, c max(|y|, 3c)) written out here, a missing value (NaN)
    leaving its row out; and the variance at a run's wheel states evaluated from the measured values."""
    cfg = KineticFullConfig(initial_state=(0.0, 0.0, 0.0, 0.0, V), wheel_state=True)
    est = _started(cfg)
    n = est.layout.size
    kf = KalmanFilter(dim_x=n, dim_z=6)
    kf.x, kf.P = est.x.copy(), est.P.copy()
    kf.F, kf.Q = est.discrete(DT)
    H = np.zeros((6, n))
    H[:2] = est.model.accelerometer_rows
    H[2:, :4] = np.eye(4)
    c = np.array([1e-5, 1e-4, 1e-5, 1e-4])
    rng = np.random.default_rng(11)
    t = 0.0
    for k in range(3):
        y = _wheel_samples(est, rng)
        if k == 1:
            y[10, 3] = np.nan  # one wheel-state value missing
            y[20, 2:] = np.nan  # a row without wheel states
            y[30, 0] = np.nan  # a front accelerometer sample missing
        times = t + DT * np.arange(1, 51)
        est.propagate(times, y)
        t = times[-1]
        for row in y:
            kf.predict()
            ok = np.isfinite(row)
            r = np.concatenate((np.full(2, 0.002**2 / DT), c * np.maximum(np.abs(row[2:]), 3.0 * c)))
            kf.update(row[ok], R=np.diag(r[ok]), H=H[ok])
        np.testing.assert_allclose(est.x, kf.x, rtol=1e-6, atol=1e-9)
        np.testing.assert_allclose(est.P, kf.P, rtol=1e-5, atol=1e-13)
    # the wheel states are now known to the measurement's precision, far better than from the accelerometers
    off = _started(dataclasses.replace(cfg, wheel_state=False))
    off.propagate(DT * np.arange(1, 151), np.vstack([_wheel_samples(off, rng)[:, :2] for _ in range(3)]))
    assert np.all(np.sqrt(np.diag(est.P)[:4]) < 0.2 * np.sqrt(np.diag(off.P)[:4]))


def test_wheel_state_columns_ignored_when_off_and_all_missing_keeps_the_interval_path():
    """Off: the wheel-state columns are ignored (the same as the accelerometers alone); on, with every
    wheel state missing: the accelerometers' interval tables, the same result."""
    rng = np.random.default_rng(12)
    y = rng.normal(scale=2.0, size=(50, 6))
    times = DT * np.arange(1, 51)
    off, alone = _started(), _started()
    off.propagate(times, y)
    alone.propagate(times, y[:, :2])
    np.testing.assert_array_equal(off.x, alone.x)
    on = _started(KineticFullConfig(initial_state=(0.0, 0.0, 0.0, 0.0, V), wheel_state=True))
    y[:, 2:] = np.nan
    on.propagate(times, y)
    np.testing.assert_array_equal(on.x, alone.x)
    np.testing.assert_array_equal(on.P, alone.P)


def test_nees_with_wheel_states_on_a_matched_model():
    """Simulated from the filter's own discrete model with the paper's uniform wheel-state errors
    (Var = c |x|), the whole state's NEES averaged over the runs near its dimension."""
    runs, frames = 30, 6
    cfg = KineticFullConfig(initial_state=(0.0, 0.0, 0.0, 0.0, V), wheel_state=True)
    est0 = _started(cfg)
    n = est0.layout.size
    Phi, Qd = est0.discrete(DT)
    w, V_ = np.linalg.eigh(Qd)
    Lq = V_ * np.sqrt(np.maximum(w, 0.0))
    L0 = np.linalg.cholesky(est0.P + 1e-18 * np.eye(n))
    c = np.array(cfg.wheel_state_variance_ratio)
    H, r = est0.model.accelerometer_rows, est0.model.accelerometer_variance(DT)
    rng = np.random.default_rng(13)
    nees = np.zeros(frames)
    for _ in range(runs):
        est = _started(cfg)
        x = est.x + L0 @ rng.standard_normal(n)
        t = 0.0
        for k in range(frames):
            ys = np.empty((50, 6))
            for j in range(50):
                x = Phi @ x + Lq @ rng.standard_normal(n)
                ys[j, :2] = H @ x + math.sqrt(r) * rng.standard_normal(2)
                ys[j, 2:] = x[:4] + np.sqrt(3.0 * c * np.abs(x[:4])) * rng.uniform(-1.0, 1.0, 4)
            times = t + DT * np.arange(1, 51)
            est.propagate(times, ys)
            t = times[-1]
            e = est.x - x
            nees[k] += e @ np.linalg.solve(est.P, e) / runs
    assert 0.7 * n < nees.mean() < 1.3 * n, nees


# -- the knot register (delay = "register") ------------------------------------------------------------
def _register(m=1, v=V, min_speed=8.0, **kw):
    return KineticFullConfig(initial_state=(0.0, 0.0, 0.0, 0.0, v), delay="register", register_knot_samples=m,
                             register_min_speed=min_speed, **kw)


def test_register_with_every_sample_is_the_generating_model():
    """m = 1, the speed known: the transition, the road noise and the accelerometer rows are the generating
    model's (`studies.bounds.accelerometer.AccelerometerModel`: dense() and H), its states picked out of ours."""
    from ridelog.estimator.full.register import CORE
    from ridelog.recorder.scenario import load_scenario
    from ridelog.studies.bounds.accelerometer import BIAS_IN_Y, DENSE, S_IN_Y, V_IN_Y, AccelerometerModel

    sc = load_scenario("rough-road")
    gen = AccelerometerModel(sc, 1e-4)
    F_gen, g_gen = gen.dense()
    model = _register(1, sc.speed, process_noise=(0.0, 0.0, 0.0, 0.0), speed_noise=0.0, bias_drift=0.0).model()
    phases = model.phases(sc.speed, sc.dt, 0.0)
    K = model.knots(sc.dt)
    Phi, Q, H = phases.dense(0, K)
    M = np.zeros((gen.n, CORE + K))  # y = M x
    M[S_IN_Y, np.arange(8)] = 1.0
    M[V_IN_Y, 8] = 1.0
    M[list(BIAS_IN_Y), [9, 10]] = 1.0
    M[DENSE + np.arange(gen.road.size), CORE + np.arange(gen.road.size)] = 1.0
    assert gen.road.size <= K and phases.bridge_variance == 0.0
    rng = np.random.default_rng(11)
    for _ in range(4):
        x = rng.normal(size=CORE + K)
        x[11] = x[CORE]  # x01 is the newest sample g_0
        x[12] = 0.0  # no bridge at m = 1
        np.testing.assert_allclose(M @ Phi @ x, F_gen @ M @ x, rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(H @ x, gen.H @ M @ x, rtol=1e-12, atol=1e-10)
    np.testing.assert_allclose(M @ Q @ M.T, gen.road.q * np.outer(g_gen, g_gen), rtol=1e-12, atol=1e-20)


@pytest.mark.parametrize("m", [5, 10])
def test_register_knots_against_the_recorders_delay_line(m):
    """The interpolation between knots of a generated road against `DelayLine`: its error RMS is the bridge σ
    (the phase-averaged q (m² − 1)/(6 m)) within 15 %, and exact at m = 1."""
    from ridelog.estimator.full.register import interpolation
    from ridelog.recorder.roads import DelayLine

    model = _register(m).model()
    rho, q = model.road_sample_law(V, DT)
    sigma_b = math.sqrt(model.bridge_variance(V, DT, 0.0))
    D = model.delay_samples(V, DT)
    K = model.knots(DT)
    road = MarkovRoadGenerator(0.012, 0.4, V * DT, np.random.default_rng(5)).next(60_000)
    line = DelayLine(D)
    line.prime(road[:2000])
    rear = line.process(road[2000:])
    errors, exact = [], []
    for k in range(2000 + m * K, road.size, 7):
        p = k % m
        k0 = k - p
        state = np.r_[np.zeros(11), road[k], 0.0, road[k0 - m * np.arange(K)]]
        cols, w = interpolation(D, p, m, K)
        errors.append(w @ state[cols] - rear[k - 2000])
        cols1, w1 = interpolation(D, 0, 1, m * K)
        exact.append(w1 @ np.r_[np.zeros(11), road[k], 0.0, road[k - np.arange(m * K)]][cols1] - rear[k - 2000])
    rms = float(np.sqrt(np.mean(np.square(errors))))
    assert 0.85 * sigma_b < rms < 1.15 * sigma_b
    assert np.abs(exact).max() < 1e-15


def _dense_register_filter(est, phases, y, steps, x, P, phase):
    """The Kalman filter on the logical state with the dense (Φ_p, Q_p, H_p)."""
    K = est.layout.knots
    r = est.model.noise.accel_density**2 / DT
    m = phases.spacing
    for row, s in zip(y, steps):
        for _ in range(s):
            Phi, Q, _ = phases.dense(phase, K)
            x, P = Phi @ x, Phi @ P @ Phi.T + Q
            phase = (phase + 1) % m
        _, _, H = phases.dense(phase, K)
        ok = np.isfinite(row)
        if ok.any():
            Hk = H[ok]
            S = Hk @ P @ Hk.T + r * np.eye(ok.sum())
            G = np.linalg.solve(S, Hk @ P).T
            x = x + G @ (row[ok] - Hk @ x)
            P = P - G @ S @ G.T
            P = 0.5 * (P + P.T)
    return x, P, phase


def test_register_compiled_path_equals_a_dense_kalman_filter():
    """register_pass (the ring buffer, the core rows, the knots' structure) against the dense filter on the
    same periodic model: samples with a missing channel, a gap of three samples, an update at the state's time."""
    est = KineticFull(_register(3, min_speed=12.0, register_speed_scale=0.0))
    est.start(_landmarks(), _camera(), 0.0)
    order = est.logical_order()
    x, P, phase = est.x[order].copy(), est.P[np.ix_(order, order)].copy(), 0
    rng = np.random.default_rng(8)
    phases = est._register_phases()
    times = DT * np.r_[0, np.arange(1, 40), np.arange(43, 120)]
    y = rng.normal(scale=2.0, size=(times.size, 2))
    y[5, 0] = y[17, 1] = np.nan
    est.propagate(times[:60], y[:60])
    est.propagate(times[60:], y[60:])
    steps = np.diff(np.r_[0, np.rint(times / DT).astype(int)])
    x, P, phase = _dense_register_filter(est, phases, y, steps, x, P, phase)
    order = est.logical_order()
    assert est._phase == phase and est._head != 0
    np.testing.assert_allclose(est.x[order], x, rtol=1e-7, atol=1e-10)
    np.testing.assert_allclose(est.P[np.ix_(order, order)], P, rtol=1e-6, atol=1e-13)


def _dense_speed_ekf(phases, K, r, y, steps, x, P, phase):
    """The extended Kalman filter in v on the logical state with the dense (Φ_p, Q_p, H_p) and the delay's
    v columns (`PhaseSet.speed_columns`) at the estimate: F' = Φ + c e_vᵀ, x' = Φ x + c (v̂ − v_model), and
    each channel a scalar update linearised at the estimate after the one before."""
    v, m = 8, phases.spacing
    for row, s in zip(y, steps):
        for _ in range(s):
            Phi, Q, _ = phases.dense(phase, K)
            c, _ = phases.speed_columns(phase, x)
            Phi_v = Phi.copy()
            Phi_v[:CORE_STATES, v] += c
            x = Phi @ x
            x[:CORE_STATES] += c * (x[v] - phases.speed)
            P = Phi_v @ P @ Phi_v.T + Q
            phase = (phase + 1) % m
        _, _, H = phases.dense(phase, K)
        for i in np.flatnonzero(np.isfinite(row)):
            _, hv = phases.speed_columns(phase, x)
            h = H[i].copy()
            h[v] += hv[i]
            nu = row[i] - H[i] @ x - hv[i] * (x[v] - phases.speed)
            ph = P @ h
            sk = h @ ph + r
            x, P = x + ph * nu / sk, P - np.outer(ph, ph) / sk
            P = 0.5 * (P + P.T)
    return x, P, phase


@pytest.mark.parametrize("m", [1, 3])
def test_register_speed_jacobian_is_the_extended_kalman_filter_in_v(m):
    """With `register_speed_jacobian` register_pass equals a dense extended Kalman filter in v
    (`_dense_speed_ekf`): mean and covariance, over samples with a missing channel and a gap; the v column is
    not zero, and v̂ moves off its start, learnt from the delay alone. The δ term is what the secant leaves:
    q c(k) δ² below a sample's delay uncertainty (`secant_residual`)."""
    cfg = _register(m, V + 0.003, min_speed=12.0, register_speed_scale=1.0, register_speed_jacobian=1.0,
                    initial_sigma=(0.01, 0.1, 0.01, 0.1, 0.01))
    est = KineticFull(cfg)
    est.start(_landmarks(), _camera(), 0.0)
    phases = est._register_phases()
    model = est.model
    delta = model.delay_sigma(phases.speed, DT, est._speed_sigma())
    _, q = model.road_sample_law(phases.speed, DT)
    assert phases.carries_speed and 0.0 < delta < 1.0
    from ridelog.estimator.full.register import secant_residual

    residual = secant_residual(model.secant_width)
    assert phases.bridge_variance == pytest.approx(q * ((m * m - 1) / (6.0 * m) + residual * delta**2), rel=1e-12)
    order = est.logical_order()
    x, P, phase = est.x[order].copy(), est.P[np.ix_(order, order)].copy(), 0
    rng = np.random.default_rng(18)
    times = DT * np.r_[np.arange(1, 40), np.arange(43, 90)]
    y = rng.normal(scale=2.0, size=(times.size, 2))
    y[5, 0] = y[17, 1] = np.nan
    est.propagate(times[:50], y[:50])
    est.propagate(times[50:], y[50:])
    steps = np.diff(np.r_[0, np.rint(times / DT).astype(int)])
    x, P, phase = _dense_speed_ekf(phases, est.layout.knots, est.model.noise.accel_density**2 / DT, y, steps, x, P, phase)
    order = est.logical_order()
    assert est._phase == phase
    np.testing.assert_allclose(est.x[order], x, rtol=1e-7, atol=1e-10)
    np.testing.assert_allclose(est.P[np.ix_(order, order)], P, rtol=1e-6, atol=1e-13)
    assert np.abs(phases.dF_coef).max() > 0 and np.abs(phases.dH_coef).max() > 0
    assert abs(est.x[8] - (V + 0.003)) > 1e-6  # v moved by the accelerometers


@pytest.mark.parametrize("k", [1.0, 3.0])
def test_register_secant_residual_is_a_random_walks_deviation_from_its_chord(k):
    """The δ term where the phases carry ∂x02/∂v is the rear road's deviation from the secant over D ± k δ,
    simulated: a random walk of the model's step variance q, read by linear interpolation at D + u,
    u ~ N(0, δ²), against q c(k) δ for δ > 1 sample (`secant_residual`)."""
    model = _register(1, min_speed=10.0, register_speed_jacobian=40.0, register_secant_width=k).model()
    D = model.delay_samples(V, DT)
    delta = 16.0
    speed_sigma = delta * V / D
    h = model.secant_half_width(V, DT, speed_sigma)
    _, q = model.road_sample_law(V, DT)
    assert model.carries_speed(V, DT, speed_sigma) and h == pytest.approx(k * delta)
    rng = np.random.default_rng(31)
    n, half = 40_000, int(h + 5 * delta) + 2
    road = np.cumsum(rng.normal(0.0, math.sqrt(q), size=(n, 2 * half + 1)), axis=1)
    c = half + (D - math.floor(D))  # the delay's position in the walk, off the samples as D is

    def at(x):
        i = np.floor(x).astype(int)
        f = x - i
        rows = np.arange(n)
        return (1.0 - f) * road[rows, i] + f * road[rows, i + 1]

    u = np.clip(rng.normal(0.0, delta, size=n), -(half - 2), half - 2)
    slope = (at(np.full(n, c + h)) - at(np.full(n, c - h))) / (2.0 * h)
    residual = at(c + u) - at(np.full(n, c)) - slope * u
    assert np.mean(residual**2) == pytest.approx(model.bridge_variance(V, DT, speed_sigma), rel=0.05)


def test_register_speed_jacobian_rows_are_the_rows_derivative_in_v():
    """The phases' v columns against central differences of the phases' rows in the delay's speed, D = L/(v Δt)
    (the road's ρ = e^(−a v Δt) held: the Jacobian carries the delay alone), on a random logical state, off a
    kink (the interpolation's weights are linear in D inside a segment)."""
    from unittest import mock

    from ridelog.estimator.full.register import RegisterModel

    model = _register(2, min_speed=12.0, register_speed_jacobian=1.0).model()
    v, h = 13.3, 1e-6
    ph = model.phases(v, DT, 1e-4)
    delay = RegisterModel.delay_samples

    def at(speed):
        with mock.patch.object(RegisterModel, "delay_samples", lambda self, _, dt: delay(self, speed, dt)):
            return model.phases(v, DT, 1e-4)

    up, down = at(v + h), at(v - h)
    K = model.knots(DT)
    D, reach = model.delay_samples(v, DT), (K - 2) * 2
    assert model.secant_half_width(v, DT, 1e-4) == pytest.approx(3.0 * D * 1e-4 / v, rel=1e-12)  # k δ, k = 3
    assert model.secant_half_width(v, DT, 3.0) == pytest.approx(reach - D, rel=1e-12)  # within the register's reach
    x = np.random.default_rng(3).normal(size=CORE_STATES + K)
    for p in range(2):
        c, hv = ph.speed_columns(p, x)
        Fu, _, Hu = up.dense(p, K)
        Fd, _, Hd = down.dense(p, K)
        np.testing.assert_allclose(c, ((Fu - Fd) @ x)[:CORE_STATES] / (2 * h), rtol=1e-5, atol=1e-9)
        np.testing.assert_allclose(hv, (Hu - Hd) @ x / (2 * h), rtol=1e-5, atol=1e-9)
        assert np.abs(hv).max() > 0


def test_register_report_is_the_quadratic_form_on_the_whole_state():
    """The reported σ of the register path (the rows' variances on the columns they read) are diag(R P Rᵀ)
    of the whole state, the rear road's row reading the core and two knots of the ring."""
    from ridelog.estimator.full.register import CORE

    est = KineticFull(_register(2, min_speed=12.0))
    est.start(_landmarks(), _camera(), 0.0)
    rng = np.random.default_rng(4)
    est.propagate(DT * np.arange(1, 38), rng.normal(scale=2.0, size=(37, 2)))
    rows = est._reported_rows()
    assert est._head != 0 and np.count_nonzero(rows[-1][CORE:]) == 2
    report = est._report(est.t, 0)
    sigma = np.sqrt(np.diag(rows @ est.P @ rows.T))
    np.testing.assert_allclose([report.states[name][1] for name in REPORTED], sigma, rtol=1e-12)
    np.testing.assert_allclose([report.states[name][0] for name in REPORTED], rows @ est.x, rtol=1e-12)


def test_register_settings():
    from pydantic import ValidationError

    with pytest.raises(ValidationError, match="register_knot_samples"):
        KineticFullConfig(delay="register", register_knot_samples=0)
    with pytest.raises(ValidationError, match="knots"):
        KineticFullConfig(delay="register", register_min_speed=0.1)
    with pytest.raises(ValidationError, match="wheel_state"):
        KineticFullConfig(delay="register", wheel_state=True)
    assert KineticFullConfig(delay="register").model().knots(DT) == 340  # ⌈(L / (8 m/s · 1 ms) + 1)⌉ + 2, L = 2.69 m


def test_register_frame_between_samples_steps_to_the_nearest_grid_sample():
    """A frame 0.4 ms after sample 50 is taken at sample 50 of the grid (no step beyond it); the next samples
    follow on the grid as without the frame's offset: the same state as the frame at 50 ms, up to the camera's
    own time (eq 28 at v t)."""
    rng = np.random.default_rng(9)
    y = rng.normal(scale=2.0, size=(101, 2))
    times = DT * np.arange(101)
    out = []
    for t_frame in (0.050, 0.0504):
        est = KineticFull(_register(5, min_speed=12.0))
        est.start(_landmarks(), _camera(), 0.0)
        est.propagate(times[:51], y[:51])
        rows = _landmarks().positions - np.array([2.0, 0.0, 0.0])
        g = _camera().geometry
        h, H = np.empty(8), np.empty((8, 5))
        camera_measurement(est.x[est.layout.body] + np.array([0.002, 0.0, 0.001, 0.0, 0.01]), t_frame, rows, g.focal_length, g.d0,
                           g.l, h, H)
        est.update(Observation(t=t_frame, ids=np.array([5, 6, 7, 8]), xy=h.reshape(-1, 2)))
        assert est._k == 50
        est.propagate(times[51:], y[51:])
        assert est._k == 100 and est._phase == 0
        out.append(est.x[est.logical_order()])
    np.testing.assert_allclose(out[0][:13], out[1][:13], rtol=0.05, atol=1e-4)

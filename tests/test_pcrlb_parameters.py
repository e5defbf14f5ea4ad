"""The bound with unknown vehicle parameters (studies/bounds/pcrlb.py, `pcrlb_with_parameters`): it reduces
to the known-parameter `pcrlb` as the prior shrinks, its cross term ∂x/∂p (eq 38) against finite
differences of the plant itself, unknown ⪰ known at every frame, and closed forms on toy models
(a scalar one, and the batch information matrix of a small linear one)."""

from __future__ import annotations

import numpy as np
import pytest

from ridelog.estimator.config import load_settings
from ridelog.estimator.core.plant import LinearPlant
from ridelog.estimator.registry import make_estimator
from ridelog.recorder.scenario import load_scenario
from ridelog.studies.bounds.common import camera_information
from ridelog.studies.bounds.pcrlb import ParameterBoundOptions, ParameterSensitivity, pcrlb, pcrlb_with_parameters
from ridelog.studies.matched import scenario_geometry
from ridelog.studies.runs import default_settings_path
from ridelog.studies.sensitivity import simulate_body, wheel_motion_of
from ridelog.vehicle import HalfCarModel

NAMES = ("W_A", "M_B", "I_yy")


@pytest.fixture(scope="module")
def rough_road():
    """The rough road's true wheel motion and body trajectory (eq 35, exact wheel motion), frames
    every 50 samples (20 Hz), the kinetic filter's plant, P0, camera information and ∂x/∂p."""
    x_w, x0, dt, params = wheel_motion_of("rough-road")
    truth = simulate_body(params, x0, x_w, dt)
    wheel_t = np.arange(len(x_w)) * dt
    frames = np.arange(0, len(x_w), 50)
    times = wheel_t[frames]
    settings = load_settings(default_settings_path("rough-road"))
    cfg = settings.kinetic
    plant = make_estimator("kinetic", settings).plant
    landmarks, camera = scenario_geometry(load_scenario("rough-road"))
    px, py = camera.geometry.pixel_pitch
    r_xy = np.array([(cfg.pixel_sigma * px) ** 2, (cfg.pixel_sigma * py) ** 2])
    info = [camera_information(truth[i][None], wheel_t[i], landmarks.positions, camera, r_xy) for i in frames]
    sens = ParameterSensitivity(params, NAMES, dt)
    S = sens.frames(times, truth[frames], wheel_t, x_w)
    return dict(x_w=x_w, truth=truth, dt=dt, params=params, times=times, frames=frames, plant=plant,
                P0=np.diag(np.square(cfg.initial_sigma)), info=info, S=S)


def _bound(case, prior, cols=(0, 1, 2), **kw):
    cols = list(cols)
    return pcrlb_with_parameters(case["times"], case["P0"], case["plant"], case["dt"], lambda k: case["info"][k],
                                 lambda k: case["S"][k][:, cols], prior, ParameterBoundOptions(**kw))


def _known(case):
    return pcrlb(case["times"], case["P0"], case["plant"], case["dt"], lambda k: case["info"][k])


def test_a_vanishing_prior_gives_the_known_parameter_bound(rough_road):
    known = _known(rough_road)
    for sigma in (1e-9, 0.0):
        b = _bound(rough_road, np.eye(3) * sigma**2)
        d = np.sqrt(np.einsum("kii->ki", known))
        scale = d[:, :, None] * d[:, None, :]  # each entry against √(P_ii P_jj)
        assert (np.abs(b.x - known) / scale).max() < 1e-9, sigma
        np.testing.assert_allclose(np.einsum("kii->ki", b.x), np.einsum("kii->ki", known), rtol=1e-9)
        assert np.abs(b.p).max() <= sigma**2 * (1 + 1e-9)


@pytest.mark.parametrize("name", NAMES)
def test_b_cross_term_equals_finite_differences_of_the_plant(rough_road, name):
    """∂x/∂p over a frame interval against re-simulating the filter's own plant (exact FOH,
    `LinearPlant.propagate`) from the true state with λ·e^{±ε} (W_B = L − W_A moving with W_A)."""
    case, eps = rough_road, 1e-5
    j = NAMES.index(name)
    for k in (1, 17, 40):
        start, end = case["frames"][k - 1], case["frames"][k]
        x, u = case["truth"][start], case["x_w"][start : end + 1]
        ends = []
        for sign in (1.0, -1.0):
            A, B = HalfCarModel(case["params"].scaled(**{name: np.exp(sign * eps)})).body_matrices
            mean, _ = LinearPlant(A, B, np.zeros((5, 5))).propagate(x, np.zeros((5, 5)), u[0], u[1:], case["dt"])
            ends.append(mean)
        fd = (ends[0] - ends[1]) / (2 * eps)
        assert np.abs(fd).max() > 0
        np.testing.assert_allclose(case["S"][k][:, j], fd, rtol=1e-6, atol=1e-8 * np.abs(fd).max())
        # and the same straight from ParameterSensitivity.interval on that one parameter
        one = ParameterSensitivity(case["params"], (name,), case["dt"]).interval(x, u)[:, 0]
        np.testing.assert_allclose(one, case["S"][k][:, j], rtol=1e-12, atol=1e-15)
    assert np.abs(case["S"][0]).max() == 0.0  # the first frame has no interval before it


def test_c_unknown_parameters_bound_at_least_the_known_one(rough_road):
    known = _known(rough_road)
    d = 1.0 / np.sqrt(np.einsum("kii->ki", known))
    for cols in ((0, 1, 2), (0,), (1,), (2,)):
        b = _bound(rough_road, np.eye(len(cols)) * 0.25, cols, smoothed=True)
        for k in range(len(known)):
            gap = d[k][:, None] * (b.x[k] - known[k]) * d[k][None, :]
            assert np.linalg.eigvalsh(gap).min() > -1e-9, (cols, k)
            # p is constant: what is known about it only grows, and the whole log knows more
            if k:
                assert np.linalg.eigvalsh(b.p[k - 1] - b.p[k]).min() > -1e-12 * b.p[k - 1].max()
            assert np.linalg.eigvalsh(b.x[k] - b.smoothed_x[k]).min() > -1e-9 * b.x[k].max()
        np.testing.assert_allclose(b.smoothed_p[0], b.p[-1], rtol=1e-6)
        assert np.sqrt(b.p[-1].diagonal()).max() < 0.1  # the log pins the parameters (σ_p = 0.5 before)
    joint = _bound(rough_road, np.eye(3) * 0.25)
    alone = _bound(rough_road, np.eye(1) * 0.25, (1,))
    assert (joint.x.diagonal(axis1=1, axis2=2) >= alone.x.diagonal(axis1=1, axis2=2) * (1 - 1e-9)).all()


def test_d_scalar_toy_equals_its_closed_form():
    """x[k+1] = a x[k] + b(θ) u[k] (no process noise), z[k] = x[k] + v, θ unknown with a prior:
    x[k] = a^k x0 + (terms in θ), so (x0, θ) is all there is to know and the bound is
    c_kᵀ J⁻¹ c_k, c_k = (a^k, g_k), g_k = ∂x[k]/∂θ = Σ_{j<k} a^(k−1−j) b'(θ) u[j],
    J = diag(1/σ0², 1/σθ²) + Σ_i c_i c_iᵀ / r, summed over the frames so far (causal) or all of them."""
    dt, alpha = 0.1, -2.0
    a = np.exp(alpha * dt)
    plant = LinearPlant(np.array([[alpha]]), np.array([[1.0]]), np.zeros((1, 1)))
    theta, b_prime = 0.7, lambda th: 3.0 * th**2  # b(θ) = θ³
    u = np.sin(np.arange(40) * 0.7) + 0.3
    r, s0, s_theta = 0.05**2, 0.2, 0.5
    times = np.arange(1, 31) * dt
    jac = lambda k: np.array([[b_prime(theta) * u[k]]])  # noqa: E731 (frame k's interval starts at sample k)
    bound = pcrlb_with_parameters(times, np.array([[s0**2]]), plant, dt, lambda k: np.array([[1.0 / r]]), jac,
                                  np.array([[s_theta**2]]), ParameterBoundOptions(smoothed=True))
    g = np.zeros(len(times) + 1)
    for k in range(1, len(times) + 1):
        g[k] = a * g[k - 1] + b_prime(theta) * u[k - 1]
    c = np.column_stack((a ** np.arange(len(times) + 1), g))[1:]  # frames k = 1 … K
    whole = np.diag([1 / s0**2, 1 / s_theta**2]) + c.T @ c / r
    for k in range(len(times)):
        A = 1 / s0**2 + np.sum(c[: k + 1, 0] ** 2) / r
        B = np.sum(c[: k + 1, 0] * c[: k + 1, 1]) / r
        C = 1 / s_theta**2 + np.sum(c[: k + 1, 1] ** 2) / r
        det = A * C - B**2
        x_bound = (c[k, 0] ** 2 * C - 2 * c[k, 0] * c[k, 1] * B + c[k, 1] ** 2 * A) / det
        assert bound.x[k, 0, 0] == pytest.approx(x_bound, rel=1e-9)
        assert bound.p[k, 0, 0] == pytest.approx(A / det, rel=1e-9)
        assert bound.smoothed_x[k, 0, 0] == pytest.approx(c[k] @ np.linalg.solve(whole, c[k]), rel=1e-8)
    known = pcrlb(times, np.array([[s0**2]]), plant, dt, lambda k: np.array([[1.0 / r]]))
    assert known[-1, 0, 0] == pytest.approx(c[-1, 0] ** 2 / (1 / s0**2 + np.sum(c[:, 0] ** 2) / r), rel=1e-9)
    assert bound.x[-1, 0, 0] > 1.5 * known[-1, 0, 0]  # the toy is one where not knowing θ costs


def test_batch_information_of_a_linear_model_with_process_noise():
    """A two-state linear model with noise (a time-varying Q_k through `process_noise`), rank-one
    measurements (and frames without any), two parameters: the causal and the smoothed bound
    against the inverse of the joint information matrix of (x_0, …, x_K, p), built term by term."""
    rng = np.random.default_rng(4)
    A = np.array([[0.0, 1.0], [-4.0, -0.6]])
    plant = LinearPlant(A, np.zeros((2, 1)), np.zeros((2, 2)))
    dt, steps, K, m = 0.01, 5, 12, 2
    times = np.arange(1, K + 1) * steps * dt
    F = plant.transition(dt, steps)[0]
    S = [rng.normal(size=(2, m)) for _ in range(K)]
    Q = [np.diag(rng.uniform(0.5, 2.0, 2)) * 1e-3 + 2e-4 for _ in range(K)]
    H = [rng.normal(size=(1, 2)) * (k % 4 != 2) for k in range(K)]  # every 4th frame sees nothing
    info = [h.T @ h / 1e-2 for h in H]
    P0, prior = np.diag([0.3, 0.8]), np.diag([0.4, 0.1])
    b = pcrlb_with_parameters(times, P0, plant, dt, lambda k: info[k], lambda k: S[k], prior,
                              ParameterBoundOptions(smoothed=True, process_noise=lambda k: Q[k]))

    def joint(frames: int) -> np.ndarray:
        """Information of (x_0 … x_frames, p): prior, transitions x_k − F x_{k−1} − S_k p ~ N(0, Q_k), camera."""
        n = 2 * (frames + 1) + m
        J = np.zeros((n, n))
        J[:2, :2] = np.linalg.inv(P0)
        J[-m:, -m:] = np.linalg.inv(prior)
        for k in range(1, frames + 1):
            D = np.zeros((2, n))
            D[:, 2 * (k - 1) : 2 * k], D[:, 2 * k : 2 * k + 2], D[:, -m:] = -F, np.eye(2), -S[k - 1]
            J += D.T @ np.linalg.solve(Q[k - 1], D)
            J[2 * k : 2 * k + 2, 2 * k : 2 * k + 2] += info[k - 1]
        return J

    whole = np.linalg.inv(joint(K))
    for k in range(1, K + 1):
        cov = np.linalg.inv(joint(k))
        np.testing.assert_allclose(b.x[k - 1], cov[2 * k : 2 * k + 2, 2 * k : 2 * k + 2], rtol=1e-9, atol=1e-14)
        np.testing.assert_allclose(b.p[k - 1], cov[-m:, -m:], rtol=1e-9, atol=1e-14)
        np.testing.assert_allclose(b.xp[k - 1], cov[2 * k : 2 * k + 2, -m:], rtol=1e-8, atol=1e-13)
        np.testing.assert_allclose(b.smoothed_x[k - 1], whole[2 * k : 2 * k + 2, 2 * k : 2 * k + 2], rtol=1e-8, atol=1e-14)
    np.testing.assert_allclose(b.smoothed_p[0], whole[-m:, -m:], rtol=1e-8)

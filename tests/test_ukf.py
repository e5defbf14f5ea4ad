"""kinetic-ukf: the unscented update equals the Kalman filter on a linear measurement, converges on
both paper scenarios, and is consistent on a matched model."""

from __future__ import annotations

import numpy as np
import pytest

from ridelog.estimator.camera.ukf import unscented_update
from ridelog.estimator.config import load_settings, settings_path_for
from ridelog.estimator.registry import make_estimator
from ridelog.replay.engine import replay_log
from ridelog.replay.results.table import results_frame
from ridelog.studies import StudyOptions, montecarlo_study


def test_linear_measurement_equals_the_kalman_filter():
    rng = np.random.default_rng(1)
    A = rng.normal(size=(5, 5))
    P = A @ A.T + 0.1 * np.eye(5)
    x = rng.normal(size=5)
    H = rng.normal(size=(6, 5))
    r = rng.uniform(0.1, 1.0, size=6)
    z = rng.normal(size=6)
    x_u, P_u, nu, nis, _ = unscented_update(x, P, z, r, lambda y: (H @ y, H))
    S = H @ P @ H.T + np.diag(r)
    K = P @ H.T @ np.linalg.inv(S)
    np.testing.assert_allclose(x_u, x + K @ (z - H @ x), rtol=1e-10, atol=1e-12)
    np.testing.assert_allclose(P_u, P - K @ S @ K.T, rtol=1e-9, atol=1e-12)
    assert nis == pytest.approx(float((z - H @ x) @ np.linalg.solve(S, z - H @ x)), rel=1e-10)


@pytest.mark.parametrize("log_name", ["bump_log", "rough_log"])
def test_converges_on_the_paper_scenarios(log_name, request):
    log = request.getfixturevalue(log_name)
    scenario = "bump" if log_name == "bump_log" else "rough-road"
    settings = load_settings(settings_path_for(scenario))
    estimators = [make_estimator("kinetic-ukf", settings), make_estimator("kinetic", settings)]
    df = results_frame(replay_log(log, estimators, settings, progress=False).rows)
    ukf = df[(df["estimator"] == "kinetic-ukf") & (df["t"] >= 0.5)]
    iekf = df[(df["estimator"] == "kinetic") & (df["t"] >= 0.5)]
    for s in ("x_c", "x_c_dot", "theta", "theta_dot", "v"):
        assert np.mean(np.abs(ukf[f"err_{s}"]) <= 2 * ukf[f"sd_{s}"]) >= 0.8, s
        rmse_u, rmse_i = (np.sqrt(np.mean(g[f"err_{s}"] ** 2)) for g in (ukf, iekf))
        assert rmse_u < 1.5 * rmse_i, (s, rmse_u, rmse_i)  # reported beside the IEKF: same league


def test_matched_model_nees():
    result = montecarlo_study("rough-road", 25, ("kinetic-ukf",), options=StudyOptions(seed=9), matched=True)
    c = result.consistency.loc["kinetic-ukf (matched)"]
    assert c["NEES inside"] >= 0.85 and 4.0 < c["mean NEES"] < 6.0, result.consistency

"""kinetic-smoother: the RTS backward pass against filterpy's, and the smoother beating the filter."""

from __future__ import annotations

import numpy as np
import pytest
from filterpy.kalman import KalmanFilter

from ridelog.estimator.camera.smoother import KineticSmoother, _FrameRecord
from ridelog.estimator.config import FilterConfig, load_settings, settings_path_for
from ridelog.estimator.registry import make_estimator
from ridelog.recorder.recorder import record
from ridelog.recorder.scenario import load_scenario
from ridelog.replay.engine import replay_log
from ridelog.replay.results.table import results_frame


def test_backward_pass_equals_filterpy_rts():
    rng = np.random.default_rng(2)
    n = 12
    Fs, Qs, posts, priors = [], [], [], []
    x, P = rng.normal(size=5), np.eye(5)
    for _ in range(n):
        F = np.eye(5) + 0.05 * rng.normal(size=(5, 5))
        A = rng.normal(size=(5, 5)) * 0.1
        Q = A @ A.T + 1e-3 * np.eye(5)
        x_bar, P_bar = F @ x, F @ P @ F.T + Q
        priors.append((x_bar, P_bar))
        B = rng.normal(size=(5, 5)) * 0.1
        P = np.linalg.inv(np.linalg.inv(P_bar) + B @ B.T + np.eye(5))  # some posterior
        x = x_bar + 0.1 * rng.normal(size=5)
        posts.append((x, P))
        Fs.append(F)
        Qs.append(Q)
    s = KineticSmoother(FilterConfig())
    s._records = [_FrameRecord(t=0.0, F=F, c=np.zeros(5), Q=Q, z=np.empty(0), positions=np.empty((0, 3)),
                               r_diag=np.empty(0), report=None) for F, Q in zip(Fs, Qs)]
    ours = s._backward(priors, posts)
    xs, Ps, _, _ = KalmanFilter(dim_x=5, dim_z=1).rts_smoother(
        np.array([p[0] for p in posts]), np.array([p[1] for p in posts]), Fs=np.array(Fs), Qs=np.array(Qs))
    np.testing.assert_allclose(np.array([o[0] for o in ours]), xs, rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(np.array([o[1] for o in ours]), Ps, rtol=1e-8, atol=1e-12)


@pytest.mark.parametrize("seed", [21, 22])
def test_smoother_beats_the_filter_on_the_rough_road(seed, tmp_path):
    log = record(load_scenario("rough-road", seed=seed), tmp_path / "r.mcap", progress=False).path
    settings = load_settings(settings_path_for("rough-road"))
    df = results_frame(replay_log(log, [make_estimator("kinetic", settings), make_estimator("kinetic-smoother", settings)],
                                  settings, progress=False).rows)
    rmse = {name: {s: float(np.sqrt(np.mean(g[f"err_{s}"] ** 2))) for s in ("x_c_dot", "theta_dot", "x_c", "theta")}
            for name, g in df.groupby("estimator")}
    for s in ("x_c_dot", "theta_dot"):
        assert rmse["kinetic-smoother"][s] <= 0.5 * rmse["kinetic"][s], (s, rmse)
    smooth = df[df["estimator"] == "kinetic-smoother"]
    assert len(smooth) == 50 and (smooth["iterations"] == KineticSmoother.passes).all()
    inside = np.mean(np.abs(smooth["err_theta_dot"]) <= 2 * smooth["sd_theta_dot"])
    assert inside >= 0.8

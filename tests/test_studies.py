"""Studies: end to end through the CLI, consistency on a matched model, the PCRLB against the Kalman
filter in a linear case, S(t) against finite differences, mismatch, backends and the cache."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from ridelog.estimator.core.plant import LinearPlant
from ridelog.paths import PAPER_DIR
from ridelog.studies import StudyOptions, mismatch_study, montecarlo_study
from ridelog.studies.bounds.pcrlb import pcrlb
from ridelog.studies.montecarlo import spawn_seeds
from ridelog.studies.runs import RunSpec, cached_run, default_settings_path
from ridelog.studies.sensitivity import PARAMETERS, finite_difference, sensitivity, wheel_motion_of
from ridelog.vehicle import HalfCarModel, VehicleParameters
from tests.oracles import iterated_update

ROOT = Path(__file__).resolve().parents[1]
ALL = ("kinetic", "kinematic", "direct")


@pytest.mark.slow
def test_small_study_through_the_cli(tmp_path):
    res = subprocess.run(
        [sys.executable, "-m", "ridelog.cli", "study", "montecarlo", "rough-road", "--runs", "3", "--no-cache",
         "--report", str(tmp_path / "report"), "--rrd", str(tmp_path / "curves.rrd"), "--no-progress"],
        capture_output=True, text=True, cwd=ROOT,
    )
    assert res.returncode == 0, res.stderr
    assert "Average RMSE over the steady window" in res.stdout and "kinetic" in res.stdout
    for name in ("report.md", "steady_rmse.csv", "steady_rmse.md", "consistency.md", "rmse.png", "bias.png", "nees.png", "pcrlb_ratio.png"):
        assert (tmp_path / "report" / name).stat().st_size > 0, name
    assert (tmp_path / "curves.rrd").stat().st_size > 0
    steady = pd.read_csv(tmp_path / "report" / "steady_rmse.csv", index_col=0)
    assert steady.loc["kinetic", "x_c_dot"] < steady.loc["kinematic", "x_c_dot"]
    bad = subprocess.run([sys.executable, "-m", "ridelog.cli", "study", "montecarlo", "rough-road", "--runs", "0"],
                         capture_output=True, text=True, cwd=ROOT)
    assert bad.returncode == 2 and "--runs must be at least 1" in bad.stderr and "Traceback" not in bad.stderr


@pytest.mark.slow
def test_the_studies_are_loaded_on_first_use():
    """`import ridelog.studies` loads no study; a study's function loads its module, and is that module's."""
    code = ("import sys, ridelog.studies as s\n"
            "print(sorted(m for m in sys.modules if m.startswith('ridelog.studies.')))\n"
            "print(s.latency_study is sys.modules['ridelog.studies.latency'].latency_study, set(s.__all__) <= set(dir(s)))")
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT)
    assert res.returncode == 0, res.stderr
    assert res.stdout.splitlines()[0] == "[]" and res.stdout.splitlines()[1] == "True True", res.stdout


@pytest.mark.slow
def test_matched_model_nees_inside_its_chi2_band():
    result = montecarlo_study("rough-road", 40, ("kinetic",), options=StudyOptions(seed=5), matched=True)
    c = result.consistency.loc["kinetic (matched)"]
    assert c["NEES inside"] >= 0.85, result.consistency
    assert 4.0 < c["mean NEES"] < 6.0  # 5 states
    assert c["NIS inside"] >= 0.85
    ratio = result.ratios[result.ratios["t"] >= result.t_steady][[f"ratio_{s}" for s in ("x_c", "theta")]].mean()
    assert (ratio > 0.7).all() and (ratio < 2.0).all(), ratio  # near-efficient, and the bound is a bound


def test_pcrlb_of_a_linear_case_equals_the_kalman_covariance():
    A, B = HalfCarModel(VehicleParameters()).body_matrices
    plant = LinearPlant(A, B, np.diag([0.0, 0.01, 0.0, 0.05, 1e-4]))
    H = np.array([[1.0, 0, 0.5, 0, 0], [0, 0, 1.0, 0, 0.02], [0.3, 0.1, 0, 0, 1.0]])
    R = np.diag([1e-4, 4e-4, 1e-2])
    P0 = np.diag([1e-4, 1e-2, 1e-4, 1e-2, 4.0])
    times = np.arange(1, 31) * 0.05
    bound = pcrlb(times, P0, plant, 1e-3, lambda k: H.T @ np.linalg.solve(R, H))
    P, t_prev = P0, 0.0
    rng = np.random.default_rng(0)
    for k, t in enumerate(times):
        F, Q = plant.transition(1e-3, round((t - t_prev) / 1e-3))
        P = F @ P @ F.T + Q
        x = rng.normal(size=5)
        _, P, _, _, _, _ = iterated_update(x, P, H @ x, np.diag(R), lambda y: (H @ y, H), 1, 1e-9)
        np.testing.assert_allclose(bound[k], P, rtol=1e-8, atol=1e-14)
        t_prev = t


def test_sensitivity_function_matches_finite_differences():
    x_w, x0, dt, params = wheel_motion_of("rough-road", seed=3)
    x, S = sensitivity(params, x0, x_w, dt)
    S_fd = finite_difference(params, x0, x_w, dt)
    for i, name in enumerate(PARAMETERS):
        scale = np.abs(S_fd[:, :4, i]).max()
        assert np.abs(S[:, :4, i] - S_fd[:, :4, i]).max() < 1e-6 * scale, name
    assert np.abs(S[0]).max() == 0.0  # S(t0) = 0, eq (38)


def test_mismatch_with_zero_change_equals_nominal_exactly():
    table = mismatch_study("rough-road", 2, (("K_f", (0.0,)), ("W_A", (-50.0,))))
    nominal = table[table["parameter"] == "nominal"].iloc[0]
    zero = table[(table["parameter"] == "K_f") & (table["change_pct"] == 0.0)].iloc[0]
    for s in ("x_c", "x_c_dot", "theta", "theta_dot", "v"):
        assert zero[s] == nominal[s]
    wa = table[table["parameter"] == "W_A"].iloc[0]
    assert wa["value"] == pytest.approx(0.6765) and wa["theta_dot"] > nominal["theta_dot"]


def test_seeds_are_reproducible_and_distinct():
    assert spawn_seeds(7, 5) == spawn_seeds(7, 5)
    assert len(set(spawn_seeds(7, 50))) == 50
    assert spawn_seeds(7, 3) != spawn_seeds(8, 3)


@pytest.mark.slow
def test_same_tables_with_one_job_two_jobs_and_dask():
    from dask.distributed import LocalCluster

    args = ("rough-road", 4, ALL)
    one = montecarlo_study(*args, options=StudyOptions(seed=3, jobs=1))
    two = montecarlo_study(*args, options=StudyOptions(seed=3, jobs=2))
    with LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None) as cluster:
        dask = montecarlo_study(*args, options=StudyOptions(seed=3, scheduler=cluster.scheduler_address))
    for other in (two, dask):
        pd.testing.assert_frame_equal(one.runs, other.runs, check_exact=True)
        pd.testing.assert_frame_equal(one.steady, other.steady, check_exact=True)
        pd.testing.assert_frame_equal(one.curves, other.curves, check_exact=True)


def test_cache_reuses_finished_runs(tmp_path):
    spec = RunSpec(scenario="rough-road", seed=42, estimators=("kinetic",), settings_path=default_settings_path("rough-road"))
    first = cached_run(spec, str(tmp_path))
    files = list(tmp_path.glob("*.parquet"))
    assert len(files) == 1
    mtime = files[0].stat().st_mtime_ns
    again = cached_run(spec, str(tmp_path))
    assert files[0].stat().st_mtime_ns == mtime  # read, not recomputed
    pd.testing.assert_frame_equal(first, again, check_exact=True)
    other = RunSpec(scenario="rough-road", seed=42, estimators=("kinematic",), settings_path=spec.settings_path)
    assert other.key() != spec.key()


def test_camera_information_is_the_average_over_runs_of_the_visible_landmarks():
    """E[HᵀR⁻¹H] against the definition, run by run, with some landmarks out of view."""
    from ridelog.estimator.base import CameraModel
    from ridelog.estimator.core.measurement import landmark_measurement
    from ridelog.studies.bounds.common import camera_information
    from ridelog.vehicle.camera import CameraGeometry, project_landmarks

    table2 = np.loadtxt(PAPER_DIR / "table2_landmarks.csv", delimiter=",", skiprows=1)
    landmarks = table2[:, 1:]
    camera = CameraModel(CameraGeometry(focal_length=0.6), cg_height=2.0)
    rng = np.random.default_rng(2)
    states = np.column_stack([0.02 * rng.normal(size=6), np.zeros(6), 0.02 * rng.normal(size=6), np.zeros(6),
                              13.45 + rng.normal(size=6)])
    t, r_xy = 1.3, np.array([1e-7, 2e-7])
    expected = np.zeros((5, 5))
    partly = False
    for x in states:
        X, Y, depth = project_landmarks(landmarks, x[0], x[2], x[4] * t, camera.geometry, 2.0)
        seen = camera.geometry.in_image(X[0], Y[0], depth[0])
        partly |= bool(seen.any() and not seen.all())
        if seen.any():
            _, H = landmark_measurement(x, t, landmarks[seen], camera)
            expected += H.T @ (np.tile(1.0 / r_xy, int(seen.sum()))[:, None] * H)
    assert partly  # the case of landmarks out of view is exercised
    np.testing.assert_allclose(camera_information(states, t, landmarks, camera, r_xy), expected / len(states),
                               rtol=1e-12)


def _blas_threads(_: int) -> list[int]:
    from threadpoolctl import threadpool_info

    return [i["num_threads"] for i in threadpool_info() if i["user_api"] == "blas"]


def test_study_runs_get_one_blas_thread():
    """Inline and pooled runs use one BLAS thread each (docs/studies.md, "Parallel runs")."""
    import scipy.linalg  # noqa: F401 - load the BLAS libraries scipy brings

    from ridelog.studies.parallel import executor

    for jobs in (1, 2):
        with executor(jobs) as pool:
            seen = [f.result() for f in [pool.submit(_blas_threads, i) for i in range(4)]]
        assert seen and all(threads and set(threads) == {1} for threads in seen), (jobs, seen)


@pytest.mark.slow
def test_mismatch_reports_kinetic_adaptive_against_the_whole_log_bound(tmp_path):
    """The mismatch study's RMSE / √bound for kinetic-adaptive: the column is there for its rows only,
    each the steady-window mean of RMSE(t) / √bound(t) recomputed here from the cached runs and the
    generating model's whole-log bound with W_A, M_B, I_yy unknown; the goal and the bound are
    labelled, and a ratio below 0.9 is flagged as a modelling error."""
    from ridelog.recorder.scenario import load_scenario
    from ridelog.studies.bounds.generating import UnknownParameters, generating_bound_with_parameters
    from ridelog.studies.consistency import error_curves, steady_window
    from ridelog.studies.mismatch import BOUND_LABEL, bound_table, format_mismatch, write_mismatch_report

    states = ("x_c", "x_c_dot", "theta", "theta_dot", "v")
    settings = default_settings_path("rough-road")
    table = mismatch_study("rough-road", 2, (("M_B", (-50.0,)),), estimators=("kinetic", "kinetic-adaptive"),
                           options=StudyOptions(settings=settings, seed=5, cache=tmp_path / "cache"))
    assert table[table["estimator"] == "kinetic"][[f"ratio_{s}" for s in states]].isna().all().all()
    adaptive = table[table["estimator"] == "kinetic-adaptive"]
    assert adaptive[[f"ratio_{s}" for s in states]].notna().all().all() and len(adaptive) == 2

    df = pd.concat([pd.read_parquet(p) for p in sorted((tmp_path / "cache").glob("*.parquet"))], ignore_index=True)
    seeds = spawn_seeds(5, 2)
    rows = df[df["estimator"] == "kinetic-adaptive M_B -50%"]
    times = np.sort(rows["t"].unique())
    truth = np.stack([rows[rows["seed"] == s].set_index("t").loc[times, [f"true_{x}" for x in states]].to_numpy() for s in seeds])
    bound = generating_bound_with_parameters([load_scenario("rough-road", seed=s) for s in seeds], "wheel-state", times, truth,
                                             5.0, UnknownParameters(("W_A", "M_B", "I_yy"), 0.5))
    curves = error_curves(df).set_index(["estimator", "t"]).loc["kinetic-adaptive M_B -50%"].loc[times]
    steady = times >= steady_window(times)
    row = adaptive[adaptive["parameter"] == "M_B"].iloc[0]
    for i, s in enumerate(states):
        expected = np.mean(curves[f"rmse_{s}"].to_numpy()[steady] / bound.sd[steady, i])
        assert row[f"ratio_{s}"] == pytest.approx(expected, rel=1e-12)

    text = format_mismatch(table)
    assert BOUND_LABEL in text and "goal ≤ 1.2" in text and "W_A, M_B, I_yy unknown" in text
    low = table.copy()
    low.loc[low["estimator"] == "kinetic-adaptive", "ratio_v"] = 0.5
    assert "kinetic-adaptive M_B -50% v 0.5 < 0.9: below the bound — a modelling error, not a result" in format_mismatch(low)
    assert bound_table(low)["below the bound"].str.contains("v 0.5").all()
    # the sampling note where the ratio's 95 % upper limit from the spread of the runs reaches 0.9
    assert (adaptive[[f"upper_{s}" for s in states]].to_numpy() > adaptive[[f"ratio_{s}" for s in states]].to_numpy()).all()
    low.loc[low["estimator"] == "kinetic-adaptive", "upper_v"] = 0.95
    assert "v 0.5 < 0.9: below the bound — a modelling error, not a result (or sampling: 2 runs, 95 % upper limit 0.95" \
        in format_mismatch(low)
    low.loc[low["estimator"] == "kinetic-adaptive", "upper_v"] = 0.6
    assert "v 0.5 < 0.9: below the bound — a modelling error, not a result (or sampling" not in format_mismatch(low)
    report = write_mismatch_report(low, tmp_path / "report", 2, "rough-road").read_text(encoding="utf-8")
    assert BOUND_LABEL in report and "below the bound — a modelling error" in report
    assert (tmp_path / "report" / "bound_ratio.csv").is_file()
    # a state the data's model admits no bound for (`states_without_bound`) is flagged as such, not as an error
    kinked = low.copy()
    kinked.attrs = {**low.attrs, "bound": {**low.attrs["bound"], "no_bound": {"v": "no bound for v: a kink"}}}
    assert "kinetic-adaptive M_B -50% v 0.5 < 0.9: no bound for v: a kink (not a modelling error)" in format_mismatch(kinked)
    assert not bound_table(kinked)["below the bound"].str.contains("v 0.5").any()


def test_states_without_bound_at_a_whole_sample_delay():
    """v has no Cramér-Rao bound on an accelerometer log whose delay L/(v Δt) is a whole number of samples
    (the rough road at 13.45 m/s: 200), as the data's model (the rear road a kink in v) holds it; at 13.4 m/s,
    on the wheel states and with the delay held at the true speed, every state has one."""
    from ridelog.recorder.scenario import load_scenario
    from ridelog.studies.bounds.generating import states_without_bound

    sc = load_scenario("rough-road", ["wheel_state.enabled=false"])
    assert sc.vehicle.wheelbase / (sc.speed * sc.dt) == pytest.approx(200.0, abs=1e-9)
    assert set(states_without_bound(sc, "accelerometer")) == {"v"}
    assert "200 samples" in states_without_bound(sc, "accelerometer")["v"]
    assert states_without_bound(load_scenario("rough-road", ["wheel_state.enabled=false", "speed=13.4"]), "accelerometer") == {}
    assert states_without_bound(sc, "wheel-state") == {} and states_without_bound(sc, "accelerometer", speed_in_delay=False) == {}


def test_consistency_steady_columns_count_the_steady_frames_only():
    """The steady share is the share of the frames t ≥ t_steady alone: NEES in band before, out after."""
    from ridelog.studies.consistency import consistency, nees_band

    runs, t = 4, np.arange(10) * 0.1
    lo, hi = nees_band(np.array([runs]), 5, 0.95)
    inside, outside = 0.5 * (lo[0] + hi[0]), 2.0 * hi[0]
    rows = [{"estimator": "f", "t": ti, "nees": inside if ti < 0.55 else outside, "nis": np.nan, "dof": 0}
            for ti in t for _ in range(runs)]
    c = consistency(pd.DataFrame(rows), t_steady=0.55).loc["f"]
    assert c["NEES inside"] == pytest.approx(0.6)
    assert c["steady NEES inside"] == 0.0
    assert c["steady mean NEES"] == pytest.approx(outside)
    assert "steady NEES inside" not in consistency(pd.DataFrame(rows)).columns

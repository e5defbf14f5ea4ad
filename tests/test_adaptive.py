"""kinetic-adaptive: joint estimation of W_A, M_B, I_yy with the body state."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest

from estimator.config import load_settings
from estimator.registry import make_estimator
from replay.engine import replay_log
from replay.results import results_frame
from vehicle.derivatives import PARAMETERS, matrix_derivatives
from vehicle import HalfCarModel, VehicleParameters

ROOT = Path(__file__).resolve().parents[1]
SETTINGS = ROOT / "data/estimators/accelerometer.toml"


def test_complex_step_derivatives_match_finite_differences():
    p = VehicleParameters()
    dA, dB = matrix_derivatives(p)
    for i, name in enumerate(PARAMETERS):
        h = 1e-6 * getattr(p, name)
        up, down = (HalfCarModel(p.scaled(**{name: 1 + s * 1e-6})).body_matrices for s in (1, -1))
        np.testing.assert_allclose(dA[i], (up[0] - down[0]) / (2 * h), rtol=1e-6, atol=1e-9)
        np.testing.assert_allclose(dB[i], (up[1] - down[1]) / (2 * h), rtol=1e-6, atol=1e-9)


def _run(log, scale: dict[str, float]):
    settings = load_settings(SETTINGS)
    wrong = dataclasses.replace(settings, kinetic=dataclasses.replace(settings.kinetic, vehicle=settings.kinetic.vehicle.scaled(**scale)))
    plain, adaptive = make_estimator("kinetic", wrong), make_estimator("kinetic-adaptive", wrong)
    return results_frame(replay_log(log, [plain, adaptive], settings, progress=False).rows)


def test_recovers_a_mismatched_W_A_within_two_sigma(rough_log):
    df = _run(rough_log, {"W_A": 0.5})
    adaptive = df[df["estimator"] == "kinetic-adaptive"]
    last = adaptive.iloc[-1]
    assert abs(last["param_W_A"] - 1.353) <= 2 * last["sd_param_W_A"], (last["param_W_A"], last["sd_param_W_A"])
    first_sigma_relative = adaptive.iloc[0]["sd_param_W_A"] / adaptive.iloc[0]["param_W_A"]
    assert last["sd_param_W_A"] / last["param_W_A"] < 0.75 * first_sigma_relative  # it learns
    steady = df[df["t"] >= 1.25]
    rmse = {n: {s: np.sqrt(np.mean(g[f"err_{s}"] ** 2)) for s in ("x_c", "x_c_dot")} for n, g in steady.groupby("estimator")}
    for s in ("x_c", "x_c_dot"):
        assert rmse["kinetic-adaptive"][s] < rmse["kinetic"][s], (s, rmse)  # the plain filter with the wrong W_A


def test_nominal_parameters_stay_consistent(rough_log):
    last = _run(rough_log, {})[lambda d: d["estimator"] == "kinetic-adaptive"].iloc[-1]
    nominal = VehicleParameters()
    for name in ("W_A", "M_B", "I_yy"):
        assert abs(last[f"param_{name}"] - getattr(nominal, name)) <= 2.5 * last[f"sd_param_{name}"], name

"""Matched-model runs: the truth drawn from the kinetic filter's own plant and noise model.

The body state follows eq (21) with the filter's A, B, driven by the exact wheel motion of the
scenario's simulation and by white process noise of the filter's own Q; the camera measures eq (28)
plus Gaussian noise of the filter's own R (no quantization); the initial state is drawn from the
filter's own N(x̂0, P0). On such data a correct filter is consistent (NEES within its χ² band) and,
if efficient, its RMSE meets the PCRLB.
"""

from __future__ import annotations

import numpy as np
import pandas as pd

from ridelog.estimator.base import CameraModel, LandmarkMap, Observation
from ridelog.estimator.registry import make_estimator
from ridelog.recorder.scenario import load_scenario
from ridelog.recorder.simulation import simulate
from ridelog.studies.runs import RunSpec, settings_for
from ridelog.vehicle.camera import project_landmarks
from ridelog.vehicle.halfcar import BODY_STATE


def _sqrt_psd(M: np.ndarray) -> np.ndarray:
    w, V = np.linalg.eigh(0.5 * (M + M.T))
    return V * np.sqrt(np.clip(w, 0.0, None))


def scenario_geometry(scenario) -> tuple[LandmarkMap, CameraModel]:
    ids = tuple(int(r[0]) for r in scenario.landmarks.positions)
    positions = np.array([r[1:] for r in scenario.landmarks.positions], dtype=float)
    return LandmarkMap(ids, positions), CameraModel(scenario.camera.geometry, scenario.vehicle.h)


def matched_run(spec: RunSpec) -> pd.DataFrame:
    """One matched-model run of the spec's first estimator (a filter on the kinetic plant)."""
    scenario = load_scenario(spec.scenario, list(spec.overrides), seed=spec.seed)
    settings = settings_for(spec)
    cfg = settings.kinetic
    landmarks, camera = scenario_geometry(scenario)
    rng = np.random.Generator(np.random.PCG64(np.random.SeedSequence(spec.seed).spawn(6)[5]))

    x_w = np.vstack([b.state[:, :4] for b in simulate(scenario, rng, 1000) if b.k[-1] >= 0])[-scenario.steps :]
    dt = scenario.dt
    times = np.arange(scenario.steps) * dt
    name = spec.estimators[0] if spec.estimators else "kinetic"
    estimator = make_estimator(name, settings)
    plant = estimator.plant
    Phi, G0, G1, Qd = plant.step(dt)
    Q_half = _sqrt_psd(Qd)
    P0 = np.diag(np.square(cfg.initial_sigma))
    x = np.array(cfg.initial_state) + _sqrt_psd(P0) @ rng.standard_normal(5)
    px, py = camera.geometry.pixel_pitch
    r_sigma = np.array([cfg.pixel_sigma * px, cfg.pixel_sigma * py])

    decimation = scenario.internal_rate_hz // scenario.camera.rate_hz
    estimator.start(landmarks, camera, 0.0)
    rows, last = [], 0
    for k in range(scenario.steps):
        if k > 0:
            x = Phi @ x + G0 @ x_w[k - 1] + G1 @ x_w[k] + Q_half @ rng.standard_normal(5)
        if k % decimation:
            continue
        t = times[k]
        X, Y, depth = project_landmarks(landmarks.positions, x[0], x[2], x[4] * t, camera.geometry, camera.cg_height)
        visible = camera.geometry.in_image(X[0], Y[0], depth[0])
        z = np.column_stack((X[0], Y[0])) + r_sigma * rng.standard_normal((len(landmarks.ids), 2))
        estimator.propagate(times[last : k + 1], x_w[last : k + 1])
        last = k + 1
        report = estimator.update(Observation(t=t, ids=np.array(landmarks.ids)[visible], xy=z[visible]))
        err = report.x - x
        row = {"seed": spec.seed, "t": t, "estimator": f"{estimator.name} (matched)"}
        for i, s in enumerate(BODY_STATE):
            row[s] = report.x[i]
            row[f"sd_{s}"] = float(np.sqrt(report.P[i, i]))
            row[f"true_{s}"] = x[i]
            row[f"err_{s}"] = err[i]
        row.update(nis=report.nis, dof=report.dof, iterations=report.iterations, landmarks=report.landmarks,
                   diverged=report.diverged, nees=float(err @ np.linalg.solve(report.P, err)))
        rows.append(row)
    return pd.DataFrame(rows)

"""The sensitivity study (`ridelog.studies.sensitivity_study(...)`, `ridelog study sensitivity`): the
sensitivity function S(t) = ∂x/∂λ of eqs (37)-(40).

With λ = (K_f, K_r, C_f, C_r, W_A, M_B, I_yy) (eq 34) and the plant ẋ = A(λ) x + B(λ) x_w (eq 35),
S obeys Ṡ = A S + G, G_i = (∂A/∂λ_i) x + (∂B/∂λ_i) x_w, S(t0) = 0 (eq 38). We integrate it beside
the nominal solution as one augmented linear system, discretised exactly (first-order hold on the
sampled x_w). ∂A/∂λ and ∂B/∂λ come from the model's own code by complex-step differentiation
(exact to rounding). W_A moves with W_B = L − W_A (the wheelbase is fixed, Section 5).

The paper ranks the parameters on raw S ("much more sensitive to W_A"), which mixes units (a metre
of W_A against a N/m of K_f); the normalised sensitivity λ ∂x/∂λ (the change per 100 % change of the
parameter) ranks them by relative change instead. Both are reported.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd

from ridelog.recorder.scenario import load_scenario
from ridelog.studies.bounds.common import truth_of
from ridelog.vehicle.derivatives import PARAMETERS, sensitivity_system
from ridelog.vehicle.discretize import foh_discretize
from ridelog.vehicle.halfcar import BODY_STATE, HalfCarModel
from ridelog.vehicle.parameters import VehicleParameters


@dataclass(frozen=True, eq=False)
class SensitivityResult:
    """S(t) on a scenario's wheel motion, its check against finite differences, and the rankings."""

    scenario: str
    params: VehicleParameters
    t: np.ndarray  # (n,) [s]
    S: np.ndarray  # (n, 5, 7): ∂x/∂λ per state and parameter (PARAMETERS)
    S_fd: np.ndarray  # the same by central differences of whole simulations
    rankings: pd.DataFrame  # per (state, parameter): RMS of S and λ·S, and their ranks

    @property
    def largest_difference(self) -> float:
        """Largest difference of S from finite differences, relative to the largest |S| (body states)."""
        return float(np.max(np.abs(self.S[:, :4] - self.S_fd[:, :4])) / np.max(np.abs(self.S_fd[:, :4])))

    @property
    def ranks(self) -> pd.DataFrame:
        """Rank of each parameter (rows) per state, raw and normalised (columns)."""
        return self.rankings.pivot(index="parameter", columns="state", values=["rank raw", "rank normalised"])


def sensitivity_study(scenario: str, *, seed: int | None = None, overrides: tuple[str, ...] = ()) -> SensitivityResult:
    """The sensitivity study: S(t) of eqs (37)-(40) on the true wheel motion of a scenario (a built-in name or
    .toml path; seed: default the scenario's; overrides: scenario parameters by dotted key), checked against
    finite differences, and the parameters' rankings per state."""
    x_w, x0, dt, params = wheel_motion_of(scenario, seed=seed, overrides=overrides)
    _, S = sensitivity(params, x0, x_w, dt)
    return SensitivityResult(scenario=scenario, params=params, t=np.arange(len(x_w)) * dt, S=S,
                             S_fd=finite_difference(params, x0, x_w, dt), rankings=rankings(params, S))


def write_sensitivity_report(result: SensitivityResult, directory: Path) -> Path:
    """The rankings as CSV and Markdown, the figure, and report.md."""
    from ridelog.studies.report import markdown_table, write_tables

    directory = Path(directory)
    write_tables({"sensitivity": result.rankings.set_index(["state", "parameter"])}, directory)
    fig = plot_sensitivity(result.t, result.S, result.params, directory / "sensitivity.png")
    path = directory / "report.md"
    path.write_text(
        f"# Sensitivity: {result.scenario}\n\nLargest relative difference from finite differences: {result.largest_difference:.2e}.\n\n"
        + markdown_table(result.rankings, index=False) + f"\n\n![sensitivity]({fig.name})\n", encoding="utf-8")
    return path


def sensitivity(params: VehicleParameters, x0: np.ndarray, x_w: np.ndarray, dt: float) -> tuple[np.ndarray, np.ndarray]:
    """Nominal trajectory x (n, 5) and S (n, 5, 7) for wheel motion x_w (n, 4) sampled every dt."""
    p = len(PARAMETERS)
    n = 5 * (p + 1)
    A_aug, B_aug = sensitivity_system(params)
    Phi, G0, G1 = foh_discretize(A_aug, B_aug, dt)
    z = np.zeros(n)
    z[:5] = x0
    out = np.empty((len(x_w), n))
    out[0] = z
    for k in range(1, len(x_w)):
        z = Phi @ z + G0 @ x_w[k - 1] + G1 @ x_w[k]
        out[k] = z
    x = out[:, :5]
    S = out[:, 5:].reshape(len(x_w), p, 5).transpose(0, 2, 1)
    return x, S


def simulate_body(params: VehicleParameters, x0: np.ndarray, x_w: np.ndarray, dt: float) -> np.ndarray:
    """x(t) of eq (35) (no noise) for the given parameters."""
    A, B = HalfCarModel(params).body_matrices
    Phi, G0, G1 = foh_discretize(A, B, dt)
    x = np.empty((len(x_w), 5))
    x[0] = x0
    for k in range(1, len(x_w)):
        x[k] = Phi @ x[k - 1] + G0 @ x_w[k - 1] + G1 @ x_w[k]
    return x


def finite_difference(params: VehicleParameters, x0, x_w, dt, relative: float = 1e-4) -> np.ndarray:
    """S by central differences of whole simulations (the independent check)."""
    cols = []
    for name in PARAMETERS:
        up = simulate_body(params.scaled(**{name: 1 + relative}), x0, x_w, dt)
        down = simulate_body(params.scaled(**{name: 1 - relative}), x0, x_w, dt)
        cols.append((up - down) / (2 * relative * getattr(params, name)))
    return np.stack(cols, axis=2)


def wheel_motion_of(scenario_name: str, seed: int | None = None, overrides=()) -> tuple[np.ndarray, np.ndarray, float, VehicleParameters]:
    """True wheel motion x_w and body state at the log start, from the scenario's simulation."""
    sc = load_scenario(scenario_name, list(overrides), seed=seed)
    states = truth_of(sc)  # the same road as the recorded log
    x0 = np.array([states[0, 4], states[0, 5], states[0, 6], states[0, 7], sc.speed])
    return states[:, :4], x0, sc.dt, sc.vehicle


def rankings(params: VehicleParameters, S: np.ndarray) -> pd.DataFrame:
    """RMS over time of raw S and normalised λ·S, per state and parameter, with ranks."""
    rows = []
    for j, state in enumerate(BODY_STATE[:4]):
        for i, name in enumerate(PARAMETERS):
            raw = float(np.sqrt(np.mean(S[:, j, i] ** 2)))
            lam = getattr(params, name)
            rows.append({"state": state, "parameter": name, "rms S": raw, "rms λ·S": raw * lam})
    df = pd.DataFrame(rows)
    df["rank raw"] = df.groupby("state")["rms S"].rank(ascending=False).astype(int)
    df["rank normalised"] = df.groupby("state")["rms λ·S"].rank(ascending=False).astype(int)
    return df


def plot_sensitivity(t: np.ndarray, S: np.ndarray, params: VehicleParameters, path: Path) -> Path:
    """Figure 12 of the paper: S over time per state, raw and normalised."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(4, 2, figsize=(10, 9), sharex=True)
    scale = np.array([getattr(params, n) for n in PARAMETERS])
    for j, state in enumerate(BODY_STATE[:4]):
        for col, (label, factor) in enumerate((("∂x/∂λ", np.ones(len(PARAMETERS))), ("λ ∂x/∂λ", scale))):
            ax = axes[j, col]
            for i, name in enumerate(PARAMETERS):
                ax.plot(t, S[:, j, i] * factor[i], lw=1.0, label=name)
            ax.set_ylabel(f"{state}: {label}", fontsize=8)
            ax.grid(alpha=0.3)
    axes[0, 0].legend(fontsize=7, ncol=4)
    axes[0, 0].set_title("raw sensitivity (units mix; cf. paper Fig. 12)", fontsize=9)
    axes[0, 1].set_title("normalised: change per 100 % parameter change", fontsize=9)
    for ax in axes[-1]:
        ax.set_xlabel("t [s]")
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


__all__ = ["PARAMETERS", "SensitivityResult", "finite_difference", "rankings", "sensitivity", "sensitivity_study",
           "simulate_body", "wheel_motion_of", "write_sensitivity_report"]

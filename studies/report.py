"""Tables as Markdown and CSV, curves as PNG figures, for study reports."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd

from ridelog.viewer.style import STATE_LABELS, color


def markdown_table(df: pd.DataFrame, float_format: str = "{:.4g}", index: bool = True) -> str:
    frame = df.reset_index() if index else df
    cols = [str(c) for c in frame.columns]
    lines = ["| " + " | ".join(cols) + " |", "|" + "---|" * len(cols)]
    for _, row in frame.iterrows():
        cells = [float_format.format(v) if isinstance(v, (float, np.floating)) else str(v) for v in row]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)


def plot_curves(curves: pd.DataFrame, metric: str, states, path: Path, title: str, bands: dict | None = None) -> Path:
    """One panel per state, one line per estimator, e.g. metric = 'bias' or 'rmse'."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(len(states), 1, figsize=(7, 2.1 * len(states)), sharex=True)
    axes = np.atleast_1d(axes)
    for ax, state in zip(axes, states):
        for k, (name, g) in enumerate(curves.groupby("estimator", sort=False)):
            rgb = np.array(color(name.split(" ")[0], k)) / 255
            ax.plot(g["t"], g[f"{metric}_{state}"], color=rgb, label=name, lw=1.4)
        if bands and state in bands:
            lo, hi = bands[state]
            ax.axhline(lo, color="0.5", lw=0.8, ls="--")
            ax.axhline(hi, color="0.5", lw=0.8, ls="--")
        ax.set_ylabel(STATE_LABELS.get(state, state), fontsize=8)
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=7, loc="upper right")
    axes[0].set_title(title, fontsize=10)
    axes[-1].set_xlabel("t [s]")
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def write_tables(tables: dict[str, pd.DataFrame], directory: Path) -> None:
    directory.mkdir(parents=True, exist_ok=True)
    for name, table in tables.items():
        table.to_csv(directory / f"{name}.csv", float_format="%.6g")
        (directory / f"{name}.md").write_text(markdown_table(table) + "\n", encoding="utf-8")

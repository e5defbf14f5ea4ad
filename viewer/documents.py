"""The recording's markdown documents: the scenario (its parameters, the estimator settings) and the
comparison with the truth (RMSE and bias per state)."""

from __future__ import annotations

from pathlib import Path

from ridelog.logformat import topics as T
from ridelog.replay.logfile import LogSummary
from ridelog.vehicle.halfcar import BODY_STATE
from ridelog.viewer.style import STATE_LABELS


def scenario_markdown(summary: LogSummary, names: list[str], settings_text: str = "") -> str:
    """The scenario the log was recorded from, the estimators replayed and their settings (TOML)."""
    run = summary.metadata.get(T.RUN_METADATA, {})
    params = summary.scenario_parameters()
    lines = [
        f"# {run.get('scenario', 'log')} (seed {run.get('seed', '?')})",
        "",
        f"Log `{Path(summary.path).name}`, ridelog {run.get('ridelog_version', '?')}; "
        f"estimators: {', '.join(names)}.",
        "",
        "## Scenario parameters",
        "",
        "| parameter | value |",
        "|---|---|",
    ]
    lines += [f"| `{k}` | {_md(v)} |" for k, v in params.items() if k != "landmarks.positions"]
    if "landmarks.positions" in params:
        lines.append("| `landmarks.positions` | " + "; ".join(str(p) for p in params["landmarks.positions"]) + " |")
    if settings_text:
        lines += ["", "## Estimator settings", "", "```toml", settings_text.strip(), "```"]
    return "\n".join(lines)


def _md(value) -> str:
    text = str(value)
    return text.replace("|", "\\|")


def comparison_markdown(table) -> str:
    """The replay's comparison table (RMSE and bias per state) as a markdown table."""
    if table.empty:
        return "No truth in the log: no comparison."
    states = list(BODY_STATE)
    out = ["# Comparison with the truth", "", "RMSE (bias) per state; steady = last half of the frames.", "",
           "| estimator | window | " + " | ".join(STATE_LABELS[s] for s in states) + " |",
           "|---|---|" + "---|" * len(states)]
    for (name, window), row in table.iterrows():
        cells = [f"{row[('rmse', s)]:.3g} ({row[('bias', s)]:+.2g})" for s in states]
        out.append(f"| {name} | {window} | " + " | ".join(cells) + " |")
    return "\n".join(out)

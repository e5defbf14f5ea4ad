"""Monte Carlo curves (bias, RMSE, NEES, RMSE / √bound over time) as a Rerun recording.

The bound's view has one curve per camera estimator and state, RMSE / √bound of the generating
model (studies/bounds/generating.py), with the flag level 0.9 and 1 as lines and the flags (steady
ratios below 0.9: a modelling error, not a result) as a text document; the kinetic filter's RMSE /
√(filter-model PCRLB) has a view of its own, labelled as such.
"""

from __future__ import annotations

from pathlib import Path

import rerun as rr
import rerun.blueprint as rrb

from ridelog.studies.consistency import nees_band
from ridelog.vehicle.halfcar import BODY_STATE
from ridelog.viewer.style import color


def write_curves(result, path: Path) -> Path:
    rec = rr.RecordingStream("ridelog-study", recording_id=f"montecarlo-{result.scenario}")
    rec.set_log_time_enabled(False)
    rec.set_log_tick_enabled(False)
    path.parent.mkdir(parents=True, exist_ok=True)
    partial = path.with_name(path.name + ".part")
    views = []
    for metric in ("bias", "rmse"):
        for s in BODY_STATE[:4]:
            views.append(rrb.TimeSeriesView(name=f"{metric} {s}", origin=f"/{metric}/{s}"))
    views.append(rrb.TimeSeriesView(name="mean NEES", origin="/nees"))
    has_filter = not result.bounds.empty and "filter_ratio_x_c" in result.ratios and not result.matched
    if not result.bounds.empty:
        views.append(rrb.TimeSeriesView(name=result.bound_label, origin="/bound_ratio"))
        views.append(rrb.TextDocumentView(name="below the bound", origin="/bound_flags"))
    if has_filter:
        views.append(rrb.TimeSeriesView(name="kinetic RMSE / √(filter-model PCRLB)", origin="/filter_pcrlb_ratio"))
    rec.save(str(partial), default_blueprint=rrb.Blueprint(rrb.Grid(*views)))
    for k, (name, g) in enumerate(result.curves.groupby("estimator", sort=False)):
        c = color(name.split(" ")[0], k)
        t = rr.TimeColumn("time", duration=g["t"].to_numpy())
        for metric in ("bias", "rmse"):
            for s in BODY_STATE[:4]:
                entity = f"/{metric}/{s}/{name}"
                rr.log(entity, rr.SeriesLines(colors=[c], names=[name]), static=True, recording=rec)
                rr.send_columns(entity, indexes=[t], columns=rr.Scalars.columns(scalars=g[f"{metric}_{s}"].to_numpy()), recording=rec)
        rr.log(f"/nees/{name}", rr.SeriesLines(colors=[c], names=[name]), static=True, recording=rec)
        rr.send_columns(f"/nees/{name}", indexes=[t], columns=rr.Scalars.columns(scalars=g["nees"].to_numpy()), recording=rec)
    runs = result.runs["seed"].nunique()
    lo, hi = nees_band(runs)
    times = sorted(result.curves["t"].unique())
    for side, value in (("lower", lo), ("upper", hi)):
        rr.log(f"/nees/band_{side}", rr.SeriesLines(colors=[(150, 150, 150)], names=["95 % band"]), static=True, recording=rec)
        rr.send_columns(f"/nees/band_{side}", indexes=[rr.TimeColumn("time", duration=times)],
                        columns=rr.Scalars.columns(scalars=[value] * len(times)), recording=rec)
    if not result.bounds.empty:
        _bound_curves(result, rec, has_filter)
    rec.flush()
    rec.disconnect()
    partial.replace(path)
    return path


def _bound_curves(result, rec: rr.RecordingStream, has_filter: bool) -> None:
    from ridelog.studies.montecarlo import BELOW_BOUND

    times = result.bounds["t"].to_numpy()
    for s in BODY_STATE[:4]:
        for level, shade in ((BELOW_BOUND, (200, 60, 60)), (1.0, (150, 150, 150))):
            entity = f"/bound_ratio/{s}/level_{level:g}"
            rr.log(entity, rr.SeriesLines(colors=[shade], names=[f"{level:g}"]), static=True, recording=rec)
            rr.send_columns(entity, indexes=[rr.TimeColumn("time", duration=times)],
                            columns=rr.Scalars.columns(scalars=[level] * len(times)), recording=rec)
    for k, (name, g) in enumerate(result.ratios.groupby("estimator", sort=False)):
        c = color(name.split(" ")[0], k)
        t = rr.TimeColumn("time", duration=g["t"].to_numpy())
        for s in BODY_STATE[:4]:
            curves = [("bound_ratio", "ratio")] + ([("filter_pcrlb_ratio", "filter_ratio")] if has_filter and f"filter_ratio_{s}" in g
                                                   and g[f"filter_ratio_{s}"].notna().any() else [])
            for origin, column in curves:
                entity = f"/{origin}/{s}/{name}"
                rr.log(entity, rr.SeriesLines(colors=[c], names=[name]), static=True, recording=rec)
                rr.send_columns(entity, indexes=[t], columns=rr.Scalars.columns(scalars=g[f"{column}_{s}"].to_numpy()), recording=rec)
    flags = result.flags()
    text = "\n".join(f"- {line}" for line in flags) if flags else f"Every steady ratio is at least {BELOW_BOUND:g}."
    rr.log("/bound_flags", rr.TextDocument(f"**{result.bound_label}** ({result.bound_what})\n\n{text}",
                                           media_type=rr.MediaType.MARKDOWN), static=True, recording=rec)

"""Monte Carlo curves (bias, RMSE, NEES, RMSE/√PCRLB over time) as a Rerun recording."""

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
    if not result.bounds.empty:
        views.append(rrb.TimeSeriesView(name="RMSE / √PCRLB (kinetic)", origin="/pcrlb_ratio"))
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
        t = rr.TimeColumn("time", duration=result.bounds["t"].to_numpy())
        for s in BODY_STATE[:4]:
            ratio = result.bounds[f"ratio_{s}"].to_numpy()
            rr.send_columns(f"/pcrlb_ratio/{s}", indexes=[t], columns=rr.Scalars.columns(scalars=ratio), recording=rec)
    rec.flush()
    rec.disconnect()
    partial.replace(path)
    return path

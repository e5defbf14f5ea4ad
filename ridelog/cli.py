"""The `ridelog` command line: record scenarios, inspect logs (replay and studies follow)."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from ridelog.errors import RidelogError


def _cmd_record(args: argparse.Namespace) -> int:
    from ridelog.recorder.recorder import record
    from ridelog.recorder.scenario import load_scenario

    scenario = load_scenario(args.scenario, args.set or [], seed=args.seed, duration=args.duration)
    out = Path(args.output) if args.output else Path(f"{scenario.name}.mcap")
    summary = record(scenario, out, progress=False if args.no_progress else None)
    print(f"wrote {summary.path} ({summary.total} messages, {summary.path.stat().st_size / 1e3:.1f} kB)")
    return 0


def _cmd_info(args: argparse.Namespace) -> int:
    from ridelog.replay.info import format_modes, log_info

    target = args.target
    if Path(target).suffix == ".mcap" or (Path(target).exists() and not target.endswith(".toml")):
        print(log_info(target))
        return 0
    from ridelog.recorder.scenario import load_scenario

    scenario = load_scenario(target)
    print(f"scenario: {scenario.name}: {scenario.description}")
    print(f"  duration {scenario.duration:g} s at {scenario.speed:g} m/s, road {scenario.road.kind}, seed {scenario.seed}")
    print("vehicle modes:")
    print("\n".join(format_modes(scenario.vehicle)))
    return 0


def _cmd_replay(args: argparse.Namespace) -> int:
    import dataclasses

    from ridelog.estimator.config import load_settings, settings_path_for
    from ridelog.estimator.registry import DEFAULT_ESTIMATORS, make_estimator
    from ridelog.replay.engine import replay_log
    from ridelog.replay.logfile import read_summary
    from ridelog.replay.results import comparison_table, digest, format_comparison, results_frame, write_results

    log = Path(args.log)
    summary = read_summary(log)
    scenario = summary.metadata.get("ridelog.run", {}).get("scenario")
    settings_path = Path(args.config) if args.config else settings_path_for(scenario)
    settings = load_settings(settings_path)
    if args.wheel_input:
        settings = dataclasses.replace(
            settings, wheel_motion=dataclasses.replace(settings.wheel_motion, source=args.wheel_input)
        )
    names = args.estimator or list(DEFAULT_ESTIMATORS)
    estimators = [make_estimator(n, settings) for n in dict.fromkeys(names)]
    viewer = _open_viewer(args, log, settings_path)
    sinks = (viewer[1],) if viewer else ()
    outcome = replay_log(log, estimators, settings, progress=False if args.no_progress else None, sinks=sinks)
    if not outcome.status.complete:
        print(
            f"ridelog: warning: {log}: {outcome.status.problem}; replayed {outcome.status.last_ns / 1e9:.3f} s"
            f" ({outcome.lost_seconds:.3f} s of the scenario lost)",
            file=sys.stderr,
        )
        if args.strict:
            raise RidelogError(f"{log}: incomplete log (--strict)")
    df = results_frame(outcome.rows)
    out = Path(args.output) if args.output else log.with_suffix(".results.parquet")
    write_results(df, out)
    print(f"replay {log} through {', '.join(e.name for e in estimators)} "
          f"(settings {settings_path}, wheel motion from {settings.wheel_motion.source})")
    print(format_comparison(comparison_table(df)))
    flagged = sorted(df.loc[df["diverged"], "estimator"].unique()) if not df.empty else []
    if flagged:
        print(f"diverged: {', '.join(flagged)} (see the 'diverged' column)")
    rejected = int(df["rejected"].sum()) if not df.empty else 0
    if outcome.wheel_rejected or rejected or outcome.map_rejected:
        print(f"rejected: {outcome.wheel_rejected} wheel samples, {rejected} landmark observations, "
              f"{outcome.map_rejected} map landmarks (non-finite or unknown)")
    print(f"wrote {out} ({len(df)} rows); results digest {digest(df)}")
    if viewer:
        _close_viewer(args, viewer, comparison_table(df))
    return 0


def _open_viewer(args: argparse.Namespace, log: Path, settings_path: Path):
    """(stream, sink, partial .rrd path) when a Rerun output is asked for, else None."""
    if not (args.rrd or args.spawn or args.connect):
        return None
    from ridelog.viewer.recording import RerunRecording, open_stream

    partial = None
    if args.rrd:
        rrd = Path(args.rrd)
        if rrd.suffix != ".rrd":
            raise RidelogError(f"{rrd}: a Rerun recording must end in .rrd")
        partial = rrd.with_name(rrd.name + ".part")
        try:
            rrd.parent.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise RidelogError(f"{rrd}: cannot write: {exc.strerror or exc}") from None
    stream = open_stream(f"ridelog-{log.stem}", rrd=partial, spawn=args.spawn, connect=args.connect)
    try:
        settings_text = settings_path.read_text(encoding="utf-8")
    except OSError:
        settings_text = ""
    return stream, RerunRecording(stream, settings_text=settings_text), partial


def _close_viewer(args: argparse.Namespace, viewer, table) -> None:
    from ridelog.viewer.recording import comparison_markdown

    stream, sink, partial = viewer
    sink.finish(comparison_markdown(table))
    stream.flush()
    stream.disconnect()
    if partial is not None:
        partial.replace(args.rrd)
        print(f"wrote {args.rrd} (open it with: ridelog view {args.rrd})")


def _cmd_view(args: argparse.Namespace) -> int:
    import subprocess

    path = Path(args.rrd)
    if not path.is_file():
        raise RidelogError(f"{path}: no such file")
    if path.suffix not in (".rrd", ".mcap"):
        raise RidelogError(f"{path}: expected a Rerun .rrd recording (or an .mcap log)")
    try:
        return subprocess.call([sys.executable, "-m", "rerun", str(path)])
    except OSError as exc:
        raise RidelogError(f"cannot start the Rerun viewer: {exc}") from None


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="ridelog",
        description="Record half-car bounce/pitch scenarios as MCAP logs, inspect them, replay them through estimators.",
    )
    sub = parser.add_subparsers(dest="command", required=True)

    rec = sub.add_parser("record", help="simulate a scenario and write an MCAP log")
    rec.add_argument("scenario", help="built-in scenario name (bump, rough-road, iso-c, iso-e) or a .toml path")
    rec.add_argument("-o", "--output", help="output .mcap path (default: SCENARIO.mcap)")
    rec.add_argument("--seed", type=int, help="random seed (overrides the scenario's)")
    rec.add_argument("--duration", type=float, help="seconds of log (overrides the scenario's)")
    rec.add_argument("--set", action="append", metavar="KEY=VALUE", help="override a scenario parameter, e.g. camera.rate_hz=20")
    rec.add_argument("--no-progress", action="store_true", help="no progress bar")
    rec.set_defaults(func=_cmd_record)

    rep = sub.add_parser("replay", help="replay a log through estimators and compare them with the truth")
    rep.add_argument("log", help="an .mcap log written by `ridelog record`")
    rep.add_argument("--estimator", action="append", metavar="NAME",
                     help="kinetic, kinematic or direct (repeatable; default: all three)")
    rep.add_argument("--config", help="estimator settings TOML (default: data/estimators/<scenario>.toml)")
    rep.add_argument("--wheel-input", choices=["accelerometer", "wheel-state"],
                     help="where the wheel motion x_w comes from (default: the settings file's)")
    rep.add_argument("-o", "--output", help="results file, .parquet or .csv (default: LOG.results.parquet)")
    rep.add_argument("--strict", action="store_true", help="fail on a truncated log instead of replaying what is readable")
    rep.add_argument("--no-progress", action="store_true", help="no progress bar")
    rep.add_argument("--rrd", metavar="OUT.rrd", help="save a Rerun recording of the replay")
    rep.add_argument("--spawn", action="store_true", help="open a Rerun viewer and stream to it live")
    rep.add_argument("--connect", metavar="URL", help="stream to a running Rerun viewer, e.g. rerun+http://127.0.0.1:9876/proxy")
    rep.set_defaults(func=_cmd_replay)

    view = sub.add_parser("view", help="open a saved Rerun recording (.rrd) in the viewer")
    view.add_argument("rrd", help="a .rrd file written by `ridelog replay --rrd`")
    view.set_defaults(func=_cmd_view)

    from ridelog.studies.cli import add_parsers as add_study_parsers

    add_study_parsers(sub)

    info = sub.add_parser("info", help="describe a log (topics, counts, rates, scenario, modes) or a scenario")
    info.add_argument("target", help="an .mcap log, or a scenario name / .toml")
    info.set_defaults(func=_cmd_info)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return args.func(args)
    except RidelogError as exc:
        print(f"ridelog: error: {exc}", file=sys.stderr)
        return exc.exit_code
    except KeyboardInterrupt:
        print("ridelog: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())

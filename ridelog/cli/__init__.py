"""The `ridelog` command line, a layer over the Python API (`ridelog.api`, the studies): record scenarios,
inspect logs, replay them through estimators, run studies.

Conventions (docs/cli.md): results on stdout, errors and warnings on stderr; an error is one line
``ridelog: error: ...`` and exit status 2 for a usage error (bad option, file or path: checked before the
work starts), 1 for a failure (a damaged log, a write that fails after the work); 130 when interrupted;
141 (128 + SIGPIPE, as a shell reports for `cat` or `yes`) when the reader of stdout goes away
(``ridelog info LOG | head -1``), without a message.
"""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path

from ridelog import __version__
from ridelog.cli.blas import pin_kernels
from ridelog.cli.studies import add_parsers as add_study_parsers
from ridelog.cli.studies import each_estimator_once
from ridelog.errors import LogError, RidelogError, RidelogFailure, UsageError
from ridelog.outputs import check_apart, check_output_file, output_folders

#: The exit status when stdout is a pipe whose reader has gone (128 + SIGPIPE, as the shell reports it).
CLOSED_PIPE_STATUS = 141


def _cmd_record(args: argparse.Namespace) -> int:
    if args.output:
        check_output_file(args.output, "-o")
    from ridelog.api import record_scenario
    from ridelog.recorder.scenario import load_scenario, resolve_scenario_path

    scenario = load_scenario(args.scenario, args.set or [], seed=args.seed, duration=args.duration)
    out = Path(args.output) if args.output else check_output_file(f"{scenario.name}.mcap", "")
    # apart from the scenario file, on a disk that holds it, its missing folders made (removed again if it fails)
    written = record_scenario(scenario, out, option="-o" if args.output else "",
                              source=resolve_scenario_path(args.scenario), progress=_progress(args))
    if not args.quiet:  # the recorder's counts: reading the log's summary back would hold all its chunk indexes
        print(f"wrote {written.path} ({written.total} messages, {written.path.stat().st_size / 1e3:.1f} kB)")
    return 0


def _progress(args: argparse.Namespace) -> bool | None:
    """Progress bars: none with --no-progress or -q, else shown when stderr is a terminal."""
    return False if args.no_progress or args.quiet else None


def _check_input_file(path: str | Path, what: str) -> Path:
    """An input file named on the command line exists (a usage error if not, before any work)."""
    path = Path(path)
    if not path.exists():
        raise UsageError(f"{path}: no such file")
    if path.is_dir():
        raise UsageError(f"{path}: is a directory, not {what}")
    return path


def _cmd_info(args: argparse.Namespace) -> int:
    from ridelog.replay.info import format_modes, log_info

    target = args.target
    if Path(target).suffix == ".mcap" or (Path(target).exists() and not target.endswith(".toml")):
        print(log_info(_check_input_file(target, "an MCAP log")))
        return 0
    from ridelog.recorder.scenario import load_scenario

    scenario = load_scenario(target)
    print(f"scenario: {scenario.name}: {scenario.description}")
    print(f"  duration {scenario.duration:g} s at {scenario.speed:g} m/s, road {scenario.road.kind}, seed {scenario.seed}")
    print("vehicle modes:")
    print("\n".join(format_modes(scenario.vehicle)))
    return 0


def _cmd_replay(args: argparse.Namespace) -> int:
    log = _check_input_file(args.log, "an MCAP log")
    option = "-o" if args.output else ""
    out = check_output_file(args.output or log.with_suffix(".results.parquet"), option, (".parquet", ".csv"))
    rrd = check_output_file(args.rrd, "--rrd", (".rrd",)) if args.rrd else None
    outputs = [(out, option), (rrd, "--rrd")]
    check_apart(outputs, [(log, "the log"), (args.config, "--config")])
    estimators = each_estimator_once(args.estimator)
    from ridelog.api import DEFAULT_ESTIMATORS, IncompleteLog, replay_log

    with output_folders(outputs):  # made now, before the replay; removed again if it fails
        try:  # the results streamed to the file as they come, never held (docs/replay.md)
            run = replay_log(log, estimators or DEFAULT_ESTIMATORS, settings=args.config, wheel_input=args.wheel_input,
                             output=out, results=False, strict=args.strict, rrd=rrd, spawn=args.spawn,
                             connect=args.connect, progress=_progress(args))
        except IncompleteLog as exc:
            _incomplete_warning(log, exc.outcome)
            raise LogError(f"{log}: incomplete log (--strict)") from None
    from ridelog.replay.results.table import format_comparison

    outcome, totals = run.outcome, run.totals
    if not run.complete:
        _incomplete_warning(log, outcome)
    if not args.quiet:
        print(f"replay {log} through {', '.join(run.estimators)} "
              f"(settings {run.settings_path}, wheel motion from {run.settings.wheel_motion.source})")
    print(format_comparison(run.figures))  # without pandas
    if totals.diverged:
        print(f"diverged: {', '.join(totals.diverged)} (see the 'diverged' column)")
    if outcome.wheel_rejected or totals.rejected or outcome.map_rejected:
        print(f"rejected: {outcome.wheel_rejected} wheel samples, {totals.rejected} landmark observations, "
              f"{outcome.map_rejected} map landmarks (non-finite or unknown)")
    if outcome.time_rejected:
        print(f"rejected: {outcome.time_rejected} samples or frames whose log time repeats or goes back")
    if args.quiet:
        print(f"results digest {run.digest}")
        return 0
    print(f"wrote {out} ({totals.rows} rows); results digest {run.digest}")
    if run.rrd:
        print(f"wrote {run.rrd} (open it with: ridelog view {args.rrd})")
    return 0


def _incomplete_warning(log: Path, outcome) -> None:
    print(f"ridelog: warning: {log}: {outcome.status.problem}; replayed {outcome.status.last_ns / 1e9:.3f} s"
          f" ({outcome.lost_seconds:.3f} s of the scenario lost)", file=sys.stderr)


def _cmd_view(args: argparse.Namespace) -> int:
    import subprocess

    path = _check_input_file(args.rrd, "a Rerun recording")
    if path.suffix not in (".rrd", ".mcap"):
        raise UsageError(f"{path}: expected a Rerun .rrd recording (or an .mcap log)")
    try:
        return subprocess.call([sys.executable, "-m", "rerun", str(path)])
    except OSError as exc:
        raise RidelogFailure(f"cannot start the Rerun viewer: {exc}") from None


def _quiet_option(parser: argparse.ArgumentParser, default=False) -> None:
    parser.add_argument("-q", "--quiet", action="store_true", default=default,
                        help="no progress bars and no 'wrote ...' notes: only results, warnings and errors")


class _Parser(argparse.ArgumentParser):
    """argparse with a one-line error, like every other ridelog error (exit status 2)."""

    def error(self, message: str):
        self.exit(2, f"ridelog: error: {message} (see: {self.prog} --help)\n")


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(
        prog="ridelog",
        description="Record half-car bounce/pitch scenarios as MCAP logs, inspect them, replay them through estimators.",
        epilog="Exit status: 0 done, 1 the work failed (a damaged log, a write error), 2 a usage error "
               "(a bad option, file or path, reported before the work starts), 130 interrupted, 141 the reader "
               "of the output went away (`ridelog ... | head`). See docs/cli.md.",
    )
    parser.add_argument("--version", action="version", version=f"ridelog {__version__}")
    _quiet_option(parser)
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
                     help="an estimator: kinetic, kinematic, direct, kinetic-smoother, kinetic-ukf, kinetic-adaptive, "
                          "kinetic-full, kinetic-full-adaptive, a plug-in's name or module:Class "
                          "(repeatable; default: kinetic, kinematic, direct)")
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

    add_study_parsers(sub)

    info = sub.add_parser("info", help="describe a log (topics, counts, rates, scenario, modes) or a scenario")
    info.add_argument("target", help="an .mcap log, or a scenario name / .toml")
    info.set_defaults(func=_cmd_info)

    for command in _subparsers(parser):  # -q after the command too (`ridelog record bump -q`)
        _quiet_option(command, default=argparse.SUPPRESS)
        if not any(action.dest == "no_progress" for action in command._actions):
            command.set_defaults(no_progress=False)
    return parser


def _subparsers(parser: argparse.ArgumentParser) -> list[argparse.ArgumentParser]:
    """Every command's parser, nested ones (`study montecarlo`) included."""
    found = []
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            for child in dict.fromkeys(action.choices.values()):
                found += [child, *_subparsers(child)]
    return found


def main(argv: list[str] | None = None) -> int:
    pin_kernels()  # before numpy loads: the same results on every x86-64 machine (ridelog.cli.blas)
    try:
        try:
            return _run(argv)
        finally:  # the output written now, so that a closed pipe is caught here, not in the interpreter's last flush
            if sys.stdout is not None:
                sys.stdout.flush()
    except BrokenPipeError:  # the reader went away (`ridelog info LOG | head -1`): stop quietly, as Unix tools do
        return _closed_pipe()


def _run(argv: list[str] | None) -> int:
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


def _closed_pipe() -> int:
    """Exit status 141, with stdout (and stderr, if its reader went away too) pointed at /dev/null so that
    the interpreter's final flush of what is still buffered does not fail again (the recipe of Python's
    documentation of `signal`, "Note on SIGPIPE")."""
    _to_devnull(sys.stdout)
    try:
        sys.stderr.flush()
    except BrokenPipeError:  # `ridelog ... 2>&1 | head -1`
        _to_devnull(sys.stderr)
    return CLOSED_PIPE_STATUS


def _to_devnull(stream) -> None:
    try:
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, stream.fileno())
        os.close(devnull)
    except (OSError, ValueError, AttributeError):  # not a file descriptor (a test's capture): nothing to flush there
        pass

"""`ridelog study ...`: the studies' command line, a layer over `ridelog.studies.montecarlo_study(...)`,
`mismatch_study`, `latency_study` and `sensitivity_study`; the options are checked here so that errors
name them."""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import TYPE_CHECKING

from ridelog.errors import ConfigError, UsageError
from ridelog.outputs import check_apart, check_output_dir, check_output_file, output_folders, writing
from ridelog.paths import RUN_CACHE_DIR

if TYPE_CHECKING:
    from ridelog.studies.options import StudyOptions

DEFAULT_CACHE = str(RUN_CACHE_DIR)


def add_parsers(sub) -> None:
    study = sub.add_parser("study", help="Monte Carlo, parameter mismatch and sensitivity studies")
    kinds = study.add_subparsers(dest="study", required=True)

    def common(p, runs: int) -> None:
        p.add_argument("scenario", help="built-in scenario name or .toml path")
        p.add_argument("--runs", type=int, default=runs, help=f"number of runs (default {runs})")
        p.add_argument("--seed", type=int, default=0, help="root seed the run seeds are spawned from")
        p.add_argument("--config", help="estimator settings TOML (default: data/estimators/<scenario>.toml)")
        p.add_argument("--jobs", type=int, default=1, help="local worker processes")
        p.add_argument("--scheduler", metavar="ADDRESS", help="run on a Dask cluster, e.g. tcp://host:8786")
        p.add_argument("--cache", default=DEFAULT_CACHE, help=f"cache of finished runs (default {DEFAULT_CACHE})")
        p.add_argument("--no-cache", action="store_true", help="do not read or write the run cache")
        p.add_argument("--report", metavar="DIR", help="write a Markdown report with tables (CSV, Markdown) and figures (PNG)")
        p.add_argument("--no-progress", action="store_true")

    mc = kinds.add_parser("montecarlo", help="bias and RMSE over time, NEES/NIS, PCRLB over N runs")
    common(mc, 20)
    mc.add_argument("--estimator", action="append", metavar="NAME", help="(repeatable; default: all three)")
    mc.add_argument("--keep-logs", metavar="DIR", help="keep every run's MCAP log in DIR")
    mc.add_argument("--matched", action="store_true", help="truth drawn from the kinetic filter's own model (efficiency check)")
    mc.add_argument("--rrd", metavar="OUT.rrd", help="write the curves to a Rerun recording")
    mc.set_defaults(func=_montecarlo)

    mm = kinds.add_parser("mismatch", help="the paper's Tables 3-5: one filter parameter mismatched at a time")
    common(mm, 20)
    mm.add_argument("--param", action="append", metavar="NAME", help="parameter to mismatch (repeatable; default: the paper's set)")
    mm.add_argument("--scale", type=float, nargs="+", metavar="S", help="scale factors for --param, e.g. 0.5 1.5")
    mm.add_argument("--estimator", action="append", metavar="NAME",
                    help="estimator(s) whose model is mismatched (default kinetic), e.g. kinetic-adaptive")
    mm.set_defaults(func=_mismatch)

    la = kinds.add_parser("latency", help="camera latency: frames at their exposure time vs at their arrival time")
    common(la, 10)
    la.add_argument("--latencies", type=float, nargs="+", default=[0.0, 0.02, 0.05, 0.1], metavar="S",
                    help="camera latencies to sweep [s] (default 0 0.02 0.05 0.1)")
    la.add_argument("--estimator", default="kinetic")
    la.set_defaults(func=_latency)

    se = kinds.add_parser("sensitivity", help="the sensitivity function S(t) of eqs (37)-(40)")
    se.add_argument("scenario")
    se.add_argument("--seed", type=int, help="the scenario's seed (default: the file's)")
    se.add_argument("--report", metavar="DIR")
    se.set_defaults(func=_sensitivity)


def _check_runs(args) -> None:
    if args.runs < 1:
        raise ConfigError(f"--runs must be at least 1 (got {args.runs})")
    if args.jobs < 1:
        raise ConfigError(f"--jobs must be at least 1 (got {args.jobs})")


def each_estimator_once(names: list[str] | None) -> list[str] | None:
    """The `--estimator` names, each given once (a usage error naming the one given twice)."""
    for k, name in enumerate(names or ()):
        if name in names[:k]:
            raise UsageError(f"--estimator {name}: given twice (name each estimator once)")
    return names


def _scenario_file(args: argparse.Namespace) -> Path | None:
    """The study's scenario file (None for a name that is not a built-in one: the study says so)."""
    from ridelog.recorder.scenario import resolve_scenario_path

    try:
        return resolve_scenario_path(args.scenario)
    except ConfigError:
        return None


def _check_outputs(args: argparse.Namespace) -> None:
    """Every output option can be written, and none is an input, before the study runs (a usage error
    otherwise). (An output directory cannot be an input file: an existing file is refused as one.)"""
    if getattr(args, "report", None):
        check_output_dir(args.report, "--report")
    if getattr(args, "rrd", None):
        check_output_file(args.rrd, "--rrd", (".rrd",))
        check_apart([(args.rrd, "--rrd")], [(_scenario_file(args), "the scenario file"), (args.config, "--config")])
    if getattr(args, "keep_logs", None):
        check_output_dir(args.keep_logs, "--keep-logs")
    if not getattr(args, "no_cache", True):
        check_output_dir(args.cache, "--cache")


def _runs_options(args: argparse.Namespace) -> StudyOptions:
    """The options every run-based study takes, from the common options, checked with the outputs and
    the settings file before any run starts."""
    _check_runs(args)
    if isinstance(args.estimator, list):  # montecarlo's and mismatch's repeatable --estimator
        each_estimator_once(args.estimator)
    _check_outputs(args)
    if args.config:
        from ridelog.estimator.config import load_settings

        load_settings(args.config)
    from ridelog.studies.options import StudyOptions

    return StudyOptions(settings=args.config, seed=args.seed, jobs=args.jobs, scheduler=args.scheduler,
                        cache=None if args.no_cache else args.cache,
                        progress=False if args.no_progress or args.quiet else None)


def _wrote(args: argparse.Namespace, path: Path, write) -> None:
    """Write an output after the study (a failure names `path`), then say so unless -q."""
    with writing(path):
        written = write()
    if not args.quiet:
        print(f"wrote {written}")


def _montecarlo(args: argparse.Namespace) -> int:
    options = _runs_options(args)
    from ridelog.estimator.registry import DEFAULT_ESTIMATORS
    from ridelog.studies import montecarlo

    with output_folders([(args.rrd, "--rrd")]):  # made before the runs; removed again if the study fails
        result = montecarlo.montecarlo_study(args.scenario, args.runs, tuple(args.estimator or DEFAULT_ESTIMATORS),
                                             options=options, keep_logs=args.keep_logs, matched=args.matched)
    print(montecarlo.format_summary(result))
    if args.report:
        _wrote(args, Path(args.report), lambda: montecarlo.write_report(result, Path(args.report)))
    if args.rrd:
        from ridelog.studies.rerun_curves import write_curves

        _wrote(args, Path(args.rrd), lambda: write_curves(result, Path(args.rrd)))
    return 0


def _mismatch(args: argparse.Namespace) -> int:
    options = _runs_options(args)
    from ridelog.studies import mismatch
    from ridelog.vehicle.derivatives import PARAMETERS

    variants = mismatch.PAPER_VARIANTS
    if args.param:
        for p in args.param:
            if p not in PARAMETERS:
                raise ConfigError(f"--param {p}: not one of {', '.join(PARAMETERS)}")
        if not args.scale:
            raise ConfigError("--param needs --scale, e.g. --scale 0.5 1.5")
        variants = mismatch.variants_from_scales(tuple(args.param), tuple(args.scale))
    table = mismatch.mismatch_study(args.scenario, args.runs, variants, estimators=tuple(args.estimator or ["kinetic"]),
                                    options=options)
    print(f"Average steady-window RMSE, {args.runs} runs, model mismatched, truth nominal (ours | paper's kinetic):")
    print(mismatch.format_mismatch(table))
    if args.report:
        _wrote(args, Path(args.report), lambda: mismatch.write_mismatch_report(table, Path(args.report), args.runs, args.scenario))
    return 0


def _latency(args: argparse.Namespace) -> int:
    options = _runs_options(args)
    if any(lat < 0 for lat in args.latencies):
        raise ConfigError("--latencies must be >= 0")
    from ridelog.studies import latency

    table = latency.latency_study(args.scenario, args.runs, tuple(args.latencies), estimator=args.estimator, options=options)
    print(f"Steady-window RMSE of {args.estimator}, {args.runs} runs: camera latency handled (exposure time) or ignored (arrival time)")
    print(table.to_string(float_format=lambda v: f"{v:.4g}"))
    if args.report:
        _wrote(args, Path(args.report), lambda: latency.write_latency_report(table, Path(args.report), args.runs, args.scenario))
    return 0


def _sensitivity(args: argparse.Namespace) -> int:
    if args.report:
        check_output_dir(args.report, "--report")
    from ridelog.studies import sensitivity

    result = sensitivity.sensitivity_study(args.scenario, seed=args.seed)
    print(f"Sensitivity S(t) = ∂x/∂λ of eqs (37)-(40) on {args.scenario}; "
          f"largest difference from finite differences of the simulation: {result.largest_difference:.2e} (relative)")
    print("Rank of each parameter per state (1 = most sensitive), raw S and normalised λ·S:")
    print(result.ranks.to_string())
    if args.report:
        _wrote(args, Path(args.report), lambda: sensitivity.write_sensitivity_report(result, Path(args.report)))
    return 0

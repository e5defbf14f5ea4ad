"""The `ridelog` command line: record scenarios, inspect logs (replay and studies follow)."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from ridelog.errors import RidelogError


def _cmd_record(args: argparse.Namespace) -> int:
    from recorder.recorder import record
    from recorder.scenario import load_scenario

    scenario = load_scenario(args.scenario, args.set or [], seed=args.seed, duration=args.duration)
    out = Path(args.output) if args.output else Path(f"{scenario.name}.mcap")
    summary = record(scenario, out, progress=False if args.no_progress else None)
    print(f"wrote {summary.path} ({summary.total} messages, {summary.path.stat().st_size / 1e3:.1f} kB)")
    return 0


def _cmd_info(args: argparse.Namespace) -> int:
    from replay.info import format_modes, log_info

    target = args.target
    if Path(target).suffix == ".mcap" or (Path(target).exists() and not target.endswith(".toml")):
        print(log_info(target))
        return 0
    from recorder.scenario import load_scenario

    scenario = load_scenario(target)
    print(f"scenario: {scenario.name}: {scenario.description}")
    print(f"  duration {scenario.duration:g} s at {scenario.speed:g} m/s, road {scenario.road.kind}, seed {scenario.seed}")
    print("vehicle modes:")
    print("\n".join(format_modes(scenario.vehicle)))
    return 0


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="ridelog",
        description="Record half-car bounce/pitch scenarios as MCAP logs and inspect them.",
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

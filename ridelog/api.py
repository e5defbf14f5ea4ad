"""The Python API: record a scenario, replay a log through estimators (docs/api.md).

The command line (`ridelog.cli`) is a layer over these functions: `ridelog record` is `record`,
`ridelog replay` is `replay_log` (it picks the settings from the log in the same way and prints the same digest).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from functools import cached_property
from pathlib import Path
from typing import TYPE_CHECKING, Any, Literal, get_args

from ridelog.errors import LogError, RidelogFailure, UsageError
from ridelog.outputs import check_apart, check_output_file, output_folders, write_reason

if TYPE_CHECKING:
    import pandas as pd

    from ridelog.estimator.base import Estimator
    from ridelog.estimator.config import EstimatorSettings
    from ridelog.recorder.recorder import RecordSummary
    from ridelog.recorder.scenario import Scenario
    from ridelog.replay.logfile import LogSummary
    from ridelog.replay.results.sink import ResultsTotals
    from ridelog.replay.results.table import ComparisonFigures

#: Where the wheel motion x_w comes from (`--wheel-input`): the accelerometers or the paper's wheel states.
WheelInput = Literal["accelerometer", "wheel-state"]

#: The estimators `replay_log` runs when none are named (those of `ridelog.estimator.registry`).
DEFAULT_ESTIMATORS = ("kinetic", "kinematic", "direct")


def record(
    scenario: str | Path | Scenario, output: str | Path, *, seed: int | None = None, duration: float | None = None,
    overrides: Mapping[str, Any] | Iterable[str] | None = None, progress: bool | None = False,
) -> Path:
    """Simulate a scenario (a built-in name, a .toml path or a `Scenario`) and write its MCAP log to `output`.

    `overrides` set scenario parameters by dotted key, as ``{"camera.rate_hz": 20}`` or ``["camera.rate_hz=20"]``
    (a `Scenario` object is used as it is). Before the work, as `ridelog record`: a duration longer than a log can
    hold raises `ConfigError`, and a log the disk it goes to cannot hold `UsageError` (`record_scenario`); a
    recording that fails removes its `output.part`.
    """
    from ridelog.recorder.scenario import Scenario, load_scenario, resolve_scenario_path

    source = None
    if isinstance(scenario, Scenario):
        scenario = _with_overrides(scenario, seed, duration, overrides)
    else:
        source = resolve_scenario_path(scenario)
        scenario = load_scenario(scenario, override_items(overrides), seed=seed, duration=duration)
    return record_scenario(scenario, Path(output), source=source, progress=progress).path


def record_scenario(
    scenario: Scenario, output: Path, *, option: str = "", source: Path | None = None, progress: bool | None = False,
) -> RecordSummary:
    """`record` of a validated scenario, as `ridelog record` runs it too (`option`: the option that named `output`,
    "-o", or "" for none; `source`: the scenario file). Before the work: `output` must not be the scenario file,
    and the disk it goes to must hold the log (estimated by `ridelog.recorder.recorder.estimate_size`); then the
    missing folders are made (removed again if the recording fails) and the log is recorded. Returns what was
    written (the path, the messages per channel)."""
    from ridelog.recorder.recorder import check_log_fits
    from ridelog.recorder.recorder import record as write_log

    check_apart([(output, option)], [(source, "the scenario file")])
    check_log_fits(scenario, output, f"{option} {output}" if option else str(output))
    with output_folders([(output, option)]):  # the missing folders made now, removed if the recording fails
        return write_log(scenario, output, progress=progress)


def _with_overrides(scenario: Scenario, seed: int | None, duration: float | None, overrides) -> Scenario:
    """A `Scenario` with a seed, duration and overrides applied, validated again."""
    from ridelog.recorder.scenario import scenario_to_dict, scenario_with_overrides

    extra = {item: f"--set {item}" for item in override_items(overrides)}
    if seed is not None:
        extra[f"seed={seed}"] = f"--seed {seed}"
    if duration is not None:
        extra[f"duration={duration!r}"] = f"--duration {duration:.10g}"
    if not extra:
        return scenario
    return scenario_with_overrides(scenario_to_dict(scenario), extra, f"scenario {scenario.name}")


def override_items(overrides: Mapping[str, Any] | Iterable[str] | None) -> list[str]:
    """Overrides as 'dotted.key=value' items (a mapping's values written as TOML values)."""
    if not overrides:
        return []
    if isinstance(overrides, Mapping):
        import tomli_w

        return [f"{key}={tomli_w.dumps({'v': value}).partition('=')[2].strip()}" for key, value in overrides.items()]
    if isinstance(overrides, str):
        return [overrides]
    return list(overrides)


@dataclass(frozen=True, eq=False)
class Replay:
    """A log replayed through estimators: the per-frame results (the table `ridelog replay` writes;
    None when replayed with `results=False`), their comparison with the truth (RMSE and bias over the
    steady window: `comparison`, a pandas table made from `figures` on first use) and their digest."""

    log: Path
    estimators: tuple[str, ...]  # the estimators' names, as in the results
    settings: EstimatorSettings
    settings_path: Path | None  # the settings file, None when the settings were given as an object
    results: pd.DataFrame | None
    figures: ComparisonFigures
    digest: str
    outcome: Any  # ridelog.replay.engine.ReplayOutcome: counts, rejected samples, the log's status
    rrd: Path | None = None  # the Rerun recording written, if any
    output: Path | None = None  # the results file written, if any
    totals: ResultsTotals | None = None  # rows, estimators flagged as diverged, landmark observations rejected

    @cached_property
    def comparison(self) -> pd.DataFrame:
        """RMSE and bias per estimator and window (rows) and statistic and state (columns)."""
        return self.figures.frame()

    @property
    def summary(self) -> LogSummary:
        """The log's summary: channels, counts, the scenario's metadata."""
        return self.outcome.summary

    @property
    def complete(self) -> bool:
        """Whether the whole log was readable (a truncated log is replayed as far as it goes)."""
        return self.outcome.status.complete


class IncompleteLog(LogError):
    """`replay_log(..., strict=True)` of a log that is not readable to its end: nothing was written to
    `output`. `outcome` is the replay's (what was read, how far)."""

    def __init__(self, message: str, outcome: Any) -> None:
        super().__init__(message)
        self.outcome = outcome


def replay_log(
    log: str | Path, estimators: str | Iterable[str | type[Estimator] | Estimator] = DEFAULT_ESTIMATORS, *,
    settings: str | Path | EstimatorSettings | None = None, wheel_input: WheelInput | None = None,
    output: str | Path | None = None, results: bool = True, strict: bool = False, batch_frames: int | None = None,
    rrd: str | Path | None = None, spawn: bool = False, connect: str | None = None, progress: bool | None = False,
) -> Replay:
    """Replay a log through estimators (names, classes or instances) in one pass.

    `settings`: a settings file or `EstimatorSettings`; by default the file for the log's scenario
    (data/estimators/<scenario>.toml, else default.toml), as `ridelog replay` chooses it. `wheel_input`
    ("accelerometer" or "wheel-state") overrides where the wheel motion comes from. `output` writes the
    results table (.parquet or .csv). `results=False` holds no table (`Replay.results` is None): the rows
    are streamed, `batch_frames` frames at a time, to `output` if any, and the comparison table and the
    digest computed as they come (the same as with the table in memory), so memory does not grow with the
    log (docs/replay.md). `strict`: a log not readable to its end raises `IncompleteLog` and leaves
    `output` as it was. `rrd` writes a Rerun recording of the replay; `spawn` opens a viewer, `connect`
    streams to one at that URL.
    """
    log = Path(log)
    if output is not None:
        output = check_output_file(output, "", (".parquet", ".csv"))
    rrd = check_output_file(rrd, "", (".rrd",)) if rrd else None
    check_apart([(output, ""), (rrd, "")],
                [(log, "the log"), (settings if isinstance(settings, (str, Path)) else None, "the settings file")])
    settings, settings_path = choose_settings(log, settings)
    if wheel_input:
        if wheel_input not in get_args(WheelInput):
            raise UsageError(f"wheel_input: expected one of {', '.join(get_args(WheelInput))}, got {wheel_input!r}")
        settings = dataclasses.replace(settings, wheel_motion=dataclasses.replace(settings.wheel_motion, source=wheel_input))
    built = build_estimators(estimators, settings)
    # The outputs' missing folders, then the engine and the results (numba; pandas for a table held), once
    # the log, settings and estimators are known good; the folders made are removed if the replay fails.
    with output_folders([(output, ""), (rrd, "")]):
        viewer = _RerunOutput.open(log, settings_path, rrd, spawn, connect) if (rrd or spawn or connect) else None
        run = _ReplayRun(log, built, settings, viewer, progress)
        try:
            if results:
                table, figures, digest_, totals, outcome = run.held(output, strict)
            else:
                table = None
                figures, digest_, totals, outcome = run.streamed(output, strict, batch_frames)
        except BaseException:
            if viewer:
                viewer.discard()  # a failed replay leaves no partial recording (and the user's .rrd as it was)
            raise
    return Replay(log=log, estimators=tuple(e.name for e in built), settings=settings, settings_path=settings_path,
                  results=table, figures=figures, digest=digest_, outcome=outcome, rrd=rrd,
                  output=output, totals=totals)


@dataclass(frozen=True)
class _ReplayRun:
    """One replay of `replay_log`, the table held in memory or streamed to the output."""

    log: Path
    estimators: list[Estimator]
    settings: EstimatorSettings
    viewer: _RerunOutput | None
    progress: bool | None

    def _replay(self, results=None):
        from ridelog.replay.engine import replay_log as run_engine

        sinks = (self.viewer.sink,) if self.viewer else ()
        return run_engine(self.log, self.estimators, self.settings, progress=self.progress, sinks=sinks, results=results)

    def held(self, output: Path | None, strict: bool):
        """(table, figures, digest, totals, outcome), the table in memory (written to `output` if given)."""
        from ridelog.replay.results.schema import ResultsSchema
        from ridelog.replay.results.sink import ResultsTotals
        from ridelog.replay.results.table import digest, results_frame, table_figures, write_results

        outcome = self._replay()
        table = results_frame(list(outcome.rows), ResultsSchema.of(self.estimators, outcome.summary))
        figures = table_figures(table)
        _check_complete(self.log, outcome, strict)
        if self.viewer:
            self.viewer.close(figures.frame())
        if output is not None:
            write_results(table, output)
        return table, figures, digest(table), ResultsTotals.of(table), outcome

    def streamed(self, output: Path | None, strict: bool, batch_frames: int | None):
        """(figures, digest, totals, outcome), the rows streamed to `output` as they come, never held."""
        from ridelog.replay.results.sink import BATCH_FRAMES, StreamedResults

        stream = StreamedResults(output, batch_frames=batch_frames or BATCH_FRAMES)
        try:
            outcome = self._replay(results=stream)
            streamed = stream.finish()
            _check_complete(self.log, outcome, strict)
            if self.viewer:
                self.viewer.close(streamed.figures.frame())
        except BaseException:
            stream.discard()
            raise
        stream.commit()
        return streamed.figures, streamed.digest, streamed.totals, outcome


def _check_complete(log: Path, outcome, strict: bool) -> None:
    if strict and not outcome.status.complete:
        raise IncompleteLog(f"{log}: incomplete log ({outcome.status.problem})", outcome)


def choose_settings(log: Path, settings: str | Path | EstimatorSettings | None) -> tuple[EstimatorSettings, Path | None]:
    """The settings for a log and the file they came from: the given file or object, else the log's scenario's file."""
    from ridelog.estimator.config import EstimatorSettings, load_settings, settings_path_for

    if isinstance(settings, EstimatorSettings):
        return settings, None
    if settings is None:
        from ridelog.replay.logfile import read_summary

        scenario = read_summary(log).metadata.get("ridelog.run", {}).get("scenario")
        path = settings_path_for(scenario)
    else:
        path = Path(settings)
    return load_settings(path), path


def build_estimators(estimators, settings: EstimatorSettings) -> list[Estimator]:
    """Estimators from names, classes (built from the settings) or instances, in order; each once (the
    results tell them apart by name): one given twice is a `UsageError` naming it."""
    from ridelog.estimator.base import Estimator
    from ridelog.estimator.registry import build_estimator, make_estimator

    items = [estimators] if isinstance(estimators, str) else list(estimators)
    for k, item in enumerate(items):
        if any(item is other or (isinstance(item, str) and item == other) for other in items[:k]):
            raise UsageError(f"estimator {_estimator_label(item)!r} given twice")
    built = []
    for item in items:
        if isinstance(item, Estimator):
            built.append(item)
        elif isinstance(item, type):
            built.append(build_estimator(item, settings))
        else:
            built.append(make_estimator(item, settings))
    names = [e.name for e in built]
    for k, name in enumerate(names):
        if name in names[:k]:  # e.g. "kinetic" and the module:Class of its class
            raise UsageError(f"estimators {_estimator_label(items[names.index(name)])!r} and "
                             f"{_estimator_label(items[k])!r} are both named {name!r} (each estimator once)")
    return built


def _estimator_label(item) -> str:
    """How an estimator given to `replay_log` is named in a message: its name, class name or instance's name."""
    if isinstance(item, str):
        return item
    if isinstance(item, type):
        return f"{item.__module__}:{item.__qualname__}"
    return getattr(item, "name", type(item).__name__)


@dataclass(frozen=True)
class _RerunOutput:
    """A Rerun recording of a replay: the stream, the engine's sink, and the .rrd being written."""

    stream: Any
    sink: Any
    rrd: Path | None
    partial: Path | None

    @classmethod
    def open(cls, log: Path, settings_path: Path | None, rrd, spawn: bool, connect: str | None) -> _RerunOutput:
        from ridelog.viewer.recording import RerunRecording, open_stream

        partial = None
        if rrd:
            rrd = check_output_file(rrd, "", (".rrd",))
            partial = rrd.with_name(rrd.name + ".part")
            try:
                rrd.parent.mkdir(parents=True, exist_ok=True)
            except OSError as exc:
                raise UsageError(f"{rrd}: cannot write: {exc.strerror or exc}") from None
        try:
            stream = open_stream(f"ridelog-{log.stem}", rrd=partial, spawn=spawn, connect=connect)
        except (OSError, RuntimeError) as exc:  # Rerun reports a file it cannot create as a RuntimeError
            if partial is None or str(partial) not in str(exc):
                raise
            raise UsageError(f"{rrd}: cannot write: {write_reason(exc, partial, rrd)}") from None
        try:
            settings_text = settings_path.read_text(encoding="utf-8") if settings_path else ""
        except OSError:
            settings_text = ""
        return cls(stream, RerunRecording(stream, settings_text=settings_text), rrd or None, partial)

    def discard(self) -> None:
        """After a failed replay: the stream closed and the partial recording removed."""
        try:
            self.stream.disconnect()
        except Exception:  # noqa: BLE001  (closing what failed must not hide the failure)
            pass
        if self.partial is not None:
            self.partial.unlink(missing_ok=True)

    def close(self, comparison: pd.DataFrame) -> None:
        from ridelog.viewer.recording import comparison_markdown

        self.sink.finish(comparison_markdown(comparison))
        self.stream.flush()
        self.stream.disconnect()
        if self.partial is not None and self.rrd is not None:
            try:
                self.partial.replace(self.rrd)
            except OSError as exc:
                if self.partial.is_file():
                    self.partial.unlink()  # the recording just made, not the user's file
                raise RidelogFailure(f"{self.rrd}: cannot write: {write_reason(exc, self.partial, self.rrd)}") from None


__all__ = ["DEFAULT_ESTIMATORS", "IncompleteLog", "Replay", "WheelInput", "record", "replay_log"]

"""`ridelog info`: what a log holds, in a few lines a person can read."""

from __future__ import annotations

from pathlib import Path

from ridelog.replay.logfile import RECORD_ERRORS, ChannelInfo, LogSummary, read_summary, scan
from ridelog.vehicle import HalfCarModel, VehicleParameters, modal_analysis


def vehicle_from_log(summary: LogSummary) -> VehicleParameters | None:
    """The vehicle parameters recorded in the log's scenario metadata, if present."""
    params = summary.scenario_parameters()
    fields = {k.split(".", 1)[1]: v for k, v in params.items() if k.startswith("vehicle.")}
    return VehicleParameters(**fields) if fields else None


def format_modes(params: VehicleParameters) -> list[str]:
    lines = [f"  {'mode':<16}{'f_n [Hz]':>9}{'f_d [Hz]':>10}{'zeta':>7}   shape |x1, x2, x_c, L/2·θ|"]
    for m in modal_analysis(HalfCarModel(params)):
        shape = ", ".join(f"{x:.3f}" for x in m.shape)
        lines.append(
            f"  {m.name:<16}{m.natural_frequency_hz:>9.3f}{m.damped_frequency_hz:>10.3f}"
            f"{m.damping_ratio:>7.3f}   {shape}"
        )
    return lines


def _measured_rate(ch: ChannelInfo, duration_s: float | None) -> float:
    """Messages per second: over the scenario's duration, or between the first and last message."""
    if duration_s:
        return ch.count / duration_s
    if ch.first_ns is not None and ch.last_ns is not None and ch.last_ns > ch.first_ns:
        return (ch.count - 1) / ((ch.last_ns - ch.first_ns) / 1e9)
    return 0.0


def format_info(summary: LogSummary) -> str:
    run = summary.metadata.get("ridelog.run", {})
    state = "complete" if summary.complete else "INCOMPLETE"
    lines = [
        f"log:       {summary.path} ({summary.size / 1e3:.1f} kB, {state}, {summary.chunks or '?'} chunks"
        f"{', ' + summary.library if summary.library else ''})",
    ]
    if not summary.complete:
        lines.append(f"problem:   {summary.problem}")
        lines.append(f"readable:  {summary.readable_bytes} of {summary.size} bytes; counts below are what survived")
    if run:
        lines.append(
            f"scenario:  {run.get('scenario', '?')} (seed {run.get('seed', '?')}), road {run.get('road', '?')}, "
            f"initial {run.get('initial', '?')}, wheel-state channel {run.get('wheel_state', '?')}"
        )
    nominal = float(run.get("duration_s", "nan")) if run else float("nan")
    lines.append(
        f"duration:  {summary.duration_s:.3f} s of messages ({summary.start_ns / 1e9:.3f} to {summary.end_ns / 1e9:.3f} s)"
        + (f", scenario {nominal:g} s" if run else "")
    )
    lines.append(f"  {'topic':<20}{'schema':<28}{'messages':>9}{'rate [Hz]':>11}{'nominal':>9}  units")
    for topic, ch in summary.channels.items():
        nominal_rate = float(ch.metadata.get("rate_hz", "0") or 0)
        measured = _measured_rate(ch, nominal if run and summary.complete else None) if nominal_rate else 0.0
        lines.append(
            f"  {topic:<20}{ch.schema:<28}{ch.count:>9}{measured:>11.2f}"
            f"{(f'{nominal_rate:g}' if nominal_rate else 'once'):>9}  {ch.metadata.get('units', '')}"
        )
    if summary.attachments:
        lines.append("attachments: " + ", ".join(f"{n} ({len(d)} B)" for n, d in summary.attachments.items()))
    params = vehicle_from_log(summary)
    if params is not None:
        lines.append("vehicle modes (from the log's Table 1 parameters):")
        lines.extend(format_modes(params))
    return "\n".join(lines)


def damaged_chunk(path: Path) -> str:
    """Where the first chunk whose records do not decompress or do not match their CRC is ("" if none):
    a log whose summary checks can still hold a damaged chunk, which only reading it finds."""
    from mcap.opcode import Opcode
    from mcap.stream_reader import CRCValidationError

    from ridelog.replay.file_records import Damage, decompress, read_chunk, records

    size = path.stat().st_size
    with open(path, "rb") as f:
        f.seek(8)
        try:
            for offset, opcode, _, body in records(f, size):
                if opcode == Opcode.CHUNK and body is not None:
                    try:
                        decompress(read_chunk(body))
                    except (*RECORD_ERRORS, CRCValidationError) as exc:
                        return f"the chunk at byte {offset} is damaged ({type(exc).__name__})"
        except Damage as damage:
            return f"the record at byte {damage.offset}: {damage.why}"
    return ""


def log_info(path: str | Path) -> str:
    """`ridelog info LOG`: the summary, and for a log whose summary checks, every chunk read and checked too;
    a damaged log is shown with the counts of what could be read before the damage."""
    summary = read_summary(path)
    if summary.complete:
        problem = damaged_chunk(summary.path)
        if problem:
            summary = scan(summary.path)  # what survives up to the damage
            summary.complete, summary.problem = False, summary.problem or problem
    return format_info(summary)

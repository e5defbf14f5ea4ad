"""Where a recording goes: an .rrd file and/or a viewer, and its default layout sent with it."""

from __future__ import annotations

from pathlib import Path

import rerun as rr


def open_stream(recording_id: str, rrd: Path | None = None, spawn: bool = False, connect: str | None = None) -> rr.RecordingStream:
    """A RecordingStream writing to an .rrd file and/or a viewer. Only our own `time` timeline is
    kept (no wall-clock log_time or log_tick), so the recording depends on the log alone."""
    rec = rr.RecordingStream("ridelog", recording_id=recording_id)
    rec.set_log_time_enabled(False)
    rec.set_log_tick_enabled(False)
    sinks = []
    if rrd is not None:
        sinks.append(rr.FileSink(str(rrd)))
    if spawn:
        rr.spawn(connect=False)
        sinks.append(rr.GrpcSink())
    if connect:
        sinks.append(rr.GrpcSink(connect))
    if sinks:
        rec.set_sinks(*sinks)
    return rec


def send_blueprint(rec: rr.RecordingStream, blueprint) -> None:
    rec.send_blueprint(blueprint, make_active=True, make_default=True)

"""The time series of a recording, each sent as one column per flush: the samples (wheel
accelerometers, road inputs, truth), each estimator's estimates and errors with their ±2σ bands (a
band: two scalars a row), its parameters and the states it reports beyond the body."""

from __future__ import annotations

import numpy as np
import rerun as rr

from ridelog.vehicle.halfcar import BODY_STATE
from ridelog.viewer.buffers import RowBuffer
from ridelog.viewer.fields import BODY_TRUTH, HAS_TRUTH, TRUTH_BODY, TRUTH_FIELDS, VAR, WHEEL_TRUTH, X
from ridelog.viewer.send import Sender, time_column
from ridelog.viewer.style import faded

_SIDES = ("front", "rear")


def send_accelerations(send: Sender, accel: np.ndarray) -> None:
    """Rows of t, front, rear: /wheel/{front,rear}/accel."""
    times = time_column(accel[:, 0])
    for i, side in enumerate(_SIDES):
        send.scalars(f"/wheel/{side}/accel", times, accel[:, 1 + i])


def send_road(send: Sender, road: np.ndarray) -> None:
    """Rows of t and the RoadInput fields: /road/{front,rear}."""
    times = time_column(road[:, 0])
    for i, side in enumerate(_SIDES):
        send.scalars(f"/road/{side}", times, road[:, 1 + i])


def send_truth(send: Sender, times: rr.TimeColumn, fields: np.ndarray) -> None:
    """TruthState rows: /truth/<state> of the body's states."""
    for i, name in enumerate(BODY_STATE):
        send.scalars(f"/truth/{name}", times, fields[:, TRUTH_BODY.start + i])


def send_wheel_truth(send: Sender, times: rr.TimeColumn, fields: np.ndarray) -> None:
    """TruthState rows: /truth/<state> of the wheel states (beside an estimator's)."""
    for name in WHEEL_TRUTH:
        send.scalars(f"/truth/{name}", times, fields[:, TRUTH_FIELDS.index(name)])


def send_estimates(send: Sender, name: str, rows: np.ndarray, t: np.ndarray, times: rr.TimeColumn) -> None:
    """An estimator's buffered rows (`viewer.fields`, at times t): each body state's estimate with its
    ±2σ band, and where the truth is known its error with the error's ±2σ."""
    x = rows[:, X]
    two_sd = 2 * np.sqrt(np.clip(rows[:, VAR], 0.0, None))
    upper, lower = x + two_sd, x - two_sd
    has_truth = rows[:, HAS_TRUTH] > 0
    any_truth, every = bool(has_truth.any()), bool(has_truth.all())
    if any_truth:
        error = x[has_truth] - rows[has_truth, BODY_TRUTH]
        error_sd = two_sd if every else two_sd[has_truth]
        error_times = times if every else time_column(t[has_truth])
    for i, state in enumerate(BODY_STATE):
        base = f"/estimate/{name}/{state}"
        send.scalars(base, times, x[:, i])
        send.band(f"{base}/band", times, upper[:, i], lower[:, i])
        if any_truth:
            base = f"/error/{name}/{state}"
            send.scalars(base, error_times, error[:, i])
            send.band(f"{base}/band", error_times, error_sd[:, i], -error_sd[:, i])


def send_states(send: Sender, name: str, states: tuple[str, ...], times: rr.TimeColumn, values: np.ndarray,
                two_sd: np.ndarray) -> None:
    """The states beyond the body an estimator reports, each with its ±2σ band."""
    for i, state in enumerate(states):
        base = f"/estimate/{name}/{state}"
        send.scalars(base, times, values[:, i])
        send.band(f"{base}/band", times, values[:, i] + two_sd[:, i], values[:, i] - two_sd[:, i])


def send_parameter(send: Sender, base: str, block: np.ndarray) -> None:
    """An estimated parameter's rows of t, value, σ: the value and its ±2σ band."""
    times = time_column(block[:, 0])
    value, two_sigma = block[:, 1], 2 * block[:, 2]
    send.scalars(base, times, value)
    send.band(f"{base}/band", times, value + two_sigma, value - two_sigma)


def send_parameters(send: Sender, name: str, parameters: dict[str, RowBuffer], styled: set[str], c: tuple[int, int, int]) -> None:
    """An estimator's buffered parameters; the style of each (colour c) logged with its first rows."""
    for param, buffer in parameters.items():
        block = buffer.take()
        if len(block):
            base = f"/parameters/{name}/{param}"
            if base not in styled:  # parameters appear with the first report that has them
                styled.add(base)
                label = f"{name} {param}"
                send.static(base, rr.SeriesLines(colors=[c], names=[label], widths=[1.5]))
                send.static(f"{base}/band", rr.SeriesLines(colors=[faded(c)] * 2, names=[label] * 2, widths=[0.7] * 2))
            send_parameter(send, base, block)

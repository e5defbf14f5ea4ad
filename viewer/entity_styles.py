"""The look of every entity a recording fills (colours, names, widths), logged once, static, at its
beginning: each estimator in its colour, its ±2σ bands faded, the truth in `style.TRUTH`."""

from __future__ import annotations

import rerun as rr

from ridelog.vehicle.camera import CameraGeometry
from ridelog.vehicle.halfcar import BODY_STATE
from ridelog.viewer.fields import WHEEL_TRUTH
from ridelog.viewer.scene import WHEEL_RADIUS
from ridelog.viewer.send import Sender
from ridelog.viewer.style import TRUTH, color, faded


def _lines(c, name: str, width: float) -> rr.SeriesLines:
    return rr.SeriesLines(colors=[c], names=[name], widths=[width])


def _band(c, name: str) -> rr.SeriesLines:
    """A band's two lines (+2σ, −2σ), both carrying the name: one legend entry per estimator."""
    return rr.SeriesLines(colors=[faded(c)] * 2, names=[name] * 2, widths=[0.7] * 2)


def log_styles(send: Sender, names: list[str], camera_names: list[str], state_names: dict[str, tuple[str, ...]],
               geometry: CameraGeometry) -> None:
    """The styles of the estimators `names` (those in `camera_names` with NIS, iterations and predicted
    points; those in `state_names` with their states beyond the body and wheels), and of the samples."""
    log = send.static
    for state in BODY_STATE:
        log(f"/truth/{state}", _lines(TRUTH, "truth", 2.0))
    for k, name in enumerate(names):
        c = color(name, k)
        for state in BODY_STATE:
            log(f"/estimate/{name}/{state}", _lines(c, name, 1.5))
            log(f"/error/{name}/{state}", _lines(c, f"{name} error", 1.5))
            log(f"/estimate/{name}/{state}/band", _band(c, name))
            log(f"/error/{name}/{state}/band", _band(c, f"{name} error"))
        for state in state_names.get(name, ()):
            log(f"/estimate/{name}/{state}", _lines(c, f"{name} {state}", 1.5))
            log(f"/estimate/{name}/{state}/band", _band(c, f"{name} {state}"))
        if state_names.get(name):
            log(f"/world/{name}/wheels", rr.Points3D.from_fields(radii=[WHEEL_RADIUS], colors=[(*c, 120)]))
        if name in camera_names:
            log(f"/nis/{name}", rr.SeriesPoints(colors=[c], names=[f"{name} NIS"], marker_sizes=[2.0]))
            log(f"/iterations/{name}", rr.SeriesPoints(colors=[c], names=[name], marker_sizes=[2.0]))
            log(f"/nis/{name}/chi2_band", rr.SeriesLines(colors=[(160, 160, 160)] * 2, names=["95 % χ² band"] * 2, widths=[1.0] * 2))
            log(f"/camera/image/predicted/{name}", rr.Points2D.from_fields(colors=[c], radii=[6.0]))
    if state_names:
        for state in WHEEL_TRUTH:
            log(f"/truth/{state}", _lines(TRUTH, "truth", 2.0))
    for side, c in (("front", (220, 80, 80)), ("rear", (80, 160, 220))):
        log(f"/wheel/{side}/accel", _lines(c, f"{side} wheel accelerometer", 0.8))
        log(f"/road/{side}", _lines(c, f"road under {side} tyre", 1.2))
    log("/camera/image/observed", rr.Points2D.from_fields(colors=[TRUTH], radii=[10.0], show_labels=[True]))
    log("/camera/image/frame", rr.Boxes2D(mins=[0, 0], sizes=[geometry.columns, geometry.rows], colors=[(90, 90, 90)]))

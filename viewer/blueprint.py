"""The default layout: a user opens the recording and sees truth against estimates at once."""

from __future__ import annotations

import rerun.blueprint as rrb

from ridelog.vehicle.halfcar import BODY_STATE
from ridelog.viewer.style import EXTRA_STATE_LABELS, EXTRA_STATE_TRUTH, PARAMETER_LABELS, STATE_LABELS


def _by_order(names, order: list[str]) -> list[str]:
    """The names sorted by their place in `order`, any other after them (alphabetically)."""
    return sorted(names, key=lambda s: (order.index(s) if s in order else len(order), s))


def _state_views(estimators: list[str], legend: rrb.PlotLegend) -> list[rrb.TimeSeriesView]:
    """A plot per body state: the truth and each estimate with its ±2σ band."""
    return [
        rrb.TimeSeriesView(
            name=STATE_LABELS[s],
            contents=[f"/truth/{s}"] + [f"/estimate/{e}/{s}/**" for e in estimators],
            plot_legend=legend,
        )
        for s in BODY_STATE
    ]


def _error_views(estimators: list[str], legend: rrb.PlotLegend) -> list[rrb.TimeSeriesView]:
    """A plot per body state: each estimate's error against its own ±2σ."""
    return [
        rrb.TimeSeriesView(name=f"error {s}", contents=[f"/error/{e}/{s}/**" for e in estimators], plot_legend=legend)
        for s in BODY_STATE
    ]


def _parameter_views(parameters: dict[str, tuple[str, ...]] | None, legend: rrb.PlotLegend) -> list[rrb.TimeSeriesView]:
    """A plot per estimated parameter (their scales differ by 10³), each estimate with its ±2σ; in eq (34)'s
    order (W_A, M_B, I_yy first), any other name after them."""
    names = _by_order({p for ps in (parameters or {}).values() for p in ps}, list(PARAMETER_LABELS))
    return [
        rrb.TimeSeriesView(name=f"{PARAMETER_LABELS.get(p, p)} ±2σ",
                           contents=[f"/parameters/{e}/{p}/**" for e, ps in parameters.items() if p in ps], plot_legend=legend)
        for p in names
    ]


def _extra_views(states: dict[str, tuple[str, ...]] | None, legend: rrb.PlotLegend) -> list[rrb.TimeSeriesView]:
    """A tab per state beyond the body (the wheels, biases and roads of the estimators that report
    them): its estimates with ±2σ beside its truth."""
    extra = _by_order({s for ss in (states or {}).values() for s in ss}, list(EXTRA_STATE_LABELS))
    return [
        rrb.TimeSeriesView(name=EXTRA_STATE_LABELS.get(s, s),
                           contents=([EXTRA_STATE_TRUTH[s]] if s in EXTRA_STATE_TRUTH else [])
                           + [f"/estimate/{e}/{s}/**" for e, ss in states.items() if s in ss], plot_legend=legend)
        for s in extra
    ]


def _scene_column(image_size: tuple[int, int], legend: rrb.PlotLegend) -> rrb.Vertical:
    """The 3-D scene, the camera's image plane, the scenario and comparison documents, the wheel inputs."""
    wheels = rrb.TimeSeriesView(name="wheel accelerations [m/s²]", contents=["/wheel/**"], plot_legend=legend)
    road = rrb.TimeSeriesView(name="road inputs [m]", contents=["/road/**"], plot_legend=legend)
    columns, rows = image_size
    image = rrb.Spatial2DView(
        name="camera image plane", origin="/camera/image",
        visual_bounds=rrb.VisualBounds2D(x_range=[0, columns], y_range=[0, rows]),
    )
    # paper axes: X up, Y right, Z forward; look from behind, left and above at the road ahead
    scene = rrb.Spatial3DView(
        name="vehicle, road, landmarks", origin="/world",
        eye_controls=rrb.EyeControls3D(position=[6.0, -16.0, -9.0], look_target=[-4.0, 0.0, 12.0], eye_up=[1.0, 0.0, 0.0]),
    )
    docs = rrb.Tabs(
        rrb.TextDocumentView(name="comparison", origin="/comparison"),
        rrb.TextDocumentView(name="scenario", origin="/scenario"),
    )
    return rrb.Vertical(scene, rrb.Horizontal(image, docs), rrb.Tabs(wheels, road), name="scene")


def build_blueprint(estimators: list[str], camera_estimators: list[str], image_size: tuple[int, int],
                    parameters: dict[str, tuple[str, ...]] | None = None,
                    states: dict[str, tuple[str, ...]] | None = None) -> rrb.Blueprint:
    """Left: the five states, truth and estimates with ±2σ bands. Middle: errors against their own
    ±2σ (and, for self-calibrating estimators, each estimated parameter with its ±2σ, `parameters`:
    estimator → parameter names), NIS against its 95 % χ² band, iterations. Below the states, for
    estimators reporting states beyond the body (`states`: estimator → state names), a tab for each
    such state, its estimates with ±2σ beside its truth. Right: the 3-D scene, the camera's image
    plane, wheel inputs, and the scenario and comparison documents."""
    legend = rrb.PlotLegend(corner=rrb.Corner2D.RightTop)
    extra_views = _extra_views(states, legend)
    nis = rrb.TimeSeriesView(name="NIS vs 95 % χ² band", contents=[f"/nis/{e}/**" for e in camera_estimators], plot_legend=legend)
    iterations = rrb.TimeSeriesView(name="IEKF iterations", contents=[f"/iterations/{e}" for e in camera_estimators], plot_legend=legend)
    errors = rrb.Tabs(*_error_views(estimators, legend), *_parameter_views(parameters, legend), name="errors")
    return rrb.Blueprint(
        rrb.Horizontal(
            rrb.Vertical(*_state_views(estimators, legend),
                         *([rrb.Tabs(*extra_views, name="wheels, biases, roads")] if extra_views else []), name="states"),
            rrb.Vertical(errors, nis, iterations, name="errors and consistency"),
            _scene_column(image_size, legend),
            column_shares=[2, 2, 3],
        ),
        rrb.BlueprintPanel(state="collapsed"),
        rrb.SelectionPanel(state="collapsed"),
        rrb.TimePanel(state="collapsed"),
    )

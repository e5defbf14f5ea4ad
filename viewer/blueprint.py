"""The default layout: a user opens the recording and sees truth against estimates at once."""

from __future__ import annotations

import rerun.blueprint as rrb

from ridelog.vehicle.halfcar import BODY_STATE
from ridelog.viewer.style import EXTRA_STATE_LABELS, EXTRA_STATE_TRUTH, PARAMETER_LABELS, STATE_LABELS


def _parameter_order(name: str) -> tuple[int, str]:
    """Eq (34)'s order (W_A, M_B, I_yy first), any other name after them."""
    order = list(PARAMETER_LABELS)
    return (order.index(name) if name in order else len(order), name)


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
    state_views = [
        rrb.TimeSeriesView(
            name=STATE_LABELS[s],
            contents=[f"/truth/{s}"] + [f"/estimate/{e}/{s}/**" for e in estimators],
            plot_legend=legend,
        )
        for s in BODY_STATE
    ]
    error_views = [
        rrb.TimeSeriesView(name=f"error {s}", contents=[f"/error/{e}/{s}/**" for e in estimators], plot_legend=legend)
        for s in BODY_STATE
    ]
    names = sorted({p for ps in (parameters or {}).values() for p in ps}, key=_parameter_order)
    parameter_views = [  # one plot a parameter: their scales differ by 10³
        rrb.TimeSeriesView(name=f"{PARAMETER_LABELS.get(p, p)} ±2σ",
                           contents=[f"/parameters/{e}/{p}/**" for e, ps in parameters.items() if p in ps], plot_legend=legend)
        for p in names
    ]
    order = list(EXTRA_STATE_LABELS)
    extra = sorted({s for ss in (states or {}).values() for s in ss}, key=lambda s: (order.index(s) if s in order else len(order), s))
    extra_views = [  # the wheels, biases and roads of the estimators that report them, one tab each
        rrb.TimeSeriesView(name=EXTRA_STATE_LABELS.get(s, s),
                           contents=([EXTRA_STATE_TRUTH[s]] if s in EXTRA_STATE_TRUTH else [])
                           + [f"/estimate/{e}/{s}/**" for e, ss in states.items() if s in ss], plot_legend=legend)
        for s in extra
    ]
    nis = rrb.TimeSeriesView(name="NIS vs 95 % χ² band", contents=[f"/nis/{e}/**" for e in camera_estimators], plot_legend=legend)
    iterations = rrb.TimeSeriesView(name="IEKF iterations", contents=[f"/iterations/{e}" for e in camera_estimators], plot_legend=legend)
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
    return rrb.Blueprint(
        rrb.Horizontal(
            rrb.Vertical(*state_views, *([rrb.Tabs(*extra_views, name="wheels, biases, roads")] if extra_views else []), name="states"),
            rrb.Vertical(rrb.Tabs(*error_views, *parameter_views, name="errors"), nis, iterations, name="errors and consistency"),
            rrb.Vertical(scene, rrb.Horizontal(image, docs), rrb.Tabs(wheels, road), name="scene"),
            column_shares=[2, 2, 3],
        ),
        rrb.BlueprintPanel(state="collapsed"),
        rrb.SelectionPanel(state="collapsed"),
        rrb.TimePanel(state="collapsed"),
    )

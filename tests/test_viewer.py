"""The Rerun recording of a replay, loaded back with Rerun's own reader, and seen as a user sees it."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
import rerun.chunk as rc

from ridelog.vehicle.halfcar import BODY_STATE

ROOT = Path(__file__).resolve().parents[1]
ESTIMATORS = ("kinetic", "kinematic", "direct")


@pytest.fixture(scope="module")
def recording(rough_log, tmp_path_factory):
    d = tmp_path_factory.mktemp("rrd")
    rrd, results = d / "rough.rrd", d / "rough.parquet"
    res = subprocess.run(
        [sys.executable, "-m", "ridelog.cli", "replay", str(rough_log), "--rrd", str(rrd), "-o", str(results), "--no-progress"],
        capture_output=True, text=True, cwd=d,
    )
    assert res.returncode == 0, res.stderr
    assert f"wrote {rrd}" in res.stdout and not (d / "rough.rrd.part").exists()
    return rrd, pd.read_parquet(results)


@pytest.fixture(scope="module")
def store(recording):
    return rc.RrdReader(recording[0]).stream().collect()


def column(store, entity: str, component: str) -> tuple[np.ndarray, list]:
    table = store.reader(index="time", contents={entity: [component]}).to_arrow_table()
    name = next(n for n in table.column_names if n.endswith(component) and n.startswith(entity))
    times = np.array([t.total_seconds() for t in table.column("time").to_pylist()])
    return times, table.column(name).to_pylist()


def test_blueprint_is_stored(recording):
    blueprints = rc.RrdReader(recording[0]).blueprints()
    assert len(blueprints) == 1 and blueprints[0].application_id == "ridelog"


def test_every_entity_exists(store):
    entities = {line.split(" ")[0] for line in store.summary().splitlines()}
    expected = {"/scenario", "/comparison", "/world/landmarks", "/world/road", "/world/truth/body", "/world/kinetic/body",
                "/world/truth/body/camera", "/world/truth/wheels", "/camera/image/observed",
                "/wheel/front/accel", "/wheel/rear/accel", "/road/front", "/road/rear"}
    for s in BODY_STATE:
        expected.add(f"/truth/{s}")
        for e in ESTIMATORS:
            expected |= {f"/estimate/{e}/{s}", f"/estimate/{e}/{s}/band", f"/error/{e}/{s}", f"/error/{e}/{s}/band"}
    for e in ("kinetic", "kinematic"):
        expected |= {f"/nis/{e}", f"/nis/{e}/chi2_band", f"/iterations/{e}", f"/camera/image/predicted/{e}"}
    missing = expected - entities
    assert not missing, sorted(missing)


def test_logged_values_equal_the_results_table(store, recording):
    _, df = recording
    for e in ESTIMATORS:
        rows = df[df["estimator"] == e]
        for s in BODY_STATE:
            times, values = column(store, f"/estimate/{e}/{s}", "Scalars:scalars")
            np.testing.assert_allclose(times, rows["t"].to_numpy(), atol=1e-9)
            np.testing.assert_array_equal(np.array(values).ravel(), rows[s].to_numpy())
            _, band = column(store, f"/estimate/{e}/{s}/band", "Scalars:scalars")  # (+2σ, −2σ) a row
            band = np.array(band)
            np.testing.assert_allclose(band[:, 0], rows[s] + 2 * rows[f"sd_{s}"], rtol=1e-12)
            np.testing.assert_allclose(band[:, 1], rows[s] - 2 * rows[f"sd_{s}"], rtol=1e-12)
            _, err = column(store, f"/error/{e}/{s}", "Scalars:scalars")
            np.testing.assert_allclose(np.array(err).ravel(), rows[f"err_{s}"], rtol=1e-12, atol=1e-15)
    kinetic = df[df["estimator"] == "kinetic"]
    _, nis = column(store, "/nis/kinetic", "Scalars:scalars")
    np.testing.assert_allclose(np.array(nis).ravel(), kinetic["nis"], rtol=1e-12)
    _, iterations = column(store, "/iterations/kinetic", "Scalars:scalars")
    np.testing.assert_array_equal(np.array(iterations).ravel(), kinetic["iterations"])


def test_row_counts_match_frames_and_samples(store):
    assert len(column(store, "/wheel/front/accel", "Scalars:scalars")[0]) == 2500  # every accelerometer sample
    assert len(column(store, "/truth/x_c", "Scalars:scalars")[0]) == 250  # truth at 100 Hz
    assert len(column(store, "/road/rear", "Scalars:scalars")[0]) == 250
    assert len(column(store, "/camera/image/observed", "Points2D:positions")[0]) == 50  # every frame
    assert len(column(store, "/world/truth/body", "Transform3D:translation")[0]) == 250
    assert len(column(store, "/world/kinetic/body", "Transform3D:translation")[0]) == 50
    _, observed = column(store, "/camera/image/observed", "Points2D:positions")
    assert all(len(points) == 4 for points in observed)
    assert all(0 <= u <= 2000 and 0 <= v <= 2000 for points in observed for u, v in points)


def test_documents(store):
    text = store.reader(index=None, contents={"/scenario": ["TextDocument:text"]}).to_arrow_table()
    scenario = text.column(text.column_names[-1]).to_pylist()[0]
    scenario = scenario[0] if isinstance(scenario, list) else scenario
    assert "rough-road" in scenario and "vehicle.K_f" in scenario and "[kinetic]" in scenario
    table = store.reader(index=None, contents={"/comparison": ["TextDocument:text"]}).to_arrow_table()
    comparison = table.column(table.column_names[-1]).to_pylist()[0]
    comparison = comparison[0] if isinstance(comparison, list) else comparison
    assert "| kinetic | steady |" in comparison


def _vulkan_available() -> bool:
    return any(Path(p).is_dir() and any(Path(p).iterdir()) for p in ("/usr/share/vulkan/icd.d", "/etc/vulkan/icd.d"))


@pytest.mark.skipif(not _vulkan_available() and not os.environ.get("RIDELOG_REQUIRE_SCREENSHOT"),
                    reason="no Vulkan driver (install Debian's mesa-vulkan-drivers; .ci/run does)")
@pytest.mark.slow
def test_screenshot_shows_plotted_data(recording, tmp_path):
    """The viewer, headless, renders the default blueprint with the plotted series in it."""
    from ridelog.viewer.screenshot import plotted_pixels, take_screenshot

    png = take_screenshot(recording[0], tmp_path / "shot.png")
    counts = plotted_pixels(png)
    for name in ("truth", *ESTIMATORS):
        assert counts[name] > 500, counts
    # and a recording with nothing plotted is told apart
    empty = tmp_path / "empty.rrd"
    import rerun as rr

    rec = rr.RecordingStream("ridelog", recording_id="empty")
    rec.save(str(empty))
    rec.set_time("time", duration=0.0)
    rr.log("/nothing", rr.TextDocument("empty"), recording=rec)
    rec.flush()
    rec.disconnect()
    blank = plotted_pixels(take_screenshot(empty, tmp_path / "blank.png", at_time=0.0, settle_s=2.0))
    assert min(blank[name] for name in ESTIMATORS) < 100, blank

"""The rerun viewer's own screenshot of a recording (osiris_ros/viz/screenshot.py), headless on a
software Vulkan driver: a real picture of what was logged, not a black frame."""

from __future__ import annotations

import numpy as np
import pytest

from osiris_ros.viz.screenshot import missing_for_headless, rerun_screenshot


@pytest.mark.skipif(bool(missing_for_headless()), reason=f"needs {missing_for_headless()} (apt packages)")
def test_the_screenshot_shows_what_the_recording_holds(tmp_path, monkeypatch):
    import cv2
    import rerun as rr

    from osiris_ros.viz.rerun_export import blueprint

    monkeypatch.delenv("DISPLAY", raising=False)  # headless: Xvfb + lavapipe, as on a robot or CI
    rec = rr.RecordingStream("osiris_test")
    rrd = tmp_path / "t.rrd"
    rec.save(str(rrd))
    rng = np.random.default_rng(0)
    pts = np.c_[rng.uniform(0, 20, 400), rng.uniform(-3, 3, 400), np.zeros(400)]
    rec.set_time("stamp", duration=1.0)
    rec.log("world/graph/plants", rr.Points3D(pts, colors=(255, 40, 40), radii=0.3))
    rec.send_blueprint(blueprint(pts), make_active=True, make_default=True)
    rec.flush()
    rec.disconnect()
    png = rerun_screenshot(rrd, tmp_path / "shot.png", size=(800, 500))
    img = cv2.imread(str(png))
    assert img is not None and img.shape[1] >= 800
    red = (img[..., 2] > 180) & (img[..., 1] < 110) & (img[..., 0] < 110)
    assert red.sum() > 500, "the logged (red) plants are not in the picture"

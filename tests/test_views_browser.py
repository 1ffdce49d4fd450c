"""The recording's layouts as a browser shows them: rerun's own web viewer in Debian's headless
Chromium, at 1600×1000 (a desk) and 1280×720 (a projector), with no view left blank.

A view is blank when nearly all of its pixels are one colour ("No data available.", a black slot):
each view's region of the screenshot must hold a real share of pixels away from its median colour.
The regions follow the layouts' shares (:mod:`hazviz.viz.recording.blueprint`). The viewer renders
in software, so the test photographs the page until every view is drawn or its time runs out.
"""

from __future__ import annotations

import os
import time
from urllib.parse import quote

import cv2
import numpy as np
import pytest

from hazviz.data.sources.folder import SAMPLE_DIR, Dataset
from hazviz.detect.loading import load_detector_for
from hazviz.params import Params
from hazviz.pipeline import Pipeline
from hazviz.viz.app.browser import CHROMIUM, cdp_screenshot, launch
from hazviz.viz.recording import viewer as rerun_server
from hazviz.viz.recording.run import record
from hazviz.viz.recording.stream import open_recording

pytestmark = [pytest.mark.browser, pytest.mark.slow,
              pytest.mark.skipif(not os.path.exists(CHROMIUM), reason="needs Debian's chromium (apt-get install chromium)")]

SETTLE_S = float(os.environ.get("HAZVIZ_VIEWER_SETTLE_S", "900"))  # software rendering on a busy machine
TOP, BOTTOM = 32, 30  # px of rerun's top bar and time panel

# (name, x0, x1, y0, y1) as fractions of the layout area, inset to each view's middle
DEFAULT_VIEWS = (
    ("3D scene", 0.02, 0.26, 0.08, 0.38),
    ("depth", 0.01, 0.13, 0.50, 0.60),
    ("before", 0.30, 0.50, 0.20, 0.50),
    ("after", 0.54, 0.74, 0.20, 0.50),
    ("view 1 raw", 0.33, 0.47, 0.62, 0.72),
    ("view 1 rectified", 0.56, 0.72, 0.62, 0.72),
    ("view 2 raw", 0.33, 0.47, 0.86, 0.95),
    ("view 2 rectified", 0.56, 0.72, 0.86, 0.95),
)
TALK_RESULT_VIEWS = (("before", 0.08, 0.42, 0.35, 0.85), ("after", 0.58, 0.92, 0.35, 0.85))


def busy_share(region: np.ndarray) -> float:
    """The share of ``region``'s pixels further than 24 grey levels (summed over RGB) from its median colour."""
    median = np.median(region.reshape(-1, 3), axis=0)
    return float((np.abs(region.astype(int) - median).sum(-1) > 24).mean())


def says_why_share(region: np.ndarray) -> float:
    """The share of ``region``'s pixels that are near-white text: an empty view slot's own canvas
    says why in white on black ("1 plane in this frame: no view 2"); rerun's "No data available."
    is grey."""
    if np.median(region) > 60:  # not the dark canvas: a white page is no text
        return 0.0
    return float((region.min(-1) > 200).mean())


def blank_views(png: bytes, views, least: float = 0.08, why: float = 0.01) -> list[tuple[str, float]]:
    img = cv2.cvtColor(cv2.imdecode(np.frombuffer(png, np.uint8), cv2.IMREAD_COLOR), cv2.COLOR_BGR2RGB)
    h, w = img.shape[:2]
    area = img[TOP:h - BOTTOM]
    ah = area.shape[0]
    out = []
    for name, x0, x1, y0, y1 in views:
        region = area[int(y0 * ah):int(y1 * ah), int(x0 * w):int(x1 * w)]
        share = busy_share(region)
        if share < least and says_why_share(region) < why:
            out.append((name, share))
    return out


def _record(path, layout: str, step: int = 1) -> None:
    # the -60° board at 1.75 m holds a single plane: the second view slot must still say something
    ds = Dataset(SAMPLE_DIR)
    pipeline = Pipeline(Params().update({"detector.confidence": 0.3, "detector.classifier": ""}),
                        detector=load_detector_for)
    recording = open_recording(f"test-browser-{layout}", save=path, layout=layout, step=step)
    record(recording.rec, ds, (16, 10), pipeline, progress=False, layout=layout, step=step)
    recording.close()


def photograph_until_drawn(path, size: tuple[int, int], views, out, port: int) -> list[tuple[str, float]]:
    """Serve ``path``, open it at ``size`` and photograph it every 20 s until no view is blank;
    the last screenshot is written to ``out``. Returns the views still blank at the end."""
    from playwright.sync_api import sync_playwright

    server = rerun_server.start(recording=path, grpc_port=port, web_port=port + 300)
    try:
        url = f"http://{server.host}:{server.web_port}/?url={quote(server.grpc_url, safe='')}"
        with sync_playwright() as p:
            browser = launch(p)
            page = browser.new_page(viewport={"width": size[0], "height": size[1]})
            page.goto(url)
            deadline = time.monotonic() + SETTLE_S
            while True:
                time.sleep(20)
                png = cdp_screenshot(page)
                blank = blank_views(png, views)
                if not blank or time.monotonic() > deadline:
                    break
            browser.close()
    finally:
        server.stop()
    out.write_bytes(png)
    return blank


def test_the_busy_share_tells_a_drawn_view_from_a_blank_one():
    blank = np.full((100, 100, 3), 245, np.uint8)
    cv2.putText(blank, "No data available.", (5, 50), cv2.FONT_HERSHEY_SIMPLEX, 0.3, (40, 40, 40), 1)
    assert busy_share(blank) < 0.08
    rng = np.random.default_rng(0)
    assert busy_share(rng.integers(0, 255, (100, 100, 3)).astype(np.uint8)) > 0.5
    # an empty slot's own canvas says why in white on black; rerun's dark-theme notice is grey
    notice = np.full((100, 300, 3), 20, np.uint8)
    cv2.putText(notice, "No data available.", (40, 50), cv2.FONT_HERSHEY_SIMPLEX, 0.5, (125, 138, 150), 1)
    why = np.zeros((100, 300, 3), np.uint8)
    cv2.putText(why, "1 plane in this frame: no view 2", (10, 50), cv2.FONT_HERSHEY_SIMPLEX, 0.5, (245, 245, 245), 1)
    assert says_why_share(notice) < 0.01 <= says_why_share(why)
    assert says_why_share(np.full((100, 100, 3), 245, np.uint8)) == 0.0


def test_the_default_layout_at_1600x1000_has_no_blank_view(tmp_path):
    path = tmp_path / "default.rrd"
    _record(path, "default")
    blank = photograph_until_drawn(path, (1600, 1000), DEFAULT_VIEWS, tmp_path / "default.png", 9931)
    assert not blank, blank


def test_the_talk_result_step_at_1280x720_has_no_blank_view(tmp_path):
    path = tmp_path / "talk.rrd"
    _record(path, "talk", step=6)
    blank = photograph_until_drawn(path, (1280, 720), TALK_RESULT_VIEWS, tmp_path / "talk.png", 9932)
    assert not blank, blank

"""End to end in a real headless browser: Debian's Chromium drives the viser panel of a running app,
on a dataset folder and on the same frames in a ROS 1 bag.

It moves the virtual-distance and tile-overlap sliders with the keyboard (one step per key, as a
user does), steps to the next frame with the button, and checks that the pipeline re-ran with
exactly those values, that the status line in the page shows the new result, and that the new
data reached rerun (read back from the app's recording with rerun's own reader).
"""

from __future__ import annotations

import os
import time
from pathlib import Path

import pytest
from rerun.chunk import RrdReader

import bags
from app_scene import write_dataset
from hazviz.data.sources.folder import Dataset
from hazviz.params import Params, spec_for
from hazviz.viz.app.launch import start_app
from hazviz.viz.app.browser import CHROMIUM, launch
from hazviz.viz.app.controls import control_label
from hazviz.viz.recording.paths import LOG, METRICS


pytestmark = [pytest.mark.browser,
              pytest.mark.skipif(not os.path.exists(CHROMIUM), reason="needs Debian's chromium (apt-get install chromium)")]


def slider_row(page, label: str):
    return page.locator("div.mantine-Flex-root", has=page.locator("label", has_text=label)).last


def press(page, label: str, key: str, times: int) -> None:
    thumb = slider_row(page, label).get_by_role("slider")
    thumb.focus()
    for _ in range(times):
        thumb.press(key)


def wait_for(predicate, timeout: float = 60.0) -> None:
    deadline = time.monotonic() + timeout
    while not predicate():
        if time.monotonic() > deadline:
            raise AssertionError("timed out waiting for the app")
        time.sleep(0.05)


def app_source(kind: str, tmp_path: Path) -> Path:
    """The app scene as a dataset folder, or the same frames recorded in a ROS 1 bag."""
    folder = write_dataset(tmp_path / "ds")
    if kind == "folder":
        return folder
    ds = Dataset(folder)
    return bags.write_rgbd_bag(tmp_path / "app.bag", "ros1", [(f.rgb, f.depth) for f in ds], ds.intrinsics.K,
                               depth_offsets_ns=(4_000_000,))


@pytest.mark.parametrize("kind", ["folder", "ros1 bag"])
def test_the_browser_moves_sliders_steps_a_frame_and_rerun_gets_the_new_result(tmp_path: Path, kind: str):
    from playwright.sync_api import sync_playwright

    record = tmp_path / "app.rrd"
    app = start_app(app_source(kind, tmp_path), port=0, viewer="none", record=record)
    try:
        worker = app.worker
        assert worker.wait_idle(60)
        defaults = Params()
        distance_label = control_label(spec_for("view.virtual_distance"))
        overlap_label = control_label(spec_for("tiles.overlap"))
        with sync_playwright() as p:
            browser = launch(p)
            try:
                page = browser.new_page(viewport={"width": 1400, "height": 900})
                page.goto(app.urls["viser"])
                page.get_by_text(distance_label).first.wait_for(timeout=60_000)

                press(page, distance_label, "ArrowRight", 3)
                press(page, overlap_label, "ArrowLeft", 2)
                want_distance = round(defaults.view.virtual_distance + 3 * spec_for("view.virtual_distance").step, 6)
                want_overlap = round(defaults.tiles.overlap - 2 * spec_for("tiles.overlap").step, 6)
                wait_for(lambda: worker.params.view.virtual_distance == want_distance
                         and worker.params.tiles.overlap == want_overlap)

                page.get_by_role("button", name="next frame").click()
                wait_for(lambda: worker.status.shown is not None and worker.status.shown.frame == 1)
                assert worker.wait_idle(60)
                st = worker.status
                res = st.result
                # exactly those values, and nothing else changed
                assert res.frame.index == 1
                assert res.params.diff() == {"view.virtual_distance": want_distance, "tiles.overlap": want_overlap}
                assert st.shown == st.requested and st.requested.revision == 5  # one revision per key press
                assert "tiles" not in res.cached and "view" not in res.cached

                # the status line in the page shows the new result
                status = f"{len(res.tiles)} tiles"
                page.get_by_text("frame 1").first.wait_for(timeout=30_000)
                page.get_by_text(status).first.wait_for(timeout=30_000)
                assert "rev 5" in page.locator("body").inner_text()

                # the status is pinned: a notification that stays on screen however far the panel scrolls
                pinned = page.locator(".mantine-Notification-root").filter(has_text="frame 1")
                pinned.first.wait_for(timeout=30_000)
                assert status in pinned.first.inner_text()
                label = page.get_by_text(overlap_label).first
                before = label.bounding_box()["y"]
                label.hover()
                page.mouse.wheel(0, 5000)  # scroll the panel to its end
                time.sleep(0.5)
                assert label.bounding_box()["y"] < before - 100  # the panel did scroll
                box = pinned.first.bounding_box()
                assert box is not None and 0 <= box["y"] and box["y"] + box["height"] <= 900
            finally:
                browser.close()
    finally:
        app.close()

    # the new result reached rerun: frame 1, revision 5, with the tile count the pipeline produced
    logged, tile_counts = [], {}
    for chunk in RrdReader(str(record)).stream():
        if chunk.is_static:
            continue
        rb = chunk.to_record_batch()
        if chunk.entity_path == LOG:
            logged += zip(rb.column("frame").to_pylist(), rb.column("revision").to_pylist(),
                          [t[0] if isinstance(t, list) else t for t in rb.column("TextLog:text").to_pylist()])
        elif chunk.entity_path == f"{METRICS}/tiles":  # written by the rerun logger for each result
            for f, r, v in zip(rb.column("frame").to_pylist(), rb.column("revision").to_pylist(),
                               rb.column("Scalars:scalars").to_pylist()):
                tile_counts[(f, r)] = v[0]
    assert tile_counts[(1, 5)] == len(res.tiles)
    final = [text for frame, rev, text in logged if (frame, rev) == (1, 5)]
    assert len(final) == 1 and status in final[0]
    assert any(rev == 0 and frame == 0 for frame, rev, _ in logged)  # the starting result is kept beside it

"""The README's screenshot of ``hazviz annotate`` (examples/assets/annotate_panel.png).

Two of the bundled sample's 13-sign boards copied as a folder with no ground truth, proposals at
``detector.confidence = 0.8`` (so two signs of the 60-degree board are left to draw), the two
missed signs drawn in the rectified view, the last one selected; then headless Chromium takes
the page.

    PYTHONPATH=. python examples/annotate_screenshot.py [--out examples/assets/annotate_panel.png]
"""

from __future__ import annotations

import argparse
import shutil
import tempfile
import time
from pathlib import Path

from hazviz.data.sources import open_source
from hazviz.data.sources.folder import SAMPLE_DIR
from hazviz.labelling.outline import outline_box, outline_in_view
from hazviz.labelling.store import LabelStore
from hazviz.params import Params
from hazviz.viz.app.annotate.launch import start_annotate
from hazviz.viz.app.browser import cdp_screenshot, launch


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default="examples/assets/annotate_panel.png")
    args = ap.parse_args()
    from playwright.sync_api import sync_playwright

    with tempfile.TemporaryDirectory() as tmp:
        root = Path(tmp) / "my_building"
        (root / "color").mkdir(parents=True)
        (root / "depth").mkdir()
        shutil.copy(SAMPLE_DIR / "camera_intrinsic.json", root)
        for i in (7, 10):
            shutil.copy(SAMPLE_DIR / "color" / f"{i:06d}.jpg", root / "color")
            shutil.copy(SAMPLE_DIR / "depth" / f"{i:06d}.png", root / "depth")
        source = open_source(root)
        truth = open_source(SAMPLE_DIR)[7]
        store = LabelStore.for_source(source, root / "annotations.json")
        running = start_annotate(source, store, Params().update({"detector.confidence": 0.8}), port=8765,
                                 out_dir=Path(tmp) / "out")
        try:
            assert running.worker.wait_idle(300)
            panel = running.annotation
            with sync_playwright() as p:
                browser = launch(p)
                page = browser.new_page(viewport={"width": 1500, "height": 950})
                page.goto(running.urls["viser"])
                page.get_by_text("proposals pending").first.wait_for(timeout=120_000)
                time.sleep(2)
                session, view = panel.session, panel.view
                for tips, cid in zip(truth.gt_polygons, truth.gt_classes):
                    if not any(outline_box(p.outline)[0] - 5 < outline_box(tips)[0] < outline_box(p.outline)[0] + 5
                               for p in session.proposals):
                        box = outline_box(outline_in_view(view.H, tips))
                        panel.act(lambda: session.draw(view, tuple(box)))
                        panel.act(lambda: session.set_class(int(cid)))
                for close in page.locator("button.mantine-Notification-closeButton").all():
                    close.click()
                time.sleep(3)
                Path(args.out).write_bytes(cdp_screenshot(page))
                browser.close()
        finally:
            running.close()
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()

"""Screenshot of the live app for the README: the viser panel beside rerun's web viewer.

Starts ``hazviz app`` in-process on localhost, moves two sliders from Python (the same callbacks a
browser fires), then photographs both pages with headless Chromium and writes them side by side.

    .venv/bin/python examples/app_screenshot.py [DATASET] [--out examples/assets/app_panel.png]

The rerun web viewer renders in software here, so its screenshot takes tens of seconds.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import cv2
import numpy as np

from hazviz.viz.app.launch import start_app
from hazviz.viz.app.browser import cdp_screenshot, launch


def decode(png: bytes) -> np.ndarray:
    return cv2.imdecode(np.frombuffer(png, np.uint8), cv2.IMREAD_COLOR)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("dataset", nargs="?", default=None)
    parser.add_argument("--out", default="examples/assets/app_panel.png")
    parser.add_argument("--frame", type=int, default=10, help="frame shown (10: a -60 degree board)")
    parser.add_argument("--settle", type=float, default=60.0, help="seconds the rerun viewer gets to render")
    args = parser.parse_args()

    from playwright.sync_api import sync_playwright

    app = start_app(args.dataset, frame=args.frame, port=0, viewer="web", rerun_port=9977, web_port=9191)
    try:
        panel, worker = app.panel, app.worker
        assert worker.wait_idle(120)
        panel.controls["view.virtual_distance"].value = 1.25
        panel.controls["tiles.overlap"].value = 0.4
        assert worker.wait_idle(120)
        with sync_playwright() as p:
            browser = launch(p)
            page = browser.new_page(viewport={"width": 1100, "height": 1000})
            page.goto(app.urls["viser"])
            page.get_by_text("parameter revision").first.wait_for(timeout=60_000)
            time.sleep(4)  # the 3D scene's first frames
            for close in page.locator(".mantine-Notification-closeButton").all():
                close.click()  # the "software WebGL" toast
            time.sleep(0.5)
            left = decode(page.screenshot())
            viewer = browser.new_page(viewport={"width": 1600, "height": 1000})
            viewer.goto(app.urls["rerun"])
            time.sleep(args.settle)
            right = decode(cdp_screenshot(viewer))
            browser.close()
    finally:
        app.close()
    h = min(left.shape[0], right.shape[0])
    side = np.hstack([left[:h], np.full((h, 8, 3), 40, np.uint8), right[:h]])
    scale = min(1.0, 2200 / side.shape[1])
    side = cv2.resize(side, None, fx=scale, fy=scale, interpolation=cv2.INTER_AREA)
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    cv2.imwrite(str(out), side, [cv2.IMWRITE_PNG_COMPRESSION, 9])
    print(f"wrote {out} ({side.shape[1]}x{side.shape[0]}, {out.stat().st_size // 1024} KiB)")


if __name__ == "__main__":
    main()

"""Screenshot a recording's layout in rerun's web viewer, driven by headless Chromium.

    .venv/bin/python examples/rerun_screenshot.py recordings/talk.rrd \
        examples/assets/rerun_default_layout.png [--size 1600x1000]

Serves the file with rerun's own binary on 127.0.0.1 and photographs the page through the
DevTools protocol. The viewer renders in software here: allow a minute (``--settle``) on a busy
machine. The layout starts paused on the recording's first frame: record the frame to show first.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path
from urllib.parse import quote

import cv2
import numpy as np

from hazviz.viz.recording import viewer as rerun_server
from hazviz.viz.app.browser import cdp_screenshot, launch


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("recording", type=Path)
    parser.add_argument("out", type=Path, help="PNG to write")
    parser.add_argument("--size", default="1600x1000", help="browser viewport, WIDTHxHEIGHT (default 1600x1000)")
    parser.add_argument("--settle", type=float, default=60.0, help="seconds to let the viewer load and render")
    parser.add_argument("--max-width", type=int, default=1600, help="downscale the PNG to at most this width")
    args = parser.parse_args()
    width, height = (int(v) for v in args.size.lower().split("x"))

    from playwright.sync_api import sync_playwright

    server = rerun_server.start(recording=args.recording, grpc_port=9897, web_port=9197)
    try:
        url = f"http://{server.host}:{server.web_port}/?url={quote(server.grpc_url, safe='')}"
        with sync_playwright() as p:
            browser = launch(p)
            page = browser.new_page(viewport={"width": width, "height": height})
            page.goto(url)
            time.sleep(args.settle)
            png = cdp_screenshot(page)
            browser.close()
    finally:
        server.stop()
    img = cv2.imdecode(np.frombuffer(png, np.uint8), cv2.IMREAD_COLOR)
    scale = min(1.0, args.max_width / img.shape[1])
    if scale < 1:
        img = cv2.resize(img, None, fx=scale, fy=scale, interpolation=cv2.INTER_AREA)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    cv2.imwrite(str(args.out), img, [cv2.IMWRITE_PNG_COMPRESSION, 9])
    print(f"wrote {args.out} ({img.shape[1]}x{img.shape[0]}, {args.out.stat().st_size // 1024} KiB)")
    return 0


if __name__ == "__main__":
    sys.exit(main())

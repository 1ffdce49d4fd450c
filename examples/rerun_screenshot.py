"""Screenshot a recording's layout in rerun's web viewer, driven by headless Chromium, or in
rerun's native viewer running headless (``--native``: needs a Vulkan driver, e.g. Mesa's lavapipe,
``apt-get install mesa-vulkan-drivers``; much faster than the web viewer on a busy machine).

    .venv/bin/python examples/rerun_screenshot.py recordings/talk.rrd \
        examples/assets/rerun_default_layout.png [--size 1600x1000] [--click X,Y:NAME.png ...]
    .venv/bin/python examples/rerun_screenshot.py data/talk.rrd out/step.png --native --size 1280x720 \
        --steps 3,4,6     # the talk's tabs: out/step3.png, out/step4.png, out/step6.png

Serves the file with rerun's own binary on 127.0.0.1 and photographs the page through the
DevTools protocol. The viewer renders in software here: allow a minute or more (``--settle``) on
a busy machine. The layout starts paused on the recording's first frame: record the frame to show
first. Each ``--click X,Y:FILE`` clicks the page at (X, Y) (a talk tab, say), waits ``--after``
seconds and writes one more PNG, in the same session.
"""

from __future__ import annotations

import argparse
import copy
import shutil
import subprocess
import sys
import time
from pathlib import Path
from urllib.parse import quote

import cv2
import numpy as np

from hazviz.viz.recording import viewer as rerun_server
from hazviz.viz.app.browser import cdp_screenshot, launch


def save(png: bytes, out: Path, max_width: int) -> None:
    img = cv2.imdecode(np.frombuffer(png, np.uint8), cv2.IMREAD_COLOR)
    scale = min(1.0, max_width / img.shape[1])
    if scale < 1:
        img = cv2.resize(img, None, fx=scale, fy=scale, interpolation=cv2.INTER_AREA)
    out.parent.mkdir(parents=True, exist_ok=True)
    cv2.imwrite(str(out), img, [cv2.IMWRITE_PNG_COMPRESSION, 9])
    print(f"wrote {out} ({img.shape[1]}x{img.shape[0]}, {out.stat().st_size // 1024} KiB)", flush=True)


def native(args: argparse.Namespace, width: int, height: int) -> int:
    """Screenshots through a headless native viewer of ``width`` x ``height`` on 127.0.0.1."""
    from rerun.experimental import ViewerClient

    exe = shutil.which("rerun") or str(Path(sys.executable).with_name("rerun"))
    proc = subprocess.Popen([exe, "--headless", "--window-size", f"{width}x{height}", "--port", str(args.port),
                             "--bind", "127.0.0.1", "--hide-welcome-screen"],
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        time.sleep(5)
        viewer = ViewerClient.connect(f"rerun+http://127.0.0.1:{args.port}/proxy")
        viewer.open(str(args.recording.resolve()))
        time.sleep(args.settle)

        def shot(out: Path) -> None:
            out.parent.mkdir(parents=True, exist_ok=True)
            for attempt in range(6):  # a busy software rasteriser misses the deadline now and then
                try:
                    viewer.save_screenshot(str(out.resolve()))
                    break
                except TimeoutError:
                    print(f"{out}: the viewer timed out (attempt {attempt + 1}), again", file=sys.stderr)
                    time.sleep(5)
            else:
                raise TimeoutError(f"{out}: the viewer never rendered a screenshot")
            save(out.read_bytes(), out, args.max_width)

        if not args.steps:
            shot(args.out)
        blueprint = viewer.get_blueprint().blueprint if args.steps else {}
        for step in (int(s) for s in args.steps.split(",") if s):
            chosen = copy.deepcopy(blueprint)
            for fields in chosen.values():  # the talk's tabs: one per step
                tabs = fields.get("ContainerBlueprint", {})
                if tabs.get("container_kind") == "Tabs" and step <= len(tabs.get("contents", [])):
                    tabs["active_tab"] = tabs["contents"][step - 1]
            viewer.set_blueprint(chosen, of="recording")
            time.sleep(args.after)
            shot(args.out.with_name(f"{args.out.stem}{step}{args.out.suffix}"))
    finally:
        proc.terminate()
        proc.wait(timeout=30)
    return 0


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("recording", type=Path)
    parser.add_argument("out", type=Path, help="PNG to write")
    parser.add_argument("--size", default="1600x1000", help="browser viewport, WIDTHxHEIGHT (default 1600x1000)")
    parser.add_argument("--settle", type=float, default=60.0, help="seconds to let the viewer load and render")
    parser.add_argument("--max-width", type=int, default=1600, help="downscale the PNG to at most this width")
    parser.add_argument("--click", action="append", default=[], metavar="X,Y:FILE",
                        help="then click at page (X, Y) and write FILE (repeatable)")
    parser.add_argument("--after", type=float, default=20.0, help="seconds to wait after each click")
    parser.add_argument("--port", type=int, default=9897, help="gRPC port (the web viewer's is 300 above)")
    parser.add_argument("--native", action="store_true", help="rerun's native viewer, headless, not Chromium")
    parser.add_argument("--steps", default="", help="with --native: the talk steps to photograph, e.g. 3,4,6")
    args = parser.parse_args()
    width, height = (int(v) for v in args.size.lower().split("x"))
    if args.native:
        return native(args, width, height)

    from playwright.sync_api import sync_playwright

    server = rerun_server.start(recording=args.recording, grpc_port=args.port, web_port=args.port + 300)
    try:
        url = f"http://{server.host}:{server.web_port}/?url={quote(server.grpc_url, safe='')}"
        with sync_playwright() as p:
            browser = launch(p)
            page = browser.new_page(viewport={"width": width, "height": height})
            page.goto(url)
            time.sleep(args.settle)
            save(cdp_screenshot(page), args.out, args.max_width)
            for spec in args.click:
                xy, name = spec.split(":", 1)
                x, y = (float(v) for v in xy.split(","))
                page.mouse.click(x, y)
                time.sleep(args.after)
                save(cdp_screenshot(page), Path(name), args.max_width)
            browser.close()
    finally:
        server.stop()
    return 0


if __name__ == "__main__":
    sys.exit(main())

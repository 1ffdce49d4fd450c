"""Screenshot a recording's default layout with rerun's native viewer, headless.

    WGPU_BACKEND=vulkan python examples/rerun_screenshot.py recordings/talk.rrd \
        examples/assets/rerun_default_layout.png --frame 2

Needs Debian's ``mesa-vulkan-drivers`` (lavapipe) on a machine without a GPU. Keep the recording
small: the viewer renders in software.
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

from rerun.experimental import ViewerClient

from hazviz.viz.server import port_is_free, rerun_binary


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("recording", type=Path)
    parser.add_argument("out", type=Path, help="PNG to write (1920x1080)")
    parser.add_argument("--frame", type=int, default=0, help="frame to show")
    parser.add_argument("--port", type=int, default=9878, help="the viewer's local gRPC port (or the next free one)")
    parser.add_argument("--settle", type=float, default=8.0, help="seconds to let the viewer load and render")
    args = parser.parse_args()
    port = next((p for p in range(args.port, args.port + 20) if port_is_free("127.0.0.1", p)), None)
    if port is None:
        sys.exit(f"ports {args.port}-{args.port + 19} are busy: pass --port")
    os.environ.setdefault("WGPU_BACKEND", "vulkan")
    viewer = ViewerClient.spawn(headless=True, port=port, hide_welcome_screen=True,
                                executable_path=str(rerun_binary()))
    try:
        viewer.open(str(args.recording.resolve()))
        time.sleep(args.settle)
        viewer.set_time("frame", sequence=args.frame, play_state="paused")
        time.sleep(args.settle / 2)
        args.out.parent.mkdir(parents=True, exist_ok=True)
        viewer.save_screenshot(str(args.out.resolve()))
        problems = [f"{v.name}: {r.summary}" for v in viewer.get_state().views for r in v.reports]
    finally:
        viewer.quit()
    print(f"wrote {args.out}")
    for p in problems:
        print(f"view report: {p}")
    return 1 if problems else 0


if __name__ == "__main__":
    sys.exit(main())

"""Headless Chromium for the app's browser test and README screenshots (Debian's package, never a download).

Playwright drives ``/usr/bin/chromium`` (``apt-get install chromium``); ``playwright install`` is never
needed. The flags keep it off the network and off the GPU.
"""

from __future__ import annotations

import base64
from typing import Any

CHROMIUM = "/usr/bin/chromium"
CHROMIUM_FLAGS = ("--headless", "--no-sandbox", "--disable-gpu", "--disable-background-networking",
                  "--disable-component-update", "--disable-sync", "--no-first-run", "--disable-quic")


def launch(playwright: Any) -> Any:
    """A headless Chromium browser from a ``sync_playwright()`` context."""
    return playwright.chromium.launch(executable_path=CHROMIUM, headless=True, args=list(CHROMIUM_FLAGS))


def cdp_screenshot(page: Any) -> bytes:
    """PNG of ``page`` through the DevTools protocol.

    rerun's web viewer re-renders continuously in software, which makes Playwright's own
    ``page.screenshot`` time out; CDP's capture does not wait for the page to be idle.
    """
    cdp = page.context.new_cdp_session(page)
    return base64.b64decode(cdp.send("Page.captureScreenshot", {"format": "png"})["data"])

"""The panel in a real headless Chromium reads only its own folder and the files the command line
named, never shows a file's content, turns every bad params file or save name into one line in the
page, and exports a frame range clipped to the source as a job that a slider move does not wait
for and that the cancel button stops."""

from __future__ import annotations

import os
import re
import time

import pytest

from app_scene import write_dataset
from hazviz.params import Params, spec_for
from hazviz.viz.app.browser import CHROMIUM, launch
from hazviz.viz.app.controls import STAGE_FOLDERS, control_label
from hazviz.viz.app.launch import start_app

pytestmark = [pytest.mark.browser,
              pytest.mark.skipif(not os.path.exists(CHROMIUM), reason="needs Debian's chromium (apt-get install chromium)")]

SECRET = "SECRET-LINE-8f3a"  # the first line of a file outside the panel's folder


def wait_for(predicate, timeout: float = 60.0, what: str = "the app") -> None:
    deadline = time.monotonic() + timeout
    while not predicate():
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out waiting for {what}")
        time.sleep(0.05)


def control_row(page, label: str, exact: bool = True):
    """The row of the control whose label is ``label`` (exactly, or containing it)."""
    text = re.compile(f"^{re.escape(label)}$") if exact else label
    return page.locator("div.mantine-Flex-root", has=page.locator("label", has_text=text)).last


# Playwright's own actions wait for the page to be "stable", which a software-rendered 3D scene on
# a busy machine may never be; these send the same DOM events a user's typing and clicks do.
SET_VALUE = """(e, v) => {
    Object.getOwnPropertyDescriptor(HTMLInputElement.prototype, "value").set.call(e, v);
    e.dispatchEvent(new Event("input", {bubbles: true}));
}"""
KEY = """(e, key) => {
    e.focus();
    e.dispatchEvent(new KeyboardEvent("keydown", {key, bubbles: true}));
    e.dispatchEvent(new KeyboardEvent("keyup", {key, bubbles: true}));
}"""


def type_into(page, label: str, text: str, exact: bool = True) -> None:
    control_row(page, label, exact).locator("input").first.evaluate(SET_VALUE, text)  # viser sends each change


def press_key(page, label: str, key: str) -> None:
    control_row(page, label).get_by_role("slider").evaluate(KEY, key)


def open_folder(page, title: str, label: str) -> None:
    """Open the folder ``title`` until the control ``label`` in it shows."""
    box = control_row(page, label).locator("input").first
    for _ in range(5):
        if box.is_visible():
            return
        page.get_by_text(title, exact=True).first.dispatch_event("click")
        try:
            box.wait_for(state="visible", timeout=5_000)
        except Exception:  # the click landed while the folder was still being drawn: once more
            continue
    assert box.is_visible(), f"the {title} folder did not open"


def send_value(app, handle, value) -> None:
    """Set a control as a websocket client holding the session's token sends it."""
    import msgspec
    import viser
    from websockets.sync.client import connect

    port = app.viser_port
    with connect(f"ws://127.0.0.1:{port}/{app.token}", origin=f"http://127.0.0.1:{port}",
                 subprotocols=[f"viser-v{viser.__version__}"], open_timeout=10) as ws:
        ws.send(msgspec.msgpack.encode({"type": "GuiUpdateMessage", "uuid": handle._impl.uuid,
                                        "updates": {"value": value}}))
        time.sleep(0.5)


def click(page, name: str) -> None:
    page.get_by_role("button", name=name).dispatch_event("click")


def open_panel(p, app):
    browser = launch(p)
    page = browser.new_page(viewport={"width": 1400, "height": 900})
    page.goto(app.urls["viser"])
    page.get_by_text("export recording").first.wait_for(timeout=60_000)
    return browser, page


def page_text(page) -> str:
    return page.locator("body").inner_text()


def page_shows(page, text, timeout: float = 60.0) -> None:
    """Wait until the page's text holds ``text`` (a string or a compiled pattern)."""
    found = (lambda t: text.search(t) is not None) if isinstance(text, re.Pattern) else (lambda t: text in t)
    wait_for(lambda: found(page_text(page)), timeout, what=f"the page to show {text!r}")



def press_and_expect(page, app, button: str, verdict: str, said: str, what: str) -> None:
    """Click ``button`` and wait until the panel's message holds ``verdict`` and ``said``, then
    check the page shows both."""
    click(page, button)
    wait_for(lambda: verdict in app.panel.message.content and said in app.panel.message.content, what=what)
    page_shows(page, said)
    assert verdict in page_text(page)

def test_the_panel_reads_only_its_folder_and_the_named_files_and_never_shows_their_content(tmp_path, capfd):
    from playwright.sync_api import sync_playwright

    secret = tmp_path / "secret.txt"
    secret.write_text(f"{SECRET}\nsecond line\n")
    named = tmp_path / "named_names.txt"  # named on the command line, but no class of the dataset
    named.write_text(f"{SECRET}-named\n")
    out = tmp_path / "out"
    out.mkdir()
    (out / "big.toml").write_text("[tiles]\noverlap = " + "9" * 5000 + "\n")
    (out / "deep.json").write_text('{"tiles": {"overlap": ' + "[" * 200_000 + "}}")
    (out / "reads_secret.toml").write_text(f'[detector]\nnames = "{secret}"\n')
    app = start_app(write_dataset(tmp_path / "ds"), Params().update({"detector.names": str(named)}),
                    port=0, viewer="none", out_dir=out)
    names_label = control_label(spec_for("detector.names"))
    model_label = control_label(spec_for("detector.model"))
    try:
        worker = app.worker
        assert worker.wait_idle(120)
        with sync_playwright() as p:
            browser, page = open_panel(p, app)
            try:
                # the file the command line named loads (and fails), and its content stays off the page
                page.get_by_text("no model").first.wait_for(timeout=60_000)
                assert SECRET not in page_text(page)

                # a file outside the folder is refused before anything reads it
                open_folder(page, STAGE_FOLDERS["detector"], names_label)
                for label, path in ((names_label, secret), (model_label, secret), (names_label, "../secret.txt")):
                    app.panel.say("")
                    type_into(page, label, str(path))
                    wait_for(lambda: "the panel reads only files inside" in app.panel.message.content,
                             what=f"{label} {path} refused")
                    page_shows(page, "the panel reads only files inside")
                    assert worker.params.detector.names == str(named) and worker.params.detector.model == ""
                # nor through a params file loaded from the folder
                for name, said in (("reads_secret.toml", "the panel reads only files inside"),
                                   ("big.toml", "4300 digits"), ("deep.json", "nested too deeply")):
                    app.panel.say("")
                    type_into(page, "params file", name)
                    wait_for(lambda: app.panel.params_path.value == name, what="the name to arrive")
                    press_and_expect(page, app, "load params", "load failed", said, f"the load of {name}")
                assert worker.wait_idle(60) and worker.params.detector.names == str(named)

                # bad save names: one line in the page, no file. A browser's text box drops a NUL or a
                # newline, so those come as a token-holding client of its own would send them.
                for name, said in (("a\u0000b.toml", "control characters"), ("x" * 300 + ".toml", "bytes"),
                                   ("two\nlines.toml", "control characters")):
                    app.panel.say("")
                    if len(name) > 100:
                        type_into(page, "params file", name)
                    else:
                        send_value(app, app.panel.params_path, name)
                    wait_for(lambda: app.panel.params_path.value == name, what="the name to arrive")
                    press_and_expect(page, app, "save params", "refused", said, f"the save as {name!r}")
                assert sorted(f.name for f in out.iterdir()) == ["big.toml", "deep.json", "reads_secret.toml"]
                assert SECRET not in page_text(page)
                assert SECRET not in app.panel.status.content and SECRET not in app.panel.message.content
            finally:
                browser.close()
    finally:
        app.close()
    console = capfd.readouterr()
    assert "Traceback" not in console.err + console.out


def test_an_export_range_is_clipped_runs_beside_live_updates_and_cancels(tmp_path):
    """Driven through the panel's websocket as the page does (a client holding the token): a range
    past the source's end, a slider move during the export, the cancel button."""
    frames = 40
    out = tmp_path / "out"
    app = start_app(write_dataset(tmp_path / "ds", yaws=tuple(20.0 + (i % 5) * 6 for i in range(frames))),
                    port=0, viewer="none", out_dir=out)
    try:
        worker, panel = app.worker, app.panel
        assert worker.wait_idle(120)
        send_value(app, panel.export_path, "range.rrd")
        send_value(app, panel.export_last, 999999)
        wait_for(lambda: panel.export_last.value == 999999 and panel.export_path.value == "range.rrd", what="the range")
        panel.export_button.value = True  # a click (as the panel tests press buttons)
        wait_for(lambda: "clipped from 0–999999" in panel.message.content, what=f"the export: {panel.message.content!r}")
        job = panel._export_job
        assert job.frames == list(range(frames))
        wait_for(lambda: re.search(r": \d+ of 40", panel.message.content) is not None, what="its progress")

        # a slider move gets its result while the export goes on
        revision = worker.status.requested.revision
        panel.controls["tiles.overlap"].value = 0.25  # fires its callback, as a move in the page does
        wait_for(lambda: worker.status.shown is not None and worker.status.shown.revision > revision,
                 timeout=60, what="the slider's result during the export")
        assert job.running, "the export ended before the slider's result came: nothing was shown beside it"
        assert worker.status.result.params.tiles.overlap == 0.25 and f"rev {revision + 1}" in panel.status.content

        panel.cancel_export_button.value = True
        summary = job.future.result(timeout=60)
        assert summary.startswith("cancelled after") and job.done < frames, summary
        wait_for(lambda: "cancelled after" in panel.message.content, what="the cancel")
    finally:
        app.close()
    assert not (out / "range.rrd").exists() and (out / "range.partial.rrd").stat().st_size > 0

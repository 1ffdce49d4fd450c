"""``hazviz annotate`` end to end in a real headless Chromium: the real command in a process of its own,
driven with the keyboard and the mouse as a user does, killed mid-session and started again, then
``hazviz eval`` on the labels it wrote.

The frames are two of the bundled sample's 13-sign boards (60 and -60 degrees), copied as a user's
own folder with no ground truth. The proposals come at ``detector.confidence = 0.8``, which leaves
signs out, so the test counts the actions a board takes when some signs must be drawn: on the
60-degree board it accepts the proposals and draws each missed sign in the rectified view; on the
other it rejects one proposal, accepts one as a wrong class, draws a sign, undoes twice and draws
it again, and leaves two signs unlabelled. The test knows where every box is on screen from the
same pipeline run in its own process and from the annotation file, which the app writes after
every change.
"""

from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from hazviz.data.sources import open_source
from hazviz.data.sources.folder import SAMPLE_DIR
from hazviz.detect.boxes import box_iou
from hazviz.geometry.homography import apply_homography
from hazviz.labelling.outline import outline_box, outline_in_view, view_box
from hazviz.params import Params
from hazviz.pipeline import Pipeline
from hazviz.viz.app.annotate.canvas import canvas_size, fit, view_region
from hazviz.viz.app.annotate.panel import class_key, proposals_of, views_of
from hazviz.viz.app.browser import CHROMIUM, launch
from hazviz.viz.app.worker import DetectorLoader
from test_annotate import own_data

pytestmark = [pytest.mark.browser,
              pytest.mark.skipif(not os.path.exists(CHROMIUM), reason="needs Debian's chromium (apt-get install chromium)")]

REPO = Path(__file__).resolve().parents[1]
CONFIDENCE = 0.8


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def start(root: Path, out: Path, log: Path) -> tuple[subprocess.Popen, str]:
    """``hazviz annotate ROOT`` in its own process, its output to ``log``; (process, panel URL)."""
    env = {**os.environ, "PYTHONPATH": f"{REPO}{os.pathsep}{os.environ.get('PYTHONPATH', '')}"}
    with open(log, "w") as sink:
        proc = subprocess.Popen([sys.executable, "-m", "hazviz.cli", "annotate", str(root), "--port", str(free_port()), "--out-dir",
                                 str(out), "--set", f"detector.confidence={CONFIDENCE}"],
                                stdout=sink, stderr=subprocess.STDOUT, text=True, env=env, cwd=out.parent)
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline and proc.poll() is None:
        for line in log.read_text().splitlines():
            if "panel (viser):" in line:
                return proc, line.split("panel (viser):", 1)[1].strip()
        time.sleep(0.2)
    proc.kill()
    raise AssertionError("hazviz annotate did not start:\n" + log.read_text())


def labels_in(path: Path) -> dict[str, list[tuple[int, np.ndarray]]]:
    """Frame stem -> its labels (class, outline) as the file holds them."""
    if not path.exists():
        return {}
    coco = json.loads(path.read_text())
    stems = {img["id"]: Path(img["file_name"]).stem for img in coco["images"]}
    out: dict[str, list] = {s: [] for s in stems.values()}
    for a in coco["annotations"]:
        out[stems[a["image_id"]]].append((a["category_id"], np.asarray(a["segmentation"][0], float).reshape(-1, 2)))
    return out


def wait_for(predicate, what: str, timeout: float = 90.0) -> None:
    deadline = time.monotonic() + timeout
    while not predicate():
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out waiting for {what}")
        time.sleep(0.1)


class Screen:
    """Where a frame's boxes are on the page: the canvas, the view the panel opens on, its layout."""

    def __init__(self, page, result):
        self.page = page
        box = page.locator("canvas").first.bounding_box()
        self.box = box
        self.view, region = views_of(result)[0]
        self.layout = fit(view_region(self.view, region), canvas_size((box["width"], box["height"])))

    def point(self, p) -> tuple[float, float]:
        c = apply_homography(self.layout.A, np.asarray(p, float).reshape(1, 2))[0]
        w, h = self.layout.size
        return self.box["x"] + (c[0] + 0.5) / w * self.box["width"], self.box["y"] + (c[1] + 0.5) / h * self.box["height"]

    def click(self, outline) -> None:
        b = view_box(self.view.H, outline)
        self.page.mouse.click(*self.point(((b[0] + b[2]) / 2, (b[1] + b[3]) / 2)))

    def drag(self, outline) -> None:
        """Drag a box around the sign where it is upright: the rectified view."""
        b = outline_box(outline_in_view(self.view.H, outline))
        self.page.mouse.move(*self.point(b[:2]))
        self.page.mouse.down()
        for t in (0.3, 0.7, 1.0):
            self.page.mouse.move(*self.point(b[:2] + t * (b[2:] - b[:2])))
        self.page.mouse.up()


def close_notifications(page) -> None:
    """Close the toasts at the canvas's top left (the pinned status, the browser's WebGL notice), as a
    user does before drawing a box under them."""
    for button in page.locator(".mantine-Notification-closeButton").all():
        button.click()
    page.locator(".mantine-Notification-root").first.wait_for(state="detached", timeout=10_000)


def matches(labels, outline, category) -> bool:
    return any(c == category and box_iou(outline_box(o)[None], outline_box(outline)[None])[0, 0] >= 0.5
               for c, o in labels)


def test_label_two_boards_kill_the_app_restart_it_and_eval_the_labels(tmp_path, capsys):
    from playwright.sync_api import sync_playwright

    root = own_data(tmp_path, frames=(7, 10))
    out = tmp_path / "out"
    labels_file = root / "annotations.json"
    sample = open_source(SAMPLE_DIR)
    truth = [sample[7], sample[10]]  # the same pixels with their signs: what the user sees
    params = Params().update({"detector.confidence": CONFIDENCE})
    pipeline = Pipeline(params, detector=DetectorLoader(sample.categories))
    frames = open_source(root)
    results = [pipeline.run(frames[i], params) for i in range(2)]
    proposals = [proposals_of(r) for r in results]

    def found(k: int, j: int) -> bool:
        return any(box_iou(outline_box(p.outline)[None], truth[k].gt_boxes[j][None])[0, 0] >= 0.5 for p in proposals[k])

    missed = [[j for j in range(13) if not found(k, j)] for k in range(2)]
    assert len(missed[0]) >= 1 and len(missed[1]) >= 2  # the confidence leaves signs for the user to draw

    proc, url = start(root, out, tmp_path / "first.log")
    actions: list[str] = []
    latency: list[float] = []  # s from the key or drag to the change in the file (or the next frame on screen)
    try:
        with sync_playwright() as p:
            browser = launch(p)
            try:
                page = browser.new_page(viewport={"width": 1500, "height": 950})
                page.goto(url)
                page.get_by_text(f"{len(proposals[0])} proposals pending").first.wait_for(timeout=120_000)
                page.get_by_text("frames labelled 0 / 2").first.wait_for(timeout=10_000)
                time.sleep(1.0)  # the canvas of the client's own size
                close_notifications(page)
                screen = Screen(page, results[0])

                def act(what: str, fn, done, why: str) -> None:
                    actions.append(what)
                    t0 = time.monotonic()
                    fn()
                    wait_for(done, why)
                    latency.append(time.monotonic() - t0)

                # the 60-degree board: accept the proposals, draw each missed sign and give its class
                act("a", lambda: page.keyboard.press("a"),
                    lambda: len(labels_in(labels_file).get("000007", [])) == len(proposals[0]), "accept all")
                for j in missed[0]:
                    n = len(labels_in(labels_file)["000007"])
                    act("drag", lambda: screen.drag(truth[0].gt_polygons[j]),
                        lambda: len(labels_in(labels_file)["000007"]) == n + 1, "a drawn box")
                    cid = int(truth[0].gt_classes[j])
                    act(class_key(cid), lambda: page.keyboard.press(class_key(cid).replace("shift+", "Shift+Digit")),
                        lambda: labels_in(labels_file)["000007"][-1][0] == cid, "the class key")
                board = labels_in(labels_file)["000007"]
                assert len(board) == 13
                assert all(matches(board, tips, c) for tips, c in zip(truth[0].gt_polygons, truth[0].gt_classes))
                act("n", lambda: page.keyboard.press("n"), lambda: "000010" in page.locator("body").inner_text(),
                    "the next frame")
                per_board = len(actions)

                # the -60-degree board: reject one, accept one as a wrong class, accept the rest
                page.get_by_text(f"{len(proposals[1])} proposals pending").first.wait_for(timeout=120_000)
                time.sleep(1.0)
                screen = Screen(page, results[1])
                rejected, wrong = proposals[1][0], proposals[1][1]
                wrong_class = 13 if wrong.category != 13 else 12
                screen.click(rejected.outline)
                page.get_by_text("proposal:").first.wait_for(timeout=30_000)
                page.keyboard.press("x")
                wait_for(lambda: len(labels_in(labels_file).get("000010", [None])) == 0, "the rejection")
                screen.click(wrong.outline)
                page.get_by_text("proposal:").first.wait_for(timeout=30_000)
                page.keyboard.press(class_key(wrong_class).replace("shift+", "Shift+Digit"))
                wait_for(lambda: [c for c, _ in labels_in(labels_file)["000010"]] == [wrong_class], "a wrong class")
                page.keyboard.press("a")
                accepted = len(proposals[1]) - 1
                wait_for(lambda: len(labels_in(labels_file)["000010"]) == accepted, "accept all")
                drawn = missed[1][0]
                cid = int(truth[1].gt_classes[drawn])
                for attempt in range(2):  # draw, give the class, undo both, draw again
                    screen.drag(truth[1].gt_polygons[drawn])
                    wait_for(lambda: len(labels_in(labels_file)["000010"]) == accepted + 1, "a drawn box")
                    page.keyboard.press(class_key(cid).replace("shift+", "Shift+Digit"))
                    wait_for(lambda: labels_in(labels_file)["000010"][-1][0] == cid, "the class key")
                    if attempt == 0:
                        page.keyboard.press("u")
                        wait_for(lambda: labels_in(labels_file)["000010"][-1][0] == wrong_class, "undo the class")
                        page.keyboard.press("u")
                        wait_for(lambda: len(labels_in(labels_file)["000010"]) == accepted, "undo the box")
                page.get_by_text("frames labelled 2 / 2").first.wait_for(timeout=30_000)
                page.keyboard.press("p")  # step back: the first board, as it was left
                page.get_by_text("this frame (000007): labelled, 13 labels").first.wait_for(timeout=60_000)
                before = labels_file.read_text()
                proc.send_signal(signal.SIGKILL)  # mid-session, the page still open: no shutdown, no last write
                proc.wait(30)
            finally:
                browser.close()

        proc, url = start(root, out, tmp_path / "second.log")
        with sync_playwright() as p:
            browser = launch(p)
            try:
                page = browser.new_page(viewport={"width": 1500, "height": 950})
                page.goto(url)
                page.get_by_text("frames labelled 2 / 2").first.wait_for(timeout=120_000)
                page.get_by_text("this frame (000007): labelled, 13 labels").first.wait_for(timeout=30_000)
                page.keyboard.press("n")
                page.get_by_text(f"this frame (000010): labelled, {accepted + 1} labels").first.wait_for(timeout=120_000)
            finally:
                browser.close()
        assert labels_file.read_text() == before  # found every label, and wrote nothing unasked
    finally:
        proc.kill()
        proc.wait(30)

    # eval picks the file up with no flag; at the display confidence the detector finds all 26 signs
    from hazviz.cli import main as cli_main

    report = tmp_path / "eval.json"
    assert cli_main(["eval", str(root), "--mode", "rectified", "--json", str(report), "-q"]) == 0
    overall = json.loads(report.read_text())["modes"]["rectified"]["overall"]
    gt = 13 + accepted + 1
    tp = round(overall["R"] * gt)
    fp = round(tp / overall["P"]) - tp
    # the first board is right; on the second the wrong class is one false positive and one miss, the
    # rejected sign and the two left unlabelled are false positives
    assert (tp, fp, gt - tp) == (13 + accepted, 1 + 1 + len(missed[1]) - 1, 1)
    with capsys.disabled():
        print(f"\n60-degree 13-sign board, {len(proposals[0])} right proposals, {len(missed[0])} missed: "
              f"{per_board} actions ({' '.join(actions)}): 2 for the proposals, 2 per missed sign; eval: "
              f"{tp} TP, {fp} FP, {gt - tp} missed; key or drag -> saved: median {np.median(latency):.2f} s, "
              f"max {max(latency):.2f} s")

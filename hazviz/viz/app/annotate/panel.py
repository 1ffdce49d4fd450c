"""The annotation panel: buttons, keyboard shortcuts and pointer gestures on a viser server, each one
:class:`~hazviz.labelling.session.Session` action, and the canvas redrawn after it.

- The canvas (:mod:`.canvas`) is the scene's background: a plane's rectified view (or the camera
  image where no plane was found) with the labels and the pending proposals. A left drag draws a
  new box (viser's ``rect-select``), a click selects the box under it.
- viser 1.1 sends no key events to Python, so the panel carries a small script (:data:`KEYS`,
  :func:`shortcut_html`) that turns a key press into a click on the panel's own button for that
  action: a shortcut and its button are one code path, and the list in the panel is the map the
  script uses.
- Every change is written by the store at once; when the file changed on disk meanwhile, a dialog
  asks whether to overwrite it or reload it, and nothing is written until the user answers.

Callbacks run on viser's thread pool and the worker's listener on the worker thread: one lock
guards the session and the drawing.
"""

from __future__ import annotations

import html
import json
import logging
import threading
import time
from typing import Any, Callable

import numpy as np
import viser

from hazviz.data.frame import CLASS_NAMES
from hazviz.errors import USER_ERRORS
from hazviz.labelling.outline import outline_from_quad
from hazviz.labelling.session import Proposal, Session, View
from hazviz.labelling.store import FileChanged, LabelStore
from hazviz.viz import style
from hazviz.viz.app.annotate.canvas import Layout, canvas_size, draw_view, fit, render, view_region, zoomed
from hazviz.viz.app.worker import AppWorker, Status
from hazviz.viz.outcomes import judge

log = logging.getLogger(__name__)

DEFAULT_SCREEN = (1280, 800)  # a client that has not said its canvas size yet

# class buttons: three rows of a button group each; the digit keys give 1-9 and 0 = 10, shift adds 10
CLASS_ROWS = ((1, 2, 3, 4, 5), (6, 7, 8, 9, 10), (11, 12, 13))


def class_option(cid: int) -> str:
    return f"{cid} {style.short_class(CLASS_NAMES[cid])}"


def class_key(cid: int) -> str:
    return str(cid % 10) if cid <= 10 else f"shift+{cid - 10}"


ZOOM = 3.0  # how much "zoom in / out" enlarges: far signs are small even in a rectified view

# (key combos, button text, what it does): the panel's shortcut list and the script's map
ACTIONS: tuple[tuple[tuple[str, ...], str, str], ...] = (
    (("a",), "accept all", "accept every pending proposal; the frame is labelled"),
    (("enter",), "accept", "accept the selected proposal"),
    (("x", "delete", "backspace"), "delete", "reject the selected proposal / delete the selected label"),
    (("u", "ctrl+z"), "undo", "take back the last change (of any frame)"),
    (("n",), "next frame", "the next frame"),
    (("p",), "previous frame", "the previous frame"),
    (("j",), "next box", "select the next box, left to right"),
    (("k",), "previous box", "select the previous box"),
    (("v",), "next view", "the next plane's rectified view, then the camera image"),
    (("l",), "labelled / not", "mark the frame labelled (seen: an empty frame too) or not"),
    (("z",), "zoom in / out", f"show the view {ZOOM:g}x around the selected box, or all of it again"),
)
NUDGES: tuple[tuple[str, str, tuple[float, float, float, float]], ...] = (
    ("arrowleft", "left", (-1, 0, -1, 0)), ("arrowright", "right", (1, 0, 1, 0)),
    ("arrowup", "up", (0, -1, 0, -1)), ("arrowdown", "down", (0, 1, 0, 1)),
    ("shift+arrowleft", "narrower", (1, 0, -1, 0)), ("shift+arrowright", "wider", (-1, 0, 1, 0)),
    ("shift+arrowup", "shorter", (0, 1, 0, -1)), ("shift+arrowdown", "taller", (0, -1, 0, 1)),
)
NUDGE_SCREEN_PX = 2.0  # one nudge moves a side by this many canvas pixels


def key_map() -> dict[str, str]:
    """Key combo (``shift+``/``ctrl+`` then the key, lower case; digits by their key) -> button text."""
    keys = {combo: label for combos, label, _ in ACTIONS for combo in combos}
    keys.update({combo: label for combo, label, _ in NUDGES})
    keys.update({class_key(cid): class_option(cid) for cid in CLASS_NAMES})
    return keys


def shortcut_html(keys: dict[str, str]) -> str:
    """An invisible element whose load error installs, once per page, the key listener that clicks
    the button a key names. Keys typed into a text box, number box or slider are left alone."""
    script = (
        "(function(){if(window.__hazvizKeys)return;window.__hazvizKeys=1;var map=" + json.dumps(keys) + ";"
        "document.addEventListener('keydown',function(e){var t=e.target;"
        "if(t&&(t.tagName==='INPUT'||t.tagName==='TEXTAREA'||t.isContentEditable||"
        "(t.getAttribute&&t.getAttribute('role')==='slider')))return;"
        "var k=e.code&&e.code.indexOf('Digit')===0?e.code.slice(5):(e.key||'').toLowerCase();"
        "var c=(e.ctrlKey||e.metaKey?'ctrl+':'')+(e.shiftKey?'shift+':'')+k;var label=map[c];if(!label)return;"
        "var b=Array.prototype.find.call(document.querySelectorAll('button'),function(x){"
        "return x.textContent.trim()===label;});if(b){e.preventDefault();e.stopPropagation();b.click();}},true);})()")
    return f'<img alt="" src="data:," style="display:none" onerror="{html.escape(script, quote=True)}">'


def shortcut_markdown() -> str:
    rows = [f"| {' / '.join(f'`{c}`' for c in combos)} | {what} |" for combos, _, what in ACTIONS]
    rows.append("| `1`–`9`, `0` = 10, `shift+1`–`3` = 11–13 | the selected box's class (nothing selected: the next box's) |")
    rows.append("| arrows / `shift+`arrows | move / resize the selected box |")
    rows.append("| drag on the canvas | a new box in the view shown; click: select a box |")
    return "| key | action |\n|---|---|\n" + "\n".join(rows)


def proposals_of(result: Any) -> tuple[Proposal, ...]:
    """The shown detections of a pipeline result (at the display confidence) as proposals."""
    dets = result.detections
    if dets is None:
        return ()
    dets = dets.above(result.params.detector.confidence)
    sources = result.regions if result.regions is not None else result.tiles
    tile_view = {t.id: t.view for t in sources.tiles}
    return tuple(Proposal(int(c), float(s), outline_from_quad(q), tile_view.get(int(t)))
                 for c, s, q, t in zip(dets.classes, dets.scores, dets.quads, dets.tiles))


def views_of(result: Any) -> list[tuple[View, np.ndarray | None]]:
    """The frame's views, the most meaningful rectified one first, the camera image last, each
    with the region worth showing."""
    outcomes = judge(result, diagnose=False)
    out: list[tuple[View, np.ndarray | None]] = []
    for j in outcomes.view_order:
        v = result.views[j]
        out.append((View(f"plane view {j + 1}", v.H, v.size), v.box))
    out.append((View("camera image", None, result.frame.size), None))
    return out


class AnnotationPanel:
    """The annotation controls and canvas on ``server``, over ``worker`` and ``store``."""

    def __init__(self, server: viser.ViserServer, worker: AppWorker, store: LabelStore,
                 reload: Callable[[], LabelStore] | None = None):
        self.server, self.worker = server, worker
        self.session = Session(store, worker.frame)
        self._reload = reload
        self._lock = threading.RLock()
        self._rgb: np.ndarray | None = None
        self._views: list[tuple[View, np.ndarray | None]] = []
        self._view_at = 0
        self._zoom, self._zoom_centre = 1.0, None
        self._on_camera = False  # the user chose the camera image: keep it from frame to frame
        self._layouts: dict[int, Layout] = {}
        self._base: tuple[tuple[Any, ...], np.ndarray] | None = None  # the last view drawn, before its boxes
        self._modal: Any = None
        self.last_save_ms: float | None = None
        gui = server.gui
        with gui.add_folder("Annotate", order=-100):
            self.progress = gui.add_markdown("")
            self.message = gui.add_markdown("")
            self.view_choice = gui.add_dropdown("view", ("camera image",), initial_value="camera image",
                                                hint="where boxes are drawn: a plane's rectified view, or the camera image")
            self.buttons = {label: gui.add_button(label) for _, label, _ in ACTIONS}
            self.class_groups = [gui.add_button_group("class" if k == 0 else " ", [class_option(c) for c in row])
                                 for k, row in enumerate(CLASS_ROWS)]
            self.move = gui.add_button_group("move", [label for _, label, _ in NUDGES[:4]])
            self.resize = gui.add_button_group("size", [label for _, label, _ in NUDGES[4:]])
            with gui.add_folder("Keyboard shortcuts", expand_by_default=True):
                gui.add_markdown(shortcut_markdown())
            self.script = gui.add_html(shortcut_html(key_map()))
        self.actions: dict[str, Callable[[], Any]] = {  # button text -> what it (and its key) does
            # looked up when pressed: a reload replaces the session
            "accept all": lambda: self.session.accept_all(), "accept": lambda: self.session.accept(),
            "delete": lambda: self.session.delete(),
            "undo": self._undo, "next frame": lambda: self._step(1), "previous frame": lambda: self._step(-1),
            "next box": lambda: self.session.select_next(self.view, 1),
            "previous box": lambda: self.session.select_next(self.view, -1),
            "next view": self._next_view, "labelled / not": lambda: self.session.toggle_labelled(),
            "zoom in / out": self._toggle_zoom,
        }
        for label, fn in self.actions.items():
            self.buttons[label].on_click(lambda _, fn=fn: self.act(lambda: fn()))
        for group in self.class_groups:
            group.on_click(lambda event: self.act(lambda: self.session.set_class(int(event.target.value.split()[0]))))
        nudges = {label: delta for _, label, delta in NUDGES}
        for group in (self.move, self.resize):
            group.on_click(lambda event: self.act(lambda: self._nudge(nudges[event.target.value])))
        self.view_choice.on_update(lambda _: self.act(self._choose_view))
        server.scene.on_rect_select()(self._on_rect)
        server.scene.on_click()(self._on_click)
        server.on_client_connect(self._on_connect)
        worker.add_listener(self.show)
        self._say("")

    # ---- state --------------------------------------------------------------------------------
    @property
    def store(self) -> LabelStore:
        return self.session.store

    @property
    def view(self) -> View:
        if not self._views:
            size = (self.store.size[0], self.store.size[1])
            return View("camera image", None, size)
        return self._views[min(self._view_at, len(self._views) - 1)][0]

    def act(self, fn: Callable[[], Any]) -> str:
        """Run one action under the lock, say what it did, redraw; a write refused because the file
        changed on disk opens the overwrite-or-reload dialog."""
        with self._lock:
            t0 = time.perf_counter()
            saves = self.store.saves
            try:
                text = fn() or ""
            except FileChanged as exc:
                self._ask_overwrite(str(exc))
                text = f"**not saved:** {exc}"
            except USER_ERRORS as exc:
                text = f"**not saved:** {exc}"
            if self.store.saves != saves:
                self.last_save_ms = (time.perf_counter() - t0) * 1e3
            self._say(text)
            self.redraw()
            return text

    def _say(self, text: str) -> None:
        labels = self.session.labels
        pending = len(self.session.pending())
        saved = (f" · saved to `{self.store.path}`" if self.store.saves else f" · file `{self.store.path}`")
        judged = self.session.judged() if not pending else None  # pending proposals are undecided, not errors
        against = ("" if judged is None else
                   f"  \nthe pipeline against these labels: {judged[0]} hits · {judged[1]} FP · {judged[2]} missed")
        self.progress.content = (f"**{self.session.progress()}**  \nthis frame "
                                 f"({self.store.slots[self.session.frame].stem}): "
                                 f"{'labelled' if labels.labelled else 'not labelled'}, {len(labels.labels)} labels, "
                                 f"{pending} proposals pending{saved}{against}")
        self.message.content = text

    def _step(self, delta: int) -> str:
        frame = self.worker.step(delta)
        return f"frame {self.store.slots[frame].stem}"

    def _undo(self) -> str:
        text, frame = self.session.undo()
        if frame is not None and frame != self.session.frame:
            self.worker.set_frame(frame)
        return text

    def _toggle_zoom(self) -> str:
        # the centre is fixed when zooming in: deleting or drawing there must not move the view
        self._zoom, self._zoom_centre = (1.0, None) if self._zoom > 1 else (ZOOM, self._centre())
        return f"zoom {self._zoom:g}x"

    def _centre(self) -> tuple[float, float] | None:
        """The selected box's centre in the view shown (where a zoom looks), if any."""
        shown = dict((sel, box) for sel, box in self.session.boxes(self.view))
        box = shown.get(self.session.selected) if self.session.selected is not None else None
        return None if box is None else ((box[0] + box[2]) / 2, (box[1] + box[3]) / 2)

    def _next_view(self) -> str:
        self._zoom = 1.0
        if self._views:
            self._view_at = (self._view_at + 1) % len(self._views)
            self._on_camera = self.view.H is None
            self._sync_view_choice()
        return f"drawing in {self.view.name}"

    def _choose_view(self) -> str:
        self._zoom = 1.0
        names = [v.name for v, _ in self._views]
        if self.view_choice.value in names:
            self._view_at = names.index(self.view_choice.value)
            self._on_camera = self.view.H is None
        return f"drawing in {self.view.name}"

    def _sync_view_choice(self) -> None:
        names = tuple(v.name for v, _ in self._views) or ("camera image",)
        if tuple(self.view_choice.options) != names:
            self.view_choice.options = names
        if self.view_choice.value != self.view.name:
            self.view_choice.value = self.view.name

    def _nudge(self, delta: tuple[float, float, float, float]) -> str:
        layout = next(iter(self._layouts.values()), None)
        step = NUDGE_SCREEN_PX / layout.scale if layout is not None else 1.0
        return self.session.nudge(self.view, tuple(d * step for d in delta))

    # ---- pointer ------------------------------------------------------------------------------
    def _on_rect(self, event: Any) -> None:
        layout = self._layouts.get(event.client_id)
        if layout is None:
            return
        (x0, y0), (x1, y1) = layout.to_view(event.screen_min), layout.to_view(event.screen_max)
        self.act(lambda: self.session.draw(self.view, (x0, y0, x1, y1)))

    def _on_click(self, event: Any) -> None:
        layout = self._layouts.get(event.client_id)
        if layout is None:
            return
        point = layout.to_view(event.screen_pos)
        self.act(lambda: self.session.select_at(self.view, point))

    def _on_connect(self, client: Any) -> None:
        client.camera.on_update(lambda camera: self._maybe_resize(camera.client))
        self.redraw()

    def _maybe_resize(self, client: Any) -> None:
        layout = self._layouts.get(client.client_id)
        if layout is None or layout.size != canvas_size(self._screen(client)):
            self.redraw()

    # ---- overwrite or reload ------------------------------------------------------------------
    def _ask_overwrite(self, why: str) -> None:
        if self._modal is not None:
            return
        gui = self.server.gui
        with gui.add_modal("Annotation file changed on disk") as modal:
            gui.add_markdown(why)
            keep = gui.add_button("overwrite it with these labels", color="red")
            reload = gui.add_button("reload it (drops the changes since)")
        self._modal = modal
        keep.on_click(lambda _: self.resolve(overwrite=True))
        reload.on_click(lambda _: self.resolve(overwrite=False))

    def resolve(self, overwrite: bool) -> str:
        """The user's answer to the changed-on-disk dialog."""
        with self._lock:
            if self._modal is not None:
                self._modal.close()
                self._modal = None
            try:
                if overwrite:
                    self.store.save(overwrite=True)
                    text = f"overwrote `{self.store.path}`"
                elif self._reload is not None:
                    session = Session(self._reload(), self.session.frame)
                    session.show(self.session.frame, self.session.proposals)
                    self.session = session
                    text = f"reloaded `{self.store.path}`"
                else:
                    text = "not reloaded"
            except USER_ERRORS as exc:
                text = f"**failed:** {exc}"
            self._say(text)
            self.redraw()
            return text

    # ---- worker -> canvas ---------------------------------------------------------------------
    def show(self, status: Status) -> None:
        """Worker listener: the requested frame's result becomes the canvas and its proposals."""
        frame = status.requested.frame
        result = status.result
        with self._lock:
            if result is not None and result.frame.index == frame:
                views = views_of(result)
                rgb, proposals, text = result.frame.rgb, proposals_of(result), None
            else:  # no result for this frame (no plane, a bad frame): the camera image, no proposals
                try:
                    rgb = self.worker.load_frame(frame).rgb
                except Exception as exc:  # shown, never raised into the worker
                    self.message.content = f"**frame {frame}:** {exc}"
                    return
                views = [(View("camera image", None, (rgb.shape[1], rgb.shape[0])), None)]
                proposals, text = (), f"no proposals: {status.error or 'no result'}; draw in the camera image"
            moved = frame != self.session.frame
            if moved:
                self._zoom = 1.0
            self._rgb, self._views = rgb, views
            if moved or self._view_at >= len(views):
                self._view_at = len(views) - 1 if self._on_camera else 0
            self.session.show(frame, proposals)
            self._sync_view_choice()
            self._say(text if text is not None else (self.message.content if not moved else ""))
            self.redraw()

    def _screen(self, client: Any) -> tuple[int, int]:
        cam = client.camera
        w, h = int(getattr(cam, "image_width", 0) or 0), int(getattr(cam, "image_height", 0) or 0)
        return (w, h) if w > 0 and h > 0 else DEFAULT_SCREEN

    def redraw(self) -> None:
        """Draw the canvas for every connected client, at its own canvas size."""
        with self._lock:
            if self._rgb is None:
                return
            view, region = self._views[min(self._view_at, len(self._views) - 1)] if self._views else (self.view, None)
            for client in list(self.server.get_clients().values()):
                shown = zoomed(view_region(view, region), self._zoom, self._zoom_centre)
                layout = fit(shown, canvas_size(self._screen(client)))
                title = f"{self.store.slots[self.session.frame].stem} · {view.name} · {self.session.progress()}"
                key = (id(self._rgb), view.name, layout.size, tuple(np.round(layout.A.reshape(-1), 6)))
                if self._base is None or self._base[0] != key:  # an action redraws the boxes, not the view
                    self._base = (key, draw_view(self._rgb, view, layout))
                img = render(self._base[1], self.session, view, layout, title)
                try:
                    client.scene.set_background_image(img, format="jpeg", jpeg_quality=85)
                except Exception:  # a client that just left
                    log.debug("background image not sent", exc_info=True)
                    continue
                self._layouts[client.client_id] = layout


"""The viser tuning panel, generated from the parameter declarations, and the viser 3D scene.

Every control comes from :func:`hazviz.params.declarations`, one folder per stage, so the panel
never drifts from the pipeline: ranged numbers become sliders (number boxes when the range has
too many steps for a slider), bools checkboxes, choices dropdowns showing the declared human
labels, free strings text boxes; the hint is the declaration's help and unit.

The status (hits / false positives / missed when there is ground truth, and the stage times) is
pinned on every client's screen as a notification that no scroll hides, and repeated at the top
of the panel. Colours follow :mod:`hazviz.viz.style`, the same as the rerun recording.

Callbacks never compute. Each one validates its value and hands it to the
:class:`~hazviz.viz.worker.AppWorker` (latest wins); the worker thread runs the pipeline and calls
:meth:`Panel.show` with the outcome.
"""

from __future__ import annotations

import contextlib
import logging
import math
import threading
import time
from pathlib import Path
from typing import Any, Callable, Iterable

import cv2
import numpy as np
import viser
import viser.transforms as vtf

from hazviz.errors import OutputError, ParamError
from hazviz.params import STAGES, Params, ParamSpec, declarations
from hazviz.pipeline import FrameResult
from hazviz.safe_io import confined
from hazviz.viz.rerun_sink import export_recording
from hazviz.viz import style
from hazviz.viz.compose import Labels
from hazviz.viz.outcomes import Outcomes, counts_line, judge
from hazviz.viz.rerun_log import mosaic_tiles
from hazviz.viz.worker import AppWorker, Status

# (worker, path, frame indices) -> summary; runs on the worker thread
Exporter = Callable[[AppWorker, Path, Iterable[int]], str]

log = logging.getLogger(__name__)

# Params block -> folder title, in the order the pipeline runs them.
STAGE_FOLDERS: dict[str, str] = {s.block: s.title for s in STAGES if s.block is not None}
MAX_SLIDER_STEPS = 200  # above this a slider's thumb cannot be put on one value: use a number box
MAX_SCENE_POINTS = 60_000  # the viser cloud is an overview; the full cloud goes to rerun
TILE_THUMB = 150  # px per tile in the panel's tile preview (two columns fill the panel)
MAX_PREVIEW_TILES = 6  # the most meaningful view's tiles first
DEFAULT_OUT_DIR = Path("hazviz_out")


def control_label(spec: ParamSpec) -> str:
    """The GUI label of a parameter, e.g. ``virtual distance (m)``; unique across the panel."""
    return spec.name.replace("_", " ") + (f" ({spec.unit})" if spec.unit else "")


def control_hint(spec: ParamSpec) -> str:
    rng = ""
    if spec.min is not None and spec.max is not None:
        rng = f" Range {spec.min:g}–{spec.max:g}{' ' + spec.unit if spec.unit else ''}."
    return f"{spec.help.rstrip('.')}.{rng} [{spec.key}]"


def _decimals(step: float | None) -> int:
    if not step:
        return 6
    text = f"{step:.10g}"
    return len(text.split(".")[1]) if "." in text else 0


def gui_value(spec: ParamSpec, value: Any) -> Any:
    """A GUI value coerced to the parameter's type, floats rounded to its step's precision.

    A browser slider reports 0.30000000000000004 for 0.3; without rounding, the params file and the
    cache key would carry that noise.
    """
    if spec.type is float:
        return round(float(value), _decimals(spec.step) + 2)
    if spec.type is int:
        return int(round(float(value)))
    if spec.choices and spec.choice_labels and value in spec.choice_labels:
        return spec.choices[spec.choice_labels.index(value)]
    return spec.validate(value)


def choice_label(spec: ParamSpec, value: Any) -> Any:
    """What a dropdown shows for ``value``: the declared human label of a choice."""
    if spec.choices and spec.choice_labels and value in spec.choices:
        return spec.choice_labels[spec.choices.index(value)]
    return value


def uses_slider(spec: ParamSpec) -> bool:
    if spec.type not in (int, float) or spec.min is None or spec.max is None or not spec.step:
        return False
    return (spec.max - spec.min) / spec.step <= MAX_SLIDER_STEPS


def add_control(gui: Any, spec: ParamSpec, value: Any) -> Any:
    """Add the control a declaration asks for, showing ``value``."""
    label, hint = control_label(spec), control_hint(spec)
    if spec.type is bool:
        return gui.add_checkbox(label, bool(value), hint=hint)
    if spec.choices:
        return gui.add_dropdown(label, spec.choice_labels or spec.choices, initial_value=choice_label(spec, value),
                                hint=hint)
    if spec.type is str:
        return gui.add_text(label, str(value), hint=hint)
    cast = int if spec.type is int else float
    if uses_slider(spec):
        return gui.add_slider(label, min=cast(spec.min), max=cast(spec.max), step=cast(spec.step),
                              initial_value=cast(value), hint=hint)
    return gui.add_number(label, cast(value), min=None if spec.min is None else cast(spec.min),
                          max=None if spec.max is None else cast(spec.max),
                          step=None if spec.step is None else cast(spec.step), hint=hint)


def tile_preview(result: FrameResult, outcomes: Outcomes | None = None, cols: int = 2) -> np.ndarray:
    """The first tiles of the most meaningful views, each bordered in its plane's colour with the
    detector's boxes and short labels drawn on it, in a ``cols``-wide RGB mosaic."""
    outcomes = outcomes or judge(result, diagnose=False)
    tiles = mosaic_tiles(result, outcomes, MAX_PREVIEW_TILES)
    if not tiles or result.tile_images is None or not len(result.tile_images):
        return np.full((TILE_THUMB // 2, TILE_THUMB * cols, 3), style.PREVIEW_BACKGROUND, np.uint8)
    names = style.class_names()
    rows = -(-len(tiles) // cols)
    mosaic = np.full((rows * TILE_THUMB, cols * TILE_THUMB, 3), style.PREVIEW_BACKGROUND, np.uint8)
    for i, tile in enumerate(tiles):
        img = np.ascontiguousarray(result.tile_images[tile.id])
        s = TILE_THUMB / max(img.shape[:2])
        thumb = cv2.resize(img, (TILE_THUMB, TILE_THUMB), interpolation=cv2.INTER_AREA)
        dets = result.tile_detections[tile.id] if result.tile_detections is not None else None
        placer = Labels(thumb, 0.4)
        for box, cid, score in zip(*(dets.boxes, dets.classes, dets.scores) if dets is not None else ((), (), ())):
            b = np.asarray(box, np.float64) * s
            cv2.rectangle(thumb, (int(b[0]), int(b[1])), (int(b[2]), int(b[3])), style.DETECTION, 2)
            placer.add(style.detection_label(names, int(cid), float(score)), b, style.DETECTION)
        cv2.rectangle(thumb, (0, 0), (TILE_THUMB - 1, TILE_THUMB - 1), style.view_color(result, tile.view), 4)
        r, c = divmod(i, cols)
        mosaic[r * TILE_THUMB:(r + 1) * TILE_THUMB, c * TILE_THUMB:(c + 1) * TILE_THUMB] = thumb
    return mosaic


def _split_status(markdown: str) -> tuple[str, str]:
    """A notification's (title, body) from the status markdown: its first line, then the rest, as plain text."""
    lines = [line.replace("**", "").replace("_", "").strip() for line in markdown.split("  \n")]
    return lines[0], " · ".join(lines[1:])  # a notification's body is one paragraph


def status_text(status: Status, outcomes: Outcomes | None) -> str:
    """The status markdown: the outcome of the shown result first, then the worker's status."""
    head = ""
    if outcomes is not None and outcomes.ours.ran:
        head = f"**{counts_line(outcomes)}**" + (f" of {outcomes.signs} signs" if outcomes.has_gt else "") + "  \n"
    return head + status.markdown()


class SceneView:
    """The viser 3D scene: cloud coloured by plane, plane outlines, camera and virtual cameras,
    each plane and camera named, in the colours of :mod:`hazviz.viz.style`.

    World = the camera frame (OpenCV: x right, y down, z forward), so the scene's up is -y.
    """

    def __init__(self, scene: Any, server: Any = None, on_distance: Callable[[float], Any] | None = None):
        self.scene = scene
        self.server = server
        self.on_distance = on_distance  # called with the new virtual distance when a gizmo is dropped
        self.gizmos: list[Any] = []
        scene.set_up_direction("-y")
        if server is not None:
            @server.on_client_connect
            def _(client: Any) -> None:  # start behind and above the camera, looking into the scene
                client.camera.up_direction = (0.0, -1.0, 0.0)
                client.camera.position = (0.8, -1.0, -1.6)
                client.camera.look_at = (0.0, 0.0, 1.8)
        scene.add_frame("/camera_axes", axes_length=0.15, axes_radius=0.005)
        scene.add_label("/camera_axes/label", "camera", position=(0.0, -0.08, 0.0), anchor="bottom-center")
        self.camera = None
        self._camera_frame: str | None = None
        self.cloud = None
        self.outlines = None
        self.virtual: list[Any] = []  # the virtual cameras' frustums (each with its label as a child)
        self.labels: list[Any] = []  # the planes' names
        self._shown: FrameResult | None = None

    def show(self, result: FrameResult, outcomes: Outcomes | None = None) -> None:
        """Draw ``result``; ``outcomes`` is its judgement when the caller already has it."""
        if result is self._shown:
            return
        self._shown = result
        # one message batch: a client never draws the new cloud beside the old planes and views
        with self.server.atomic() if self.server is not None else contextlib.nullcontext():
            self._draw(result, outcomes or judge(result, diagnose=False))

    def _draw(self, result: FrameResult, outcomes: Outcomes) -> None:
        frame, cloud, planes = result.frame, result.cloud, result.planes
        w, h = frame.size
        fov = 2 * math.atan(h / (2 * frame.K[1, 1]))
        if self._camera_frame != frame.key:  # the frustum carries a thumbnail of the frame
            self._camera_frame = frame.key
            thumb = cv2.resize(frame.rgb, (160, max(1, round(160 * h / w))), interpolation=cv2.INTER_AREA)
            if self.camera is not None:
                self.camera.remove()
            self.camera = self.scene.add_camera_frustum("/camera", fov=fov, aspect=w / h, scale=0.25,
                                                        color=style.CAMERA, image=thumb, format="jpeg")
        pts, labels = cloud.points, planes.labels
        if len(pts) > MAX_SCENE_POINTS:
            keep = np.linspace(0, len(pts) - 1, MAX_SCENE_POINTS).astype(np.int64)
            pts, labels = pts[keep], labels[keep]
        palette = np.array([style.cloud_plane_color(p, k) for k, p in enumerate(planes.planes)] or [style.UNASSIGNED],
                           np.uint8)
        colors = np.empty((len(pts), 3), np.uint8)
        colors[:] = style.UNASSIGNED
        assigned = labels >= 0
        colors[assigned] = palette[labels[assigned]]
        if self.cloud is None:
            self.cloud = self.scene.add_point_cloud("/cloud", points=pts.astype(np.float32), colors=colors,
                                                    point_size=0.008)
        else:
            self.cloud.points, self.cloud.colors = pts.astype(np.float32), colors
        segments, seg_colors = [], []
        for k, plane in enumerate(planes.planes):
            poly = np.asarray(plane.polygon, np.float32).reshape(-1, 3)
            if len(poly) < 2:
                continue
            seg = np.stack([poly, np.roll(poly, -1, axis=0)], axis=1)
            segments.append(seg)
            seg_colors.append(np.broadcast_to(np.array(palette[k], np.uint8), seg.shape).copy())
        if self.outlines is not None:
            self.outlines.remove()
            self.outlines = None
        if segments:
            self.outlines = self.scene.add_line_segments("/planes", np.concatenate(segments),
                                                         np.concatenate(seg_colors), thickness=0.01)
        for handle in self.virtual + self.gizmos + self.labels:
            handle.remove()
        self.virtual, self.gizmos, self.labels = [], [], []
        for k, plane in enumerate(planes.planes):
            if plane.rejected:
                self.labels.append(self.scene.add_label(f"/plane_labels/{k}", f"{plane.rejected} (rejected)",
                                                         position=np.asarray(plane.centroid, np.float64)))
        for slot, i in enumerate(outcomes.view_order):
            view = result.views[i]
            x0, y0, x1, y1 = (float(v) for v in view.box)
            vw, vh = max(x1 - x0, 1.0), max(y1 - y0, 1.0)
            color = style.view_color(result, i)
            wxyz = vtf.SO3.from_matrix(np.asarray(view.R, np.float64)).wxyz
            centre = np.asarray(view.center, np.float64)
            signs = outcomes.view_signs[i]
            # named as in the rerun layout: view 1 is the most meaningful
            self.labels.append(self.scene.add_label(
                f"/plane_labels/{view.plane}", f"plane of view {slot + 1}" + (f": {signs} signs" if signs else ""),
                position=np.asarray(result.planes.planes[view.plane].centroid, np.float64)))
            self.virtual.append(self.scene.add_camera_frustum(
                f"/virtual/{i}", fov=2 * math.atan(vh / (2 * view.K[1, 1])), aspect=vw / vh, scale=0.2,
                color=color, wxyz=wxyz, position=centre))
            self.scene.add_label(f"/virtual/{i}/label", f"virtual camera {slot + 1}", position=(0.0, -0.12, 0.0),
                                 anchor="bottom-center")
            if self.on_distance is not None:
                # a gizmo that slides the virtual camera along its optical axis, i.e. the plane normal;
                # drawn over the frustum (no depth test), with a ball in the plane's colour to grab
                gizmo = self.scene.add_transform_controls(
                    f"/virtual_drag/{i}", scale=0.3, line_width=4.0, active_axes=(False, False, True),
                    disable_rotations=True, disable_sliders=True, depth_test=False, wxyz=wxyz, position=centre)
                self.scene.add_icosphere(f"/virtual_drag/{i}/handle", radius=0.035, color=color)
                gizmo.on_update(lambda event, i=i, g=gizmo: self.drag_virtual(i, g.position)
                                if getattr(event, "phase", "end") == "end" else None)
                self.gizmos.append(gizmo)

    def drag_virtual(self, view_index: int, position: np.ndarray) -> float | None:
        """A virtual camera was dropped at ``position``: its distance to the plane is the new virtual distance."""
        result = self._shown
        if result is None or self.on_distance is None or view_index >= len(result.views):
            return None
        view = result.views[view_index]
        centroid = np.asarray(result.planes.planes[view.plane].centroid, np.float64)
        distance = float(np.dot(centroid - np.asarray(position, np.float64), np.asarray(view.R, np.float64)[:, 2]))
        self.on_distance(distance)
        return distance


class Panel:
    """The tuning panel on a :class:`viser.ViserServer`, driving an :class:`AppWorker`.

    Args:
        server: the viser server (its ``gui`` and ``scene`` are used).
        worker: the app state; the panel registers itself as a listener.
        params_file: default name shown in the "params file" box.
        export_file: default name of "export recording".
        out_dir: the one folder the panel reads and writes: every name typed into it resolves inside
            (no absolute paths, no ``..``, no symlink out), and an existing file is overwritten only
            after a confirm in the panel.
        export: writes the recording of a frame range (default: :func:`~hazviz.viz.rerun_sink.export_recording`).
        scene: also draw the 3D scene.
    """

    def __init__(self, server: viser.ViserServer, worker: AppWorker, *, params_file: str | Path = "hazviz_params.toml",
                 export_file: str | Path = "app_export.rrd", out_dir: str | Path = DEFAULT_OUT_DIR, scene: bool = True,
                 export: Exporter = export_recording):
        self.server, self.worker = server, worker
        self._export = export
        self.out_dir = Path(out_dir)
        self._pending_overwrite: Callable[[], Any] | None = None
        self._overwrite_modal: Any = None
        self.controls: dict[str, Any] = {}
        self.specs = {spec.key: spec for spec in declarations()}
        self._syncing = threading.local()  # set while the panel itself writes handle values
        self._player: threading.Thread | None = None
        self._frame_seen = worker.frame  # the frame the panel last requested or showed
        self._previewed: FrameResult | None = None
        self._outcomes: Outcomes | None = None
        self._status_text = "starting…"
        self._play_stop = threading.Event()
        gui = server.gui
        n = max(worker.n_frames, 1)
        self.status = gui.add_markdown("**status:** starting…")
        self.message = gui.add_markdown("")
        self.tiles_preview = gui.add_image(np.zeros((TILE_THUMB // 2, 2 * TILE_THUMB, 3), np.uint8),
                                           label="tiles + detections", format="jpeg")
        self._pinned: dict[int, Any] = {}  # client id -> its pinned status notification
        self._pinned_lock = threading.Lock()
        server.on_client_connect(self._pin_status)
        server.on_client_disconnect(lambda client: self._pinned.pop(client.client_id, None))
        with gui.add_folder("Frame"):
            # one frame control: the slider, whose number box takes a typed index
            self.frame_slider = gui.add_slider("frame", min=0, max=max(n - 1, 1), step=1, initial_value=worker.frame,
                                               hint=f"frame index, 0–{n - 1}: drag, or type it in the box",
                                               disabled=n < 2)
            self.prev_button = gui.add_button("prev frame", icon=viser.Icon.ARROW_LEFT)
            self.next_button = gui.add_button("next frame", icon=viser.Icon.ARROW_RIGHT)
            self.play = gui.add_checkbox("play", False, hint="step through the frames at the fps below")
            self.fps = gui.add_slider("fps", min=0.5, max=30.0, step=0.5, initial_value=2.0,
                                      hint="playback speed; a frame is never skipped, so slow stages slow it down")
        for stage, title in STAGE_FOLDERS.items():
            with gui.add_folder(title, expand_by_default=stage in ("planes", "view", "tiles")):
                for spec in declarations(stage):
                    handle = add_control(gui, spec, worker.params.get(spec.key))
                    handle.on_update(self._on_param(spec))
                    self.controls[spec.key] = handle
        with gui.add_folder("Params & recording"):
            self.revision = gui.add_markdown("")
            self.params_path = gui.add_text("params file", str(params_file),
                                            hint=f"TOML or JSON, inside {self.out_dir}; every hazviz command reads it "
                                                 "with --params FILE")
            self.save_button = gui.add_button("save params", icon=viser.Icon.DEVICE_FLOPPY)
            self.load_button = gui.add_button("load params", icon=viser.Icon.FOLDER_OPEN)
            self.reset_button = gui.add_button("reset to defaults", color="red", icon=viser.Icon.RESTORE)
            self.export_path = gui.add_text("recording file", str(export_file),
                                            hint=f"the .rrd export's name inside {self.out_dir}")
            self.export_first = gui.add_number("export from frame", 0, min=0, max=n - 1, step=1)
            self.export_last = gui.add_number("export to frame", n - 1, min=0, max=n - 1, step=1)
            self.export_button = gui.add_button("export recording", icon=viser.Icon.DOWNLOAD,
                                                hint="run the current parameters over the frame range into one .rrd")
        self.frame_slider.on_update(self._on_frame)
        self.prev_button.on_click(lambda _: self._set_frame_control(self.worker.frame - 1))
        self.next_button.on_click(lambda _: self._set_frame_control(self.worker.frame + 1))
        self.play.on_update(self._on_play)
        self.save_button.on_click(lambda _: self.save(self.params_path.value))
        self.load_button.on_click(lambda _: self.load(self.params_path.value))
        self.reset_button.on_click(lambda _: self.apply(Params()))
        self.export_button.on_click(lambda _: self.export(self.export_path.value, int(self.export_first.value),
                                                          int(self.export_last.value)))
        self.scene = SceneView(server.scene, server, on_distance=self._set_virtual_distance) if scene else None
        self._show_revision()
        worker.add_listener(self.show)

    # ---- callbacks: validate, write the request, return ---------------------------------------
    def _quiet(self) -> bool:
        return getattr(self._syncing, "on", False)

    def _on_param(self, spec: ParamSpec):
        def callback(event: Any) -> None:
            if self._quiet():
                return
            handle = self.controls[spec.key]
            try:
                self.worker.update({spec.key: gui_value(spec, handle.value)})
            except ParamError as exc:
                self.say(f"**not applied:** {exc}")
                self._write(handle, choice_label(spec, self.worker.params.get(spec.key)))  # the value in force
                return
            self._show_revision()
        return callback

    def _on_frame(self, event: Any) -> None:
        if self._quiet():
            return
        self._frame_seen = self.worker.set_frame(int(round(self.frame_slider.value)))

    def _set_frame_control(self, index: int) -> None:
        n = max(self.worker.n_frames, 1)
        if n - 1 > self.frame_slider.max:  # a live camera: one more frame is always there to capture
            self.frame_slider.max = n - 1
            self.frame_slider.disabled = False
        self.frame_slider.value = int(index) % n  # fires _on_frame

    def _write(self, handle: Any, value: Any) -> None:
        """Set a handle without its callbacks requesting anything (the panel is echoing state)."""
        self._syncing.on = True
        try:
            handle.value = value
        finally:
            self._syncing.on = False

    def _set_virtual_distance(self, distance: float) -> None:
        spec = self.specs["view.virtual_distance"]
        steps = round((distance - spec.min) / spec.step)
        value = gui_value(spec, min(max(spec.min + steps * spec.step, spec.min), spec.max))
        self.controls[spec.key].value = value  # fires the slider's callback, like a user's move

    # ---- buttons -------------------------------------------------------------------------------
    def say(self, text: str) -> None:
        self.message.content = text

    def sync_controls(self, params: Params) -> None:
        for key, handle in self.controls.items():
            self._write(handle, choice_label(self.specs[key], params.get(key)))

    def apply(self, params: Params) -> None:
        """Show ``params`` in every control and request them as one change (one revision)."""
        self.sync_controls(params)
        self.worker.set_params(params)
        self._show_revision()

    def target(self, name: str | Path) -> Path | None:
        """Where ``name`` lies inside :attr:`out_dir`; None (and the reason in the panel) when it
        would lie outside."""
        try:
            return confined(self.out_dir, name)
        except OutputError as exc:
            self.say(f"**refused:** {exc}")
            return None

    def _confirm_overwrite(self, target: Path, action: Callable[[], Any]) -> None:
        """Ask in a dialog before ``action`` replaces ``target``."""
        self._close_overwrite_dialog()
        self._pending_overwrite = action
        self.say(f"`{target.name}` exists in `{self.out_dir}`: confirm the overwrite in the dialog")
        gui = self.server.gui
        with gui.add_modal("Overwrite?") as modal:
            gui.add_markdown(f"`{target}` exists. Replace it?")
            yes = gui.add_button("overwrite", color="red")
            no = gui.add_button("cancel")
        self._overwrite_modal = modal
        yes.on_click(lambda _: self.confirm_overwrite())
        no.on_click(lambda _: self.cancel_overwrite())

    def _close_overwrite_dialog(self) -> None:
        if self._overwrite_modal is not None:
            self._overwrite_modal.close()
            self._overwrite_modal = None

    def confirm_overwrite(self) -> Any:
        """The user confirmed: run the write that waited for it (None when nothing waited)."""
        action, self._pending_overwrite = self._pending_overwrite, None
        self._close_overwrite_dialog()
        return action() if action is not None else None

    def cancel_overwrite(self) -> None:
        self._pending_overwrite = None
        self._close_overwrite_dialog()
        self.say("not overwritten")

    def save(self, name: str | Path, *, overwrite: bool = False) -> Path | None:
        """Write the parameters to ``name`` inside :attr:`out_dir`; an existing file only with ``overwrite``
        (else the panel asks first and this returns None)."""
        target = self.target(name)
        if target is None:
            return None
        if target.exists() and not overwrite:
            self._confirm_overwrite(target, lambda: self.save(name, overwrite=True))
            return None
        try:
            written = self.worker.params.save(target)
        except OutputError as exc:
            self.say(f"**save failed:** {exc}")
            return None
        self.say(f"saved to `{written}`; batch-run with `hazviz run {self.worker.dataset.root} --params {written}`")
        return written

    def load(self, name: str | Path) -> Params | None:
        target = self.target(name)
        if target is None:
            return None
        try:
            params = Params.load(target)
        except ParamError as exc:
            self.say(f"**load failed:** {exc}")
            return None
        self.apply(params)
        self.say(f"loaded `{target}`")
        return params

    def export(self, name: str | Path, first: int, last: int, *, overwrite: bool = False) -> Any:
        """Record frames ``first``..``last`` to ``name`` inside :attr:`out_dir` on the worker thread;
        returns its future (None when refused or waiting for the overwrite confirm)."""
        target = self.target(name)
        if target is None:
            return None
        if target.exists() and not overwrite:
            self._confirm_overwrite(target, lambda: self.export(name, first, last, overwrite=True))
            return None
        first, last = sorted((first, last))
        self.say(f"exporting frames {first}–{last} to `{target}`…")
        future = self.worker.submit(lambda: self._export(self.worker, target, range(first, last + 1)))

        def done(f: Any) -> None:
            exc = f.exception()
            self.say(f"**export failed:** {exc}" if exc else f"exported {f.result()} to `{target}`")
        future.add_done_callback(done)
        return future

    def _on_play(self, event: Any) -> None:
        if self.play.value and (self._player is None or not self._player.is_alive()):
            self._play_stop.clear()
            self._player = threading.Thread(target=self._play_loop, name="hazviz-app-player", daemon=True)
            self._player.start()
        elif not self.play.value:
            self._play_stop.set()

    def _play_loop(self) -> None:
        while not self._play_stop.is_set():
            t0 = time.monotonic()
            self._set_frame_control(self.worker.frame + 1)
            self.worker.wait_idle(timeout=60)  # show every frame rather than skip
            period = 1.0 / max(float(self.fps.value), 0.1)
            self._play_stop.wait(max(0.0, period - (time.monotonic() - t0)))

    def close(self) -> None:
        self._play_stop.set()

    # ---- worker -> GUI -------------------------------------------------------------------------
    def _pin_status(self, client: Any) -> None:
        """Pin the status on a new client's screen: a notification no scroll of the panel hides."""
        title, body = _split_status(self._status_text)
        handle = client.add_notification(title, body, with_close_button=False, auto_close_seconds=None)
        with self._pinned_lock:
            self._pinned[client.client_id] = handle

    def _update_pinned(self, text: str) -> None:
        self._status_text = text
        title, body = _split_status(text)
        with self._pinned_lock:
            handles = list(self._pinned.values())
        for handle in handles:
            handle.title, handle.body = title, body

    def _show_revision(self) -> None:
        params, req = self.worker.params, self.worker.status.requested
        changed = params.diff()
        listed = ", ".join(f"`{k}`={v!r}" for k, v in list(changed.items())[:6]) + (" …" if len(changed) > 6 else "")
        self.revision.content = (f"**parameter revision {req.revision}** · {len(changed)} changed from defaults"
                                 + (f": {listed}" if changed else ""))

    def show(self, status: Status) -> None:
        """Worker listener: the status line, the frame controls and the scene."""
        if status.result is not None and status.result is not self._previewed:
            self._previewed = status.result
            self._outcomes = judge(status.result, diagnose=False)
            self.tiles_preview.image = tile_preview(status.result, self._outcomes)
        text = status_text(status, self._outcomes if status.result is not None else None)
        self.status.content = text
        self._update_pinned(text)
        frame = status.requested.frame
        if frame != self._frame_seen:  # moved by code, not by the frame controls: follow it
            self._frame_seen = frame
            self._write(self.frame_slider, frame)
        if self.scene is not None and status.result is not None:
            try:
                self.scene.show(status.result, self._outcomes)
            except Exception:  # the scene is a view; never let it stop the worker
                log.exception("viser scene update failed")

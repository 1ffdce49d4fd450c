"""The viser tuning panel: one folder of controls per stage, generated from the parameter
declarations (:mod:`.controls`), so the panel never drifts from the pipeline; the frame controls;
saving, loading and exporting inside one folder; the tile preview (:mod:`.tile_preview`) and the
3D scene (:mod:`.scene`); the plane budget's selection of the frame on screen (each candidate
plane kept, or why not) in the "Planes: kept or why not" folder.

The status (hits / false positives / missed when there is ground truth, and the stage times) is
pinned on every client's screen as a notification that no scroll hides, and repeated at the top
of the panel. Colours follow :mod:`hazviz.viz.style`, the same as the rerun recording.

Callbacks never compute. Each one validates its value and hands it to the
:class:`~hazviz.viz.app.worker.AppWorker` (latest wins); the worker thread runs the pipeline and calls
:meth:`Panel.show` with the outcome.
"""

from __future__ import annotations

import contextlib
import logging
import threading
import time
from dataclasses import replace
from pathlib import Path
from typing import Any, Callable

import numpy as np
import viser

from hazviz.detect.classify import AUTO as CLASSIFIER_AUTO, SHIPPED as CLASSIFIER_SHIPPED
from hazviz.errors import OutputError, ParamError
from hazviz.params import Params, ParamSpec, declarations, shown_value
from hazviz.pipeline import FrameResult
from hazviz.safe_io import confined
from hazviz.viz import style
from hazviz.viz.app.controls import STAGE_FOLDERS, add_control, choice_label, gui_value, human_change
from hazviz.viz.app.export import ExportJob
from hazviz.viz.app.scene import SceneView
from hazviz.viz.app.status_line import split_status, status_text
from hazviz.viz.app.tile_preview import TILE_THUMB, tile_preview
from hazviz.viz.app.worker import AppWorker, Status
from hazviz.viz.outcomes import Outcomes, change_line, judge
from hazviz.viz.plane_identity import PlaneTracker, board_plane

log = logging.getLogger(__name__)

DEFAULT_OUT_DIR = Path("hazviz_out")
# The parameters that name a file the pipeline reads, with the values that name none (or a shipped one)
FILE_PARAMS: dict[str, tuple[str, ...]] = {
    "detector.model": ("",),
    "detector.names": ("",),
    "detector.classifier": ("", CLASSIFIER_AUTO, CLASSIFIER_SHIPPED),
}


def _frame_number(value: Any) -> int:
    """A frame index typed into a number box (a client may send any number)."""
    try:
        return int(round(float(value)))
    except (TypeError, ValueError, OverflowError):
        return -1


class Panel:
    """The tuning panel on a :class:`viser.ViserServer`, driving an :class:`AppWorker`.

    Args:
        server: the viser server (its ``gui`` and ``scene`` are used).
        worker: the app state; the panel registers itself as a listener.
        params_file: default name shown in the "params file" box.
        export_file: default name of "export recording".
        out_dir: the one folder the panel reads and writes: every name typed into it resolves inside
            (no absolute paths, no ``..``, no symlink out), and an existing file is overwritten only
            after a confirm in the panel. The model, names and classifier boxes take a file inside it
            or one the starting parameters named (``--model``, ``--names``, ``--params``), no other.
        scene: also draw the 3D scene.
    """

    def __init__(self, server: viser.ViserServer, worker: AppWorker, *, params_file: str | Path = "hazviz_params.toml",
                 export_file: str | Path = "app_export.rrd", out_dir: str | Path = DEFAULT_OUT_DIR, scene: bool = True):
        self.server, self.worker = server, worker
        self.out_dir = Path(out_dir)
        # the files the command line named: the panel may read these, outside out_dir too
        self._named_files = {str(worker.params.get(key)) for key in FILE_PARAMS} - {"", CLASSIFIER_AUTO,
                                                                                    CLASSIFIER_SHIPPED}
        self._export_job: ExportJob | None = None
        self._pending_overwrite: Callable[[], Any] | None = None
        self._overwrite_modal: Any = None
        self.controls: dict[str, Any] = {}
        self.specs = {spec.key: spec for spec in declarations()}
        self._syncing = threading.local()  # set while the panel itself writes handle values
        self._player: threading.Thread | None = None
        self._frame_seen = worker.frame  # the frame the panel last requested or showed
        self._previewed: FrameResult | None = None
        self._outcomes: Outcomes | None = None
        self._change = ""  # how the counts moved since the previous revision of the same frame
        self._planes = PlaneTracker()  # a plane keeps its colour across frames and revisions
        self._status_text = "starting…"
        self._play_stop = threading.Event()
        self._pinned: dict[int, Any] = {}  # client id -> its pinned status notification
        self._pinned_lock = threading.Lock()
        gui = server.gui
        self.status = gui.add_markdown("**status:** starting…")
        self.message = gui.add_markdown("")
        self.tiles_preview = gui.add_image(np.zeros((TILE_THUMB // 2, 2 * TILE_THUMB, 3), np.uint8),
                                           label="tiles + detections", format="jpeg")
        with gui.add_folder("Planes: kept or why not"):
            # the plane budget's selection of the frame on screen: one line per candidate plane
            self.planes_text = gui.add_markdown("")
        server.on_client_connect(self._pin_status)
        server.on_client_disconnect(lambda client: self._pinned.pop(client.client_id, None))
        self._add_frame_controls(gui)
        self._add_param_controls(gui)
        self._add_file_controls(gui, params_file, export_file)
        self.scene = SceneView(server.scene, server, on_distance=self._set_virtual_distance) if scene else None
        self._show_revision()
        worker.add_listener(self.show)

    def _add_frame_controls(self, gui: Any) -> None:
        n = max(self.worker.n_frames, 1)
        with gui.add_folder("Frame"):
            # one frame control: the slider, whose number box takes a typed index
            self.frame_slider = gui.add_slider("frame", min=0, max=max(n - 1, 1), step=1,
                                               initial_value=self.worker.frame,
                                               hint=f"frame index, 0–{n - 1}: drag, or type it in the box",
                                               disabled=n < 2)
            self.prev_button = gui.add_button("prev frame", icon=viser.Icon.ARROW_LEFT)
            self.next_button = gui.add_button("next frame", icon=viser.Icon.ARROW_RIGHT)
            self.play = gui.add_checkbox("play", False, hint="step through the frames at the fps below")
            self.fps = gui.add_slider("fps", min=0.5, max=30.0, step=0.5, initial_value=2.0,
                                      hint="playback speed; a frame is never skipped, so slow stages slow it down")
        self.frame_slider.on_update(self._on_frame)
        self.prev_button.on_click(lambda _: self._set_frame_control(self.worker.frame - 1))
        self.next_button.on_click(lambda _: self._set_frame_control(self.worker.frame + 1))
        self.play.on_update(self._on_play)

    def _add_param_controls(self, gui: Any) -> None:
        """One folder per stage, one control per declared parameter."""
        for stage, title in STAGE_FOLDERS.items():
            with gui.add_folder(title, expand_by_default=stage in ("planes", "view", "tiles")):
                for spec in declarations(stage):
                    handle = add_control(gui, spec, self.worker.params.get(spec.key))
                    handle.on_update(self._on_param(spec))
                    self.controls[spec.key] = handle

    def _add_file_controls(self, gui: Any, params_file: str | Path, export_file: str | Path) -> None:
        """Save, load and reset the parameters; export a frame range to an .rrd."""
        n = max(self.worker.n_frames, 1)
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
            self.cancel_export_button = gui.add_button("cancel export", icon=viser.Icon.X, disabled=True,
                                                       hint="stop the export after its current frame; the frames "
                                                            "so far are kept as NAME.partial.rrd")
        self.save_button.on_click(lambda _: self.save(self.params_path.value))
        self.load_button.on_click(lambda _: self.load(self.params_path.value))
        self.reset_button.on_click(lambda _: self.apply(Params()))
        self.export_button.on_click(lambda _: self.export(self.export_path.value, _frame_number(self.export_first.value),
                                                          _frame_number(self.export_last.value)))
        self.cancel_export_button.on_click(lambda _: self.cancel_export())

    # ---- callbacks: validate, write the request, return ---------------------------------------
    def _quiet(self) -> bool:
        return getattr(self._syncing, "on", False)

    def _on_param(self, spec: ParamSpec):
        def callback(event: Any) -> None:
            if self._quiet():
                return
            handle = self.controls[spec.key]
            try:
                value = gui_value(spec, handle.value)
                if spec.key in FILE_PARAMS:
                    value = self.readable_file(spec.key, value)
                self.worker.update({spec.key: value})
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

    def readable_file(self, key: str, value: str) -> str:
        """``value`` for the file parameter ``key`` as the pipeline may read it: a file the command
        line named, a name inside :attr:`out_dir` (returned resolved), or a value naming no file.

        Raises ParamError for any other file, before anything reads it."""
        value = str(value).strip()
        if value in FILE_PARAMS[key] or value in self._named_files:
            return value
        refused = ParamError(f"{key} {shown_value(value)}: the panel reads only files inside {self.out_dir} "
                             "and the ones the command line named")
        try:
            if Path(value).is_absolute():
                real = Path(value).resolve()
                if self.out_dir.resolve() not in real.parents:
                    raise refused
                return str(real)
            return str(confined(self.out_dir, value))
        except (OutputError, OSError, ValueError):
            raise refused from None

    def readable_params(self, params: Params) -> Params:
        """``params`` with each file parameter checked by :meth:`readable_file` (ParamError if refused)."""
        changes = {key: self.readable_file(key, params.get(key)) for key in FILE_PARAMS}
        return params.update({k: v for k, v in changes.items() if v != params.get(k)})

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
            params = self.readable_params(Params.load(target))
        except ParamError as exc:
            self.say(f"**load failed:** {exc}")
            return None
        self.apply(params)
        self.say(f"loaded `{target}`")
        return params

    def export(self, name: str | Path, first: int, last: int, *, overwrite: bool = False) -> Any:
        """Record frames ``first``..``last`` (clipped to the source) to ``name`` inside :attr:`out_dir`,
        one frame per worker turn between the live updates; returns the job's future (None when
        refused or waiting for the overwrite confirm). The panel shows its progress."""
        if self._export_job is not None and self._export_job.running:
            self.say("an export is running: cancel it first, or wait for it")
            return None
        n = self.worker.n_frames
        first, last = sorted((first, last))
        if n < 1 or last < 0 or first > n - 1:
            self.say(f"**refused:** frames {first}–{last}: the source has frames 0–{n - 1}")
            return None
        clipped = (max(first, 0), min(last, n - 1))
        note = f" (clipped from {first}–{last} to the source's frames)" if clipped != (first, last) else ""
        first, last = clipped
        target = self.target(name)
        if target is None:
            return None
        if target.exists() and not overwrite:
            self._confirm_overwrite(target, lambda: self.export(name, first, last, overwrite=True))
            return None
        self.say(f"exporting frames {first}–{last} to `{target}`{note}…")

        def progress(done: int, frames: int) -> None:
            self.say(f"exporting frames {first}–{last} to `{target}`{note}: {done} of {frames}")

        job = self._export_job = ExportJob(self.worker, target, range(first, last + 1), on_progress=progress)
        self.cancel_export_button.disabled = False

        def done(f: Any) -> None:
            self.cancel_export_button.disabled = True
            if f.exception() is not None:
                self.say(f"**export failed:** {f.exception()}")
            elif job.cancelled:
                self.say(f"export {f.result()} (in `{target.parent}`)")
            else:
                self.say(f"exported {f.result()} to `{target}`")
        job.future.add_done_callback(done)
        job.start()
        return job.future

    def cancel_export(self) -> None:
        """Stop a running export after its current frame."""
        if self._export_job is not None and self._export_job.running:
            self._export_job.cancel()
            self.say("cancelling the export after its current frame…")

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

    def close(self, timeout: float = 30.0) -> None:
        """Stop playing; cancel a running export and wait (at most ``timeout`` s) for its file to close."""
        self._play_stop.set()
        job = self._export_job
        if job is not None and job.running:
            job.cancel()
            with contextlib.suppress(Exception):
                job.future.result(timeout)

    # ---- worker -> GUI -------------------------------------------------------------------------
    def _pin_status(self, client: Any) -> None:
        """Pin the status on a new client's screen: a notification no scroll of the panel hides, and one the
        user can close where it covers the image."""
        title, body = split_status(self._status_text)
        handle = client.add_notification(title, body, with_close_button=True, auto_close_seconds=None)
        with self._pinned_lock:
            self._pinned[client.client_id] = handle

    def _update_pinned(self, text: str) -> None:
        self._status_text = text
        title, body = split_status(text)
        with self._pinned_lock:
            handles = list(self._pinned.values())
        for handle in handles:
            handle.title, handle.body = title, body

    def _show_revision(self) -> None:
        params, req = self.worker.params, self.worker.status.requested
        changed = params.diff()
        listed = ", ".join(human_change(self.specs[k], v) for k, v in list(changed.items())[:6]) + \
            (" …" if len(changed) > 6 else "")
        self.revision.content = (f"**parameter revision {req.revision}** · {len(changed)} changed from defaults"
                                 + (f": {listed}" if changed else ""))

    def show(self, status: Status) -> None:
        """Worker listener: the status line, the frame controls and the scene."""
        if status.result is not None and status.result is not self._previewed:
            before, shown = self._outcomes, self._previewed
            self._previewed = status.result
            outcomes = judge(status.result, diagnose=False)
            board = board_plane(status.result, outcomes)
            self._outcomes = replace(outcomes, plane_ids=self._planes.identify(status.result.planes.planes, board))
            same_frame = shown is not None and shown.frame.key == status.result.frame.key
            self._change = change_line(before, self._outcomes) if before is not None and same_frame else ""
            self.tiles_preview.image = tile_preview(status.result, self._outcomes)
            self.planes_text.content = style.selection_markdown(status.result.planes)
        text = status_text(status, self._outcomes if status.result is not None else None, self._change)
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

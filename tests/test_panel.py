"""The viser panel driven from Python (no browser): generated controls, callbacks, buttons, load."""

from __future__ import annotations

import ctypes
import gc
import random
import threading
import time
import tracemalloc

import pytest
import viser

import scenes
from app_scene import write_dataset
from hazviz.data.sources.folder import Dataset
from hazviz.cli import build_parser
from hazviz.params import Params, declarations, spec_for
from hazviz.params_cli import from_cli
from hazviz.viz import style
from hazviz.viz.outcomes import judge
from hazviz.viz.app.controls import STAGE_FOLDERS, choice_label, control_label, gui_value, uses_slider
from hazviz.viz.app.panel import Panel
from hazviz.viz.app.tile_preview import MAX_PREVIEW_TILES, TILE_THUMB
from hazviz.viz.app.worker import AppWorker

BOARD_SIZE = (640, 360)  # the board and the wall behind it both in view


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    return Dataset(write_dataset(tmp_path_factory.mktemp("panel_ds")))


@pytest.fixture
def server():
    s = viser.ViserServer(host="127.0.0.1", port=0, verbose=False)
    yield s
    s.stop()


def rss_mb() -> float:
    """Anonymous resident memory (heap, arrays; not the pages of shared libraries, which grow as
    new code paths run) after handing freed heap pages back (glibc keeps them per thread arena)."""
    gc.collect()
    try:
        ctypes.CDLL("libc.so.6").malloc_trim(0)
    except OSError:
        pass
    with open("/proc/self/status") as f:
        for line in f:
            if line.startswith("RssAnon:"):
                return int(line.split()[1]) / 1024
    raise RuntimeError("no RssAnon in /proc/self/status")


def test_controls_are_generated_from_the_declarations(server, dataset):
    worker = AppWorker(dataset)
    panel = Panel(server, worker, scene=False)
    specs = list(declarations())
    assert set(panel.controls) == {s.key for s in specs}
    assert set(STAGE_FOLDERS) == {s.stage for s in specs}
    assert len({control_label(s) for s in specs}) == len(specs)  # labels are unique: get_by_label works
    kinds = {key: type(h).__name__ for key, h in panel.controls.items()}
    assert kinds["tiles.overlap"] == "GuiSliderHandle" and uses_slider(next(s for s in specs if s.key == "tiles.overlap"))
    assert kinds["planes.seed"] == "GuiNumberHandle"  # 2**31 steps are no slider
    assert kinds["detector.baseline"] == "GuiCheckboxHandle"
    assert kinds["view.homography"] == "GuiDropdownHandle"
    assert kinds["tiles.max_tiles"] == "GuiNumberHandle"  # 1-1000: a slider could not land on 24
    assert panel.controls["view.homography"].options == ("closed form", "4-point DLT (paper)")  # human labels
    assert kinds["detector.model"] == "GuiTextHandle"
    for spec in specs:  # every control shows its default and carries the declaration's help
        h = panel.controls[spec.key]
        assert h.value == choice_label(spec, spec.default)
        assert spec.help in h.hint and spec.key in h.hint


def test_setting_a_handle_value_fires_its_callback_into_the_worker(server, dataset):
    worker = AppWorker(dataset)
    panel = Panel(server, worker)
    worker.process_pending()
    panel.controls["view.virtual_distance"].value = 2.05
    panel.controls["tiles.overlap"].value = 0.30000000000000004  # what a browser slider sends
    panel.controls["detector.baseline"].value = False
    panel.controls["view.homography"].value = "4-point DLT (paper)"  # a dropdown sends the label it shows
    assert worker.params.view.virtual_distance == 2.05 and worker.params.tiles.overlap == 0.3
    assert worker.params.detector.baseline is False and worker.params.view.homography == "dlt"
    assert worker.status.requested.revision == 4
    assert "parameter revision 4" in panel.revision.content

    panel.next_button.value = True  # a button's value setter fires on_click
    assert worker.frame == 1 and panel.frame_slider.value == 1
    panel.prev_button.value = True
    panel.prev_button.value = True  # wraps around
    assert worker.frame == len(dataset) - 1
    panel.frame_slider.value = 0  # its number box types an index
    assert worker.frame == 0 and panel.frame_slider.value == 0

    worker.process_pending()  # the panel listens: status line and scene follow the result
    res = worker.status.result
    assert res.params.view.virtual_distance == 2.05
    assert f"{len(res.tiles)} tiles" in panel.status.content and "rev 4" in panel.status.content
    assert len(panel.scene.virtual) == len(res.views) > 0
    assert "plane of view 1" in " ".join(label.text for label in panel.scene.labels)
    # dragging a virtual camera 0.3 m closer to its plane sets the virtual distance (and the slider)
    view = res.views[0]
    assert len(panel.scene.gizmos) == len(res.views)
    moved = panel.scene.drag_virtual(0, view.center + 0.3 * view.R[:, 2])
    assert abs(moved - 1.75) < 1e-6
    assert worker.params.view.virtual_distance == 1.75 == panel.controls["view.virtual_distance"].value
    preview = panel.tiles_preview.image  # two columns of the most meaningful view's tiles, boxes drawn
    assert preview.shape[:2] == (TILE_THUMB * -(-min(len(res.tiles), MAX_PREVIEW_TILES) // 2), 2 * TILE_THUMB)
    first = judge(res).view_order[0]
    assert tuple(preview[2, 2]) == style.view_color(res, first)  # bordered in its plane's colour


def test_an_invalid_value_is_refused_and_the_control_reset(server, dataset):
    worker = AppWorker(dataset)
    panel = Panel(server, worker, scene=False)
    panel.controls["cloud.depth_min"].value = 4.5  # above depth_max
    assert worker.params.cloud.depth_min == Params().cloud.depth_min
    assert panel.controls["cloud.depth_min"].value == Params().cloud.depth_min
    assert "cloud.depth_min" in panel.message.content and worker.status.requested.revision == 0


def test_save_load_and_reset_buttons(server, dataset, tmp_path):
    worker = AppWorker(dataset)
    panel = Panel(server, worker, scene=False, params_file="tuned.toml", out_dir=tmp_path)
    panel.controls["planes.distance_threshold"].value = 0.03 if Params().planes.distance_threshold != 0.03 else 0.05
    panel.controls["tiles.cover"].value = choice_label(spec_for("tiles.cover"), "original")
    panel.save_button.value = True
    assert Params.load(tmp_path / "tuned.toml") == worker.params
    for command in ("run", "eval", "sweep", "bench", "app"):  # every command's --params reads it
        argv = [command, str(dataset.root), "--params", str(tmp_path / "tuned.toml")]
        argv += ["--grid", "tiles.overlap=0.25"] if command == "sweep" else []
        args, _ = build_parser(only=command).parse_known_args(argv)
        assert from_cli(args) == worker.params, command
    rev = worker.status.requested.revision

    panel.reset_button.value = True
    assert worker.params == Params() and panel.controls["planes.distance_threshold"].value == Params().planes.distance_threshold
    assert worker.status.requested.revision == rev + 1  # one revision for the whole reset

    panel.params_path.value = "tuned.json"
    Params().update({"tiles.overlap": 0.75}).save(tmp_path / "tuned.json")
    panel.load_button.value = True
    assert worker.params.tiles.overlap == 0.75 and panel.controls["tiles.overlap"].value == 0.75
    assert worker.status.requested.revision == rev + 2

    (tmp_path / "bad.toml").write_text("[tiles]\noverlap = 7\n")
    panel.params_path.value = "bad.toml"
    panel.load_button.value = True
    assert "tiles.overlap" in panel.message.content and worker.params.tiles.overlap == 0.75


def test_play_steps_through_the_frames_and_stops(server, dataset):
    with AppWorker(dataset) as worker:
        panel = Panel(server, worker, scene=False)
        seen = set()
        worker.add_listener(lambda st: seen.add(st.shown.frame) if st.shown else None)
        panel.fps.value = 30.0
        panel.play.value = True
        deadline = time.monotonic() + 60
        while len(seen) < len(dataset) and time.monotonic() < deadline:
            time.sleep(0.05)
        panel.play.value = False
        panel._player.join(10)
        assert seen == set(range(len(dataset))) and not panel._player.is_alive()
        frame = worker.frame
        time.sleep(0.3)
        assert worker.frame == frame and panel.frame_slider.value == frame


def test_export_button_writes_a_recording(server, dataset, tmp_path):
    with AppWorker(dataset) as worker:
        panel = Panel(server, worker, scene=False, export_file="range.rrd", out_dir=tmp_path)
        panel.export_first.value, panel.export_last.value = 1, 2
        future = panel.export(panel.export_path.value, 1, 2)
        assert future.result(timeout=60) == "2 frames"
        assert worker.wait_idle(30)
    assert (tmp_path / "range.rrd").stat().st_size > 0 and "exported 2 frames" in panel.message.content


def random_value(spec, rng: random.Random):
    if spec.type is bool:
        return rng.random() < 0.5
    if spec.choices:
        return rng.choice(spec.choice_labels or spec.choices)
    steps = int(round((spec.max - spec.min) / spec.step))
    return gui_value(spec, spec.min + spec.step * rng.randint(0, steps))


# Always-valid knobs a user drags most, over their whole ranges. tiles.max_tiles stays at its
# default cap: every tile's warp is held in the cache, so the cap sets the footprint.
LOAD_KEYS = ("tiles.overlap", "tiles.tile_size", "tiles.cover", "view.virtual_distance",
             "view.focal_scale", "planes.distance_threshold", "planes.max_planes", "detector.confidence",
             "merge.iou", "tiles.min_valid_fraction", "view.homography")


def test_500_random_changes_keep_the_app_up_with_flat_memory(server, dataset, tmp_path):
    specs = {s.key: s for s in declarations()}
    # Geometry only (a missing model, itself a case the app must survive): onnxruntime's CPU arena
    # keeps the largest batch it has seen, which would make RSS measure the detector, not the app.
    params = Params().update({"detector.model": str(tmp_path / "absent.onnx")})
    with AppWorker(dataset, params) as worker:
        panel = Panel(server, worker)
        rng = random.Random(6)

        def burst(n: int, seed: int) -> None:
            r = random.Random(seed)
            for _ in range(n):
                key = r.choice(LOAD_KEYS)
                panel.controls[key].value = random_value(specs[key], r)
                time.sleep(r.uniform(0.0, 0.04))  # ~3 s for 500 changes: a user dragging four sliders

        def fire(n: int) -> None:  # four threads, like viser's callback pool
            threads = [threading.Thread(target=burst, args=(n // 4, rng.random())) for _ in range(4)]
            for t in threads:
                t.start()
            for t in threads:
                t.join()

        # The pipeline cache legitimately holds a few results per stage (with 1280 px tiles that is
        # hundreds of MB), so it is emptied before each reading: what remains would be a leak.
        def settle() -> float:
            """RSS once the app shows the start state again and the cache is empty: what remains is kept."""
            panel.apply(params)
            assert worker.wait_idle(120)
            worker.submit(worker.pipeline.clear).result(timeout=60)
            return rss_mb(), tracemalloc.get_traced_memory()[0] / 2**20

        tracemalloc.start()  # numpy arrays report to it: a kept result per change would show at once
        fire(100)  # warm-up: allocator pools, viser's message buffers
        assert worker.wait_idle(120)
        before = settle()
        runs = worker.status.processed
        fire(500)
        assert worker.wait_idle(120)
        st = worker.status
        runs = st.processed - runs
        assert worker._thread.is_alive()
        expected = {k: gui_value(specs[k], panel.controls[k].value) for k in LOAD_KEYS}
        assert {k: st.requested.params.get(k) for k in LOAD_KEYS} == expected  # the controls and the state agree
        assert st.shown == st.requested  # the last request is what was computed and shown
        assert st.result.params == worker.params and st.error is None and "no model" in st.note
        assert st.skipped > 0 and runs < 500  # coalesced, not queued
        after = settle()
    tracemalloc.stop()
    print(f"RSS {before[0]:.0f} -> {after[0]:.0f} MB, traced heap {before[1]:.1f} -> {after[1]:.1f} MB "
          f"over 500 changes ({runs} pipeline runs)")
    assert after[1] - before[1] < 8, "Python/numpy memory grew: something keeps results"
    assert after[0] - before[0] < 60, "RSS grew"  # loose: the allocator keeps freed pages per thread


def test_the_scene_and_panel_say_which_planes_were_kept_and_why(server, tmp_path):
    """A budget of one plane keeps the wall, not the board in front of it: the scene names both
    with their verdicts and the panel lists the budget's selection."""
    K = scenes.intrinsics(*BOARD_SIZE)
    rgb, depth, _ = scenes.render(scenes.board_wall_floor(0.0), K, BOARD_SIZE, noise=0.0025, seed=0)
    root = scenes.write_dataset(tmp_path / "board", [(rgb, depth)], K)
    worker = AppWorker(Dataset(root), Params().replace(planes__max_planes=1))
    panel = Panel(server, worker)
    worker.process_pending()
    res = worker.status.result
    planes = res.planes.planes
    kept, = res.planes.accepted
    skipped = [k for k, p in enumerate(planes) if p.rejected is not None]
    assert skipped and all(planes[k].rejected == "budget" for k in skipped), res.planes.selection()
    names = [label.text for label in panel.scene.labels]
    assert any(n.startswith("plane of view 1") and f"plane {kept} kept: yield" in n for n in names), names
    for k in skipped:
        assert f"plane {k} not kept: over budget" in names
    for line in res.planes.selection():
        assert f"- {line}\n" in panel.planes_text.content
    # the not-kept plane's outline is grey, the kept one's in its own colour
    colors = {tuple(c) for c in panel.scene.outlines.colors.reshape(-1, 3)}
    assert style.REJECTED in colors and style.plane_color(kept) in colors

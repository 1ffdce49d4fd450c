"""The annotation mode's pure core (no browser): the outline a box drawn in a rectified view maps to,
the label store and its file, what each action does, importing CVAT and Label Studio exports, the
annotation file's path rules, and ``hazviz eval`` scoring only the labelled frames."""

from __future__ import annotations

import dataclasses
import json
import shutil
from pathlib import Path

import cv2
import numpy as np
import pytest

from hazviz.cli import main as cli_main
from hazviz.data.sources import open_source
from hazviz.data.sources.folder import SAMPLE_DIR
from hazviz.errors import DatasetError, OutputError
from hazviz.geometry.homography import apply_homography
from hazviz.labelling.outline import box_outline, outline_box, outline_from_view_box, outline_in_view, view_box
from hazviz.labelling.session import Proposal, Session, View
from hazviz.labelling.store import FileChanged, FrameLabels, Label, LabelStore
from hazviz.params import Params
from hazviz.pipeline import Pipeline
from hazviz.viz.app.annotate.canvas import canvas_size, fit, view_region
from hazviz.viz.app.annotate.launch import annotation_target
from hazviz.viz.outcomes import judge

BOARD_60 = 7  # the bundled sample's frame of the 13-sign board at 60 degrees, 1.5 m
SCREEN = (1176, 950)  # the canvas of a 1500 x 950 browser window beside the panel


def own_data(tmp_path: Path, frames=(BOARD_60, 10, 4)) -> Path:
    """Frames of the bundled sample as a user's own folder: no annotations.json."""
    root = tmp_path / "own"
    (root / "color").mkdir(parents=True)
    (root / "depth").mkdir()
    shutil.copy(SAMPLE_DIR / "camera_intrinsic.json", root)
    for i in frames:
        shutil.copy(SAMPLE_DIR / "color" / f"{i:06d}.jpg", root / "color")
        shutil.copy(SAMPLE_DIR / "depth" / f"{i:06d}.png", root / "depth")
    return root


def polygon_iou(a: np.ndarray, b: np.ndarray) -> float:
    a32, b32 = np.asarray(a, np.float32).reshape(-1, 2), np.asarray(b, np.float32).reshape(-1, 2)
    inter = cv2.intersectConvexConvex(a32, b32)[0]
    return float(inter / (cv2.contourArea(a32) + cv2.contourArea(b32) - inter))


def box_iou(a: np.ndarray, b: np.ndarray) -> float:
    from hazviz.detect.boxes import box_iou as iou

    return float(iou(np.asarray(a)[None], np.asarray(b)[None])[0, 0])


def on_screen(box: np.ndarray, layout) -> np.ndarray:
    """A box as a user drags it: its corners on whole canvas pixels, mapped back."""
    corners = np.round(apply_homography(layout.A, box.reshape(2, 2)))
    return apply_homography(np.linalg.inv(layout.A), corners).reshape(4)


def test_a_box_drawn_in_the_rectified_view_lands_on_the_projected_sign_corners(capsys):
    ds = open_source(SAMPLE_DIR)
    # the sample's camera is level: its true gravity is the camera's +y. Given that, the board's
    # view is upright, and what is measured is the box's mapping, not the up estimate's error
    # (without it, up comes from the wall-board corner, about 1 degree off on this frame)
    frame = dataclasses.replace(ds[BOARD_60], meta={**ds[BOARD_60].meta, "gravity": [0.0, 1.0, 0.0]})
    result = Pipeline(Params().update({"planes.up": "imu"})).run(frame, outputs=())
    assert result.planes.up_source == "imu"
    board = result.views[judge(result, diagnose=False).view_order[0]]  # the view the panel opens on: the board's
    view = View("board", board.H, board.size)
    layout = fit(view_region(view, board.box), canvas_size(SCREEN))
    cam = View("camera image", None, frame.size)
    cam_layout = fit(view_region(cam, None), canvas_size(SCREEN))
    errors, rect_box, rect_poly, cam_box, cam_poly = [], [], [], [], []
    for tips, gt_box in zip(frame.gt_polygons, frame.gt_boxes):
        upright = outline_box(outline_in_view(board.H, tips))  # the sign's box where it is square
        drawn = outline_from_view_box(board.H, on_screen(upright, layout))
        errors.append(np.linalg.norm(drawn - tips, axis=1).max())
        rect_box.append(box_iou(outline_box(drawn), gt_box))
        rect_poly.append(polygon_iou(drawn, tips))
        around = box_outline(on_screen(np.asarray(gt_box), cam_layout))  # the same sign boxed in the camera image
        cam_box.append(box_iou(outline_box(around), gt_box))
        cam_poly.append(polygon_iou(around, tips))
    assert len(errors) == 13
    assert max(errors) <= 2.0
    assert min(rect_poly) > 0.9
    assert np.mean(rect_poly) > np.mean(cam_poly)  # at 60 degrees a camera-image box's diamond is off the sign
    with capsys.disabled():
        print(f"\n60-degree board, canvas {SCREEN[0]}x{SCREEN[1]}: rectified-view box -> tips within "
              f"{max(errors):.2f} px (mean {np.mean(errors):.2f}); IoU with the true box {np.mean(rect_box):.3f} "
              f"(min {min(rect_box):.3f}), with the true outline {np.mean(rect_poly):.3f}; camera-image box: IoU with "
              f"the true box {np.mean(cam_box):.3f} (min {min(cam_box):.3f}), its diamond with the true outline "
              f"{np.mean(cam_poly):.3f} (min {min(cam_poly):.3f})")


def store_of(tmp_path: Path) -> tuple[LabelStore, object]:
    src = open_source(own_data(tmp_path))
    return LabelStore.for_source(src, tmp_path / "own" / "annotations.json"), src


def test_the_store_writes_labelled_frames_only_keeps_foreign_keys_and_never_overwrites_a_changed_file(tmp_path):
    store, src = store_of(tmp_path)
    tips = box_outline(np.array([100.0, 100, 140, 160]))
    store.set(0, FrameLabels(True, (Label(2, tips, "camera"),)))
    store.set(2, FrameLabels(True, ()))  # seen, no sign: ground truth too
    coco = json.loads(store.path.read_text())
    assert [img["file_name"] for img in coco["images"]] == ["color/000004.jpg", "color/000010.jpg"]
    assert all(img["labelled"] is True for img in coco["images"])
    ann, = coco["annotations"]
    assert ann["bbox"] == [100.0, 100.0, 40.0, 60.0] and ann["category_id"] == 2
    assert ann["segmentation"] == [[120.0, 100.0, 140.0, 130.0, 120.0, 160.0, 100.0, 130.0]]
    assert [c["id"] for c in coco["categories"]] == list(range(1, 14))

    # the source reads it as its ground truth; a reloaded store finds every label and flag
    reread = open_source(src.root)
    assert reread[0].gt_classes.tolist() == [2] and reread.image_id(1) is None and reread.image_id(2) is not None
    coco["images"][0]["angle_deg"] = 15
    coco["annotations"][0]["attributes"] = {"occluded": False}
    store.path.write_text(json.dumps(coco))
    with pytest.raises(FileChanged, match="changed on disk"):
        store.set(1, FrameLabels(True, ()))
    assert json.loads(store.path.read_text()) == coco  # nothing written
    again = LabelStore.for_source(src, store.path)
    assert again.labelled == 2 and again[0].labels[0].category == 2
    np.testing.assert_allclose(again[0].labels[0].outline, tips)
    again.set(1, FrameLabels(True, ()))
    kept = json.loads(store.path.read_text())
    assert kept["images"][0]["angle_deg"] == 15 and kept["annotations"][0]["attributes"] == {"occluded": False}
    assert len(kept["images"]) == 3


def test_a_store_refuses_a_file_it_cannot_read_and_never_writes_over_it(tmp_path):
    root = own_data(tmp_path)
    src = open_source(root)
    bad = root / "labels.json"
    bad.write_text("{not json")
    with pytest.raises(DatasetError, match="labels.json: not valid JSON"):
        LabelStore.for_source(src, bad)
    assert bad.read_text() == "{not json"


def test_actions_accept_reject_change_class_nudge_draw_and_undo(tmp_path):
    store, _ = store_of(tmp_path)
    H = np.array([[2.0, 0, -100], [0, 2.0, -50], [0, 0, 1]])  # camera -> view: a plain zoom, so boxes read easily
    view = View("plane view 1", H, (1000, 800))
    proposals = tuple(Proposal(c, 0.9, box_outline(np.array(b, float)), 0)
                      for c, b in ((1, [100, 100, 120, 130]), (5, [200, 100, 220, 130]), (9, [300, 100, 320, 130])))
    s = Session(store)
    s.show(0, proposals)
    assert len(s.pending()) == 3 and not s.labels.labelled
    assert "nothing selected" in s.select_at(view, (0, 0))
    s.select_at(view, tuple(apply_homography(H, [[210.0, 115.0]])[0]))
    assert s.delete().startswith("rejected")
    assert s.accept_all() == "accepted 2 proposals; frame labelled"
    assert [lab.category for lab in s.labels.labels] == [1, 9]
    s.select_next(view)
    assert s.set_class(13) == "label 1: corrosive"
    before = view_box(H, s.labels.labels[0].outline)
    s.nudge(view, (2, 0, 2, 0))
    np.testing.assert_allclose(view_box(H, s.labels.labels[0].outline), before + [2, 0, 2, 0], atol=1e-9)
    assert "new corrosive box" in s.draw(view, (700, 100, 760, 160))
    s.set_class(3)
    assert [lab.category for lab in s.labels.labels] == [13, 9, 3]
    np.testing.assert_allclose(view_box(H, s.labels.labels[2].outline), [700, 100, 760, 160], atol=1e-9)
    assert s.undo()[0].startswith("undone") and [lab.category for lab in s.labels.labels] == [13, 9, 13]
    s.undo()
    assert [lab.category for lab in s.labels.labels] == [13, 9]
    assert s.pending() == []  # the rejected proposal stays rejected, the accepted ones are their labels' signs
    assert s.judged() == (1, 2, 1)  # 9 matches its label; 1 was relabelled 13 (a FP and a miss); 5 was rejected
    assert store.labelled == 1 and json.loads(store.path.read_text())["annotations"][0]["category_id"] == 13
    s.show(1, ())
    assert s.toggle_labelled() == "frame labelled" and store.labelled == 2
    s.show(0, proposals)
    assert "delete them first" in s.toggle_labelled()


def test_the_annotation_file_is_the_sidecar_or_lies_inside_the_out_dir(tmp_path):
    root = own_data(tmp_path)
    out = tmp_path / "out"
    assert annotation_target(None, root, out) == root / "annotations.json"
    assert annotation_target(root / "annotations.json", root, out) == root / "annotations.json"
    assert annotation_target(out / "mine.json", root, out) == out / "mine.json"
    with pytest.raises(OutputError, match="is the source's own .* or lies inside --out-dir"):
        annotation_target(tmp_path / "elsewhere.json", root, out)
    with pytest.raises(OutputError):
        annotation_target(out / ".." / "escape.json", root, out)
    bag = tmp_path / "run.bag"
    assert annotation_target(None, bag, out) == tmp_path / "run.annotations.json"


def export_of(kind: str, src) -> dict:
    """What CVAT and Label Studio write for two of the frames: their file names, ids and class names."""
    frame = src[0]
    tips = frame.gt_polygons[0] if frame.gt_polygons else box_outline(np.array([500.0, 200, 560, 300]))
    x0, y0, x1, y1 = outline_box(tips)
    if kind == "cvat":  # CVAT: ids from 1, the task's own label names, bare file names, polygons
        return {"images": [{"id": 1, "file_name": "000004.jpg", "width": 1280, "height": 720},
                           {"id": 2, "file_name": "000010.jpg", "width": 1280, "height": 720}],
                "categories": [{"id": 1, "name": "Flammable"}, {"id": 2, "name": "non_flammable_gas"}],
                "annotations": [{"id": 1, "image_id": 1, "category_id": 2, "bbox": [x0, y0, x1 - x0, y1 - y0],
                                 "segmentation": [tips.reshape(-1).tolist()], "area": 1.0, "iscrowd": 0,
                                 "attributes": {"occluded": False}}]}
    # Label Studio: ids from 0, uploads prefixed with a hash, boxes only
    return {"images": [{"id": 0, "file_name": "images/1a2b3c4d-000004.jpg", "width": 1280, "height": 720}],
            "categories": [{"id": 0, "name": "corrosive"}],
            "annotations": [{"id": 0, "image_id": 0, "category_id": 0, "bbox": [x0, y0, x1 - x0, y1 - y0],
                             "ignore": 0, "iscrowd": 0, "area": 1.0}]}


@pytest.mark.parametrize("kind", ["cvat", "label studio"])
def test_importing_a_cvat_or_label_studio_export(tmp_path, kind):
    root = own_data(tmp_path)
    src = open_source(root)
    export = tmp_path / "export.json"
    export.write_text(json.dumps(export_of(kind, src)))
    assert cli_main(["annotate", str(root), "--import", str(export)]) == 0
    ds = open_source(root)  # the sidecar: every command reads it now
    assert ds[0].gt_classes.tolist() == ([3] if kind == "cvat" else [13])
    assert ds.image_id(1) is None and (ds.image_id(2) is not None) == (kind == "cvat")
    written = json.loads((root / "annotations.json").read_text())
    assert ("segmentation" in written["annotations"][0]) == (kind == "cvat")
    assert cli_main(["annotate", str(root), "--import", str(export)]) == 1  # never over an existing file unasked
    assert cli_main(["annotate", str(root), "--import", str(export), "--force"]) == 0


@pytest.mark.parametrize("change, message", [
    (lambda c: c["images"][0].update(width=640, height=360), "'000004.jpg' is 640x360, but the source's frames are 1280x720"),
    (lambda c: c["images"][0].update(file_name="holiday.jpg"), "image 'holiday.jpg' names no frame of the source"),
    (lambda c: c["categories"][0].update(name="fire"), "category 'fire' .* is none of the 13 hazmat classes"),
])
def test_an_export_that_does_not_match_is_one_line_naming_it(tmp_path, capsys, change, message):
    root = own_data(tmp_path)
    export = tmp_path / "export.json"
    coco = export_of("cvat", open_source(root))
    change(coco)
    export.write_text(json.dumps(coco))
    assert cli_main(["annotate", str(root), "--import", str(export)]) == 1
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and str(export) in err
    import re

    assert re.search(message, err), err
    assert not (root / "annotations.json").exists()


def test_eval_scores_only_the_labelled_frames(tmp_path, capsys):
    store, src = store_of(tmp_path)
    frame = open_source(SAMPLE_DIR)[BOARD_60]  # the same pixels, with their true signs
    labels = tuple(Label(int(c), p, "view") for c, p in zip(frame.gt_classes, frame.gt_polygons))
    store.set(1, FrameLabels(True, labels))
    report = tmp_path / "eval.json"
    assert cli_main(["eval", str(src.root), "--mode", "rectified", "--json", str(report), "-q"]) == 0
    doc = json.loads(report.read_text())
    assert doc["frames"] == 1
    assert doc["modes"]["rectified"]["overall"]["AP50"] > 0.8


def test_where_no_plane_is_found_boxes_are_drawn_in_the_camera_image(tmp_path):
    from app_scene import H as HEIGHT, W as WIDTH, write_dataset
    from hazviz.viz.app.annotate.launch import start_annotate

    root = write_dataset(tmp_path / "walls", yaws=(35.0, 20.0))
    cv2.imwrite(str(root / "depth" / "000001.png"), np.zeros((HEIGHT, WIDTH), np.uint16))  # nothing measured
    src = open_source(root)
    store = LabelStore.for_source(src, root / "annotations.json")
    running = start_annotate(src, store, frame=1, port=8790, out_dir=tmp_path / "out")
    try:
        assert running.worker.wait_idle(120)
        panel = running.annotation
        assert panel.view.name == "camera image" and panel.session.proposals == ()
        assert "draw in the camera image" in panel.message.content
        panel.act(lambda: panel.session.draw(panel.view, (40, 50, 100, 130)))
        panel.act(lambda: panel.session.set_class(8))
    finally:
        running.close()
    written = json.loads((root / "annotations.json").read_text())
    ann, = written["annotations"]
    assert ann["bbox"] == [40.0, 50.0, 60.0, 80.0] and ann["category_id"] == 8
    assert [img["file_name"] for img in written["images"]] == ["color/000001.png"]


def test_a_bag_is_labelled_in_its_own_sidecar_file(tmp_path):
    import bags
    from app_scene import write_dataset
    from hazviz.data.sources.folder import Dataset

    ds = Dataset(write_dataset(tmp_path / "ds", yaws=(35.0, 20.0)))
    bag = bags.write_rgbd_bag(tmp_path / "walk.bag", "ros1", [(f.rgb, f.depth) for f in ds], ds.intrinsics.K)
    src = open_source(bag)
    target = annotation_target(None, src.root, tmp_path / "out")
    assert target == tmp_path / "walk.annotations.json"
    s = Session(LabelStore.for_source(src, target))
    s.show(1, ())
    s.draw(View("camera image", None, (320, 240)), (10, 20, 50, 80))
    s.show(0, ())
    s.toggle_labelled()
    again = open_source(bag)  # every command finds it beside the bag
    assert again[1].gt_classes.tolist() == [1] and again[0].image_id is not None and len(again[0].gt_boxes) == 0
    assert LabelStore.for_source(again, target).labelled == 2


def test_the_panel_asks_before_writing_over_a_file_changed_on_disk(tmp_path):
    from app_scene import write_dataset
    from hazviz.viz.app.annotate.launch import start_annotate

    root = write_dataset(tmp_path / "walls", yaws=(35.0, 20.0))
    src = open_source(root)
    store = LabelStore.for_source(src, root / "annotations.json")
    running = start_annotate(src, store, port=8791, out_dir=tmp_path / "out")
    try:
        assert running.worker.wait_idle(120)
        panel = running.annotation
        panel.act(panel.session.toggle_labelled)  # frame 0: seen, no sign
        theirs = json.loads(store.path.read_text())
        theirs["images"][0]["note"] = "edited by hand"
        store.path.write_text(json.dumps(theirs))
        said = panel.act(lambda: panel.session.draw(View("camera image", None, (320, 240)), (10, 10, 60, 70)))
        assert "changed on disk" in said and panel._modal is not None
        assert json.loads(store.path.read_text()) == theirs  # nothing written yet
        panel.resolve(overwrite=False)  # reload: their file wins, the unsaved box is gone
        assert panel.session.labels.labels == () and panel.store[0].record == {"note": "edited by hand"}
        panel.act(lambda: panel.session.draw(View("camera image", None, (320, 240)), (10, 10, 60, 70)))
        mine = json.loads(store.path.read_text())
        assert mine["images"][0]["note"] == "edited by hand" and len(mine["annotations"]) == 1
        panel.session.select_at(View("camera image", None, (320, 240)), (30, 30))
        panel.act(panel.actions["delete"])  # what the button (and its key) runs acts on the reloaded session
        assert json.loads(store.path.read_text())["annotations"] == []
    finally:
        running.close()


def test_the_canvas_maps_the_pointer_back_to_view_pixels_zoomed_or_not():
    from hazviz.viz.app.annotate.canvas import zoomed

    region = np.array([0.0, 0.0, 758.0, 502.0])
    for zoom, centre in ((1.0, None), (3.0, (700.0, 40.0))):
        shown = zoomed(region, zoom, centre)
        assert shown[0] >= 0 and shown[1] >= 0 and shown[2] <= 758 and shown[3] <= 502  # kept inside the view
        np.testing.assert_allclose(shown[2:] - shown[:2], (region[2:] - region[:2]) / zoom)
        layout = fit(shown, canvas_size(SCREEN))
        for p in ((100.0, 200.0), tuple(shown[:2] + 10)):
            c = apply_homography(layout.A, np.array([p]))[0]
            screen = ((c[0] + 0.5) / layout.size[0], (c[1] + 0.5) / layout.size[1])
            np.testing.assert_allclose(layout.to_view(screen), p, atol=1e-9)
    assert canvas_size((3200, 1800)) == (1600, 900)  # the drawn image is capped, the aspect kept

"""Dataset loading, every error case naming its file, and ``hazviz info`` on a generated dataset."""

import json
import re
import shutil

import cv2
import numpy as np
import pytest

import scenes
from hazviz.cli import main as cli_main
from hazviz.data.frame import CATEGORIES
from hazviz.data.sources.folder import Dataset, read_intrinsics
from hazviz.errors import DatasetError, ParamError
from hazviz.data.frames import default_workers, select_frames

SIZE = (96, 64)
K = scenes.intrinsics(*SIZE, f=80.0)


def coco(n_images=2):
    images = [{"id": i + 1, "file_name": f"color/{i:06d}.png", "width": SIZE[0], "height": SIZE[1],
               "angle_deg": [0, 45, 45][i % 3], "distance_m": 1.5, "background": "wall", "layout": "single", "seed": i}
              for i in range(n_images)]
    anns = [{"id": 1, "image_id": 1, "category_id": 2, "bbox": [10, 12, 20, 22], "area": 440, "iscrowd": 0,
             "segmentation": [[20, 12, 30, 23, 20, 34, 10, 23]]},
            {"id": 2, "image_id": 2, "category_id": 13, "bbox": [40, 10, 16, 16], "area": 256, "iscrowd": 0},
            {"id": 3, "image_id": 2, "category_id": 2, "bbox": [5, 5, 10, 10], "area": 100, "iscrowd": 0}]
    cats = [{"id": cid, "name": name, "supercategory": "hazmat"} for cid, (name, _) in CATEGORIES.items()]
    return {"images": images, "annotations": anns, "categories": cats}


@pytest.fixture
def dataset_dir(tmp_path):
    frames = []
    for yaw in (0, 45, 45):
        rgb, depth, _ = scenes.render([scenes.board(yaw, 1.2, 0.8)], K, SIZE)
        frames.append((rgb, depth))
    return scenes.write_dataset(tmp_path / "ds", frames, K, coco(3))


def test_frames_load_lazily_with_metres_and_ground_truth(dataset_dir):
    ds = Dataset(dataset_dir)
    assert len(ds) == 3 and ds.stems == ["000000", "000001", "000002"]
    f = ds[1]
    assert f.rgb.shape == (64, 96, 3) and f.rgb.dtype == np.uint8
    assert f.depth.dtype == np.float32 and np.isclose(np.median(f.depth[f.depth > 0]), 1.2, atol=0.2)
    assert np.allclose(f.K, K) and f.image_id == 2 and f.meta["angle_deg"] == 45
    assert np.allclose(f.gt_boxes, [[40, 10, 56, 26], [5, 5, 15, 15]]) and list(f.gt_classes) == [13, 2]
    assert np.allclose(ds[0].gt_polygons[0], [[20, 12], [30, 23], [20, 34], [10, 23]])
    assert ds[2].gt_boxes.shape == (0, 4) and ds[-1].stem == "000002"
    with pytest.raises(IndexError):
        ds[3]
    # The colour is RGB: the rendered checkerboard's light cells are (230, 230, 230) either way,
    # so compare against the written file read back as BGR.
    bgr = cv2.imread(str(dataset_dir / "color" / "000001.png"))
    assert np.array_equal(f.rgb, bgr[..., ::-1])


def expect_error(root, *fragments):
    with pytest.raises(DatasetError) as err:
        ds = Dataset(root)
        for i in range(len(ds)):
            ds[i]
    message = str(err.value)
    assert "\n" not in message
    for fragment in fragments:
        assert fragment in message, message
    return message


def test_missing_intrinsics(dataset_dir):
    (dataset_dir / "camera_intrinsic.json").unlink()
    expect_error(dataset_dir, "camera_intrinsic.json", "missing")


@pytest.mark.parametrize("content, fragment", [
    ("{not json", "not valid JSON"),
    ('{"width": 96, "height": 64}', "intrinsic_matrix"),
    ('{"width": 96, "height": 64, "intrinsic_matrix": [1, 2, 3]}', "9 numbers"),
    ('{"width": 96, "height": 64, "intrinsic_matrix": ["a", 0, 0, 0, 1, 0, 0, 0, 1]}', "malformed"),
    ('{"width": 96, "height": 64, "intrinsic_matrix": [0, 0, 0, 0, 80, 0, 48, 32, 1]}', "implausible"),
    ('[1, 2]', "malformed"),
])
def test_malformed_intrinsics(dataset_dir, content, fragment):
    (dataset_dir / "camera_intrinsic.json").write_text(content)
    expect_error(dataset_dir, "camera_intrinsic.json", fragment)


def test_intrinsics_are_column_major_and_depth_scale_defaults(tmp_path):
    path = tmp_path / "camera_intrinsic.json"
    path.write_text(json.dumps({"width": 640, "height": 480, "intrinsic_matrix": [500, 0, 0, 0, 510, 0, 320, 240, 1]}))
    intr = read_intrinsics(path)
    assert np.allclose(intr.K, [[500, 0, 320], [0, 510, 240], [0, 0, 1]]) and intr.depth_scale == 1000


def test_colour_without_depth(dataset_dir):
    (dataset_dir / "depth" / "000001.png").unlink()
    expect_error(dataset_dir, "000001.png", "no depth")


def test_size_mismatch(dataset_dir):
    cv2.imwrite(str(dataset_dir / "depth" / "000002.png"), np.ones((32, 48), np.uint16))
    expect_error(dataset_dir, "depth/000002.png", "48x32")


def test_colour_size_differs_from_intrinsics(dataset_dir):
    cv2.imwrite(str(dataset_dir / "color" / "000000.png"), np.zeros((30, 40, 3), np.uint8))
    expect_error(dataset_dir, "color/000000.png", "40x30")


@pytest.mark.parametrize("bad", [np.ones((64, 96), np.uint8), np.ones((64, 96, 3), np.uint16)])
def test_depth_must_be_single_channel_uint16(dataset_dir, bad):
    cv2.imwrite(str(dataset_dir / "depth" / "000000.png"), bad)
    expect_error(dataset_dir, "depth/000000.png", "uint16")


@pytest.mark.parametrize("which", ["color", "depth"])
def test_corrupt_png(dataset_dir, which):
    path = dataset_dir / which / "000001.png"
    path.write_bytes(path.read_bytes()[:60])  # truncated
    expect_error(dataset_dir, f"{which}/000001.png", "cannot decode")
    path.write_bytes(b"garbage")
    expect_error(dataset_dir, f"{which}/000001.png")


def test_annotation_pointing_at_a_missing_image(dataset_dir):
    data = coco(3)
    data["images"][2]["file_name"] = "color/999999.png"
    (dataset_dir / "annotations.json").write_text(json.dumps(data))
    expect_error(dataset_dir, "annotations.json", "999999.png")
    data = coco(3)
    data["annotations"][0]["image_id"] = 42
    (dataset_dir / "annotations.json").write_text(json.dumps(data))
    expect_error(dataset_dir, "annotations.json", "image id 42")


@pytest.mark.parametrize("mutate, fragment", [
    (lambda d: d["annotations"][0].update(category_id=99), "unknown category_id 99"),
    (lambda d: d["annotations"][0].update(bbox=[1, 2, 3]), "malformed bbox"),
    (lambda d: d["annotations"][0].pop("bbox"), "'bbox'"),
    (lambda d: d["images"][0].pop("id"), "'id'"),
    (lambda d: d.update(images="nope"), "not a COCO"),
    (lambda d: d["categories"][0].pop("name"), "'name'"),
])
def test_malformed_annotations(dataset_dir, mutate, fragment):
    data = coco(3)
    mutate(data)
    (dataset_dir / "annotations.json").write_text(json.dumps(data))
    message = expect_error(dataset_dir, "annotations.json", fragment)
    assert message.count("annotations.json") == 1, message  # one error, not one wrapped in another


def test_missing_folders_and_empty_colour(dataset_dir, tmp_path):
    expect_error(tmp_path / "nowhere", "does not exist")
    shutil.rmtree(dataset_dir / "depth")
    expect_error(dataset_dir, "depth", "missing folder")
    (dataset_dir / "depth").mkdir()
    for p in (dataset_dir / "color").iterdir():
        p.unlink()
    expect_error(dataset_dir, "no colour frames")


def test_hazviz_info_prints_the_summary(dataset_dir, capsys):
    assert cli_main(["info", str(dataset_dir)]) == 0
    out = capsys.readouterr().out
    assert "frames      3" in out and "96 x 64" in out and "fx=80.00" in out
    assert "median 1.200 m" in out and "40.2% of pixels valid" in out and "over all frames" in out
    assert "flammable" in out and "corrosive" in out
    lines = {m[2]: m[3] for m in re.finditer(r"^\s+(\d+)\s+(\S+)\s+(\d+)$", out, re.M)}
    assert len(lines) == 13
    assert lines["flammable"] == "2" and lines["corrosive"] == "1" and lines["poison"] == "0"
    assert "angle_deg: 0 (1), 45 (2)" in out and "background: wall (3)" in out


def test_hazviz_info_errors_are_one_line_naming_the_file(dataset_dir, capsys):
    cv2.imwrite(str(dataset_dir / "depth" / "000002.png"), np.ones((64, 96), np.uint8))
    assert cli_main(["info", str(dataset_dir), "--sample", "1"]) == 1  # found by the header check
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and "depth/000002.png" in err and "uint16" in err


def test_hazviz_info_without_annotations_and_without_the_sample(dataset_dir, tmp_path, capsys, monkeypatch):
    (dataset_dir / "annotations.json").unlink()
    assert cli_main(["info", str(dataset_dir), "--sample", "2"]) == 0
    out = capsys.readouterr().out
    assert "annotations none" in out and "over 2 sampled frames" in out
    import hazviz.data.info as info

    monkeypatch.setattr(info, "SAMPLE_DIR", tmp_path / "no_sample_here")
    assert cli_main(["info"]) == 1
    assert "bundled sample dataset is not there" in capsys.readouterr().err
    monkeypatch.setattr(info, "SAMPLE_DIR", dataset_dir)
    assert cli_main(["info"]) == 0 and "frames      3" in capsys.readouterr().out


def test_select_frames_follows_python_slices_and_names_a_bad_spec():
    assert select_frames(None, 3) == [0, 1, 2] and select_frames("", 2) == [0, 1]
    assert select_frames("2:5", 10) == [2, 3, 4] and select_frames("1:8:3", 10) == [1, 4, 7]
    assert select_frames("-2:", 5) == [3, 4] and select_frames("-1:", 5) == [4] and select_frames("::-2", 5) == [4, 2, 0]
    assert select_frames("4", 10) == [4] and select_frames("-1", 10) == [9]
    for bad, message in (("12:14", "selects no frame of 10"), ("10", "has 10 frames"), ("-11", "has 10 frames"),
                         ("a:b", "expected A:B"), ("1:2:0", "expected A:B"), ("1:2:3:4", "expected A:B")):
        with pytest.raises(ParamError, match=message) as err:
            select_frames(bad, 10)
        assert repr(bad) in str(err.value)


def test_default_workers_counts_usable_cores_and_honours_a_limit():
    import os

    cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count()
    assert default_workers() == cores and default_workers(limit=1) == 1 and default_workers(limit=10 * cores) == cores

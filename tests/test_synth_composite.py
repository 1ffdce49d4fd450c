"""The composite protocol: placards pasted onto the walls and floors of a recording, with its depth.

The "recordings" are built here by the tests' ray-caster: a wall and a floor seen by a camera
pitched down, with depth noise, holes and a 16-bit sensor's invalid marker. Nothing here reads
a real recording.
"""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np
import pytest

import bags
import scenes
from hazviz.data.sources.folder import Dataset
from hazviz.errors import DatasetError
from hazviz.data.sources import SourceRef, open_source
from hazviz.synth.composite import write_composite
from hazviz.synth.composite.appearance import estimate_blur_sigma, estimate_noise_sigma
from hazviz.synth.composite.dataset import frame_plans
from hazviz.synth.composite.placement import PLACARD_SIZE_M
from hazviz.synth.scene import rotation

SIZE = (640, 480)
K = scenes.intrinsics(*SIZE, f=525.0)
PITCH_DEG = 25.0
CAMERA_HEIGHT = 0.8
INVALID_MARKER = 65535


def room(yaw: float, wall_colour=(185, 180, 172), floor_colour=(120, 112, 104), textured: bool = False,
         wall_distance: float = 3.2) -> list[scenes.PlaneSpec]:
    """A wall turned ``yaw`` degrees, ``wall_distance`` ahead, and a floor ``CAMERA_HEIGHT`` below a
    camera pitched ``PITCH_DEG`` down: planes 0 (wall) and 1 (floor) in the camera frame."""
    wall = scenes.PlaneSpec(center=np.array([0.0, 0.0, wall_distance]), axes=scenes.yawed_axes(yaw),
                            texture=scenes.checker(0.4, ((200, 196, 190), (150, 146, 140))) if textured
                            else scenes.solid(wall_colour))
    floor = scenes.PlaneSpec(center=np.array([0.0, CAMERA_HEIGHT, 0.0]), axes=scenes.floor_axes(),
                             texture=scenes.checker(0.5, ((120, 112, 104), (95, 90, 84))) if textured
                             else scenes.solid(floor_colour))
    T = np.eye(4)
    T[:3, :3] = rotation(0, -PITCH_DEG, 0).T  # level frame -> the pitched camera's frame
    return bags.planes_in([wall, floor], T)


def frames(yaws=(-25.0, 20.0), **kw) -> list[tuple[np.ndarray, np.ndarray, np.ndarray]]:
    """(rgb, depth metres, plane label) per yaw: depth with noise, a hole and invalid-marker pixels."""
    out = []
    for i, yaw in enumerate(yaws):
        rgb, depth, label = scenes.render(room(yaw, **kw), K, SIZE, noise=0.0008, seed=i)
        depth[40:90, 300:380] = 0  # a hole on the wall
        depth[200:204, 100:110] = INVALID_MARKER / 1000.0  # the sensor's "no measurement" marker
        out.append((rgb, depth, label))
    return out


def write_source(root: Path, rendered) -> Path:
    return scenes.write_dataset(root, [(rgb, depth) for rgb, depth, _ in rendered], K, depth_scale=1000.0)


@pytest.fixture(scope="module")
def plain(tmp_path_factory):
    """A plain wall and floor (solid colours), and its composite of 10 frames."""
    tmp = tmp_path_factory.mktemp("composite")
    rendered = frames()
    src = write_source(tmp / "src", rendered)
    coco, summary = write_composite(tmp / "out", SourceRef(str(src)), 10, seed=0, workers=1)
    return src, tmp / "out", rendered, coco, summary


def _source_frame_index(record: dict, src: Path) -> int:
    return Dataset(src).stems.index(record["source_frame"])


def test_pasted_signs_are_where_their_ground_truth_says(plain):
    src, out, rendered, coco, _ = plain
    ds = Dataset(out)
    by_image: dict[int, list[dict]] = {}
    for a in coco["annotations"]:
        by_image.setdefault(a["image_id"], []).append(a)
    checked = 0
    for i in range(len(ds)):
        frame = ds[i]
        original = rendered[_source_frame_index(frame.meta, src)][0]
        changed = np.abs(frame.rgb.astype(int) - original.astype(int)).max(axis=2) > 3
        anns = by_image.get(frame.image_id, [])
        assert len(anns) == len(frame.meta["signs"])
        if not anns:
            assert not changed.any(), "a sign-free frame must be the source frame, pixel for pixel"
            continue
        claimed = np.zeros_like(changed)
        for a in anns:
            x, y, w, h = a["bbox"]
            tips = np.asarray(a["segmentation"][0]).reshape(4, 2)
            assert np.allclose([tips[:, 0].min(), tips[:, 1].min(), np.ptp(tips[:, 0]), np.ptp(tips[:, 1])],
                               [x, y, w, h], atol=0.02)
            diamond = np.zeros(changed.shape, np.uint8)
            cv2.fillConvexPoly(diamond, np.round(tips * 16).astype(np.int32), 1, cv2.LINE_8, shift=4)
            diamond = diamond.astype(bool)
            # the sign covers its diamond: white paper and ink both differ from the plain wall
            assert changed[diamond].mean() > 0.9
            ys, xs = np.nonzero(changed & (cv2.dilate(diamond.astype(np.uint8), np.ones((7, 7), np.uint8)) > 0))
            assert abs(xs.min() - x) <= 1.5 and abs(ys.min() - y) <= 1.5
            assert abs(xs.max() - (x + w)) <= 1.5 and abs(ys.max() - (y + h)) <= 1.5
            claimed |= cv2.dilate(diamond.astype(np.uint8), np.ones((5, 5), np.uint8)) > 0
            checked += 1
        assert not (changed & ~claimed).any(), "pixels changed away from every ground-truth sign"
    assert checked >= 8


def test_depth_is_the_source_depth_unchanged(plain):
    src, out, _, coco, _ = plain
    stems = Dataset(src).stems
    for record in coco["images"]:
        stem = Path(record["file_name"]).stem
        source_depth = cv2.imread(str(src / "depth" / f"{stems.index(record['source_frame']):06d}.png"), cv2.IMREAD_UNCHANGED)
        written = cv2.imread(str(out / "depth" / f"{stem}.png"), cv2.IMREAD_UNCHANGED)
        # the source's measurements unchanged; its invalid marker is written as 0, no measurement,
        # the dataset format's one way to say so (never a metre value)
        assert written.dtype == np.uint16 and np.array_equal(written, np.where(source_depth == INVALID_MARKER, 0, source_depth))
        assert (source_depth == INVALID_MARKER).sum() == 40 and not (written == INVALID_MARKER).any()
    assert json.loads((out / "camera_intrinsic.json").read_text())["depth_scale"] == 1000.0


def test_surface_metadata_tells_the_wall_from_the_floor(plain):
    src, out, rendered, coco, summary = plain
    kinds = {"vertical": 0, "horizontal": 0}
    for record in coco["images"]:
        label = rendered[_source_frame_index(record, src)][2]
        depth = rendered[_source_frame_index(record, src)][1]
        anns = [a for a in coco["annotations"] if a["image_id"] == record["id"]]
        if record["surface"] == "none":
            assert not anns and "angle_deg" not in record
            continue
        kinds[record["surface"]] += 1
        plane = {"vertical": 0, "horizontal": 1}[record["surface"]]
        for a, sign in zip(anns, record["signs"]):
            assert sign["surface"] == record["surface"]
            diamond = np.zeros(label.shape, np.uint8)
            tips = np.asarray(a["segmentation"][0]).reshape(4, 2)
            cv2.fillConvexPoly(diamond, np.round(tips * 16).astype(np.int32), 1, cv2.LINE_8, shift=4)
            assert np.all(label[diamond > 0] == plane), "a sign off the surface its record names"
            under = depth[diamond > 0]
            assert np.all((under > 0) & (under < 10)), "a sign over a depth hole or invalid marker"
            # the sign's normal is the true one: the floor's up in the pitched camera, the wall's level
            up = rotation(0, -PITCH_DEG, 0).T @ np.array([0.0, -1.0, 0.0])
            tilt = np.degrees(np.arccos(abs(np.dot(sign["normal"], up))))
            assert (tilt < 3) if plane == 1 else (tilt > 87)
        assert record["angle_deg"] % 15 == 0 and record["distance_m"] % 0.5 == 0
        first = record["signs"][0]
        assert abs(record["angle_deg"] - first["angle_deg"]) <= 7.5
        assert record["source_frame"] in Dataset(src).stems
    assert kinds["vertical"] >= 3 and kinds["horizontal"] >= 3
    assert summary.by_surface["none"] == 2 and summary.frames == len(coco["images"]) == 10


def test_signs_are_sized_as_placards_upright_and_in_perspective(plain):
    """Back-projected onto the exact plane the ray-caster drew, the diamond's tips are
    PLACARD_SIZE_M apart; a wall sign's top is straight up, a floor sign's top the far tip."""
    src, _, _, coco, _ = plain
    yaws = (-25.0, 20.0)  # those of the fixture's frames
    up = rotation(0, -PITCH_DEG, 0).T @ np.array([0.0, -1.0, 0.0])
    Kinv = np.linalg.inv(K)
    seen = set()
    for record in coco["images"]:
        if record["surface"] == "none":
            continue
        wall, floor = room(yaws[_source_frame_index(record, src)])
        plane = wall if record["surface"] == "vertical" else floor
        for a in [a for a in coco["annotations"] if a["image_id"] == record["id"]]:
            tips = np.asarray(a["segmentation"][0]).reshape(4, 2)
            rays = np.column_stack([tips, np.ones(4)]) @ Kinv.T
            points = rays * ((plane.normal @ plane.center) / (rays @ plane.normal))[:, None]
            assert np.linalg.norm(points[0] - points[2]) == pytest.approx(PLACARD_SIZE_M, rel=0.04)
            assert np.linalg.norm(points[1] - points[3]) == pytest.approx(PLACARD_SIZE_M, rel=0.04)
            axis = (points[0] - points[2]) / np.linalg.norm(points[0] - points[2])
            if record["surface"] == "vertical":
                assert np.degrees(np.arccos(axis @ up)) < 3 + 2  # the roll jitter plus the fit
            else:
                assert points[0][2] > points[2][2]  # the top is the far tip
            seen.add(record["surface"])
    assert seen == {"vertical", "horizontal"}


def test_the_same_seed_gives_the_same_bytes_whatever_the_workers(tmp_path):
    src = write_source(tmp_path / "src", frames(textured=True))
    write_composite(tmp_path / "a", SourceRef(str(src)), 5, seed=7, workers=1)
    write_composite(tmp_path / "b", SourceRef(str(src)), 5, seed=7, workers=2)
    write_composite(tmp_path / "c", SourceRef(str(src)), 5, seed=8, workers=1)
    files = sorted(p.relative_to(tmp_path / "a") for p in (tmp_path / "a").rglob("*") if p.is_file())
    assert files == sorted(p.relative_to(tmp_path / "b") for p in (tmp_path / "b").rglob("*") if p.is_file())
    for rel in files:
        assert (tmp_path / "a" / rel).read_bytes() == (tmp_path / "b" / rel).read_bytes(), rel
    assert (tmp_path / "a/annotations.json").read_bytes() != (tmp_path / "c/annotations.json").read_bytes()


@pytest.mark.parametrize("kind", ["tum", "ros1"])
def test_a_tum_sequence_or_a_bag_is_a_source_too(tmp_path, kind):
    rendered = frames(yaws=(10.0,), textured=True)
    pairs = [(rgb, depth) for rgb, depth, _ in rendered]
    if kind == "tum":
        src, scale = bags.write_tum(tmp_path / "rgbd_dataset_test", pairs, K=K), 5000.0
    else:
        src, scale = bags.write_rgbd_bag(tmp_path / "rec.bag", "ros1", pairs, K), 1000.0
    coco, summary = write_composite(tmp_path / "out", SourceRef(str(src)), 3, seed=0, workers=1)
    ds = Dataset(tmp_path / "out")
    assert len(ds) == 3 and summary.signs >= 2
    assert ds.intrinsics.depth_scale == scale
    # the source's depth as hazviz reads it (its invalid markers read as 0), in the source's units
    measured = np.round(open_source(src)[0].depth * scale).astype(np.uint16)
    assert np.array_equal(cv2.imread(str(tmp_path / "out/depth/000000.png"), cv2.IMREAD_UNCHANGED), measured)
    assert {r["source_frame"] for r in coco["images"]} == set(open_source(src).stems)


def test_frame_plans_give_every_source_frame_every_slot():
    plans = frame_plans(5 * 7, 7, seed=0)
    for s in range(7):
        slots = sorted(p.slot for p in plans if p.source_index == s)
        assert slots == ["horizontal", "horizontal", "none", "vertical", "vertical"]
    few = frame_plans(3, 9, seed=0)
    assert [p.source_index for p in few] == [0, 3, 6]
    assert [p.seed for p in frame_plans(3, 9, seed=1)] != [p.seed for p in few]


def test_frames_without_depth_or_a_flat_spot_are_skipped_and_said(tmp_path):
    rendered = frames(yaws=(0.0,))
    no_depth = (rendered[0][0], np.zeros_like(rendered[0][1]))
    src = scenes.write_dataset(tmp_path / "src", [(rendered[0][0], rendered[0][1]), no_depth], K)
    coco, summary = write_composite(tmp_path / "out", SourceRef(str(src)), 4, seed=0, workers=1)
    assert summary.skipped == ("source frame 000001 has no valid depth",) * 2
    assert "skipped 2 planned frames:" in summary.lines() and coco["info"]["skipped"] == list(summary.skipped)
    assert {r["source_frame"] for r in coco["images"]} == {"000000"}
    # a frame whose only surface is too small for a placard: nothing can take a sign
    tiny = [scenes.board(0.0, 2.5, 0.2)]
    rgb, depth, _ = scenes.render(tiny, K, SIZE)
    small = scenes.write_dataset(tmp_path / "small", [(rgb, depth)], K)
    with pytest.raises(DatasetError, match=r"--onto .*small: no frame could take a sign \(source frame 000000: no flat"):
        write_composite(tmp_path / "out2", SourceRef(str(small)), 2, seed=0, workers=1)


def test_bad_input_is_one_line_naming_the_option(tmp_path, capsys):
    from hazviz.cli import main

    missing = tmp_path / "nowhere"
    assert main(["synth", str(tmp_path / "o"), "--protocol", "composite", "--onto", str(missing)]) == 1
    err = capsys.readouterr().err
    assert "--onto" in err and str(missing) in err and "Traceback" not in err
    assert main(["synth", str(tmp_path / "o"), "--protocol", "composite"]) == 1
    assert "needs --onto SOURCE" in capsys.readouterr().err
    assert main(["synth", str(tmp_path / "o"), "--protocol", "paper", "--onto", str(tmp_path)]) == 1
    assert "--onto applies to --protocol composite only" in capsys.readouterr().err
    src = write_source(tmp_path / "src", frames(yaws=(0.0,)))
    assert main(["synth", str(src / "color"), "--protocol", "composite", "--onto", str(src), "--force"]) == 1
    assert "is part of the input dataset" in capsys.readouterr().err
    assert main(["synth", str(tmp_path / "o"), "--protocol", "composite", "--onto", str(src), "--count", "0"]) == 1
    assert "--count must be at least 1" in capsys.readouterr().err
    assert not (tmp_path / "o").exists()


def test_the_command_writes_a_dataset_eval_can_group(tmp_path, capsys):
    from hazviz.cli import main
    from hazviz.eval.coco import metadata_groups

    src = write_source(tmp_path / "src", frames(yaws=(-10.0,), textured=True))
    assert main(["-q", "synth", str(tmp_path / "out"), "--protocol", "composite", "--onto", str(src),
                 "--count", "5", "--workers", "1"]) == 0
    said = capsys.readouterr().out
    assert "5 frames (" in said and "1 none" in said
    groups = metadata_groups(Dataset(tmp_path / "out").coco["images"])
    assert set(groups["surface"]) == {"vertical", "horizontal", "none"}
    assert set(groups["source_frame"]) == {"000000"}
    assert "angle_deg" in groups and "distance_m" in groups and "signs" not in groups


# ------------------------------------------------------------------------------------ appearance
def _edges_image(seed: int = 0) -> np.ndarray:
    """(240, 320) float32 sharp rectangles, area-sampled from 8x: a sharp camera's edges."""
    rng = np.random.default_rng(seed)
    big = np.full((240 * 8, 320 * 8), 0.3, np.float32)
    for _ in range(30):
        x, y = rng.integers(0, 320 * 8, 2)
        w, h = rng.integers(160, 640, 2)
        big[y:y + h, x:x + w] = rng.uniform(0.1, 0.9)
    return cv2.resize(big, (320, 240), interpolation=cv2.INTER_AREA)


@pytest.mark.parametrize("sigma", [1.0, 1.5, 2.0])
def test_blur_estimate_recovers_a_known_blur(sigma):
    blurred = cv2.GaussianBlur(_edges_image(), (0, 0), sigma)
    blurred += np.random.default_rng(1).normal(0, 0.005, blurred.shape).astype(np.float32)
    expected = np.sqrt(sigma ** 2 + 1 / 12)  # the blur plus the pixel's own footprint
    assert estimate_blur_sigma(blurred) == pytest.approx(expected, rel=0.15)
    assert estimate_blur_sigma(np.full((100, 100), 0.5, np.float32)) is None  # no edge, no estimate


def test_noise_estimate_recovers_a_known_noise_over_edges():
    img = np.repeat(_edges_image()[..., None], 3, axis=2)
    noisy = img + np.random.default_rng(2).normal(0, [0.01, 0.02, 0.04], img.shape).astype(np.float32)
    estimate = estimate_noise_sigma(noisy, np.ones(img.shape[:2], bool))
    assert estimate == pytest.approx([0.01, 0.02, 0.04], rel=0.15)


def test_signs_take_the_light_and_colour_of_their_surface(tmp_path):
    """The same sign at the same spot of a bright neutral wall and of a dim warm one: darker and
    warmer on the second, but less dark than that wall (paper is whiter than a dim surface)."""
    looks = {}
    for name, colour in (("bright", (190, 190, 190)), ("warm", (120, 85, 55))):
        rendered = frames(yaws=(15.0,), wall_colour=colour)
        src = write_source(tmp_path / name, rendered)
        coco, _ = write_composite(tmp_path / f"{name}-out", SourceRef(str(src)), 1, seed=3, workers=1)
        assert coco["images"][0]["surface"] == "vertical"
        rgb = Dataset(tmp_path / f"{name}-out")[0].rgb.astype(np.float64)
        tips = np.asarray(coco["annotations"][0]["segmentation"][0]).reshape(4, 2)
        diamond = np.zeros(rgb.shape[:2], np.uint8)
        cv2.fillConvexPoly(diamond, np.round(tips * 16).astype(np.int32), 1, cv2.LINE_8, shift=4)
        inner = cv2.erode(diamond, np.ones((5, 5), np.uint8)) > 0
        looks[name] = (tips, rgb[inner].mean(axis=0), np.array(colour, np.float64))
    (tips_b, sign_b, wall_b), (tips_w, sign_w, wall_w) = looks["bright"], looks["warm"]
    assert np.allclose(tips_b, tips_w)
    assert sign_w.mean() < sign_b.mean() - 20
    assert sign_w[0] / sign_w[2] > 1.3 * sign_b[0] / sign_b[2]
    assert sign_w.mean() / wall_w.mean() > 1.1 * sign_b.mean() / wall_b.mean()


def test_the_sources_own_signs_are_kept_and_kept_clear_of(tmp_path):
    rendered = frames(yaws=(0.0,))
    box = [250.0, 60.0, 60.0, 60.0]
    gt = {"images": [{"id": 7, "file_name": "color/000000.png", "width": SIZE[0], "height": SIZE[1]}],
          "annotations": [{"id": 1, "image_id": 7, "category_id": 5, "bbox": box, "area": 3600.0, "iscrowd": 0}],
          "categories": [{"id": c, "name": str(c)} for c in range(1, 14)]}
    src = scenes.write_dataset(tmp_path / "src", [(rgb, depth) for rgb, depth, _ in rendered], K, annotations=gt)
    coco, _ = write_composite(tmp_path / "out", SourceRef(str(src)), 4, seed=0, workers=1)
    x0, y0, w, h = box
    for record in coco["images"]:
        anns = [a for a in coco["annotations"] if a["image_id"] == record["id"]]
        assert anns[0]["bbox"] == box and anns[0]["category_id"] == 5
        assert len(anns) == 1 + len(record["signs"])
        for a in anns[1:]:  # pasted signs keep off the source's sign
            ax, ay, aw, ah = a["bbox"]
            assert ax > x0 + w or ax + aw < x0 or ay > y0 + h or ay + ah < y0
    assert sum(len(r["signs"]) for r in coco["images"]) >= 2


def test_without_a_known_up_the_signs_of_a_wall_all_hang_alike():
    # one wall seen at 60 degrees by a camera pitched 30 degrees down, no floor, no IMU, no corner:
    # every sign's top is the camera's -y projected on the wall, the same direction in the world
    # for all of them (straight up in the image would turn each by a different angle on the wall)
    from hazviz.synth.composite.placement import place_signs
    from hazviz.synth.composite.surfaces import frame_surfaces

    R_cl = rotation(0, -30.0, 0).T
    wall = scenes.PlaneSpec(np.array([0.0, 0.0, 2.0]), scenes.yawed_axes(60.0), texture=scenes.solid((190, 186, 180)))
    spec = scenes.PlaneSpec(R_cl @ wall.center, R_cl @ wall.axes, wall.half, wall.texture)
    rgb, depth, _ = scenes.render([spec], K, SIZE, noise=0.0008, seed=2)
    frame = scenes.frame(rgb, depth, K, stem="steep")
    surfaces = frame_surfaces(frame)
    assert surfaces.up_source == "camera"
    signs = place_signs(frame, surfaces, "vertical", 3, 0, np.random.default_rng(0))
    assert len(signs) >= 2
    camera_up = np.array([0.0, -1.0, 0.0])
    top = camera_up - (camera_up @ spec.normal) * spec.normal
    top /= np.linalg.norm(top)
    for sign in signs:
        # within the +-3 degree turn and the local fit's tilt
        assert np.degrees(np.arccos(np.clip(-sign.down @ top, -1, 1))) < 5.0

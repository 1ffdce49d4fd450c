"""The wild synthetic protocol: every condition, its geometry and metadata, a written frame read
back (with its own camera), and the paper protocol's output unchanged."""

from __future__ import annotations

import hashlib
import json

import numpy as np
import pytest

from paper_frame import REFERENCE, cell_statistics, render_paper_frame0
from hazviz.data.sources.folder import Dataset
from hazviz.synth.protocols import frame_specs
from hazviz.synth.scene import d435
from hazviz.synth.wild import CONDITIONS, WIDE_K, build_wild_scene
from hazviz.synth.writer import write_dataset


def scene_of(condition: str, seed: int = 0):
    return build_wild_scene(condition, "single-centre", "plain", np.random.default_rng(seed))


def yaw_of(plane) -> float:
    """Yaw in degrees of a vertical plane's normal about the gravity axis, in the level frame."""
    n = plane.normal
    return float(np.degrees(np.arctan2(n[0], n[2])))


def level(scene, v):
    """A camera-frame vector in the level frame (x right, y down = gravity, z ahead)."""
    g = scene.gravity
    z = np.array([0.0, 0.0, 1.0]) - g[2] * g
    z /= np.linalg.norm(z)
    x = np.cross(g, z)
    return np.array([v @ x, v @ g, v @ z])


def test_frame_specs_cycle_every_condition():
    specs = frame_specs("wild", 2 * len(CONDITIONS), 0)
    assert [s.condition for s in specs[:len(CONDITIONS)]] == list(CONDITIONS)
    assert all(s.meta()["condition"] == s.condition for s in specs)
    assert {s.layout for s in specs} == {"single-top_left", "all13"}
    assert "angle_deg" not in specs[0].meta()  # drawn per frame, not a design cell: no group of its own


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_each_condition_builds_the_scene_it_names(seed):
    far = scene_of("far", seed)
    assert 2.5 <= far.meta["pose"]["distance_m"] <= 4.0
    assert 2.4 < float(far.layers[0].board.points(np.array([[s.center[0], s.center[1]] for s in far.layers[0].signs]))[0, 2]) < 4.3

    pitched = scene_of("pitch_roll", seed)
    pose = pitched.meta["pose"]
    assert 15 <= pose["camera_pitch_deg"] <= 35 and 10 <= abs(pose["camera_roll_deg"]) <= 25
    assert pitched.layers[0].floor is not None  # the floor that gives gravity is in view
    np.testing.assert_allclose(np.linalg.norm(pitched.gravity), 1.0)
    assert np.degrees(np.arccos(pitched.gravity[1])) > 15  # gravity is far from the camera's y

    tilted = scene_of("tilted_back", seed)
    n = level(tilted, tilted.layers[0].board.normal)  # away from the camera: down and ahead for a board leaning back
    assert 20 - 1 <= np.degrees(np.arcsin(n[1])) <= 40 + 1

    wall = scene_of("wall", seed)
    assert 40 <= abs(yaw_of(wall.layers[0].board) if abs(yaw_of(wall.layers[0].board)) < 90 else 180 - abs(yaw_of(wall.layers[0].board))) <= 70.5
    assert wall.layers[0].board.size[0] > 5 and len(wall.layers[0].signs) >= 4

    corner = scene_of("corner", seed)
    assert len(corner.layers) == 2 and all(layer.signs for layer in corner.layers)
    a, b = corner.layers[0].board, corner.layers[1].board
    assert abs(a.normal @ b.normal) < 0.6  # two walls meeting at an angle
    np.testing.assert_allclose(a.points(np.array([[a.size[0], 0.0]]))[0], b.origin, atol=1e-9)  # they share the corner edge

    two = scene_of("two_boards", seed)
    assert len(two.layers) == 2
    assert abs(yaw_of(two.layers[0].board) - yaw_of(two.layers[1].board)) >= 29

    occluded = scene_of("occluded", seed)
    board, occluder = occluded.layers[0].board, occluded.layers[1].board
    assert not occluded.layers[1].signs
    centre = occluder.points(np.array([[occluder.size[0] / 2, occluder.size[1] / 2]]))[0]
    assert np.linalg.norm(centre) < np.linalg.norm(board.points(np.array([[board.size[0] / 2, board.size[1] / 2]]))[0])

    wide = scene_of("wide_camera", seed)
    assert (wide.camera.width, wide.camera.height) == (1280, 720) and wide.camera.K[0, 0] == 600
    assert scene_of("low_light", seed).camera.K[0, 0] == d435().K[0, 0]


def test_a_written_wild_dataset_reads_back_with_conditions_and_cameras(tmp_path):
    specs = [s for s in frame_specs("wild", len(CONDITIONS), 3) if s.condition in ("low_light", "wide_camera")]
    coco = write_dataset(tmp_path / "wild", specs, workers=1)
    ds = Dataset(tmp_path / "wild")
    assert [ds.image_meta(i)["condition"] for i in range(len(ds))] == ["low_light", "wide_camera"]
    for i in range(len(ds)):
        meta = ds.image_meta(i)
        assert set(meta) >= {"condition", "layout", "background", "seed", "pose", "gravity", "floor"}
        assert "intrinsic_matrix" not in meta  # it is the frame's K, not metadata
    np.testing.assert_allclose(ds[0].K, d435().K)
    np.testing.assert_allclose(ds[1].K, WIDE_K)
    assert coco["images"][1]["intrinsic_matrix"] == [float(v) for v in WIDE_K.T.reshape(-1)]
    assert all(len(ds[i].gt_boxes) >= 1 for i in range(len(ds)))
    # low light: the rendered image is darker-noisy, not black
    assert 10 < ds[0].rgb.mean() < 200


def test_a_bad_per_image_camera_is_a_clear_error(tmp_path):
    specs = [s for s in frame_specs("wild", len(CONDITIONS), 3) if s.condition == "wide_camera"]
    write_dataset(tmp_path / "w", specs, workers=1)
    path = tmp_path / "w" / "annotations.json"
    coco = json.loads(path.read_text())
    coco["images"][0]["intrinsic_matrix"] = [1, 2, 3]
    path.write_text(json.dumps(coco))
    with pytest.raises(ValueError, match="intrinsic_matrix"):
        Dataset(tmp_path / "w")


# sha256 prefixes of the paper protocol's frame 0 (seed 0): depth and ground truth, and its JPEG
# quality. The RGB image is compared by cell statistics instead (see tests/paper_frame.py).
PAPER_FRAME0 = ("9287c07129b12add", "0f5a6008e1e5a451", 95)
# grey levels, per cell mean and standard deviation: a rounding that moved every pixel by one grey
# level would give 1, OpenCV's AVX2 vs SSE paths give 0.001, an exposure 2 % brighter 1.6
RGB_TOLERANCE = 1.0


@pytest.fixture(scope="module")
def paper_frame0():
    return render_paper_frame0()


def rgb_difference(rgb: np.ndarray) -> float:
    """Largest difference, in grey levels, of ``rgb``'s cell statistics from the stored reference."""
    return float(np.abs(cell_statistics(rgb) - np.load(REFERENCE)["cells"]).max())


def test_the_paper_protocol_is_unchanged(paper_frame0):
    rgb, depth, anns, quality = paper_frame0
    got = (hashlib.sha256(depth.tobytes()).hexdigest()[:16], hashlib.sha256(json.dumps(anns).encode()).hexdigest()[:16],
           quality)
    assert got == PAPER_FRAME0
    assert rgb_difference(rgb) <= RGB_TOLERANCE, "the paper protocol renders other RGB images"


def test_the_rgb_comparison_sees_a_change_of_exposure_or_a_pixel_of_shift(paper_frame0):
    rgb = paper_frame0[0]
    brighter = np.clip(rgb * np.float32(1.02) + 0.5, 0, 255).astype(np.uint8)
    assert rgb_difference(brighter) > RGB_TOLERANCE
    assert rgb_difference(np.roll(rgb, 1, axis=1)) > RGB_TOLERANCE

"""Frame sources: ROS 1 and ROS 2 bags, RealSense .bag files, TUM sequences, against the same frames
in the folder layout; their bad input; the live camera's no-camera path and ring buffer.

Every recording is written here, from frames rendered here, with rosbags' own writers.
"""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np
import pytest

import bags
import scenes
from hazviz.errors import USER_ERROR_EXIT, DatasetError, ParamError
from hazviz.cli import main as cli_main
from hazviz.data.frame import Intrinsics
from hazviz.data.sources.folder import Dataset, write_intrinsics
from hazviz.data.sources import open_source
from hazviz.data.sources.association import associate
from hazviz.data.sources.camera import CameraModel, Undistorter, register_depth
from hazviz.data.sources.live import LiveSource
from hazviz.data.sources.realsense_bag import RealSenseBagSource
from hazviz.data.sources.tum import TUM_PRESETS, TumSource
from hazviz.geometry.cloud import backproject
from hazviz.geometry.planes import find_planes
from hazviz.params import Params

SIZE = (320, 240)
K = scenes.intrinsics(*SIZE, f=300.0)
YAWS = (-30, -10, 15, 35)
DEPTH_OFFSETS_NS = (5_000_000, 9_000_000, 15_000_000, 7_000_000)  # 5-15 ms, as real streams drift


@pytest.fixture(scope="module")
def frames():
    return bags.render_frames(len(YAWS), K, SIZE, YAWS)


@pytest.fixture(scope="module")
def folder(frames, tmp_path_factory):
    return Dataset(scenes.write_dataset(tmp_path_factory.mktemp("folder") / "ds", frames, K))


def planes_of(frame):
    p = Params()
    return find_planes(backproject(frame.depth, frame.K, frame.rgb, p.cloud), p.planes).planes


def assert_same_planes(frame, reference):
    """The pipeline finds the same planes: normals within 0.5 deg, distances within 5 mm."""
    ours, theirs = planes_of(frame), planes_of(reference)
    assert len(theirs) >= 2 and len(ours) == len(theirs)
    for p in theirs:
        # Board and wall can be parallel: pair by normal and distance together.
        angle = [np.degrees(np.arccos(np.clip(float(p.normal @ q.normal), -1, 1))) for q in ours]
        gap = [abs(q.offset - p.offset) for q in ours]
        k = int(np.argmin(np.asarray(angle) + 100 * np.asarray(gap)))
        assert angle[k] < 0.5 and gap[k] < 0.005, (p.normal, p.offset, ours[k].normal, ours[k].offset)


def assert_matches_folder(source, folder, color_exact=True):
    assert len(source) == len(folder)
    assert (source.intrinsics.width, source.intrinsics.height) == (folder.intrinsics.width, folder.intrinsics.height)
    assert np.allclose(source.intrinsics.K, folder.intrinsics.K)
    for i in range(len(folder)):
        ours, ref = source[i], folder[i]
        assert np.array_equal(ours.depth, ref.depth)  # both millimetre-quantised, registered already
        if color_exact:
            assert np.array_equal(ours.rgb, ref.rgb)
        else:  # jpeg
            assert np.abs(ours.rgb.astype(int) - ref.rgb).mean() < 3
    for i in (0, len(folder) - 1):
        assert_same_planes(source[i], folder[i])


def test_ros1_bag_reads_like_the_folder_layout(frames, folder, tmp_path):
    path = bags.write_rgbd_bag(tmp_path / "rec.bag", "ros1", frames, K, depth_offsets_ns=DEPTH_OFFSETS_NS)
    source = open_source(path)
    assert source.kind == "ros1 bag" and source.color_topic == bags.COLOR and source.depth_topic == bags.DEPTH
    assert_matches_folder(source, folder)
    # Random access in any order gives the same frame as in order.
    assert np.array_equal(source[2].depth, source[-2].depth) and source[3].stem == source.stems[3]
    assert source.stems[1] == "1700000000.033333333"


def test_ros2_sqlite3_bag_with_bgr8_colour_and_32fc1_depth(frames, folder, tmp_path):
    path = bags.write_rgbd_bag(tmp_path / "rec_sqlite", "sqlite3", frames, K, color_encoding="bgr8",
                               depth_encoding="32FC1", depth_offsets_ns=DEPTH_OFFSETS_NS)
    source = open_source(path)
    assert source.kind == "ros2 bag"
    # 32FC1 carries metres unquantised; the folder holds millimetres.
    assert len(source) == len(folder) and np.allclose(source.intrinsics.K, folder.intrinsics.K)
    for i in range(len(folder)):
        assert np.array_equal(source[i].rgb, folder[i].rgb)
        assert np.abs(source[i].depth - folder[i].depth).max() <= 0.0005 + 1e-6
    assert_same_planes(source[1], folder[1])


def test_ros2_mcap_bag_with_compressed_colour(frames, folder, tmp_path):
    path = bags.write_rgbd_bag(tmp_path / "rec_mcap", "mcap", frames, K, compressed="jpeg",
                               depth_offsets_ns=DEPTH_OFFSETS_NS)
    source = open_source(path)
    assert source.bag.msgtype(source.color_topic) == "sensor_msgs/msg/CompressedImage"
    assert_matches_folder(source, folder, color_exact=False)


@pytest.mark.parametrize("encoding", ["rgba8", "bgra8", "mono8"])
def test_colour_encodings(frames, tmp_path, encoding):
    source = open_source(bags.write_rgbd_bag(tmp_path / "rec.bag", "ros1", frames[:1], K, color_encoding=encoding))
    rgb = frames[0][0]
    expect = cv2.cvtColor(cv2.cvtColor(rgb, cv2.COLOR_RGB2GRAY), cv2.COLOR_GRAY2RGB) if encoding == "mono8" else rgb
    assert np.array_equal(source[0].rgb, expect)


def test_png_colour_and_compressed_depth(frames, folder, tmp_path):
    path = bags.write_rgbd_bag(tmp_path / "rec.bag", "ros1", frames, K, compressed="png", depth_encoding="compressedDepth")
    assert_matches_folder(open_source(path), folder)


def test_topic_overrides_and_ambiguity(frames, tmp_path):
    msgs = bags.rgbd_messages(frames[:2], K, False)
    # A second colour camera: the choice is ambiguous until the user names one.
    msgs += [("/cam2/color/image_raw", *m[1:]) for m in msgs if m[0] == bags.COLOR]
    path = bags.write_bag(tmp_path / "two.bag", "ros1", msgs)
    with pytest.raises(DatasetError) as err:
        open_source(path)
    assert str(path) in str(err.value) and bags.COLOR in str(err.value) and "/cam2/color/image_raw" in str(err.value)
    assert "--color-topic" in str(err.value)
    source = open_source(path, color_topic="/cam2/color/image_raw")
    assert source.color_topic == "/cam2/color/image_raw" and len(source) == 2
    with pytest.raises(DatasetError, match="--depth-topic /nope is not an image topic"):
        open_source(path, color_topic=bags.COLOR, depth_topic="/nope")


def test_raw_colour_beats_its_compressed_twin(frames, tmp_path):
    msgs = bags.rgbd_messages(frames[:2], K, False)
    ts = bags.typestore(False)
    msgs += [(bags.COLOR + "/compressed", "sensor_msgs/msg/CompressedImage", m[2], bags.compressed_image(ts, m[2], frames[0][0]))
             for m in msgs if m[0] == bags.COLOR]
    source = open_source(bags.write_bag(tmp_path / "twins.bag", "ros1", msgs))
    assert source.color_topic == bags.COLOR


def test_distorted_camera_info_is_undistorted_and_said(frames, tmp_path, capsys):
    D = (0.08, -0.05, 0.001, -0.0005, 0.0)
    path = bags.write_rgbd_bag(tmp_path / "dist.bag", "ros1", frames[:2], K, D=D)
    source = open_source(path)
    und = Undistorter(CameraModel(*SIZE, K, np.asarray(D), "plumb_bob"))
    assert np.array_equal(source[0].rgb, und.color(frames[0][0]))
    depth_mm = np.round(frames[0][1] * 1000).astype(np.uint16).astype(np.float32) / np.float32(1000)
    assert np.array_equal(source[0].depth, und.depth(depth_mm))
    assert not np.array_equal(source[0].rgb, frames[0][0])
    assert cli_main(["info", str(path)]) == 0
    assert "plumb_bob D=[0.08, -0.05" in capsys.readouterr().out


# ------------------------------------------------------------------------- RealSense bag
def unaligned_recording(tmp_path):
    """A RealSense-layout bag written here whose depth camera differs from colour in size, intrinsics and pose."""
    frames = bags.rs_frames()
    T_color_depth = np.linalg.inv(bags.rs_depth_from_color())
    path = bags.write_realsense_bag(tmp_path / "d435.bag", [f[0] for f in frames], [f[1] for f in frames], bags.RS_K_COLOR,
                                    bags.RS_K_DEPTH, T_color_depth, depth_offsets_ns=DEPTH_OFFSETS_NS)
    return path, frames


def within_one_pixel(registered, exact, mask, slack=0.0011):
    """Share of ``mask`` pixels whose registered depth lies within the exact depths of their 3x3
    neighbourhood (plus the millimetre quantisation): registration within 1 px."""
    lo = cv2.erode(exact, np.ones((3, 3), np.uint8))
    hi = cv2.dilate(exact, np.ones((3, 3), np.uint8))
    ok = (registered >= lo - slack) & (registered <= hi + slack)
    return float(ok[mask].mean())


def assert_registered(source, frames, tmp_path):
    """Colour as recorded, depth within 1 px of the exact colour-camera render on the board, and
    the planes of the exact render."""
    assert isinstance(source, RealSenseBagSource) and len(source) == len(frames)
    assert np.allclose(source.intrinsics.K, bags.RS_K_COLOR) and np.allclose(source.depth_camera.K, bags.RS_K_DEPTH, atol=1e-4)
    assert np.allclose(source.T_color_depth, np.linalg.inv(bags.rs_depth_from_color()), atol=1e-5)
    folder = Dataset(scenes.write_dataset(tmp_path / "exact", [(f[0], f[2]) for f in frames], bags.RS_K_COLOR))
    for i, (rgb, _, exact, label) in enumerate(frames):
        f = source[i]
        assert np.abs(f.rgb.astype(int) - rgb).max() <= 1
        board = cv2.erode((label == 0).astype(np.uint8), np.ones((5, 5), np.uint8)) > 0
        assert board.sum() > 1000 and (f.depth[board] > 0).all()
        assert within_one_pixel(f.depth, exact, board) > 0.99
        assert_same_planes(f, folder[i])


def test_realsense_bag_registers_unaligned_depth(tmp_path):
    path, frames = unaligned_recording(tmp_path)
    assert_registered(open_source(path), frames, tmp_path)


@pytest.mark.parametrize("name", ["librealsense-2.56.bag", "librealsense-2.59.db3"])
def test_genuine_librealsense_recordings(name, tmp_path):
    """Recordings librealsense itself wrote (ROS 1 up to 2.56, ROS 2 sqlite3 from 2.57): the same
    registration, so the layout and the extrinsic's direction are librealsense's, not a guess."""
    path = Path(__file__).parent / "data" / "realsense" / name
    assert_registered(open_source(path), bags.rs_frames(), tmp_path)


def test_registration_of_an_identity_extrinsic_is_the_input():
    depth = np.full((48, 64), 1.25, np.float32)
    depth[10:20, 30:40] = 0.8
    Kd = scenes.intrinsics(64, 48, f=60.0)
    out = register_depth(depth, Kd, Kd, np.eye(4), (64, 48))
    assert np.array_equal(out, depth)


def test_realsense_bag_file_version_3_depth_units(tmp_path):
    K_d = K.copy()
    rgb, d, _ = scenes.render(bags.board_scene(0), K, SIZE)
    path = bags.write_realsense_bag(tmp_path / "v3.bag", [rgb], [d], K, K_d, np.eye(4), depth_unit=0.0001, file_version=3)
    source = open_source(path)
    assert source.depth_unit == pytest.approx(0.0001)
    ok = d > 0
    assert np.abs(source[0].depth - d)[ok].max() < 0.0002


# ------------------------------------------------------------------------------------ TUM
def test_tum_sequence_with_offset_stamps(frames, folder, tmp_path):
    offsets = [o / 1e9 for o in DEPTH_OFFSETS_NS]
    root = bags.write_tum(tmp_path / "rgbd_dataset_synthetic", frames, depth_offsets_s=offsets, K=K)
    source = open_source(root)
    assert isinstance(source, TumSource) and source.association.dropped == 0
    assert len(source) == len(folder) and np.allclose(source.intrinsics.K, K)
    for i in range(len(folder)):
        assert np.array_equal(source[i].rgb, folder[i].rgb)
        assert np.abs(source[i].depth - folder[i].depth).max() <= 0.0006  # 1/5000 m vs 1/1000 m steps
    assert_same_planes(source[0], folder[0])
    assert_same_planes(source[3], folder[3])


def test_tum_presets_and_intrinsics_file(frames, tmp_path):
    root = bags.write_tum(tmp_path / "rgbd_dataset_freiburg3_walking", frames[:1])
    fr3 = open_source(root)
    assert fr3.intrinsics_from.startswith("preset fr3") and fr3.intrinsics.K[0, 0] == TUM_PRESETS["fr3"][0][0]
    assert not fr3.camera.distorted
    fr1 = open_source(root, intrinsics="fr1")
    assert fr1.camera.distorted and "undistorted" in "\n".join(fr1.describe())
    write_intrinsics(tmp_path / "cam.json", *SIZE, K, 5000.0)
    assert np.allclose(open_source(root, intrinsics=str(tmp_path / "cam.json")).intrinsics.K, K)
    plain = bags.write_tum(tmp_path / "plain", frames[:1])
    with pytest.raises(DatasetError, match="--intrinsics"):
        open_source(plain)


# --------------------------------------------------------------------- timestamp pairing
def test_association_is_one_to_one_nearest_within_tolerance():
    color = np.array([0.0, 0.033, 0.066, 0.100, 0.133])
    depth = np.array([0.004, 0.031, 0.090, 0.099, 0.5])
    a = associate(color, depth, 0.02)
    assert a.color.tolist() == [0, 1, 3] and a.depth.tolist() == [0, 1, 3]  # 0.066 -> 0.090 is 24 ms
    assert a.dropped == 2
    # 0.090 is taken by nobody closer than 0.066 once the tolerance allows it.
    b = associate(color, depth, 0.03)
    assert b.color.tolist() == [0, 1, 2, 3] and b.depth.tolist() == [0, 1, 2, 3]


def test_info_reports_frames_the_tolerance_dropped(frames, tmp_path, capsys):
    offsets = (5_000_000, 25_000_000, 0, 12_000_000)  # one depth 25 ms late: its colour frame goes
    path = bags.write_rgbd_bag(tmp_path / "late.bag", "ros1", frames, K, depth_offsets_ns=offsets)
    assert len(open_source(path)) == 3
    assert cli_main(["info", str(path)]) == 0
    out = capsys.readouterr().out
    assert "3 of 4 colour frames paired" in out and "(1 dropped;" in out
    assert len(open_source(path, tolerance_s=0.04)) == 4


# ------------------------------------------------------------------------------ bad input
def info_error(capsys, *argv) -> str:
    assert cli_main(["info", *map(str, argv)]) == USER_ERROR_EXIT
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "Traceback" not in err
    return err


def test_bag_without_an_image_topic(tmp_path, capsys):
    ts = bags.typestore(False)
    path = bags.write_bag(tmp_path / "info_only.bag", "ros1",
                          [(bags.INFO, "sensor_msgs/msg/CameraInfo", 1, bags.camera_info(ts, 1, K, SIZE))])
    err = info_error(capsys, path)
    assert str(path) in err and "no image topic" in err and bags.INFO in err


def test_unsupported_depth_encoding(frames, tmp_path, capsys):
    path = bags.write_rgbd_bag(tmp_path / "f64.bag", "ros1", frames[:1], K, depth_encoding="64FC1")
    err = info_error(capsys, path)
    assert str(path) in err and "depth encoding '64FC1' is not supported" in err


def test_camera_info_missing(frames, tmp_path, capsys):
    path = bags.write_rgbd_bag(tmp_path / "noinfo.bag", "ros1", frames[:1], K, with_info=False)
    err = info_error(capsys, path)
    assert str(path) in err and "no sensor_msgs/CameraInfo" in err and "--intrinsics" in err
    write_intrinsics(tmp_path / "cam.json", *SIZE, K)
    assert len(open_source(path, intrinsics=str(tmp_path / "cam.json"))) == 1


def test_colour_and_depth_never_within_tolerance(frames, tmp_path, capsys):
    path = bags.write_rgbd_bag(tmp_path / "apart.bag", "ros1", frames[:1], K, depth_offsets_ns=(25_000_000,))
    err = info_error(capsys, path)
    assert str(path) in err and "never come within 20 ms" in err and "closest 25.0 ms" in err


def test_truncated_bags(frames, tmp_path, capsys):
    for storage, name in (("ros1", "cut.bag"), ("mcap", "cut_mcap")):
        path = bags.write_rgbd_bag(tmp_path / name, storage, frames, K)
        data = next(path.glob("*.mcap")) if path.is_dir() else path
        data.write_bytes(data.read_bytes()[: data.stat().st_size // 2])
        err = info_error(capsys, path)
        assert str(path) in err and "reindex" in err


def test_realsense_bag_without_depth_stream(tmp_path, capsys):
    rgb, d, _ = scenes.render(bags.board_scene(0), K, SIZE)
    path = bags.write_realsense_bag(tmp_path / "rs.bag", [rgb], [d], K, K, np.eye(4))
    # Drop the depth stream by rewriting the bag without it.
    from rosbags.rosbag1 import Reader

    with Reader(path) as r:
        ts = bags.typestore(False)
        msgs = [(c.topic, c.msgtype, t, ts.deserialize_ros1(raw, c.msgtype)) for c, t, raw in r.messages()
                if "Depth_0/image" not in c.topic]
    bad = bags.write_bag(tmp_path / "nodepth.bag", "ros1", msgs)
    err = info_error(capsys, bad)
    assert str(bad) in err and "without a Depth stream" in err


# ---------------------------------------------------------------------------- ground truth
def test_bag_sidecar_annotations_name_colour_stamps(frames, tmp_path, capsys):
    path = bags.write_rgbd_bag(tmp_path / "gt.bag", "ros1", frames[:2], K)
    stem = open_source(path).stems[1]
    coco = {"images": [{"id": 7, "file_name": f"{stem}.png", "width": SIZE[0], "height": SIZE[1], "angle_deg": 45}],
            "annotations": [{"id": 1, "image_id": 7, "category_id": 2, "bbox": [10, 20, 30, 40], "area": 1200, "iscrowd": 0}]}
    (tmp_path / "gt.annotations.json").write_text(json.dumps(coco), encoding="utf-8")
    source = open_source(path)
    assert source.image_id(1) == 7 and source.image_id(0) is None and source.image_meta(1) == {"angle_deg": 45}
    assert np.allclose(source[1].gt_boxes, [[10, 20, 40, 60]]) and source[1].gt_classes.tolist() == [2]
    assert cli_main(["info", str(path)]) == 0
    assert "1 boxes on 1 of 1 images" in capsys.readouterr().out
    coco["images"][0]["file_name"] = "1.5.png"
    (tmp_path / "gt.annotations.json").write_text(json.dumps(coco), encoding="utf-8")
    err = info_error(capsys, path)
    assert "gt.annotations.json" in err and "'1.5.png'" in err


# ------------------------------------------------------------------------------ live camera
def test_live_camera_without_pyrealsense2_is_one_line(capsys):
    try:
        import pyrealsense2  # noqa: F401
    except ImportError:
        with pytest.raises(SystemExit) as exit_:
            cli_main(["info", "--source", "realsense"])
        assert exit_.value.code == "hazviz info needs the realsense extra: pip install 'hazviz[realsense]'"
    else:
        err = info_error(capsys, "--source", "realsense")  # no camera on a test machine
        assert "no RealSense camera found" in err


def test_live_ring_buffer_keeps_the_last_frames():
    rgb, depth, _ = scenes.render(bags.board_scene(0), K, SIZE)
    grabbed = []

    def grab():
        grabbed.append(len(grabbed))
        return np.full_like(rgb, len(grabbed)), depth

    intr = Intrinsics(SIZE[0], SIZE[1], K, 1000.0)
    live = LiveSource(intr, grab, keep=3)
    assert len(live) == 1
    for i in range(5):
        assert live[i].rgb[0, 0, 0] == i + 1  # the next index captures
    assert len(grabbed) == 5 and len(live) == 6
    assert live[3].rgb[0, 0, 0] == 4 and live[-2].index == 4 and len(grabbed) == 5  # stepping back reads the buffer
    with pytest.raises(IndexError, match="keeps the last 3 frames"):
        live[1]
    assert live.stems == ["000002", "000003", "000004"]


# ------------------------------------------------------------------------------ hazviz import
def test_import_writes_the_folder_layout_and_refuses_a_non_empty_out(frames, folder, tmp_path, capsys):
    path = bags.write_rgbd_bag(tmp_path / "rec.bag", "ros1", frames, K, depth_offsets_ns=DEPTH_OFFSETS_NS)
    stems = open_source(path).stems
    coco = {"images": [{"id": 3, "file_name": f"{stems[2]}.png", "width": SIZE[0], "height": SIZE[1], "angle_deg": 15}],
            "annotations": [{"id": 1, "image_id": 3, "category_id": 5, "bbox": [1, 2, 3, 4], "area": 12, "iscrowd": 0}]}
    (tmp_path / "rec.annotations.json").write_text(json.dumps(coco), encoding="utf-8")
    out = tmp_path / "imported"
    assert cli_main(["import", str(path), str(out), "--quiet"]) == 0
    assert "4 frames" in capsys.readouterr().out
    ds = Dataset(out)
    assert len(ds) == len(folder) and np.allclose(ds.intrinsics.K, K)
    for i in range(len(folder)):
        assert np.array_equal(ds[i].rgb, folder[i].rgb) and np.array_equal(ds[i].depth, folder[i].depth)
    assert ds.image_id(2) == 3 and ds.image_meta(2) == {"angle_deg": 15} and ds[2].gt_classes.tolist() == [5]
    assert (out / "source_frames.csv").read_text().splitlines()[3] == f"000002,{stems[2]}"
    # A second import into the now non-empty folder is refused, and nothing in it changes.
    before = sorted(p.name for p in out.rglob("*"))
    assert cli_main(["import", str(path), str(out)]) == USER_ERROR_EXIT
    err = capsys.readouterr().err.strip()
    assert err.endswith(f"{out}: not empty; pass --force to replace it") and len(err.splitlines()) == 1
    assert sorted(p.name for p in out.rglob("*")) == before
    (out / "stray.txt").write_text("x")
    assert cli_main(["import", str(path), str(out), "--force", "--quiet"]) == 0
    assert not (out / "stray.txt").exists() and len(Dataset(out)) == 4
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".imported")]  # no temporary folder left


def test_import_of_a_bad_source_leaves_out_untouched(tmp_path, capsys):
    out = tmp_path / "out"
    assert cli_main(["import", str(tmp_path / "missing.bag"), str(out)]) == USER_ERROR_EXIT
    assert "missing.bag: no such file" in capsys.readouterr().err and not out.exists()


# ------------------------------------------------------------------- commands on a bag source
def test_eval_on_a_bag_equals_eval_on_its_import(frames, tmp_path, constant_model, capsys):
    """Spawned eval workers reopen the bag (with its options); the scores match the imported folder's."""
    model = constant_model(tmp_path / "constant.onnx", np.array([[[100, 100, 180, 180, 0.8, 0]]], np.float32),
                           input_shape=(1, 3, 320, 320), names={0: "explosive"}, extra_meta={"layout": "xyxy_score_class"})
    path = bags.write_rgbd_bag(tmp_path / "gt.bag", "ros1", frames[:3], K, depth_offsets_ns=DEPTH_OFFSETS_NS)
    stems = open_source(path).stems
    coco = {"images": [{"id": i + 1, "file_name": f"{s}.png", "width": SIZE[0], "height": SIZE[1], "angle_deg": YAWS[i]}
                       for i, s in enumerate(stems)],
            "annotations": [{"id": i + 1, "image_id": i + 1, "category_id": 1, "bbox": [100 + 20 * i, 60, 80, 80],
                             "area": 6400, "iscrowd": 0} for i in range(3)],
            "categories": [{"id": 1, "name": "explosive", "supercategory": "hazmat"}]}
    sidecar = tmp_path / "truth.json"
    sidecar.write_text(json.dumps(coco), encoding="utf-8")
    common = ["--model", str(model), "--quiet", "--mode", "baseline"]
    assert cli_main(["eval", str(path), "--annotations", str(sidecar), "--workers", "2", "--json", str(tmp_path / "bag.json"), *common]) == 0
    assert cli_main(["import", str(path), str(tmp_path / "folder"), "--annotations", str(sidecar), "--quiet"]) == 0
    assert cli_main(["eval", str(tmp_path / "folder"), "--workers", "1", "--json", str(tmp_path / "folder.json"), *common]) == 0
    bag_report, folder_report = (json.loads((tmp_path / f"{n}.json").read_text()) for n in ("bag", "folder"))
    scores = [{m: (r["overall"], r["by"]) for m, r in rep["modes"].items()} for rep in (bag_report, folder_report)]
    assert scores[0] == scores[1] and bag_report["frames"] == 3
    ap50 = bag_report["modes"]["baseline"]["overall"]["AP50"]
    assert 0 < ap50 < 1  # the constant box matches the first frames' truth, not the last one's
    # no sidecar beside it, no --annotations: what can be measured without ground truth, not a refusal
    assert cli_main(["eval", str(path), *common]) == 0
    assert "no ground truth" in capsys.readouterr().err


def test_run_records_a_bag_source(frames, tmp_path):
    from rerun.chunk import RrdReader

    path = bags.write_rgbd_bag(tmp_path / "run.bag", "ros1", frames[:3], K)
    out = tmp_path / "run.rrd"
    assert cli_main(["run", str(path), "--frames", "1:3", "--save", str(out), "--quiet"]) == 0
    frames_logged = set()
    for chunk in RrdReader(str(out)).stream():
        if not chunk.is_static and "frame" in chunk.to_record_batch().schema.names:
            frames_logged |= set(chunk.to_record_batch().column("frame").to_pylist())
    assert frames_logged == {1, 2}


def test_export_composes_the_frames_of_a_bag_source(frames, tmp_path):
    import cv2

    path = bags.write_rgbd_bag(tmp_path / "slides.bag", "ros1", frames[:3], K)
    video = tmp_path / "slides.mp4"
    assert cli_main(["export", str(path), "--frames", "0:2", "--out", str(tmp_path / "stills"), "--video", str(video),
                     "--quiet"]) == 0
    assert len(list((tmp_path / "stills").glob("*.png"))) == 2
    cap = cv2.VideoCapture(str(video))
    assert int(cap.get(cv2.CAP_PROP_FRAME_COUNT)) == 2
    cap.release()


def test_live_run_needs_a_frame_count(capsys, monkeypatch):
    import hazviz.data.sources.live as live

    rgb, depth, _ = scenes.render(bags.board_scene(0), K, SIZE)
    monkeypatch.setattr(live.LiveSource, "realsense", classmethod(
        lambda cls, keep=64: cls(Intrinsics(SIZE[0], SIZE[1], K, 1000.0), lambda: (rgb, depth), keep=keep)))
    assert cli_main(["run", "--source", "realsense", "--save", "/dev/null"]) == USER_ERROR_EXIT
    assert "--frames 0:N" in capsys.readouterr().err


def test_the_panel_steps_a_live_camera_forward_and_back_through_its_ring_buffer():
    import viser

    from hazviz.viz.app.panel import Panel
    from hazviz.viz.app.worker import AppWorker

    renders = [scenes.render(bags.board_scene(yaw), K, SIZE)[:2] for yaw in (-20, 0, 20, 30)]
    captured = []

    def grab():
        captured.append(len(captured))
        return renders[(len(captured) - 1) % len(renders)]

    live = LiveSource(Intrinsics(SIZE[0], SIZE[1], K, 1000.0), grab, keep=8)
    server = viser.ViserServer(host="127.0.0.1", port=0, verbose=False)
    try:
        worker = AppWorker(live)
        panel = Panel(server, worker, scene=False)
        worker.process_pending()
        for _ in range(3):  # "next frame" captures a new one each time
            panel._set_frame_control(worker.frame + 1)
            worker.process_pending()
        assert worker.status.shown.frame == 3 and len(captured) == 4 and panel.frame_slider.max >= 3
        panel._set_frame_control(worker.frame - 1)  # "prev frame" reads the ring buffer
        worker.process_pending()
        assert worker.status.shown.frame == 2 and len(captured) == 4
        assert np.array_equal(worker.status.result.frame.depth, renders[2][1])
    finally:
        server.stop()


def test_a_flag_that_does_not_apply_is_an_error_not_ignored(frames, folder, tmp_path, capsys):
    tum = bags.write_tum(tmp_path / "tum", frames[:1], K=K)
    err = info_error(capsys, tum, "--color-topic", "/camera/color/image_raw")
    assert str(tum) in err and "--color-topic does not apply to a TUM sequence" in err
    err = info_error(capsys, folder.root, "--tolerance-ms", "5")
    assert "--tolerance-ms does not apply to a dataset folder" in err
    # through the API: an option that does not apply and one that does not exist are both ParamErrors
    with pytest.raises(ParamError, match="--tolerance-ms does not apply to a dataset folder"):
        open_source(folder.root, tolerance_s=0.005)
    with pytest.raises(ParamError, match=r"unknown source options \['colour_topic'\]"):
        open_source(folder.root, colour_topic="/camera/color/image_raw")
    # --annotations does apply to a folder: ground truth from elsewhere.
    coco = {"images": [{"id": 9, "file_name": "color/000001.png", "width": SIZE[0], "height": SIZE[1]}], "annotations": []}
    (tmp_path / "elsewhere.json").write_text(json.dumps(coco), encoding="utf-8")
    ds = open_source(folder.root, annotations=str(tmp_path / "elsewhere.json"))
    assert ds.image_id(1) == 9 and ds.image_id(0) is None


@pytest.mark.parametrize("storage", ["ros1", "sqlite3", "mcap"])
def test_bags_pair_by_header_stamps_not_by_record_time(frames, folder, tmp_path, storage):
    """Colour recorded 30 ms after its stamp: by record time it would pair with the next depth frame."""
    path = bags.write_rgbd_bag(tmp_path / ("rec.bag" if storage == "ros1" else "rec"), storage, frames, K,
                               depth_offsets_ns=(5_000_000,), color_latency_ns=30_000_000)
    source = open_source(path)
    assert source.pairing_basis == "header stamps"
    assert source.association.color.tolist() == source.association.depth.tolist() == [0, 1, 2, 3]
    assert source.stems[1] == "1700000000.033333333"  # the colour header stamp
    assert np.array_equal(source[2].depth, folder[2].depth)
    assert "pairing     by header stamps" in "\n".join(source.describe())


def test_realsense_inverse_brown_conrady_colour_is_undistorted(tmp_path):
    """librealsense's Inverse Brown Conrady holds the formula that undistorts a seen pixel; a
    colour image distorted that way comes back to the ideal render."""
    from hazviz.data.sources.camera import _brown_conrady

    D = np.array([0.3, -0.1, 0.002, -0.001, 0.0])  # up to 18 px at the corners
    (rgb, depth, exact, _), = bags.rs_frames([15.0])
    Kc, (W, H) = bags.RS_K_COLOR, bags.RS_SIZE
    u, v = np.meshgrid(np.arange(W, dtype=np.float64), np.arange(H, dtype=np.float64))
    xu, yu = _brown_conrady((u - Kc[0, 2]) / Kc[0, 0], (v - Kc[1, 2]) / Kc[1, 1], D, modified=False)
    seen = cv2.remap(rgb, (xu * Kc[0, 0] + Kc[0, 2]).astype(np.float32), (yu * Kc[1, 1] + Kc[1, 2]).astype(np.float32),
                     cv2.INTER_LINEAR)
    path = bags.write_realsense_bag(tmp_path / "dist.bag", [seen], [depth], Kc, bags.RS_K_DEPTH,
                                    np.linalg.inv(bags.rs_depth_from_color()), color_D=tuple(D))
    source = open_source(path)
    assert "Inverse Brown Conrady D=[0.3" in "\n".join(source.describe())
    # Compared blurred: two bilinear resamplings of the fine texture differ pixel by pixel anyway.
    inner = (slice(30, H - 30), slice(30, W - 30))

    def off(image):
        blur = [cv2.GaussianBlur(a.astype(np.float32), (0, 0), 2.0)[inner] for a in (image, rgb)]
        return float(np.abs(blur[0] - blur[1]).mean())

    assert off(seen) > 4 and off(source[0].rgb) < off(seen) / 5, (off(seen), off(source[0].rgb))

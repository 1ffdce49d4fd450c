"""The synthetic RGB-D generator: artwork, geometry, ground truth, depth model, determinism, YOLO crops."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest
import resvg_py

from hazviz.data.frame import CATEGORIES
from hazviz.data.sources.folder import Dataset
from hazviz.synth.depth import DepthModel, sensor_depth
from hazviz.synth.placards import PICTOGRAM_DIR, fix_svg, placard_rgba, rasterize_svg
from hazviz.synth.protocols import PAPER_ANGLES, FrameSpec, build_scene, frame_seed, frame_specs, ground_truth
from hazviz.synth.render import render
from hazviz.synth.scene import Camera, sign_tips_image
from hazviz.synth.writer import coco_categories, write_dataset
from hazviz.synth.yolo import CROP, crop_jobs, crop_scene, data_yaml, photo_backdrop, write_crop

FORMAT_TABLE = {  # docs/dataset-format.md, copied by hand so a change to either side fails here
    1: ("explosive", "division11.svg"), 2: ("flammable", "class3.svg"), 3: ("non-flammable-gas", "division22.svg"),
    4: ("inhalation-hazard", "division23.svg"), 5: ("flammable-solid", "division41.svg"),
    6: ("spontaneously-combustible", "division42.svg"), 7: ("dangerous-when-wet", "division43.svg"),
    8: ("oxidizer", "division51.svg"), 9: ("organic-peroxide", "division52.svg"), 10: ("poison", "division61.svg"),
    11: ("infectious-substance", "class62.svg"), 12: ("radioactive", "class7a.svg"), 13: ("corrosive", "class8.svg"),
}


def spec(angle: int, layout: str = "all13", distance: float = 1.25, background: str = "plywood", cid: int = 0,
         seed: int = 7) -> FrameSpec:
    return FrameSpec(0, frame_seed(seed, angle + 100), "paper", angle, distance, background, layout, cid)


def half_res(scene):
    """The same scene seen by a half-resolution camera (same field of view): faster to render."""
    K = scene.camera.K.copy()
    K[:2] *= 0.5
    K[:2, 2] -= 0.25  # pixel centres at integers at both resolutions
    return dataclasses.replace(scene, camera=Camera(640, 360, K))


# ---------------------------------------------------------------------------------------- artwork
def test_pt_sizes_are_stripped_so_resvg_accepts_them():
    raw = (PICTOGRAM_DIR / "ghs01.svg").read_text(encoding="utf-8")
    assert 'pt"' in raw
    with pytest.raises(ValueError):
        resvg_py.svg_to_bytes(svg_string=raw, width=64)
    fixed = fix_svg(raw)
    assert 'width="579"' in fixed and 'height="579"' in fixed
    img = rasterize_svg(fixed, 64)
    assert img.shape == (64, 64, 4) and img[..., 3].max() == 255
    assert fix_svg(fixed) == fixed


@pytest.mark.parametrize("cid", [2, 7])  # class3.svg "3", division43.svg "4"
def test_class_digits_render_in_a_sans_face(cid):
    with_text = placard_rgba(cid, 256).astype(np.int32)
    without = placard_rgba(cid, 256, with_text=False).astype(np.int32)
    changed = np.abs(with_text[..., :3] - without[..., :3]).max(axis=-1) > 60
    ys, xs = np.nonzero(changed)
    assert changed.sum() > 150, "the digit did not render"
    # the digit sits in the bottom corner of the diamond, centred horizontally
    assert ys.min() > 0.7 * 256 and abs(xs.mean() - 128) < 12
    # and it is dark ink on the coloured field
    assert with_text[changed][:, :3].mean() < 80
    svg = fix_svg((PICTOGRAM_DIR / CATEGORIES[cid][1]).read_text(encoding="utf-8"))
    assert "font-family:'Liberation Sans'" in svg


def test_categories_match_the_format_table():
    assert {cid: v for cid, v in CATEGORIES.items()} == FORMAT_TABLE
    cats = coco_categories()
    assert [(c["id"], c["name"], c["supercategory"]) for c in cats] == [(i, FORMAT_TABLE[i][0], "hazmat") for i in range(1, 14)]
    yaml = data_yaml(Path("/tmp/x"))
    names = [line.strip().split(": ", 1) for line in yaml.splitlines() if line.startswith("  ")]
    assert names == [[str(i - 1), FORMAT_TABLE[i][0]] for i in range(1, 14)]
    for cid in FORMAT_TABLE:  # every artwork renders as a full diamond (tips at the canvas edges)
        a = placard_rgba(cid, 128)[..., 3]
        assert a[64, 0] > 0 or a[64, 1] > 0
        assert a[0, 0] == 0 and a[127, 127] == 0


# -------------------------------------------------------------------------------- geometry / GT
@pytest.mark.parametrize("angle,layout", [(0, "all13"), (-60, "all13"), (45, "single-bottom_left"), (75, "all13")])
def test_gt_boxes_contain_their_sign_pixels_and_are_tight(angle, layout):
    s = spec(angle, layout, cid=4)
    rng = np.random.default_rng(s.seed)
    scene = half_res(build_scene(s, rng, floor_wall_share=1.0))
    r = render(scene, rng, with_labels=True)
    anns = {a["category_id"]: a for a in ground_truth(scene)}
    assert len(anns) == len(scene.signs)
    for k, sign in enumerate(scene.signs):
        ys, xs = np.nonzero(r.labels == k + 1)
        assert len(xs) > 20
        x, y, w, h = anns[sign.category_id]["bbox"]
        # contains every pixel of the sign (pixel centres; 1 px for anti-aliased edges)
        assert xs.min() >= x - 1 and xs.max() <= x + w + 1 and ys.min() >= y - 1 and ys.max() <= y + h + 1
        # tight: within 2 px of the pixels' extent (at 75 degrees the top and bottom tips are needles
        # narrower than a pixel for several rows, so no pixel centre falls in them), and equal to the
        # projected tips' bbox
        tol = 2 if abs(angle) <= 60 else 5
        assert abs(xs.min() - x) <= 2 and abs(xs.max() - (x + w)) <= 2
        assert abs(ys.min() - y) <= tol and abs(ys.max() - (y + h)) <= tol
        tips = sign_tips_image(scene, sign)
        assert np.allclose([x, y, x + w, y + h], [*tips.min(0), *tips.max(0)], atol=0.02)
        seg = np.asarray(anns[sign.category_id]["segmentation"][0]).reshape(4, 2)
        assert np.argmin(seg[:, 1]) == 0  # clockwise from the top
        e1, e2 = seg[1] - seg[0], seg[2] - seg[1]
        assert e1[0] * e2[1] - e1[1] * e2[0] > 0  # clockwise in image coordinates (y down)


def test_a_sign_mostly_outside_the_image_is_dropped():
    s = spec(0, "single-top_left", cid=3)
    rng = np.random.default_rng(s.seed)
    scene = build_scene(s, rng)
    tips = sign_tips_image(scene, scene.signs[0])
    cx = tips[:, 0].mean()
    K = scene.camera.K.copy()
    for shift, kept in ((cx - 0.30 * np.ptp(tips[:, 0]), True), (cx + 0.30 * np.ptp(tips[:, 0]), False)):
        K2 = K.copy()
        K2[0, 2] -= shift  # moves the sign centre to x = cx - shift
        moved = dataclasses.replace(scene, camera=Camera(scene.camera.width, scene.camera.height, K2))
        anns = ground_truth(moved)
        assert (len(anns) == 1) == kept
        if kept:
            assert anns[0]["bbox"][0] == 0.0  # clipped to the image


# ------------------------------------------------------------------------------------------- depth
@pytest.mark.parametrize("angle", [0, 45])
def test_depth_agrees_with_the_plane_within_the_noise_model(angle):
    s = spec(angle, "all13", distance=1.5)
    rng = np.random.default_rng(s.seed)
    scene = half_res(build_scene(s, rng, floor_wall_share=0.0))
    r = render(scene, rng)
    model = DepthModel()
    d = sensor_depth(r, float(scene.camera.K[0, 0]), rng, model)
    interior = (r.board_alpha == 1.0) & (d > 0)
    assert interior.sum() > 0.7 * (r.board_alpha == 1.0).sum()  # dropouts stay moderate below 60 degrees
    z = r.z[interior]
    err = d[interior] / model.depth_scale - z
    scaled = err / z**2  # the axial noise grows with z^2
    assert abs(np.median(err)) < 0.002
    lo, hi = model.sigma_at_1m
    assert 0.7 * lo < scaled.std() < 1.3 * hi
    assert 0.005 < (err.std() / np.mean(z**2) * 1.5**2) < 0.011  # 5-10 mm at 1.5 m
    assert np.all(np.abs(err) < 6 * hi * z**2 + 0.001)
    # and the measured points lie on the rendered plane: fit it and compare with the true one
    ys, xs = np.nonzero(interior)
    K = scene.camera.K
    zm = d[interior] / model.depth_scale
    P = np.column_stack([(xs - K[0, 2]) / K[0, 0] * zm, (ys - K[1, 2]) / K[1, 1] * zm, zm])
    c = P.mean(0)
    n = np.linalg.svd(P - c, full_matrices=False)[2][-1]
    n_true = scene.board.normal
    assert np.degrees(np.arccos(min(abs(n @ n_true), 1.0))) < 1.0
    assert abs(n_true @ c - scene.board.offset) < 0.003


def test_depth_model_grazing_dropouts_range_and_quantisation():
    rates = {}
    for angle in (0, 75):
        s = spec(angle, "all13", distance=1.25)
        rng = np.random.default_rng(s.seed)
        scene = half_res(build_scene(s, rng, floor_wall_share=0.0))
        r = render(scene, rng)
        d = sensor_depth(r, float(scene.camera.K[0, 0]), rng)
        board = r.board_alpha == 1.0
        rates[angle] = 1 - (d[board] > 0).mean()
        assert d.dtype == np.uint16 and d.max() <= 6000
        assert np.all(d[~np.isfinite(r.z) & (r.board_alpha == 0)] == 0)  # nothing measured where nothing is in range
    assert rates[75] > rates[0] + 0.1


def test_flying_pixels_lie_between_board_and_background():
    s = spec(30, "all13", distance=1.25)
    rng = np.random.default_rng(s.seed)
    scene = half_res(build_scene(s, rng, floor_wall_share=1.0))
    r = render(scene, rng)
    d = sensor_depth(r, float(scene.camera.K[0, 0]), rng).astype(np.float64) / 1000
    edge = (r.board_alpha > 0.2) & (r.board_alpha < 0.8) & np.isfinite(r.z_behind) & (d > 0)
    assert edge.sum() > 20
    gap = r.z_behind[edge] - r.z_board[edge]
    between = (d[edge] > r.z_board[edge] + 0.1 * gap) & (d[edge] < r.z_behind[edge] - 0.1 * gap)
    assert between.mean() > 0.3


# ---------------------------------------------------------------------------------- determinism
def test_same_seed_gives_identical_bytes_whatever_the_workers(tmp_path):
    specs = frame_specs("paper", 2, seed=3)
    write_dataset(tmp_path / "a", specs, workers=1)
    write_dataset(tmp_path / "b", specs, workers=2)
    files_a = sorted(p.relative_to(tmp_path / "a") for p in (tmp_path / "a").rglob("*") if p.is_file())
    files_b = sorted(p.relative_to(tmp_path / "b") for p in (tmp_path / "b").rglob("*") if p.is_file())
    assert files_a == files_b and len(files_a) == 6
    for rel in files_a:
        assert (tmp_path / "a" / rel).read_bytes() == (tmp_path / "b" / rel).read_bytes(), rel
    other = frame_specs("paper", 2, seed=4)
    write_dataset(tmp_path / "c", other, workers=1)
    assert (tmp_path / "c/color/000000.jpg").read_bytes() != (tmp_path / "a/color/000000.jpg").read_bytes()
    ds = Dataset(tmp_path / "a")
    assert len(ds) == 2 and ds[0].depth.shape == (720, 1280)
    meta = ds.image_meta(0)
    assert isinstance(meta["angle_deg"], int) and isinstance(meta["distance_m"], float)
    assert {"background", "layout", "seed"} <= set(meta)


def test_paper_design_is_balanced():
    specs = frame_specs("paper", 360, seed=0)
    single = [s for s in specs if s.layout != "all13"]
    assert len(single) == 130 and len(specs) - len(single) == 230
    cells = {(s.angle_deg, s.distance_m) for s in specs[:27]}
    assert len(cells) == 27
    assert sorted({s.angle_deg for s in specs}) == sorted(PAPER_ANGLES)
    counts = np.bincount([s.category_id for s in single], minlength=14)[1:]
    assert counts.min() == 10 and counts.max() == 10
    assert {s.background for s in specs} == {"plain", "plywood"}
    assert sum(s.background == "plain" for s in specs) == 180
    for angle in PAPER_ANGLES:  # every angle is seen on both backgrounds and at every distance
        at = [s for s in specs if s.angle_deg == angle]
        assert sum(s.background == "plain" for s in at) == 20 and {s.distance_m for s in at} == {1.25, 1.5, 1.75}
    small = frame_specs("paper", 18, seed=0)
    assert sorted({s.angle_deg for s in small}) == sorted(PAPER_ANGLES)
    assert {s.layout == "all13" for s in small} == {True, False}


# ------------------------------------------------------------------------------------ YOLO crops
def test_yolo_crops_are_canonical_balanced_and_labelled(tmp_path):
    jobs = crop_jobs(tmp_path, "train", 39, seed=5)
    mains = [j.category_id for j in jobs if j.category_id]
    counts = np.bincount(mains, minlength=14)[1:]
    assert counts.max() - counts.min() <= 1
    job = next(j for j in jobs if j.category_id)
    rng = np.random.default_rng(job.seed)
    scene = crop_scene(job, rng)
    for sign in scene.signs:  # no perspective: each diamond stays a square (equal, perpendicular diagonals)
        t = sign_tips_image(scene, sign)
        d1, d2 = t[2] - t[0], t[1] - t[3]
        assert abs(np.linalg.norm(d1) / np.linalg.norm(d2) - 1) < 0.005
        assert abs(d1 @ d2) / (np.linalg.norm(d1) * np.linalg.norm(d2)) < 0.005
    (tmp_path / "images/train").mkdir(parents=True)
    (tmp_path / "labels/train").mkdir(parents=True)
    boxes = write_crop(job)
    assert job.category_id in [c for c, _ in boxes]
    lines = (tmp_path / f"labels/train/{job.index:06d}.txt").read_text().splitlines()
    assert len(lines) == len(boxes) >= 1
    for line in lines:
        cls, *xywh = line.split()
        assert 0 <= int(cls) <= 12 and all(0 <= float(v) <= 1 for v in xywh)
    main_w = max(w for c, w in boxes if c == job.category_id)
    assert 55 <= main_w <= 205
    import cv2

    img = cv2.imread(str(tmp_path / f"images/train/{job.index:06d}.jpg"))
    assert img.shape == (CROP, CROP, 3)


def test_photo_share_puts_a_real_photograph_behind_that_share_of_crops(tmp_path, capsys):
    pytest.importorskip("skimage")
    import cv2

    plain = crop_jobs(tmp_path / "plain", "train", 200, seed=5)
    mixed = crop_jobs(tmp_path / "photo", "train", 200, seed=5, photo_share=0.4)
    assert not any(j.photo for j in plain)
    assert 55 <= sum(bool(j.photo) for j in mixed) <= 105
    # the photo draw has a stream of its own: the same scenes, classes and seeds either way
    assert [dataclasses.replace(j, photo="", root=p.root) for j, p in zip(mixed, plain)] == plain
    grey = lambda img: cv2.cvtColor(img, cv2.COLOR_RGB2GRAY).astype(np.float64)  # noqa: E731
    seen_modes = set()
    for job, twin in zip(mixed, plain):
        if not job.photo or len(seen_modes) == 2:
            continue
        backdrop, onto_photo = photo_backdrop(job)
        rng = np.random.default_rng(job.seed)
        r = render(crop_scene(job, rng), rng, with_labels=True)
        replaced = (r.labels == 0) if onto_photo else (r.board_alpha == 0)
        if onto_photo in seen_modes or replaced.mean() < 0.2:
            continue
        seen_modes.add(onto_photo)
        for j in (job, twin):
            for sub in ("images/train", "labels/train"):
                (Path(j.root) / sub).mkdir(parents=True, exist_ok=True)
            write_crop(j)
        stem = f"images/train/{job.index:06d}.jpg"
        with_photo = cv2.cvtColor(cv2.imread(str(Path(job.root) / stem)), cv2.COLOR_BGR2RGB)
        without = cv2.cvtColor(cv2.imread(str(Path(twin.root) / stem)), cv2.COLOR_BGR2RGB)
        photo = grey(np.clip(backdrop * 255, 0, 255).astype(np.uint8))[replaced]
        assert np.corrcoef(grey(with_photo)[replaced], photo)[0, 1] > 0.8
        assert abs(np.corrcoef(grey(without)[replaced], photo)[0, 1]) < 0.5
        label = f"labels/train/{job.index:06d}.txt"
        assert (Path(job.root) / label).read_text() == (Path(twin.root) / label).read_text()
    assert seen_modes == {True, False}  # signs printed onto the photograph, and a board seen in front of it
    with pytest.raises(ValueError, match="photo_share"):
        crop_jobs(tmp_path, "train", 3, seed=5, photo_share=1.5)
    from hazviz.cli import main

    assert main(["synth", str(tmp_path / "x"), "--protocol", "canonical", "--photo-share", "2"]) == 1
    assert "--photo-share must be in [0, 1]" in capsys.readouterr().err
    assert main(["synth", str(tmp_path / "x"), "--protocol", "paper", "--photo-share", "0.5"]) == 1
    assert "--photo-share applies to --protocol canonical only" in capsys.readouterr().err


# ------------------------------------------------------------------------------ sample and CLI
def test_bundled_sample_covers_the_protocol_and_fits_the_budget():
    from hazviz.data.sources.folder import SAMPLE_DIR

    ds = Dataset(SAMPLE_DIR)
    assert 18 <= len(ds) <= 27
    metas = [ds.image_meta(i) for i in range(len(ds))]
    assert sorted({m["angle_deg"] for m in metas}) == sorted(PAPER_ANGLES)
    assert {m["background"] for m in metas} >= {"plain", "plywood"}
    assert {m["layout"] == "all13" for m in metas} == {True, False}
    assert any(m["floor"] for m in metas) and any(m["wall"] for m in metas)
    assert {a["category_id"] for a in ds.coco["annotations"]} == set(range(1, 14))
    assert sum(p.stat().st_size for p in SAMPLE_DIR.rglob("*") if p.is_file()) <= 15_000_000
    frame = ds[0]
    assert frame.depth.shape == (720, 1280) and frame.gt_boxes.shape[1] == 4


def test_cli_reports_bad_arguments_in_one_line(tmp_path, capsys):
    from hazviz.cli import main

    assert main(["synth", str(tmp_path / "x"), "--count", "0"]) == 1
    assert "--count must be at least 1" in capsys.readouterr().err
    with pytest.raises(SystemExit) as exit_:
        main(["synth", str(tmp_path / "x"), "--frames", "5"])
    assert exit_.value.code == 2 and "--count 5" in capsys.readouterr().err
    (tmp_path / "file").write_text("")
    assert main(["synth", str(tmp_path / "file"), "--count", "1"]) == 1
    assert "not a folder" in capsys.readouterr().err

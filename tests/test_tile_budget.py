"""The tile budget: tiles over bare wall and over-magnified tiles are skipped with their reason, and
the cap keeps the tiles of the highest expected yield, so a sign on a big wall keeps a whole tile."""

from __future__ import annotations

import cv2
import numpy as np
import scenes
from hazviz.geometry.budget import structure_map
from hazviz.geometry.tileset import SkipReason, TileSet
from hazviz.params import PRESET_DIR, Params, spec_for
from hazviz.pipeline import Pipeline

K = scenes.intrinsics(640, 360, 500.0)
SIZE = (640, 360)
SIGN = 0.15
WALL_YAW, WALL_DIST = 55.0, 2.0
SIGN_PIXELS = ((230, 110), (590, 250), (380, 310))  # where the signs are seen: far left, near right, low


def wall_axes():
    return scenes.yawed_axes(WALL_YAW)


def sign_centres_on_wall() -> np.ndarray:
    """(S, 2) plane coordinates (a, b) of the signs, from the pixels they are seen at."""
    axes, centre = wall_axes(), np.array([0.0, 0.0, WALL_DIST])
    out = []
    for u, v in SIGN_PIXELS:
        ray = np.linalg.inv(K) @ np.array([u, v, 1.0])
        X = ray * (axes[:, 2] @ centre) / (axes[:, 2] @ ray)
        out.append([(X - centre) @ axes[:, 0], (X - centre) @ axes[:, 1]])
    return np.array(out)


def wall_frame():
    signs = sign_centres_on_wall()

    def texture(a, b):
        rgb = np.full((len(a), 3), 200, np.uint8)   # bare painted wall
        for sa, sb in signs:
            inside = (np.abs(a - sa) < SIGN / 2) & (np.abs(b - sb) < SIGN / 2)
            check = ((np.floor((a - sa) / 0.03) + np.floor((b - sb) / 0.03)) % 2).astype(bool)
            rgb[inside & check] = (200, 30, 30)
            rgb[inside & ~check] = (20, 20, 20)
        return rgb

    wall = scenes.PlaneSpec(np.array([0.0, 0.0, WALL_DIST]), wall_axes(), texture=texture)
    rgb, depth, _ = scenes.render([wall], K, SIZE)
    corners = []
    for sa, sb in signs:
        pts = np.array([[sa + da, sb + db] for da, db in ((-1, -1), (1, -1), (1, 1), (-1, 1))]) * 1.0
        pts = np.array([[sa, sb]]) + (pts - [[sa, sb]]) * SIGN / 2
        X = np.array([0.0, 0.0, WALL_DIST]) + pts[:, :1] * wall_axes()[:, 0] + pts[:, 1:] * wall_axes()[:, 1]
        p = X @ K.T
        corners.append(p[:, :2] / p[:, 2:])
    return scenes.frame(rgb, depth, K, stem="bigwall"), np.array(corners)


def covered(tiles: TileSet, sign_corners: np.ndarray) -> bool:
    """Whether some tile that runs holds the whole sign (all four corners inside its footprint)."""
    for t in tiles.tiles:
        poly = t.footprint.astype(np.float32).reshape(-1, 1, 2)
        if all(cv2.pointPolygonTest(poly, (float(x), float(y)), False) > 0 for x, y in sign_corners):
            return True
    return False


PARAMS = Params().replace(tiles__tile_size=160, tiles__max_tiles=6, planes__max_planes=1)


def test_the_budget_keeps_every_sign_on_a_big_wall_where_the_plain_cap_did_not():
    frame, signs = wall_frame()
    plain = Pipeline(PARAMS.replace(tiles__max_magnification=0.0, tiles__min_structure=0.0)).run(frame)
    budget = Pipeline(PARAMS).run(frame)
    assert len(plain.views) == len(budget.views) == 1
    assert plain.tiles.requested == budget.tiles.requested > 3 * PARAMS.tiles.max_tiles  # a wall's worth of tiles
    assert len(plain.tiles) == PARAMS.tiles.max_tiles and len(budget.tiles) <= PARAMS.tiles.max_tiles  # bounded cost
    assert not all(covered(plain.tiles, c) for c in signs)   # the plain cap spends its tiles on the centre
    assert all(covered(budget.tiles, c) for c in signs)
    reasons = budget.tiles.skipped_by_reason()
    assert reasons.get(SkipReason.BLANK, 0) > 0 and set(reasons) <= set(SkipReason)
    assert len(budget.tiles) + len(budget.tiles.skipped) == budget.tiles.requested
    assert budget.tile_images.shape[0] == len(budget.tiles)  # only the tiles that run are warped
    # a blank tile's footprint sees no sign
    for t in budget.tiles.skipped:
        if t.reason is SkipReason.BLANK:
            poly = t.footprint.astype(np.float32).reshape(-1, 1, 2)
            centres = signs.mean(axis=1)
            assert all(cv2.pointPolygonTest(poly, (float(x), float(y)), False) < 0 for x, y in centres)
    assert "blank" in budget.summary()


def test_over_magnified_tiles_are_skipped_and_say_by_how_much():
    frame, _ = wall_frame()
    loose = Pipeline(PARAMS.replace(tiles__max_tiles=1000, tiles__min_structure=0.0)).run(frame)
    strict = Pipeline(PARAMS.replace(tiles__max_tiles=1000, tiles__min_structure=0.0,
                                     tiles__max_magnification=1.5)).run(frame)
    mags = [t.value for t in strict.tiles.skipped if t.reason is SkipReason.MAGNIFIED]
    assert mags and min(mags) > 1.5
    assert len(strict.tiles) < len(loose.tiles)


def test_structure_map_sees_edges_not_noise():
    rng = np.random.default_rng(0)
    flat = np.clip(128 + rng.normal(0, 6, (360, 640, 3)), 0, 255).astype(np.uint8)  # a noisy bare wall
    sign = flat.copy()
    sign[150:210, 300:360] = 20
    assert structure_map(flat).max() < spec_for("tiles.min_structure").default
    assert structure_map(sign).max() > 10.0


def test_the_paper_preset_runs_the_plain_sliding_window():
    paper = Params.load(PRESET_DIR / "paper.toml")
    assert paper.tiles.max_magnification == 0.0 and paper.tiles.min_structure == 0.0
    frame, _ = wall_frame()
    result = Pipeline(paper.replace(tiles__tile_size=160)).run(frame)
    assert result.tiles.skipped == () and len(result.tiles) == result.tiles.requested


def _union_pixels(tiles: TileSet) -> int:
    """The pixels the kept tiles cover, each view apart (overlaps counted once)."""
    total = 0
    for view in {t.view for t in tiles.tiles}:
        boxes = np.array([[*t.origin, *(np.asarray(t.origin) + t.size)] for t in tiles.tiles if t.view == view], int)
        lo = boxes[:, :2].min(axis=0)
        mask = np.zeros(tuple((boxes[:, 2:].max(axis=0) - lo)[::-1]), bool)
        for x0, y0, x1, y1 in boxes - np.tile(lo, 2):
            mask[y0:y1, x0:x1] = True
        total += int(mask.sum())
    return total


def test_the_pixel_budget_bounds_the_detectors_pixels_and_keeps_the_signs():
    frame, signs = wall_frame()
    side = PARAMS.tiles.tile_size
    free = Pipeline(PARAMS.replace(tiles__max_tiles=1000, tiles__max_pixels=0)).run(frame)
    budget = 7 * side * side // 2  # room for a tile on each of the three signs, not for the wall's other structure
    capped = Pipeline(PARAMS.replace(tiles__max_tiles=1000, tiles__max_pixels=budget)).run(frame)
    assert _union_pixels(free.tiles) > 1.5 * budget  # without it, the wall's structure asks for more
    assert _union_pixels(capped.tiles) <= budget
    assert all(covered(capped.tiles, c) for c in signs)  # the highest yield (the signs) is spent first
    over = [t for t in capped.tiles.skipped if t.reason is SkipReason.PIXELS]
    assert over and len(capped.tiles) + len(capped.tiles.skipped) == capped.tiles.requested
    assert "over the pixel budget" in capped.summary()
    # tiles mode: each tile's pixels count
    tiles_mode = Pipeline(PARAMS.replace(tiles__max_tiles=1000, tiles__max_pixels=budget, tiles__dense=False)).run(frame)
    assert len(tiles_mode.tiles) == 3

"""Scene geometry: the camera, textured planar rectangles (board, floor, wall) and the signs.

Everything is in the camera frame (OpenCV: x right, y down, z forward), in metres. A plane is a
rectangle ``origin + u * ex + v * ey`` with ``0 <= u <= width``, ``0 <= v <= height``; its texture's
row axis runs along ``ey``. A board's front face looks at the camera, so ``ex`` is the board's
"right" and ``ey`` its "down" as seen from the camera.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import cv2
import numpy as np

SIGN_SIZE_M = 0.15  # placard size tip to tip, the same for every sign of a synthetic scene
# RealSense D435 colour stream at 1280x720 (typical factory calibration).
D435_WIDTH, D435_HEIGHT = 1280, 720
D435_K = np.array([[918.4, 0.0, 641.3], [0.0, 917.9, 362.6], [0.0, 0.0, 1.0]])
POSITIONS = ("top_left", "top_right", "centre", "bottom_left", "bottom_right")


@dataclass(frozen=True)
class Camera:
    width: int
    height: int
    K: np.ndarray  # (3, 3) float64


def d435() -> Camera:
    return Camera(D435_WIDTH, D435_HEIGHT, D435_K.copy())


def rotation(yaw_deg: float = 0.0, pitch_deg: float = 0.0, roll_deg: float = 0.0) -> np.ndarray:
    """(3, 3) R = Ry(yaw) @ Rx(pitch) @ Rz(roll). Positive yaw turns a board's right edge towards the camera."""
    y, p, r = np.radians([yaw_deg, pitch_deg, roll_deg])
    Ry = np.array([[np.cos(y), 0, np.sin(y)], [0, 1, 0], [-np.sin(y), 0, np.cos(y)]])
    Rx = np.array([[1, 0, 0], [0, np.cos(p), -np.sin(p)], [0, np.sin(p), np.cos(p)]])
    Rz = np.array([[np.cos(r), -np.sin(r), 0], [np.sin(r), np.cos(r), 0], [0, 0, 1]])
    return Ry @ Rx @ Rz


@dataclass
class Plane:
    """A textured rectangle in the camera frame."""

    kind: str  # "board", "floor" or "wall"
    texture: str  # surface kind, see textures.surface
    origin: np.ndarray  # (3,) the (u, v) = (0, 0) corner
    ex: np.ndarray  # (3,) unit vector along u
    ey: np.ndarray  # (3,) unit vector along v
    size: tuple[float, float]  # (width along u, height along v) metres

    @property
    def normal(self) -> np.ndarray:
        """(3,) unit normal ex x ey."""
        n = np.cross(self.ex, self.ey)
        return n / np.linalg.norm(n)

    @property
    def offset(self) -> float:
        """d of the plane equation n . X = d."""
        return float(self.normal @ self.origin)

    def points(self, uv: np.ndarray) -> np.ndarray:
        """(N, 2) plane coordinates -> (N, 3) camera-frame points."""
        uv = np.asarray(uv, np.float64).reshape(-1, 2)
        return self.origin + uv[:, :1] * self.ex + uv[:, 1:] * self.ey

    def corners(self) -> np.ndarray:
        """(4, 3) corners: (0,0), (W,0), (W,H), (0,H)."""
        w, h = self.size
        return self.points(np.array([[0, 0], [w, 0], [w, h], [0, h]]))

    def homography(self, K: np.ndarray) -> np.ndarray:
        """(3, 3) map from plane coordinates (u, v, 1) in metres to image pixels."""
        return K @ np.column_stack([self.ex, self.ey, self.origin])


@dataclass
class Sign:
    category_id: int
    center: tuple[float, float]  # (u, v) on the board, metres

    def tips_uv(self) -> np.ndarray:
        """(4, 2) diamond tips on the board: top, right, bottom, left (clockwise from the top)."""
        u, v = self.center
        r = SIGN_SIZE_M / 2
        return np.array([[u, v - r], [u + r, v], [u, v + r], [u - r, v]])


@dataclass
class Scene:
    camera: Camera
    board: Plane
    signs: list[Sign]
    floor: Plane | None = None
    wall: Plane | None = None
    meta: dict = field(default_factory=dict)

    def planes(self) -> list[Plane]:
        return [p for p in (self.board, self.floor, self.wall) if p is not None]


def project(K: np.ndarray, points: np.ndarray) -> np.ndarray:
    """(N, 3) camera-frame points -> (N, 2) pixels."""
    p = (K @ np.asarray(points, np.float64).T).T
    return p[:, :2] / p[:, 2:3]


def sign_tips_image(scene: Scene, sign: Sign) -> np.ndarray:
    """(4, 2) projected tips of ``sign``, clockwise from the top."""
    return project(scene.camera.K, scene.board.points(sign.tips_uv()))


# A sign less than half inside the image is dropped from the ground truth; in composited scenes
# the same share of it must also be unoccluded.
MIN_VISIBLE = 0.5


def visible_fraction(polygon: np.ndarray, width: int, height: int) -> float:
    """Fraction of a convex polygon's area inside the image [-0.5, W-0.5] x [-0.5, H-0.5]."""
    area = abs(cv2.contourArea(np.asarray(polygon, np.float32).reshape(-1, 2)))
    return clipped_area(polygon, width, height) / area if area > 0 else 0.0


def clipped_area(polygon: np.ndarray, width: int, height: int) -> float:
    """Area of a convex (N, 2) polygon inside the image [-0.5, W-0.5] x [-0.5, H-0.5]."""
    poly = np.asarray(polygon, np.float32).reshape(-1, 2)
    rect = np.array([[-0.5, -0.5], [width - 0.5, -0.5], [width - 0.5, height - 0.5], [-0.5, height - 0.5]], np.float32)
    inter, _ = cv2.intersectConvexConvex(poly, rect)
    return float(inter)


def sign_annotation(category_id: int, tips: np.ndarray, width: int, height: int) -> dict:
    """The COCO annotation of a sign whose (4, 2) projected diamond ``tips`` (clockwise from the
    top) lie at least partly in the image: ``bbox`` the tips' box clipped to the pixel centres
    [0, W-1] x [0, H-1], ``area`` the clipped diamond's, ``segmentation`` the tips."""
    x0, y0 = np.clip(tips.min(axis=0), 0, [width - 1, height - 1])
    x1, y1 = np.clip(tips.max(axis=0), 0, [width - 1, height - 1])
    return {"category_id": int(category_id),
            "bbox": [round(float(x0), 2), round(float(y0), 2), round(float(x1 - x0), 2), round(float(y1 - y0), 2)],
            "area": round(clipped_area(tips, width, height), 2),
            "segmentation": [[round(float(c), 2) for c in tips.reshape(-1)]],
            "iscrowd": 0}


# ----------------------------------------------------------------------------------------- layouts
ALL13_ROWS = (5, 4, 4)
PITCH_U, PITCH_V, MARGIN = 0.18, 0.19, 0.05


def layout_signs(layout: str, category_ids: list[int], rng: np.random.Generator) -> tuple[tuple[float, float], list[Sign]]:
    """Board size (W, H) metres and its signs for ``layout``.

    ``"all13"`` puts 13 signs in staggered rows of 5, 4, 4 in the order of ``category_ids``;
    ``"single-<position>"`` puts ``category_ids[0]`` at one of :data:`POSITIONS`.
    """
    r = SIGN_SIZE_M / 2
    if layout == "all13":
        if len(category_ids) != 13:
            raise ValueError("layout all13 needs 13 category ids")
        width = 2 * MARGIN + 2 * r + (max(ALL13_ROWS) - 1) * PITCH_U
        height = 2 * MARGIN + 2 * r + (len(ALL13_ROWS) - 1) * PITCH_V
        signs, k = [], 0
        for row, count in enumerate(ALL13_ROWS):
            u0 = MARGIN + r + (max(ALL13_ROWS) - count) * PITCH_U / 2
            for j in range(count):
                signs.append(Sign(int(category_ids[k]), (u0 + j * PITCH_U, MARGIN + r + row * PITCH_V)))
                k += 1
        return (width, height), signs
    if layout.startswith("single-") and layout[7:] in POSITIONS:
        width, height = rng.uniform(0.55, 0.65), rng.uniform(0.42, 0.48)
        inset = MARGIN + r + rng.uniform(0.0, 0.02)
        pos = layout[7:]
        u = {"left": inset, "right": width - inset}.get(pos.split("_")[-1], width / 2)
        v = {"top": inset, "bottom": height - inset}.get(pos.split("_")[0], height / 2)
        return (width, height), [Sign(int(category_ids[0]), (u, v))]
    raise ValueError(f"unknown layout {layout!r}: 'all13' or 'single-' + one of {POSITIONS}")


def board_plane(size: tuple[float, float], center: np.ndarray, R: np.ndarray, texture: str) -> Plane:
    """The board of ``size`` whose centre is at ``center`` with orientation R (columns ex, ey, n)."""
    ex, ey = R[:, 0], R[:, 1]
    origin = np.asarray(center, np.float64) - ex * size[0] / 2 - ey * size[1] / 2
    return Plane("board", texture, origin, ex.copy(), ey.copy(), (float(size[0]), float(size[1])))


def floor_plane(board: Plane, rng: np.random.Generator, tilt: np.ndarray) -> Plane:
    """A floor below the board: level in a frame tilted by ``tilt`` (3, 3) against the camera."""
    ex, ey = tilt @ np.array([1.0, 0, 0]), tilt @ np.array([0, 0, 1.0])  # normal ex x ey points up, at the camera
    down = -np.cross(ex, ey)
    height = rng.uniform(0.55, 1.1)
    lowest = max(float(c @ down) for c in board.corners())
    height = max(height, lowest + rng.uniform(0.05, 0.3))
    origin = -6.0 * ex + 0.05 * ey + height * down
    return Plane("floor", str(rng.choice(["concrete", "tiles", "linoleum"])), origin, ex, ey, (12.0, 10.0))


def wall_plane(board: Plane, rng: np.random.Generator) -> Plane:
    """A back wall behind the whole board, turned up to 20 degrees from fronto-parallel."""
    R = rotation(rng.uniform(-20, 20), rng.uniform(-3, 3), 0)
    ex, ey = R[:, 0], R[:, 1]
    n = np.cross(ex, ey)  # points away from the camera
    center = board.points(np.array([[board.size[0] / 2, board.size[1] / 2]]))[0]
    depth = float(n @ center) + rng.uniform(0.25, 1.6)
    behind = min(depth - float(n @ c) for c in board.corners())
    if behind < 0.1:
        depth += 0.1 - behind
    anchor = n * depth
    origin = anchor - 8.0 * ex - 4.0 * ey
    return Plane("wall", str(rng.choice(["painted", "painted", "concrete"])), origin, ex, ey, (16.0, 8.0))

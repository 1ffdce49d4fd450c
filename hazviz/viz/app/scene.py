"""The viser 3D scene of the app: the cloud coloured by plane, plane outlines, the camera and a
virtual camera per view, each named, in the colours of :mod:`hazviz.viz.style`; every plane's name
says whether the plane budget kept it and why (``"plane 0 not kept: blank"``, grey); a virtual
camera can be dragged along its plane's normal to set the virtual distance.
"""

from __future__ import annotations

import contextlib
import math
from typing import Any, Callable

import cv2
import numpy as np
import viser.transforms as vtf

from hazviz.pipeline import FrameResult
from hazviz.viz import style
from hazviz.viz.outcomes import Outcomes, judge

MAX_SCENE_POINTS = 60_000  # the viser cloud is an overview; the full cloud goes to rerun


class SceneView:
    """The viser 3D scene: cloud coloured by plane, plane outlines, camera and virtual cameras,
    each plane and camera named, in the colours of :mod:`hazviz.viz.style`.

    World = the camera frame (OpenCV: x right, y down, z forward), so the scene's up is -y.
    """

    def __init__(self, scene: Any, server: Any = None, on_distance: Callable[[float], Any] | None = None):
        self.scene = scene
        self.server = server
        self.on_distance = on_distance  # called with the new virtual distance when a gizmo is dropped
        self.gizmos: list[Any] = []
        scene.set_up_direction("-y")
        if server is not None:
            @server.on_client_connect
            def _(client: Any) -> None:  # start behind and above the camera, looking into the scene
                client.camera.up_direction = (0.0, -1.0, 0.0)
                client.camera.position = (0.8, -1.0, -1.6)
                client.camera.look_at = (0.0, 0.0, 1.8)
        scene.add_frame("/camera_axes", axes_length=0.15, axes_radius=0.005)
        scene.add_label("/camera_axes/label", "camera", position=(0.0, -0.08, 0.0), anchor="bottom-center")
        self.camera = None
        self._camera_frame: str | None = None
        self.cloud = None
        self.outlines = None
        self.virtual: list[Any] = []  # the virtual cameras' frustums (each with its label as a child)
        self.labels: list[Any] = []  # the planes' names
        self._shown: FrameResult | None = None
        self._distance: float | None = None  # the virtual distance of the result on screen

    def show(self, result: FrameResult, outcomes: Outcomes | None = None) -> None:
        """Draw ``result``; ``outcomes`` is its judgement when the caller already has it."""
        if result is self._shown:
            return
        self._shown = result
        # one message batch: a client never draws the new cloud beside the old planes and views
        with self.server.atomic() if self.server is not None else contextlib.nullcontext():
            self._draw(result, outcomes or judge(result, diagnose=False))

    def _draw(self, result: FrameResult, outcomes: Outcomes) -> None:
        palette = np.array([style.cloud_plane_color(p, k, outcomes.plane_ids) for k, p in enumerate(result.planes.planes)]
                           or [style.UNASSIGNED], np.uint8)
        distance = result.params.view.virtual_distance
        if self._distance is not None and distance != self._distance:
            self.reframe(result)  # the virtual cameras moved: keep them all on screen
        self._distance = distance
        self._draw_camera(result.frame)
        self._draw_cloud(result, palette)
        self._draw_plane_outlines(result, palette)
        for handle in self.virtual + self.gizmos + self.labels:
            handle.remove()
        self.virtual, self.gizmos, self.labels = [], [], []
        viewed = {result.views[i].plane for i in outcomes.view_order}
        for k, plane in enumerate(result.planes.planes):
            if k not in viewed:  # a plane with a view is named with it, below
                self.labels.append(self.scene.add_label(f"/plane_labels/{k}", style.plane_label(plane, k),
                                                         position=np.asarray(plane.centroid, np.float64)))
        for slot, i in enumerate(outcomes.view_order):
            self._draw_view(result, outcomes, slot, i)

    def _draw_camera(self, frame: Any) -> None:
        """The real camera's frustum, with a thumbnail of ``frame`` (redrawn only for a new frame)."""
        if self._camera_frame == frame.key:
            return
        self._camera_frame = frame.key
        w, h = frame.size
        fov = 2 * math.atan(h / (2 * frame.K[1, 1]))
        thumb = cv2.resize(frame.rgb, (160, max(1, round(160 * h / w))), interpolation=cv2.INTER_AREA)
        if self.camera is not None:
            self.camera.remove()
        self.camera = self.scene.add_camera_frustum("/camera", fov=fov, aspect=w / h, scale=0.25,
                                                    color=style.CAMERA, image=thumb, format="jpeg")

    def _draw_cloud(self, result: FrameResult, palette: np.ndarray) -> None:
        """At most :data:`MAX_SCENE_POINTS` cloud points, each in its plane's (N, 3) ``palette`` colour."""
        pts, labels = result.cloud.points, result.planes.labels
        if len(pts) > MAX_SCENE_POINTS:
            keep = np.linspace(0, len(pts) - 1, MAX_SCENE_POINTS).astype(np.int64)
            pts, labels = pts[keep], labels[keep]
        colors = np.empty((len(pts), 3), np.uint8)
        colors[:] = style.UNASSIGNED
        assigned = labels >= 0
        colors[assigned] = palette[labels[assigned]]
        if self.cloud is None:
            self.cloud = self.scene.add_point_cloud("/cloud", points=pts.astype(np.float32), colors=colors,
                                                    point_size=0.008)
        else:
            self.cloud.points, self.cloud.colors = pts.astype(np.float32), colors

    def _draw_plane_outlines(self, result: FrameResult, palette: np.ndarray) -> None:
        segments, seg_colors = [], []
        for k, plane in enumerate(result.planes.planes):
            poly = np.asarray(plane.polygon, np.float32).reshape(-1, 3)
            if len(poly) < 2:
                continue
            seg = np.stack([poly, np.roll(poly, -1, axis=0)], axis=1)
            segments.append(seg)
            seg_colors.append(np.broadcast_to(np.array(palette[k], np.uint8), seg.shape).copy())
        if self.outlines is not None:
            self.outlines.remove()
            self.outlines = None
        if segments:
            self.outlines = self.scene.add_line_segments("/planes", np.concatenate(segments),
                                                         np.concatenate(seg_colors), thickness=0.01)

    def _draw_view(self, result: FrameResult, outcomes: Outcomes, slot: int, i: int) -> None:
        """View ``i`` in ``slot``: its plane's name, its virtual camera and, to drag it, a gizmo."""
        view = result.views[i]
        x0, y0, x1, y1 = (float(v) for v in view.box)
        vw, vh = max(x1 - x0, 1.0), max(y1 - y0, 1.0)
        color = outcomes.view_color(result, i)
        wxyz = vtf.SO3.from_matrix(np.asarray(view.R, np.float64)).wxyz
        centre = np.asarray(view.center, np.float64)
        signs = outcomes.view_signs[i]
        plane = result.planes.planes[view.plane]
        # named as in the rerun layout (view 1 is the most meaningful), with the budget's verdict
        self.labels.append(self.scene.add_label(
            f"/plane_labels/{view.plane}", f"plane of view {slot + 1}" + (f": {signs} signs" if signs else "")
            + f" · {style.plane_label(plane, view.plane)}", position=np.asarray(plane.centroid, np.float64)))
        self.virtual.append(self.scene.add_camera_frustum(
            f"/virtual/{i}", fov=2 * math.atan(vh / (2 * view.K[1, 1])), aspect=vw / vh, scale=0.2,
            color=color, wxyz=wxyz, position=centre))
        self.scene.add_label(f"/virtual/{i}/label", f"virtual camera {slot + 1}", position=(0.0, -0.12, 0.0),
                             anchor="bottom-center")
        if self.on_distance is not None:
            # a gizmo that slides the virtual camera along its optical axis, i.e. the plane normal;
            # drawn over the frustum (no depth test), with a ball in the plane's colour to grab
            gizmo = self.scene.add_transform_controls(
                f"/virtual_drag/{i}", scale=0.3, line_width=4.0, active_axes=(False, False, True),
                disable_rotations=True, disable_sliders=True, depth_test=False, wxyz=wxyz, position=centre)
            self.scene.add_icosphere(f"/virtual_drag/{i}/handle", radius=0.035, color=color)
            gizmo.on_update(lambda event, i=i, g=gizmo: self.drag_virtual(i, g.position)
                            if getattr(event, "phase", "end") == "end" else None)
            self.gizmos.append(gizmo)

    def reframe(self, result: FrameResult) -> list[tuple[np.ndarray, np.ndarray]]:
        """Point every client's camera at the camera, the planes with a view and their virtual
        cameras, keeping the direction it looks from; returns each client's (position, look_at)."""
        pts = [np.zeros(3)]
        for view in result.views:
            pts += [np.asarray(view.center, np.float64), np.asarray(result.planes.planes[view.plane].centroid, np.float64)]
        p = np.array(pts)
        target = (p.min(0) + p.max(0)) / 2
        radius = max(0.3, float(np.linalg.norm(p.max(0) - p.min(0))) / 2)
        placed = []
        clients = self.server.get_clients().values() if self.server is not None else ()
        for client in clients:
            eye, at = np.asarray(client.camera.position, np.float64), np.asarray(client.camera.look_at, np.float64)
            if _all_in_view(p, eye, at):
                continue  # nothing left the screen: a camera that moves under the user's hand is worse
            away = eye - at
            away = away / np.linalg.norm(away) if np.linalg.norm(away) > 1e-9 else np.array([0.3, -0.4, -0.87])
            position = target + away * radius / math.tan(math.radians(25))
            with client.atomic():
                client.camera.look_at = tuple(target)
                client.camera.position = tuple(position)
            placed.append((position, target))
        return placed

    def drag_virtual(self, view_index: int, position: np.ndarray) -> float | None:
        """A virtual camera was dropped at ``position``: its distance to the plane is the new virtual distance."""
        result = self._shown
        if result is None or self.on_distance is None or view_index >= len(result.views):
            return None
        view = result.views[view_index]
        centroid = np.asarray(result.planes.planes[view.plane].centroid, np.float64)
        distance = float(np.dot(centroid - np.asarray(position, np.float64), np.asarray(view.R, np.float64)[:, 2]))
        self.on_distance(distance)
        return distance


def _all_in_view(points: np.ndarray, eye: np.ndarray, look_at: np.ndarray, half_angle_deg: float = 25.0) -> bool:
    """Whether every (N, 3) point lies within ``half_angle_deg`` of the line from ``eye`` to ``look_at``."""
    axis = look_at - eye
    rays = points - eye
    norms = np.linalg.norm(rays, axis=1) * max(np.linalg.norm(axis), 1e-9)
    cos = (rays @ axis) / np.maximum(norms, 1e-9)
    return bool((cos >= np.cos(np.radians(half_angle_deg))).all())

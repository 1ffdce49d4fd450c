"""The default rerun layout: the method at a glance.

Left: the 3D scene (cloud coloured by plane, plane outlines and normals, the real camera's
frustum and every virtual camera's frustum with its rectified image lying on the plane) above
the numbers. Middle: the original image with ground truth, detections (TP green / FP red,
missed yellow) and every tile's footprint, and below it the rectified views with their tile
grids, the tile mosaic, and the baseline on the raw image. Right: the text log and the
documents (method description, parameters, plane table).
"""

from __future__ import annotations

import rerun.blueprint as rrb

from hazviz.params import spec_for
from hazviz.viz import rerun_log as E

SHOWN_VIEWS = 3  # rectified-view tabs; further views are one click away in the blueprint panel
MAX_VIEWS = int(spec_for("planes.max_planes").max)  # one view per accepted plane at most


def blueprint(views: int = SHOWN_VIEWS) -> rrb.Blueprint:
    """The default layout; ``views`` rectified-view tabs."""
    scene = rrb.Spatial3DView(
        origin=E.WORLD, name="3D: cloud, planes, camera + virtual cameras",
        # The half-resolution depth back-projects to ~200k points: off by default (the cloud is shown).
        # The rectified images are padded canvases: shown in 2D, their frustums only in 3D.
        contents=["+ $origin/**", f"- {E.DEPTH}",
                  *(f"- {E.view_path(k)}/image/{child}" for k in range(MAX_VIEWS) for child in E.VIEW_IMAGE_CHILDREN)],
        eye_controls=rrb.EyeControls3D(position=(1.3, -0.9, -0.9), look_target=(0.0, 0.1, 1.5), eye_up=(0, -1, 0)),
    )
    original = rrb.Spatial2DView(
        origin=E.IMAGE, name="Original: GT, detections (TP/FP/missed), tile footprints",
        contents=["+ $origin/**", f"- {E.BASELINE}"],
    )
    baseline = rrb.Spatial2DView(
        origin=E.IMAGE, name="Baseline: detector on the raw image",
        contents=[f"+ {E.RGB}", f"+ {E.GT}", f"+ {E.BASELINE}"],
    )
    rectified = rrb.Tabs(
        *[rrb.Spatial2DView(origin=f"{E.view_path(k)}/image", name=f"Rectified view {k} + tiles")
          for k in range(views)],
        rrb.Spatial2DView(origin=E.TILES, name="Tiles (detector inputs)"),
        active_tab=0,
    )
    numbers = rrb.Tabs(  # recall of the rectified pipeline vs the raw-image baseline is the punchline
        rrb.TimeSeriesView(origin=E.METRICS, name="Precision / recall (vs baseline)",
                           contents=[f"+ {E.METRICS}/precision", f"+ {E.METRICS}/recall",
                                     f"+ {E.METRICS}/baseline_precision", f"+ {E.METRICS}/baseline_recall"]),
        rrb.TimeSeriesView(origin=E.TIMINGS, name="Stage times (ms)"),
        rrb.TimeSeriesView(origin=E.METRICS, name="Tiles and planes",
                           contents=[f"+ {E.METRICS}/tiles", f"+ {E.METRICS}/planes"]),
        active_tab=0,
    )
    docs = rrb.Tabs(
        rrb.TextDocumentView(origin=E.DESCRIPTION, name="Method"),
        rrb.TextDocumentView(origin=E.PARAMS, name="Parameters"),
        rrb.TextDocumentView(origin=E.PLANE_TABLE, name="Planes"),
        active_tab=0,
    )
    return rrb.Blueprint(
        rrb.Horizontal(
            rrb.Vertical(scene, numbers, row_shares=[3, 2]),
            rrb.Vertical(original, rrb.Horizontal(rectified, baseline), row_shares=[1, 1]),
            rrb.Vertical(docs, rrb.TextLogView(origin=E.LOG, name="Log"), row_shares=[3, 2]),
            column_shares=[3, 4, 2],
        ),
        rrb.BlueprintPanel(state="collapsed"),
        rrb.SelectionPanel(state="collapsed"),
        rrb.TimePanel(state="collapsed", timeline=E.FRAME_TIMELINE),
    )

"""Ground truth made by hand: the label store, the outline maths and the import of other tools' COCO.

Pure and typed, below the viewers, so every rule of the annotation mode is testable without a
browser:

- :mod:`.outline`: a sign's outline (a diamond placard's four tips) from a box drawn in a rectified
  view (through the plane's homography), in the camera image, or from a detection's quadrilateral;
  nudging an outline in the view it is shown in.
- :mod:`.store`: :class:`~.store.LabelStore`, the labels and the "labelled" flag of every frame,
  undo, and the COCO file written atomically after every change.
- :mod:`.session`: :class:`~.session.Session`, what a user does to one frame's proposals and labels
  (accept, reject, change class, nudge, draw, undo), in the terms the panel shows.
- :mod:`.interchange`: a COCO file exported by CVAT or Label Studio, matched to a source's frames,
  sizes and classes, with a one-line error for what does not match.
"""

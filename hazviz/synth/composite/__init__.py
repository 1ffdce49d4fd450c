"""The ``composite`` protocol: hazmat placards pasted onto the planes of real RGB-D frames.

``hazviz synth OUT --protocol composite --onto SOURCE`` turns a recording of a real place (any
source :func:`~hazviz.data.sources.open_source` reads) into a labelled benchmark of that place. Each
output frame is one source frame with 1-3 placards printed, in perspective, on one flat surface of
it, or the source frame unchanged (a sign-free frame, for false positives per frame). The depth is
the source's, unchanged: a paper placard does not change the geometry.

Placement (:func:`~hazviz.synth.composite.placement.place_sign`):

* candidate surfaces are the planes :func:`~hazviz.geometry.planes.find_planes` peels off the
  frame's cloud with no ground rejection, so floors and table tops are candidates too; each is
  ``vertical`` (normal at least :data:`~hazviz.synth.composite.surfaces.VERTICAL_MIN_TILT_DEG` from
  up) or ``horizontal`` (within :data:`~hazviz.synth.composite.surfaces.HORIZONTAL_MAX_TILT_DEG` of
  up, below the camera); planes in between are not used. Up is the frame's gravity when its record
  has one, else the floor the plane finder saw, else the line two walls of a corner meet along
  (unless it lies within 2 degrees of the camera's -y, which is kept then),
  else the camera's -y;
* a sign is a diamond :data:`~hazviz.synth.composite.placement.PLACARD_SIZE_M` tip to tip, centred
  on a random pixel of a surface. Its own plane is fitted by least squares to the depth under it
  (twice: around the pixel, then under the diamond), and it is kept only when every pixel under the
  diamond has valid depth, the depth is flat there to within the sensor's noise at that distance
  (:func:`~hazviz.synth.composite.surfaces.depth_sigma`), the view is at most
  :data:`~hazviz.synth.composite.placement.MAX_VIEW_ANGLE_DEG` off the normal, the sign lies wholly
  in the image and is at least :data:`~hazviz.synth.composite.placement.MIN_SIGN_PX` px each way,
  and it keeps clear of the other signs;
* a sign on a wall is upright: its top is up projected on the wall (without a floor, an IMU or
  a corner, up is the camera's -y, so every sign of a wall hangs alike); on a floor or table its top points away
  from the camera, so it reads upright to someone facing it.

Appearance (:func:`~hazviz.synth.composite.appearance.paste_signs`): the placard art
(:mod:`~hazviz.synth.placards`, with its printed look) is warped at 4x supersampling and
area-averaged, then lit in linear light by the frame around it: the light and colour cast are the
surrounding surface's, spread over the sign by normalised convolution (so gradients and vignetting
carry on under it), with the paper's white between the local level and the frame's white; the sign
is blurred like the frame (:func:`~hazviz.synth.composite.appearance.estimate_blur_sigma`, gradient
ratio at edges) and gets the frame's noise level measured on the surrounding surface
(:func:`~hazviz.synth.composite.appearance.estimate_noise_sigma`).

Every frame's record carries ``surface`` (vertical, horizontal, or none for a sign-free frame),
``angle_deg`` and ``distance_m`` (of its first sign, in bins of
:data:`~hazviz.synth.composite.dataset.ANGLE_BIN_DEG` and
:data:`~hazviz.synth.composite.dataset.DISTANCE_BIN_M`), ``source_frame`` (the stem it came from)
and ``signs`` (each sign's exact angle, distance and normal). A frame is a function of the source
frame, its index and the seed, so the output is byte-identical whatever ``--workers``.
"""

from hazviz.synth.composite.dataset import CompositeSummary, write_composite

__all__ = ["CompositeSummary", "write_composite"]

"""Frames for slides, drawn with OpenCV from a FrameResult (``hazviz export``): no viewer, no screenshot."""

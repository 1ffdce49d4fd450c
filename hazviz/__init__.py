"""hazviz: an interactive visualisation and debugging tool for plane-rectified planar-object detection."""

__version__ = "0.1.0"

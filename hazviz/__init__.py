"""hazviz: an interactive visualisation and debugging tool for plane-rectified planar-object detection.

The Python API, for notebooks and scripts (each name is imported on first use, so ``import hazviz``
stays fast and loads neither rerun nor onnxruntime)::

    import hazviz
    source = hazviz.open_source()                # a folder, bag or TUM sequence; none = the bundled sample
    pipeline = hazviz.Pipeline(detector=hazviz.load_detector_for)
    result = pipeline.run(source[0], hazviz.Params().replace(tiles__overlap=0.25))
    print(result.summary())

``log_frame(rec, result)`` logs every stage of a result to a rerun recording; see the README's
"Python API" section and ``examples/notebook.ipynb``.
"""

from __future__ import annotations

import importlib
from typing import Any

# public name -> the module that defines it
_API: dict[str, str] = {
    "Params": "hazviz.params",
    "Dataset": "hazviz.data.sources.folder",
    "Frame": "hazviz.data.frame",
    "open_source": "hazviz.data.sources",
    "Pipeline": "hazviz.pipeline",
    "FrameResult": "hazviz.pipeline",
    "Detections": "hazviz.detect",
    "load_detector_for": "hazviz.detect.loading",
    "log_static": "hazviz.viz.recording.static",
    "log_frame": "hazviz.viz.recording.frame_logger",
    "blueprint": "hazviz.viz.recording.blueprint",
    "new_stream": "hazviz.viz.recording.stream",
}

__all__ = ["__version__", *_API]


def _version() -> str:
    """The installed distribution's version; in a source tree that is not installed, pyproject.toml's."""
    import re
    from importlib import metadata
    from pathlib import Path

    try:
        return metadata.version("hazviz")
    except metadata.PackageNotFoundError:
        pyproject = Path(__file__).resolve().parent.parent / "pyproject.toml"
        try:
            found = re.search(r'(?m)^version\s*=\s*"([^"]+)"', pyproject.read_text(encoding="utf-8"))
        except OSError:
            found = None
        return found.group(1) if found else "0+unknown"


def __getattr__(name: str) -> Any:
    if name == "__version__":
        value: Any = _version()
    else:
        module = _API.get(name)
        if module is None:
            raise AttributeError(f"module 'hazviz' has no attribute {name!r}")
        value = getattr(importlib.import_module(module), name)
    globals()[name] = value  # later look-ups skip this function
    return value


def __dir__() -> list[str]:
    """The public API only: the names of :data:`__all__` (submodules and helpers stay out of sight)."""
    return sorted(__all__)

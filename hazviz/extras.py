"""The optional extras: which one provides each third-party module that only some commands
import, and the one-line hint for a command run without it.

The core (the pipeline, the detector, rerun recording) imports none of these modules; each is
imported where a command first needs it, so its absence surfaces as a ``ModuleNotFoundError``
that names it, and :func:`missing_extra` maps that to the extra to install.
"""

from __future__ import annotations

import importlib
from types import ModuleType

# top-level module -> extra (pyproject.toml's [project.optional-dependencies])
EXTRA_OF_MODULE: dict[str, str] = {
    "viser": "app",
    "rosbags": "bags",
    "matplotlib": "plots",
    "resvg_py": "synth",
    "ghs_hazard_pictogram": "synth",
    "pyrealsense2": "realsense",
    "ray": "ray",
    "torch": "train",
    "onnx": "train",
    "skimage": "train",
    "rerun_notebook": "notebook",
}

# PyPI's torch is the multi-GB CUDA build; PyTorch's own index has the CPU one.
TORCH_CPU = "pip install torch==2.13.0 --index-url https://download.pytorch.org/whl/cpu"


def install_command(extra: str) -> str:
    """The command that installs ``extra`` into an environment that has hazviz."""
    command = f"pip install 'hazviz[{extra}]'"
    return f"{TORCH_CPU} && {command}" if extra in ("train", "all") else command


def missing_extra(exc: BaseException) -> str | None:
    """The extra whose module ``exc`` (a ``ModuleNotFoundError``) failed to find, or None when it
    is about some other module."""
    name = getattr(exc, "name", None) if isinstance(exc, ModuleNotFoundError) else None
    return EXTRA_OF_MODULE.get((name or "").partition(".")[0])


def extra_hint(what: str, extra: str) -> str:
    """``"hazviz app needs the app extra: pip install 'hazviz[app]'"`` for ``what="hazviz app"``."""
    return f"{what} needs the {extra} extra: {install_command(extra)}"


def require(module: str, what: str) -> ModuleType:
    """Import ``module``; where it is missing, raise a ``ModuleNotFoundError`` (still naming the
    module, so the command line's hint finds it) whose message says which extra ``what`` needs."""
    try:
        return importlib.import_module(module)
    except ModuleNotFoundError as exc:
        extra = missing_extra(exc)
        if extra is None:
            raise
        raise ModuleNotFoundError(extra_hint(what, extra), name=exc.name) from None

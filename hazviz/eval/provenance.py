"""What every JSON report records so that its numbers can be traced and reproduced."""

from __future__ import annotations

import datetime as _dt
import hashlib
import platform
from pathlib import Path
from typing import Any

from hazviz import __version__
from hazviz.params import Params


def file_sha256(path: str | Path) -> str | None:
    """The SHA-256 of a file as hex, None when it cannot be read."""
    digest = hashlib.sha256()
    try:
        with open(path, "rb") as f:
            for block in iter(lambda: f.read(1 << 20), b""):
                digest.update(block)
    except OSError:
        return None
    return digest.hexdigest()


def model_file(model: str | Path) -> Path:
    """The model file ``model`` names, or the shipped model when it is empty."""
    from hazviz.detect.onnx import DEFAULT_MODEL

    return Path(model) if str(model) else DEFAULT_MODEL


def model_path(params: Params) -> Path:
    """The model file ``params`` runs: ``detector.model``, or the shipped model when empty."""
    return model_file(params.detector.model)


def provenance(params: Params | None, model: str | Path | None = None) -> dict[str, Any]:
    """hazviz version, date (UTC, ISO 8601), Python, model file and its SHA-256, and every parameter.

    ``model`` defaults to the one ``params`` names; without params (a training run, say) only the
    model, when given, is recorded.
    """
    out: dict[str, Any] = {"hazviz_version": __version__,
                           "created": _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds"),
                           "python": platform.python_version()}
    if model is None and params is not None:
        model = model_path(params)
    if model is not None:
        out["model"] = str(model)
        out["model_sha256"] = file_sha256(model)
    if params is not None:
        out["params"] = params.to_dict()
    return out

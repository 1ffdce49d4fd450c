"""Fixtures shared by the test modules."""

from __future__ import annotations

from collections import defaultdict
from pathlib import Path

import numpy as np
import pytest

from hazviz.data.frame import CATEGORIES

HAZMAT_NAMES = {i: CATEGORIES[i + 1][0] for i in range(13)}


def _constant_model(path: str | Path, output: np.ndarray, input_shape=(1, 3, 640, 640), names: dict | None = None,
                    extra_meta: dict | None = None) -> Path:
    """An ONNX model whose output is ``output`` whatever the image (the image still flows through it)."""
    import onnx
    from onnx import TensorProto, helper, numpy_helper

    const = numpy_helper.from_array(output.astype(np.float32), "const")
    nodes = [
        helper.make_node("ReduceMean", ["images"], ["mean"], keepdims=0),
        helper.make_node("Mul", ["mean", "zero"], ["nothing"]),
        helper.make_node("Add", ["const", "nothing"], ["output0"]),
    ]
    graph = helper.make_graph(
        nodes, "constant_detector",
        [helper.make_tensor_value_info("images", TensorProto.FLOAT, list(input_shape))],
        [helper.make_tensor_value_info("output0", TensorProto.FLOAT, list(output.shape))],
        [const, numpy_helper.from_array(np.zeros((), np.float32), "zero")])
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", 17)])
    model.ir_version = 9
    meta = {"names": repr(names if names is not None else HAZMAT_NAMES), "stride": "32", **(extra_meta or {})}
    for k, v in meta.items():
        model.metadata_props.add(key=k, value=v)
    onnx.checker.check_model(model)
    onnx.save(model, str(path))
    return Path(path)


@pytest.fixture(scope="session")
def constant_model():
    """``constant_model(path, output, input_shape=..., names=..., extra_meta=...) -> path``: write an
    ONNX detector whose raw output is the given array for every image, so a test knows every box."""
    return _constant_model


def _check_provenance(doc: dict, model: str | Path) -> None:
    import hashlib
    from datetime import datetime, timezone

    import hazviz

    assert doc["hazviz_version"] == hazviz.__version__
    created = datetime.fromisoformat(doc["created"])
    assert abs((datetime.now(timezone.utc) - created).total_seconds()) < 3600
    assert doc["model"] == str(model)
    assert doc["model_sha256"] == hashlib.sha256(Path(model).read_bytes()).hexdigest()
    assert set(doc["params"]) == {"cloud", "planes", "view", "tiles", "detector", "merge"}


@pytest.fixture(scope="session")
def check_provenance():
    """``check_provenance(doc, model_path)``: assert a JSON report records the hazviz version, its
    date, the model file and its SHA-256, and every parameter."""
    return _check_provenance


def _read_recording(path: str | Path) -> tuple[dict[str, list], dict[str, set]]:
    """entity -> list of (frame or None for static, {column: value of the row}) in log order, and
    entity -> the archetypes logged there, read back with rerun's own reader."""
    from rerun.chunk import RrdReader

    rows: dict[str, list] = defaultdict(list)
    archetypes: dict[str, set] = defaultdict(set)
    for chunk in RrdReader(str(path)).stream():
        rb = chunk.to_record_batch()
        names = [n for n in rb.schema.names if ":" in n]
        frames = rb.column("frame").to_pylist() if "frame" in rb.schema.names else [None] * rb.num_rows
        for r in range(rb.num_rows):
            rows[chunk.entity_path].append((frames[r], {n: rb.column(n)[r].as_py() for n in names}))
            archetypes[chunk.entity_path] |= {n.split(":")[0] for n in names}
    return rows, archetypes


@pytest.fixture(scope="session")
def read_recording():
    """``read_recording(path) -> (rows, archetypes)``: every row of an .rrd by entity (see above)."""
    return _read_recording


def _rgba(color) -> int:
    return int.from_bytes(bytes((*color, 255)), "big")


@pytest.fixture(scope="session")
def rgba():
    """``rgba((r, g, b)) -> int``: an opaque colour as rerun stores it (0xRRGGBBAA)."""
    return _rgba

"""Write the shipped detector in the shape of an Ultralytics YOLO ONNX export, to try ``--model`` end to end.

The shipped CenterNet already decodes its boxes in the graph; this script appends the ops that
re-encode them as each Ultralytics export lays them out, fixes the input at ``--imgsz`` with batch 1
(as ``yolo export`` does by default) and writes Ultralytics' metadata keys:

- ``nms``: ``export(nms=True)``, the layout of one-to-one heads too (YOLOv10, YOLO26 with ``nms=False``):
  ``[1, 300, 6]``, with the boxes below Ultralytics' export conf (0.25) zeroed, as its in-graph NMS drops them;
- ``v8``: the raw head of v5u/v8/v11/v12 exports and YOLO26's default one, ``[1, 4 + nc, 8400]`` at 640;
- ``v5``: the raw head of the YOLOv5 and YOLOv3 repositories' exports, ``[1, 25200, 5 + nc]`` at 640.

Usage::

    .venv/bin/python examples/export_like_ultralytics.py models/yolo_nms.onnx --layout nms
    .venv/bin/python examples/export_like_ultralytics.py models/yolo_v8.onnx --layout v8 --no-names
      # --no-names also writes models/data.yaml, as a training run leaves it, for --names

Needs the ``onnx`` package (in the dev extra).
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
import onnx
from onnx import TensorProto, helper, numpy_helper

from hazviz.data.frame import CLASS_NAMES
from hazviz.detect.onnx import DEFAULT_MODEL
from hazviz.detect.yolo import ULTRALYTICS_NMS_CONF

NAMES = [CLASS_NAMES[c] for c in sorted(CLASS_NAMES)]


def raw_anchor_count(imgsz: int, layout: str) -> int:
    cells = sum((imgsz // s) ** 2 for s in (8, 16, 32))
    return cells if layout == "v8" else 3 * cells


def convert(layout: str, imgsz: int, with_names: bool) -> onnx.ModelProto:
    model = onnx.load(str(DEFAULT_MODEL))
    graph = model.graph
    nc = len(NAMES)
    e2e = "decoded"  # the shipped output, renamed: the new head takes its name
    for n in graph.node:
        n.output[:] = [e2e if o == graph.output[0].name else o for o in n.output]
        n.input[:] = [e2e if i == graph.output[0].name else i for i in n.input]
    del graph.output[:]
    dims = graph.input[0].type.tensor_type.shape.dim
    for d, v in zip(dims, (1, 3, imgsz, imgsz)):
        d.Clear()
        d.dim_value = v
    count = 300 if layout == "nms" else raw_anchor_count(imgsz, layout)
    consts = {"pad": np.array([0, 0, 0, 0, count, 0], np.int64), "zero": np.array([0], np.int64),
              "count": np.array([count], np.int64), "one": np.array([1], np.int64),
              "i0": np.array([0], np.int64), "i2": np.array([2], np.int64), "i4": np.array([4], np.int64),
              "i5": np.array([5], np.int64), "i6": np.array([6], np.int64), "two": np.array(2.0, np.float32),
              "depth": np.array(nc, np.int64), "onoff": np.array([0.0, 1.0], np.float32),
              "conf": np.array(ULTRALYTICS_NMS_CONF, np.float32)}
    graph.initializer.extend(numpy_helper.from_array(v, f"x_{k}") for k, v in consts.items())

    def node(op, inputs, output, **attrs):
        graph.node.append(helper.make_node(op, inputs, [output], **attrs))
        return output

    # Ultralytics pads with zero rows to a fixed count; raw heads have one row per anchor.
    padded = node("Pad", [e2e, "x_pad"], "x_padded")
    rows = node("Slice", [padded, "x_zero", "x_count", "x_one"], "x_rows")
    if layout == "nms":
        score = node("Slice", [rows, "x_i4", "x_i5", "x_i2"], "x_score")
        kept = node("Cast", [node("GreaterOrEqual", [score, "x_conf"], "x_at_conf")], "x_kept", to=TensorProto.FLOAT)
        out = node("Mul", [rows, kept], "output0")
    else:
        xy0 = node("Slice", [rows, "x_i0", "x_i2", "x_i2"], "x_xy0")
        xy1 = node("Slice", [rows, "x_i2", "x_i4", "x_i2"], "x_xy1")
        score = node("Slice", [rows, "x_i4", "x_i5", "x_i2"], "x_score")
        cls = node("Cast", [node("Squeeze", [node("Slice", [rows, "x_i5", "x_i6", "x_i2"], "x_cls_f"), "x_i2"],
                                 "x_cls_sq")], "x_cls", to=TensorProto.INT64)
        onehot = node("OneHot", [cls, "x_depth", "x_onoff"], "x_onehot", axis=-1)
        cxcy = node("Div", [node("Add", [xy0, xy1], "x_sum"), "x_two"], "x_cxcy")
        wh = node("Sub", [xy1, xy0], "x_wh")
        if layout == "v8":
            scores = node("Mul", [onehot, score], "x_scores")
            out = node("Transpose", [node("Concat", [cxcy, wh, scores], "x_pred", axis=2)], "output0", perm=[0, 2, 1])
        else:
            out = node("Concat", [cxcy, wh, score, onehot], "output0", axis=2)
    shape = {"nms": [1, 300, 6], "v8": [1, 4 + nc, count], "v5": [1, count, 5 + nc]}[layout]
    graph.output.append(helper.make_tensor_value_info(out, TensorProto.FLOAT, shape))

    meta = {"description": f"hazviz's shipped detector laid out as an Ultralytics {layout} export",
            "author": "hazviz examples/export_like_ultralytics.py", "stride": "32", "task": "detect", "batch": "1",
            "imgsz": f"[{imgsz}, {imgsz}]", "end2end": "False",
            "args": repr({"batch": 1, "half": False, "dynamic": False, "simplify": True, "nms": layout == "nms"})}
    if with_names:
        meta["names"] = repr(dict(enumerate(NAMES)))
    del model.metadata_props[:]
    for k, v in meta.items():
        model.metadata_props.add(key=k, value=v)
    onnx.checker.check_model(model)
    return model


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("out", type=Path, help="the .onnx file to write")
    parser.add_argument("--layout", choices=("nms", "v8", "v5"), default="nms")
    parser.add_argument("--imgsz", type=int, default=640, help="fixed input side (a multiple of 32)")
    parser.add_argument("--no-names", action="store_true",
                        help="leave the names out of the metadata and write data.yaml beside the model")
    args = parser.parse_args()
    args.out.parent.mkdir(parents=True, exist_ok=True)
    onnx.save(convert(args.layout, args.imgsz, not args.no_names), str(args.out))
    print(f"wrote {args.out}")
    if args.no_names:
        data = args.out.parent / "data.yaml"
        data.write_text("names:\n" + "".join(f"  {i}: {n}\n" for i, n in enumerate(NAMES)), encoding="utf-8")
        print(f"wrote {data}")


if __name__ == "__main__":
    main()

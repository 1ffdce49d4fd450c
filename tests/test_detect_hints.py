"""Models that are no ONNX detector hazviz reads are refused in one line that says what to do:
a PyTorch checkpoint, Ultralytics segmentation and pose exports, a model with two outputs.
Every model here is a real ONNX graph run by onnxruntime."""

from __future__ import annotations

import zipfile

import numpy as np
import pytest

from hazviz.cli import main
from hazviz.data.frame import CLASS_NAMES
from hazviz.detect.loading import load_detector_for
from hazviz.errors import ModelError
from hazviz.params import DetectorParams

COCO80 = {i: f"class{i}" for i in range(80)}


def multi_output_model(path, outputs: dict[str, np.ndarray], meta: dict[str, str]):
    """An ONNX model with one [1, 3, 640, 640] input and one constant output per entry of ``outputs``."""
    import onnx
    from onnx import TensorProto, helper, numpy_helper

    nodes = [helper.make_node("ReduceMean", ["images"], ["mean"], keepdims=0),
             helper.make_node("Mul", ["mean", "zero"], ["nothing"])]
    inits = [numpy_helper.from_array(np.zeros((), np.float32), "zero")]
    for name, value in outputs.items():
        inits.append(numpy_helper.from_array(value.astype(np.float32), f"{name}_const"))
        nodes.append(helper.make_node("Add", [f"{name}_const", "nothing"], [name]))
    graph = helper.make_graph(
        nodes, "multi_output", [helper.make_tensor_value_info("images", TensorProto.FLOAT, [1, 3, 640, 640])],
        [helper.make_tensor_value_info(n, TensorProto.FLOAT, list(v.shape)) for n, v in outputs.items()], inits)
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", 17)])
    model.ir_version = 9
    for k, v in meta.items():
        model.metadata_props.add(key=k, value=v)
    onnx.checker.check_model(model)
    onnx.save(model, str(path))
    return path


def segmentation_export(path, with_task: bool = True):
    """What Ultralytics writes for a YOLO11n-seg export: boxes with 32 mask coefficients, and the prototypes."""
    meta = {"names": repr(COCO80), "stride": "32", "imgsz": "[640, 640]"}
    if with_task:
        meta["task"] = "segment"
    return multi_output_model(path, {"output0": np.zeros((1, 4 + 80 + 32, 8400)),
                                     "output1": np.zeros((1, 32, 160, 160))}, meta)


def one_line_refusal(exc: pytest.ExceptionInfo) -> str:
    message = str(exc.value)
    assert "\n" not in message and "INVALID_PROTOBUF" not in message
    return message


@pytest.mark.parametrize("name", ["best.pt", "last.pth", "weights.onnx"])
def test_a_pytorch_checkpoint_asks_for_the_onnx_export(tmp_path, name):
    path = tmp_path / name
    with zipfile.ZipFile(path, "w") as z:  # the container torch.save writes
        z.writestr("best/data.pkl", b"\x80\x02}q\x00.")
        z.writestr("best/version", "3\n")
    with pytest.raises(ModelError) as exc:
        load_detector_for(DetectorParams(model=str(path)))
    assert one_line_refusal(exc) == (f"model {path} is a PyTorch checkpoint, not an ONNX model: export it to "
                                     f"ONNX first: yolo export model={path} format=onnx")


def test_the_cli_prints_the_export_command_for_a_pt_file(tmp_path, capsys):
    path = tmp_path / "best.pt"
    path.write_bytes(b"PK\x03\x04" + bytes(60))
    assert main(["run", "--model", str(path), "--frames", "0", "--save", str(tmp_path / "x.rrd"), "-q"]) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert err == [f"hazviz run: error: model {path} is a PyTorch checkpoint, not an ONNX model: "
                   f"export it to ONNX first: yolo export model={path} format=onnx"]


def test_a_segmentation_export_is_refused_as_segmentation(tmp_path):
    with pytest.raises(ModelError) as exc:
        load_detector_for(DetectorParams(model=str(segmentation_export(tmp_path / "seg.onnx"))))
    message = one_line_refusal(exc)
    assert "seg.onnx: it is an Ultralytics segmentation model (task=segment)" in message
    assert "segmentation models are not supported" in message and "class names but" not in message
    # without Ultralytics' metadata the mask prototypes tell it
    with pytest.raises(ModelError, match=r"seg\.onnx: it has 2 outputs \(output0 \[1, 116, 8400\], output1 "
                                         r"\[1, 32, 160, 160\]\), the second one mask prototypes: "
                                         r"segmentation models are not supported"):
        load_detector_for(DetectorParams(model=str(segmentation_export(tmp_path / "seg.onnx", with_task=False))))


def test_a_pose_export_is_refused_as_pose(constant_model, tmp_path):
    person = {0: CLASS_NAMES[10]}  # one class, so the names would pass; the head is 4 + 1 + 17 x 3
    pose = constant_model(tmp_path / "pose.onnx", np.zeros((1, 56, 8400), np.float32), names=person,
                          extra_meta={"task": "pose", "kpt_shape": "[17, 3]"})
    with pytest.raises(ModelError, match=r"pose\.onnx: it is an Ultralytics pose model \(task=pose\): pose models "
                                         r"are not supported"):
        load_detector_for(DetectorParams(model=str(pose)))
    bare = constant_model(tmp_path / "bare.onnx", np.zeros((1, 56, 8400), np.float32), names=person)
    with pytest.raises(ModelError, match=r"bare\.onnx: 1 class names but 52 classes in its yolov8 output "
                                         r"\[1, 56, 8400\]; 51 channels more than classes is what a pose head "
                                         r"adds: pose models are not supported"):
        load_detector_for(DetectorParams(model=str(bare)))


def test_a_two_output_detector_is_refused_by_rule(tmp_path):
    """Boxes and scores in separate outputs: the layout table reads one output, so this one must not run."""
    boxes = np.zeros((1, 300, 4))
    scores = np.zeros((1, 300, 13))
    boxes[0, 0], scores[0, 0, 1] = (10, 10, 60, 60), 0.9
    path = multi_output_model(tmp_path / "two.onnx", {"boxes": boxes, "scores": scores},
                              {"names": repr({i: CLASS_NAMES[i + 1] for i in range(13)})})
    with pytest.raises(ModelError) as exc:
        load_detector_for(DetectorParams(model=str(path)))
    message = one_line_refusal(exc)
    assert message.startswith(f"model {path}: it has 2 outputs (boxes [1, 300, 4], scores [1, 300, 13]); "
                              f"hazviz reads detection models with one output")
    assert "segmentation" not in message


@pytest.mark.parametrize("command", [["run", "--frames", "0:3", "--save", "{tmp}/x.rrd"],
                                     ["eval", "--frames", "0:3", "--workers", "2", "--mode", "rectified",
                                      "--json", "{tmp}/x.json"],
                                     ["bench", "--count", "1"]],  # two pipelines: defaults and the paper's
                         ids=["run", "eval-2-workers", "bench"])
def test_model_warnings_print_once_with_the_prefix_in_every_command(constant_model, tmp_path, capfd, command):
    """A model without names at a tile size it does not take: two warnings, each once, however many
    frames and worker processes."""
    model = constant_model(tmp_path / "fixed.onnx", np.zeros((1, 300, 6), np.float32), names={})
    argv = [a.format(tmp=tmp_path) for a in command]
    assert main([*argv, "--model", str(model), "--set", "tiles.tile_size=416", "-q"]) == 0
    err = capfd.readouterr().err
    for warning in (f"hazviz: warning: model {model} has no class names; class i is taken as category i + 1",
                    f"hazviz: warning: model {model} takes a fixed 640x640 input: each 416 px tile is scaled 1.54x"):
        assert err.count(warning) == 1, err
    assert err.count("has no class names") == 1 and err.count("takes a fixed 640x640 input") == 1, err


@pytest.mark.parametrize("output,meta,layout,floor", [
    # YOLO26's default export from Ultralytics 8.4.142 on: the one-to-many raw head, [1, 4 + nc, N]
    (np.zeros((1, 17, 8400)), {"end2end": "False"}, "yolov8", None),
    # YOLO26 with nms=False (and YOLOv10 by default): the one-to-one head, top 300, every score kept
    (np.zeros((1, 300, 6)), {"end2end": "True", "args": "{'nms': False}"}, "xyxy_score_class", None),
    # nms=True: in-graph NMS at the export's conf
    (np.zeros((1, 300, 6)), {"args": "{'nms': True}"}, "xyxy_score_class", 0.25),
], ids=["yolo26-default", "yolo26-nms-false", "nms-true"])
def test_the_readme_layout_table_rows_load(constant_model, tmp_path, output, meta, layout, floor):
    names = {i: CLASS_NAMES[i + 1] for i in range(13)}
    path = constant_model(tmp_path / "m.onnx", output.astype(np.float32), names=names,
                          extra_meta={"task": "detect", "imgsz": "[640, 640]", **meta})
    det = load_detector_for(DetectorParams(model=str(path)))
    assert (det.layout, det.score_floor, len(det.class_names)) == (layout, floor, 13)

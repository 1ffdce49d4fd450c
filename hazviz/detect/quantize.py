"""int8 static quantisation of an ONNX detector, calibrated on canonical crops the generator renders.

    python -m hazviz.detect.quantize IN.onnx OUT.onnx [--crops 200] [--seed 7] [--check 100]
        [--weights uint8|int8] [--reduce-range]

onnxruntime's QDQ tooling (``quantize_static``) inserts QuantizeLinear/DequantizeLinear pairs
around the convolutions; onnxruntime then fuses them into int8 kernels (VNNI/AMX where the CPU has
them). Only the network is quantised: the in-graph decoding (sigmoid, peak max-pool, top-K, box
arithmetic) stays float, and so do the two head convolutions, whose outputs are the scores and
box sizes (``--heads`` quantises them too).

Weights are uint8 by default (see :data:`WEIGHT_TYPES`), so that the fused kernels compute the
exact integer arithmetic on every x86 CPU, with or without VNNI: the same model gives the same
detections everywhere, and :func:`exact_arithmetic_detector` is the reference that shows it.

Calibration crops are rendered in memory by :mod:`hazviz.synth.yolo` exactly as the training
crops are (fronto-parallel boards, photometric augmentation), from a seed of their own, so the
same command on the same model gives the same file on every CPU up to float rounding (the
calibration's float runs and OpenCV's SIMD paths round a little differently: about 1e-6 of a
calibrated scale). After writing, the command runs both models on ``--check`` fresh crops and
prints how well their detections agree (:func:`agreement`), and how well this CPU's int8 kernels
agree with the exact integer arithmetic, so a quantisation that broke the model, or kernels that
saturate, are visible at once.
"""

from __future__ import annotations

import argparse
import hashlib
import sys
import tempfile
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Iterator, Sequence

import numpy as np

from hazviz.errors import ModelError

if TYPE_CHECKING:
    from hazviz.detect.onnx import OnnxDetector

CALIBRATION_SEED = 7  # not the training seed: calibration crops are new to the model
CHECK_SEED = 8
SOURCE_KEY = "quantized_from_sha256"  # metadata: the float model this copy was made from
# Tensors fed to the network: the op types whose weights and activations become int8.
QUANTISED_OPS = ("Conv", "Relu", "Resize", "Add")
# Weight types, the default first. Activations are uint8, and x86 CPUs without VNNI (AVX2, and
# AVX-512 before VNNI) multiply uint8 by int8 with VPMADDUBSW, which adds pairs of products into
# int16 and saturates (2 * 255 * 127 > 32767): int8 weights give other, worse detections on those
# CPUs than on VNNI ones. uint8 weights run kernels that widen to int16 before multiplying and
# accumulate in int32, exact on every CPU. int8 with ``reduce_range`` (7-bit weights) is exact too,
# at half the weight resolution; plain int8 is exact only on VNNI CPUs.
WEIGHT_TYPES = ("uint8", "int8")


def canonical_crops(count: int, seed: int = CALIBRATION_SEED) -> list[np.ndarray]:
    """``count`` (320, 320, 3) uint8 RGB canonical crops rendered like the training set's."""
    from hazviz.synth.render import render
    from hazviz.synth.yolo import augment, crop_jobs, crop_scene

    crops = []
    for job in crop_jobs(Path("."), "val", count, seed):
        rng = np.random.default_rng(job.seed)
        scene = crop_scene(job, rng)
        crops.append(augment(render(scene, rng).rgb, rng))
    return crops


@dataclass
class _Reader:
    """onnxruntime's CalibrationDataReader protocol over a list of crops, one per batch."""

    name: str
    crops: list[np.ndarray]
    position: int = 0

    def get_next(self) -> dict[str, np.ndarray] | None:
        if self.position >= len(self.crops):
            return None
        self.position += 1
        from hazviz.detect.onnx import to_input

        return {self.name: to_input([self.crops[self.position - 1]])}

    def rewind(self) -> None:
        self.position = 0

    def __iter__(self) -> Iterator[dict[str, np.ndarray]]:
        self.rewind()
        while (item := self.get_next()) is not None:
            yield item


def network_nodes(model_path: Path, heads: bool = False) -> list[str]:
    """Names of the network's nodes of :data:`QUANTISED_OPS`, the decoding's excluded.

    A *head* is a Conv whose output no network op reads (the heatmap logits and the box
    regression feed the decoding). Everything upstream of the heads' inputs is the network.
    With ``heads`` False the head convolutions stay float: their outputs are scores and box
    sizes, where int8 steps would show directly in the detections.
    """
    import onnx

    graph = onnx.load(str(model_path)).graph
    producers = {out: node for node in graph.node for out in node.output}
    network_ops = set(QUANTISED_OPS)
    readers: dict[str, set[str]] = {}
    for node in graph.node:
        for tensor in node.input:
            readers.setdefault(tensor, set()).add(node.op_type)
    head_nodes = [n for n in graph.node if n.op_type == "Conv" and not (readers.get(n.output[0], set()) & network_ops)]
    seen: set[str] = {n.name for n in head_nodes} if heads else set()
    stack = [t for n in head_nodes for t in n.input]
    while stack:
        node = producers.get(stack.pop())
        if node is None or node.name in seen:
            continue
        seen.add(node.name)
        stack.extend(node.input)
    return [n.name for n in graph.node if n.name in seen and n.op_type in QUANTISED_OPS]


def file_sha256(path: Path) -> str:
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()


def quantize(src: Path, dst: Path, crops: int = 200, seed: int = CALIBRATION_SEED, heads: bool = False,
             weights: str = WEIGHT_TYPES[0], reduce_range: bool = False) -> Path:
    """Write the int8 QDQ copy of the detector ``src`` to ``dst`` (see the module docstring), with
    per-channel ``weights`` of :data:`WEIGHT_TYPES`, 7-bit where ``reduce_range``."""
    import onnx
    from onnxruntime.quantization import CalibrationMethod, QuantFormat, QuantType, quantize_static
    from onnxruntime.quantization.shape_inference import quant_pre_process

    src, dst = Path(src), Path(dst)
    if weights not in WEIGHT_TYPES:
        raise ModelError(f"weights {weights!r}: choose from {', '.join(WEIGHT_TYPES)}")
    if not src.is_file():
        raise ModelError(f"model {src}: no such file")
    model = onnx.load(str(src))
    name = model.graph.input[0].name
    dst.parent.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory() as tmp:
        pre = Path(tmp) / "pre.onnx"
        # Shape inference and the float optimisations (BatchNorm folding, constant folding) first,
        # as onnxruntime recommends: calibration then sees the tensors the int8 kernels will get.
        quant_pre_process(str(src), str(pre), skip_symbolic_shape=True)
        quantize_static(str(pre), str(dst), _Reader(name, canonical_crops(crops, seed)),
                        quant_format=QuantFormat.QDQ, activation_type=QuantType.QUInt8,
                        weight_type=QuantType.QUInt8 if weights == "uint8" else QuantType.QInt8,
                        per_channel=True, reduce_range=reduce_range,
                        calibrate_method=CalibrationMethod.MinMax,
                        nodes_to_quantize=network_nodes(pre, heads), op_types_to_quantize=list(QUANTISED_OPS))
    # quantize_static drops custom metadata on some versions: the detector needs names/stride/layout
    out = onnx.load(str(dst))
    have = {p.key for p in out.metadata_props}
    for prop in model.metadata_props:
        if prop.key not in have:
            out.metadata_props.add(key=prop.key, value=prop.value)
    # A copy that names its source: a test tells a stale int8 model (float model retrained) by this
    out.metadata_props.add(key=SOURCE_KEY, value=file_sha256(src))
    entry = {p.key: p for p in out.metadata_props}.get("description")
    bits = "7-bit " if reduce_range else ""
    note = f" (int8 QDQ, {bits}{weights} weights, calibrated on {crops} canonical crops, seed {seed})"
    if entry is not None and not entry.value.endswith(note):
        entry.value += note
    onnx.save(out, str(dst))
    return dst


def exact_arithmetic_detector(path: Path) -> OnnxDetector:
    """The detector ``path`` run with onnxruntime's graph optimisations off.

    Unfused, each DequantizeLinear -> Conv -> QuantizeLinear runs in float on the dequantised
    values: the integer products and sums exactly (up to float rounding), without any CPU's int8
    kernel. The shipped model's detections must match these on every CPU.
    """
    import onnxruntime as ort

    from hazviz.detect.loading import load_detector_for
    from hazviz.params import DetectorParams

    detector = load_detector_for(DetectorParams(model=str(path)))
    options = ort.SessionOptions()
    options.intra_op_num_threads = detector.session.get_session_options().intra_op_num_threads
    options.graph_optimization_level = ort.GraphOptimizationLevel.ORT_DISABLE_ALL
    options.log_severity_level = 3
    detector.session = ort.InferenceSession(str(path), sess_options=options, providers=detector.session.get_providers())
    return detector


def agreement(reference: object, candidate: object, images: Sequence[np.ndarray], confidence: float = 0.3,
              iou: float = 0.5, margin: float = 0.05) -> dict[str, float]:
    """How well ``candidate``'s detections reproduce ``reference``'s on ``images``.

    A box either model is sure of (score >= ``confidence + margin``) must be found by the other
    model at IoU >= ``iou`` with the same class and a score of at least ``confidence - margin``:
    a box scoring right at the threshold may fall on either side of it after quantisation, and
    that is not a disagreement. Returns the share of the reference's sure boxes found
    (``recall``), the share of the candidate's sure boxes found (``precision``), the median and
    largest score difference of the matched pairs, and the count of the reference's sure boxes.
    """
    from hazviz.detect.boxes import box_iou

    low = max(confidence - margin, 0.0)
    ref = reference.detect(list(images), low, 0.5)  # type: ignore[attr-defined]
    new = candidate.detect(list(images), low, 0.5)  # type: ignore[attr-defined]
    sure = confidence + margin
    n_ref = n_new = hit_ref = hit_new = 0
    diffs: list[float] = []
    for a, b in zip(ref, new):
        strong_a, strong_b = a.scores >= sure, b.scores >= sure
        n_ref, n_new = n_ref + int(strong_a.sum()), n_new + int(strong_b.sum())
        if not len(a) or not len(b):
            continue
        overlap = box_iou(a.boxes, b.boxes) * (a.classes[:, None] == b.classes[None, :])
        best = overlap.argmax(1)
        found_a = overlap[np.arange(len(a)), best] >= iou
        hit_ref += int((found_a & strong_a).sum())
        hit_new += int(((overlap.max(0) >= iou) & strong_b).sum())
        diffs += list(np.abs(a.scores[found_a] - b.scores[best[found_a]]))
    return {"recall": hit_ref / max(n_ref, 1), "precision": hit_new / max(n_new, 1),
            "score_diff_median": float(np.median(diffs)) if diffs else 0.0,
            "score_diff_max": float(np.max(diffs)) if diffs else 0.0, "boxes": float(n_ref)}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m hazviz.detect.quantize", description=__doc__.splitlines()[0],
                                     allow_abbrev=False)
    parser.add_argument("model", type=Path, help="float ONNX detector")
    parser.add_argument("out", type=Path, help="int8 QDQ model to write")
    parser.add_argument("--crops", type=int, default=200, help="calibration crops")
    parser.add_argument("--seed", type=int, default=CALIBRATION_SEED, help="calibration crops' seed")
    parser.add_argument("--check", type=int, default=100, help="fresh crops to compare both models on (0: skip)")
    parser.add_argument("--heads", action="store_true", help="also quantise the head convolutions")
    parser.add_argument("--weights", choices=WEIGHT_TYPES, default=WEIGHT_TYPES[0],
                        help="weight type: uint8 is exact on every x86 CPU; int8 saturates on CPUs without VNNI "
                             "unless --reduce-range")
    parser.add_argument("--reduce-range", action="store_true", help="7-bit weights")
    args = parser.parse_args(argv)
    from hazviz.detect.loading import load_detector_for
    from hazviz.params import DetectorParams

    try:
        reference = load_detector_for(DetectorParams(model=str(args.model)))  # a bad model fails here, before the calibration
        quantize(args.model, args.out, args.crops, args.seed, args.heads, args.weights, args.reduce_range)
        print(f"wrote {args.out} ({args.out.stat().st_size / 1e6:.2f} MB, from {args.model.stat().st_size / 1e6:.2f} MB)")
        if args.check:
            quantised = load_detector_for(DetectorParams(model=str(args.out)))
            crops = canonical_crops(args.check, CHECK_SEED)
            for what, ref in (("int8 vs float", reference), ("this CPU's int8 kernels vs exact integer arithmetic",
                                                             exact_arithmetic_detector(args.out))):
                a = agreement(ref, quantised, crops)
                print(f"on {args.check} fresh canonical crops, {what}: {a['recall']:.3f} of {a['boxes']:.0f} boxes "
                      f"found again (same class, IoU >= 0.5), precision {a['precision']:.3f}, score difference "
                      f"median {a['score_diff_median']:.3f}, max {a['score_diff_max']:.3f}")
    except ModelError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

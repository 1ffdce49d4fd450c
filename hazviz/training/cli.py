"""``hazviz train``: the canonical-view CenterNet detector (:mod:`.model`), trained on
fronto-parallel crops only (:mod:`.data`) by :mod:`.loop`, exported to ONNX by :mod:`.export`.

A run writes its best model to ``--out`` (default ``WORKDIR/best.onnx``), never over the shipped
model, and its checkpoint and history to ``--workdir``.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np

from hazviz.detect.onnx import DEFAULT_MODEL
from hazviz.errors import DatasetError, OutputError
from hazviz.training.data import DEFAULT_DATA, CanonicalSet, degraded_copy
from hazviz.training.export import validate_onnx
from hazviz.training.loop import start_run, train_for_budget

DEFAULT_OUT_NAME = "best.onnx"  # in --workdir: a training run never writes into the installed package


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--data", type=Path, default=DEFAULT_DATA, help="YOLO export of canonical crops (images/{train,val})")
    parser.add_argument("--out", type=Path, default=None,
                        help=f"ONNX file written with the best validation mAP50 (default: WORKDIR/{DEFAULT_OUT_NAME}); "
                             "never the shipped model")
    parser.add_argument("--minutes", type=float, default=40.0, help="wall-clock budget; the learning rate anneals over it")
    parser.add_argument("--export-every", type=float, default=5.0, help="minutes between checkpoint + ONNX export + validation")
    parser.add_argument("--batch", type=int, default=16)
    parser.add_argument("--crop", type=int, default=256,
                        help="training crop side (px, multiple of 8) cut from the jittered image; the scale is unchanged")
    parser.add_argument("--lr", type=float, default=2e-3)
    parser.add_argument("--smear-max", type=float, default=6.0,
                        help="largest one-axis resolution loss of the blur jitter (1 = off; 75 deg yaw needs ~5)")
    parser.add_argument("--threads", type=int, default=2, help="torch threads (the CPU is shared)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--resume", type=Path, default=None, help="checkpoint (.pt) to continue from")
    parser.add_argument("--init-onnx", type=Path, default=None,
                        help="fine-tune from this exported model's weights (BatchNorms frozen)")
    parser.add_argument("--photometric", type=float, default=1.0,
                        help="strength of the photometric degradations (0 = off, 1 = the default mix)")
    parser.add_argument("--workdir", type=Path, default=Path("data/train"), help="checkpoints and the history")
    parser.add_argument("--evaluate", type=Path, nargs="+", default=None, metavar="MODEL",
                        help="only validate these ONNX models on the clean and the photometrically degraded "
                             "validation crops (seed 0, strength --photometric), and exit")


def evaluate_models(models: list[Path], data: Path, strength: float) -> int:
    """Print each model's validation mAP50 on the clean and the degraded crops."""
    val = CanonicalSet(data, "val")
    if not len(val):
        raise DatasetError(f"{data}: no YOLO validation crops (images/val)")
    degraded = degraded_copy(val, strength)
    for model in models:
        clean, _ = validate_onnx(model, val)
        bad, _ = validate_onnx(model, degraded)
        print(f"{model}: val mAP50 {clean:.4f} clean, {bad:.4f} degraded (strength {strength}, {len(val)} crops)", flush=True)
    return 0


def output_path(out: Path | None, workdir: Path) -> Path:
    """Where ``hazviz train`` writes its best model: ``out``, or ``workdir/best.onnx``.

    Raises OutputError for the shipped model's own file: a run would replace it in the installed
    package, and with it every result that names it.
    """
    path = Path(out) if out is not None else Path(workdir) / DEFAULT_OUT_NAME
    if path.resolve() == DEFAULT_MODEL.resolve():
        raise OutputError(f"--out {path}: that is the shipped model inside the package; train to another file "
                         f"(default {Path(workdir) / DEFAULT_OUT_NAME}), try it with --model, and copy it over "
                         f"the shipped one by hand to ship it")
    return path


def main(args: argparse.Namespace) -> int:
    args.out = output_path(args.out, args.workdir)
    if args.evaluate:
        return evaluate_models(args.evaluate, args.data, args.photometric)
    import torch  # without it, hazviz.cli names the train extra and how to install it

    torch.set_num_threads(args.threads)
    torch.set_num_interop_threads(1)
    torch.manual_seed(args.seed)
    rng = np.random.default_rng(args.seed)
    args.workdir.mkdir(parents=True, exist_ok=True)
    train, val = load_crops(args.data)
    run = start_run(args)
    print(f"model: {run.n_params / 1e6:.3f} M parameters, {args.minutes:.0f} min budget, torch threads {args.threads}", flush=True)
    return train_for_budget(run, args, train, val, rng)


def load_crops(data: Path) -> tuple[CanonicalSet, CanonicalSet]:
    """The training and validation crops of the YOLO export ``data``; DatasetError without training crops."""
    t_load = time.time()
    train = CanonicalSet(data, "train")
    val = CanonicalSet(data, "val")
    if not len(train):
        raise DatasetError(f"{data}: no YOLO training crops (expected {data}/images/train/*.jpg "
                           f"with labels/train/*.txt; write them with hazviz synth --protocol canonical)")
    n_boxes = sum(len(b) for b in train.boxes)
    print(f"data {data}: {len(train)} train images ({n_boxes} signs), {len(val)} val images, "
          f"loaded in {time.time() - t_load:.0f} s", flush=True)
    return train, val

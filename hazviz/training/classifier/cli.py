"""The command line of ``python -m hazviz.training.classifier``: ``train``, ``measure``,
``sign-free`` and ``cost``."""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Sequence

import hazviz.training.classifier as package
from hazviz.detect.classify import DEFAULT_CLASSIFIER
from hazviz.training.classifier.measure import cost, measure, sign_free
from hazviz.training.classifier.train import train


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m hazviz.training.classifier", description=package.__doc__.split("\n\n")[0],
                                     allow_abbrev=False)
    sub = parser.add_subparsers(dest="command", required=True)
    t = sub.add_parser("train", allow_abbrev=False, help="train the crop classifier")
    t.add_argument("--data", type=Path, default=Path("data/canonical/yolo"),
                   help="YOLO export of canonical crops (hazviz synth OUT --protocol canonical writes OUT/yolo)")
    t.add_argument("--out", type=Path, default=Path("data/classifier/classifier.onnx"),
                   help="the ONNX file (copy it over the shipped one by hand to ship it)")
    t.add_argument("--workdir", type=Path, default=Path("data/classifier"))
    t.add_argument("--cpu-minutes", type=float, default=12.0, help="CPU-time budget of the training loop")
    t.add_argument("--validate-every", type=float, default=3.0, help="CPU minutes between export + validation")
    t.add_argument("--composites", type=int, default=1200, help="placards-on-photos composites (each with its twin)")
    t.add_argument("--textures", type=int, default=36, help="generator textures for the background class")
    t.add_argument("--batch", type=int, default=48, help="samples drawn per step (their skull twins come along)")
    t.add_argument("--lr", type=float, default=3e-3)
    t.add_argument("--threads", type=int, default=1)
    t.add_argument("--seed", type=int, default=0)
    t.add_argument("--strength", type=float, default=0.8, help="strength of the crops' photometric degradation")
    t.add_argument("--ramp", type=float, default=0.35,
                   help="share of the budget over which the degradation ramps up from none to --strength")
    t.add_argument("--stem-stride", type=int, default=2, choices=(1, 2), help="stride of the first convolution")
    m = sub.add_parser("measure", allow_abbrev=False, help="rectified AP50 per class without and with the classifier")
    m.add_argument("datasets", type=Path, nargs="+")
    m.add_argument("--model", type=Path, default=DEFAULT_CLASSIFIER)
    m.add_argument("--confidence", type=float, default=0.01)
    m.add_argument("--json", type=Path, default=None)
    m.add_argument("--rules", action="store_true", help="also every score rule at every --classify-from")
    m.add_argument("--classify-from", type=float, nargs="+", default=[0.05, 0.1, 0.2])
    f = sub.add_parser("sign-free", allow_abbrev=False, help="detections per sign-free frame without and with the classifier")
    f.add_argument("--model", type=Path, default=DEFAULT_CLASSIFIER)
    f.add_argument("--threshold", type=float, default=0.45, help="the display threshold (detector.confidence)")
    f.add_argument("--photo", type=Path, nargs="*", default=[], help="more sign-free photographs")
    f.add_argument("--source", nargs="*", default=[],
                   help="RGB-D sources; of an annotated one only the frames without signs are run")
    f.add_argument("--detector", type=Path, default=None,
                   help="the detector's ONNX file (default: the shipped detector)")
    c = sub.add_parser("cost", allow_abbrev=False, help="ms per frame the classifier adds (pipeline at the defaults, off vs on)")
    c.add_argument("source", nargs="?", default=None, help="a source (default: the bundled sample)")
    c.add_argument("--model", type=Path, default=DEFAULT_CLASSIFIER)
    c.add_argument("--repeat", type=int, default=3)
    args = parser.parse_args(argv)
    if args.command == "train":
        if args.out.resolve() == DEFAULT_CLASSIFIER.resolve():
            parser.error(f"--out {args.out}: that is the shipped model; train to another file and copy it by hand")
        args.out.parent.mkdir(parents=True, exist_ok=True)
        return train(args)
    return {"measure": measure, "sign-free": sign_free, "cost": cost}[args.command](args)


"""``train``: the classifier's training loop, budgeted in CPU time, with a periodic ONNX export
and validation through :class:`hazviz.detect.classify.CropClassifier`."""

from __future__ import annotations

import argparse
import json
import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from hazviz.detect.classify import CropClassifier
from hazviz.training.classifier.batches import make_batch, sampling_weights
from hazviz.training.classifier.labels import MARGIN, NAMES, SIZE
from hazviz.training.classifier.model import build_model, export_onnx, validate
from hazviz.training.classifier.samples import CropSet, build_sets
from hazviz.training.loop import scheduled_lr

WARMUP_STEPS = 50
LOG_EVERY = 50  # steps between loss lines
METADATA = {"names": repr(dict(enumerate(NAMES))), "imgsz": f"[{SIZE}, {SIZE}]", "margin": str(MARGIN),
            "task": "classify", "license": "MIT", "author": "hazviz",
            "description": "hazviz canonical-crop classifier: the 13 placards and background (canonical views only)"}


@dataclass
class ClassifierRun:
    """What the loop carries from step to step.

    Attributes:
        model, opt: the torch model and its AdamW optimiser.
        train_set, val_set, weights: the samples and the training samples' draw probabilities.
        check: (N, S, S, 3) uint8 validation crops each export is checked on against torch.
        rng: the draws of batches, jitter and degradation.
        cpu0, wall0, train_cpu0: CPU and wall clocks at the start, CPU clock when the loop began.
        step, losses, history: steps taken, losses since the last loss line, one record per export.
    """

    model: Any
    opt: Any
    train_set: CropSet
    val_set: CropSet
    weights: np.ndarray
    check: np.ndarray
    rng: np.random.Generator
    cpu0: float
    wall0: float
    train_cpu0: float
    step: int = 0
    losses: list[float] = field(default_factory=list)
    history: list[dict[str, Any]] = field(default_factory=list)


def train(args: argparse.Namespace) -> int:
    """Build the samples, train for ``args.cpu_minutes`` of CPU time and export to ``args.out``."""
    import torch

    torch.set_num_threads(args.threads)
    torch.set_num_interop_threads(1)
    torch.manual_seed(args.seed)
    rng = np.random.default_rng(args.seed)
    args.workdir.mkdir(parents=True, exist_ok=True)
    cpu0, wall0 = time.process_time(), time.time()
    train_set, val_set = build_samples(args, cpu0)
    run = start_run(args, train_set, val_set, rng, cpu0, wall0)
    return train_for_budget(run, args)


def build_samples(args: argparse.Namespace, cpu0: float) -> tuple[CropSet, CropSet]:
    """The training and validation samples, the shipped detector's boxes among them."""
    from hazviz.detect.loading import load_detector_for
    from hazviz.params import DetectorParams

    detector = load_detector_for(DetectorParams(), threads=args.threads)
    train_set, val_set = build_sets(args.data, args.seed, args.composites, args.textures, detector)
    print(f"samples: train {len(train_set)} {train_set.counts()}; val {len(val_set)} {val_set.counts()}; "
          f"built in {time.process_time() - cpu0:.0f} s CPU", flush=True)
    return train_set, val_set


def start_run(args: argparse.Namespace, train_set: CropSet, val_set: CropSet, rng: np.random.Generator,
              cpu0: float, wall0: float) -> ClassifierRun:
    """A new model with its optimiser, the draw probabilities and the export check crops."""
    import torch

    model = build_model(stem_stride=args.stem_stride).to(memory_format=torch.channels_last)
    opt = torch.optim.AdamW(model.parameters(), lr=args.lr, weight_decay=5e-4)
    weights = sampling_weights(train_set.labels, train_set.twin)
    train_cpu0 = time.process_time()
    check, _ = make_batch(val_set, np.arange(min(32, len(val_set))), rng, augment=False)
    return ClassifierRun(model, opt, train_set, val_set, weights, check, rng, cpu0, wall0, train_cpu0)


def train_for_budget(run: ClassifierRun, args: argparse.Namespace) -> int:
    """Step until ``args.cpu_minutes`` of CPU time are spent (the learning rate anneals over
    them), exporting and validating every ``args.validate_every`` CPU minutes and at the end."""
    budget = args.cpu_minutes * 60
    next_val = args.validate_every * 60
    while True:
        used = time.process_time() - run.train_cpu0
        run.losses.append(train_step(run, args, min(used / budget, 1.0)))
        if run.step % LOG_EVERY == 0:
            print(f"step {run.step} cpu {used / 60:.1f} min wall {(time.time() - run.wall0) / 60:.1f} min "
                  f"lr {run.opt.param_groups[0]['lr']:.2e} loss {np.mean(run.losses):.3f}", flush=True)
            run.losses = []
        done = used >= budget
        if used >= next_val or done:
            next_val += args.validate_every * 60
            export_and_validate(run, args, used)
        if done:
            total = time.process_time() - run.cpu0
            print(f"done: {run.step} steps of {args.batch}, {total / 60:.1f} min CPU in all "
                  f"({(time.time() - run.wall0) / 60:.1f} min wall) -> {args.out} "
                  f"({args.out.stat().st_size / 1e6:.2f} MB)", flush=True)
            return 0


def train_step(run: ClassifierRun, args: argparse.Namespace, frac: float) -> float:
    """One optimiser step on a drawn batch at ``frac`` of the budget; returns its loss."""
    import torch

    for g in run.opt.param_groups:
        g["lr"] = scheduled_lr(args.lr, run.step, frac, WARMUP_STEPS)
    idx = run.rng.choice(len(run.train_set), args.batch, p=run.weights)
    # clean crops first, so the class digit is found before the degradations hide it half the time
    strength = args.strength * min(1.0, frac / args.ramp) if args.ramp > 0 else args.strength
    crops, labels = make_batch(run.train_set, idx, run.rng, strength=strength, twins=True)
    x = torch.from_numpy(np.ascontiguousarray(crops.transpose(0, 3, 1, 2))).float().div_(255)
    x = x.contiguous(memory_format=torch.channels_last)
    y = torch.from_numpy(labels)
    run.model.train()
    loss = torch.nn.functional.cross_entropy(run.model(x), y, label_smoothing=0.05)
    run.opt.zero_grad()
    loss.backward()
    run.opt.step()
    run.step += 1
    return loss.item()


def export_and_validate(run: ClassifierRun, args: argparse.Namespace, used: float) -> None:
    """Export to ``args.out``, validate it on the held-out samples and append the report to
    ``args.workdir/classifier_history.json``."""
    diff = export_onnx(run.model.eval(), args.out, METADATA, run.check)
    report = validate(CropClassifier(args.out), run.val_set)
    report.update(step=run.step, cpu_minutes=round(used / 60, 2), wall_minutes=round((time.time() - run.wall0) / 60, 1),
                  ort_vs_torch=diff)
    run.history.append(report)
    print("validation", json.dumps({k: v for k, v in report.items() if k != "counts"}), flush=True)
    (args.workdir / "classifier_history.json").write_text(json.dumps(run.history, indent=1) + "\n")

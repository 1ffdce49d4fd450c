"""The training loop of ``hazviz train``: batches, steps, the learning-rate schedule and the
periodic checkpoint + ONNX export + validation, within a wall-clock budget."""

from __future__ import annotations

import argparse
import json
import math
import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from hazviz.data.frame import CATEGORIES
from hazviz.safe_io import write_bytes, write_text
from hazviz.training.data import CanonicalSet, augment
from hazviz.training.export import METADATA, build_decoding_copy, export_onnx, load_onnx_weights, validate_onnx
from hazviz.training.model import box_loss, build_model, focal_loss, freeze_batchnorm, make_targets

LOG_EVERY = 25  # steps between loss lines
WARMUP_STEPS = 30


@dataclass
class TrainingRun:
    """What a run carries from step to step, and what its checkpoint holds.

    Attributes:
        model, opt: the torch model (decode off) and its AdamW optimiser.
        n_params: the model's parameter count.
        frozen_bn: BatchNorms stay in eval mode (a fine-tune from folded ONNX weights).
        elapsed0: seconds trained before this process (a resumed run).
        step, best, history: steps taken, the best validation mAP50 so far, one record per export.
    """

    model: Any
    opt: Any
    n_params: int
    frozen_bn: bool = False
    elapsed0: float = 0.0
    step: int = 0
    best: float = -1.0
    history: list[dict[str, Any]] = field(default_factory=list)


def start_run(args: argparse.Namespace) -> TrainingRun:
    """A new model, or the one ``--init-onnx`` or ``--resume`` names, with its optimiser."""
    import torch

    model = build_model(decode=False).to(memory_format=torch.channels_last)  # oneDNN trains faster this way
    opt = torch.optim.AdamW(model.parameters(), lr=args.lr, weight_decay=1e-4)
    run = TrainingRun(model, opt, sum(p.numel() for p in model.parameters()), frozen_bn=args.init_onnx is not None)
    if args.init_onnx is not None:
        load_onnx_weights(model, args.init_onnx)
        print(f"fine-tuning from {args.init_onnx}", flush=True)
    if args.resume:
        ck = torch.load(args.resume, map_location="cpu")
        run.frozen_bn = ck.get("frozen_bn", False)
        model.load_state_dict(ck["model"])
        opt.load_state_dict(ck["opt"])
        run.elapsed0, run.step, run.best, run.history = ck["elapsed_s"], ck["step"], ck["best"], ck["history"]
    return run


def train_for_budget(run: TrainingRun, args: argparse.Namespace, train: CanonicalSet, val: CanonicalSet,
                     rng: np.random.Generator) -> int:
    """Train for ``args.minutes`` of wall-clock time (the learning rate anneals over it), exporting
    every ``args.export_every`` minutes and at the end."""
    budget = args.minutes * 60
    start = time.time() - run.elapsed0
    next_export = run.elapsed0 + args.export_every * 60
    losses: list[tuple[float, float]] = []
    epoch = 0
    while True:
        if epoch:
            added = train.refresh()  # the export may still be writing crops
            if added:
                print(f"epoch {epoch}: {added} new training crops, {len(train)} in all", flush=True)
        order = rng.permutation(len(train))
        for b0 in range(0, len(order) - args.batch + 1, args.batch):
            elapsed = time.time() - start
            set_learning_rate(run, args.lr, min(elapsed / budget, 1.0))
            losses.append(train_step(run, *training_batch(train, order[b0:b0 + args.batch], rng, args)))
            if run.step % LOG_EVERY == 0:
                lh, lb = np.mean(losses, 0)
                losses = []
                print(f"step {run.step} epoch {epoch} {elapsed / 60:.1f} min lr {run.opt.param_groups[0]['lr']:.2e} "
                      f"heat {lh:.3f} box {lb:.3f}", flush=True)
            done = elapsed >= budget
            if elapsed >= next_export or done:
                next_export += args.export_every * 60
                run.best = checkpoint_and_export(run, args, val, elapsed)
            if done:
                print(f"done: {run.step} steps, {elapsed / 60:.1f} min, best val mAP50 {run.best:.4f} -> {args.out}", flush=True)
                return 0
        epoch += 1


def scheduled_lr(lr: float, step: int, frac: float, warmup_steps: int = WARMUP_STEPS) -> float:
    """The learning rate at ``step``: a linear warm-up over the first ``warmup_steps``, then a cosine
    from ``lr`` to 2 % of it at ``frac`` = 1 (the share of the budget spent)."""
    warm = min(1.0, (step + 1) / warmup_steps)
    return lr * warm * (0.02 + 0.98 * 0.5 * (1 + math.cos(math.pi * frac)))


def set_learning_rate(run: TrainingRun, lr: float, frac: float) -> None:
    """:func:`scheduled_lr` on every parameter group of the run's optimiser."""
    for g in run.opt.param_groups:
        g["lr"] = scheduled_lr(lr, run.step, frac)


def training_batch(train: CanonicalSet, indices: np.ndarray, rng: np.random.Generator, args: argparse.Namespace):
    """The augmented crops ``indices`` of ``train`` and their targets, as torch tensors:
    images (B, 3, S, S) float32 in 0..1 (channels-last), heatmaps (B, C, S/8, S/8), box
    regression (B, 4, S/8, S/8) and its weights (B, S/8, S/8), S = ``args.crop``."""
    import torch

    imgs, heats, regs, weights = [], [], [], []
    for i in indices:
        img, boxes = augment(train.images[i], train.boxes[i], rng, size=args.crop, smear_max=args.smear_max,
                             photometric=args.photometric)
        heat, reg, weight = make_targets(boxes, size=args.crop)
        imgs.append(img)
        heats.append(heat)
        regs.append(reg)
        weights.append(weight)
    x = torch.from_numpy(np.stack(imgs).transpose(0, 3, 1, 2).astype(np.float32) / 255)
    x = x.contiguous(memory_format=torch.channels_last)
    heat_t, reg_t, w_t = (torch.from_numpy(np.stack(a)) for a in (heats, regs, weights))
    return x, heat_t, reg_t, w_t


def train_step(run: TrainingRun, x, heat_t, reg_t, w_t) -> tuple[float, float]:
    """One optimiser step on a batch; returns its (heatmap, box) losses."""
    import torch

    run.model.train()
    if run.frozen_bn:
        freeze_batchnorm(run.model)
    heat_p, reg_p = run.model(x)
    l_heat = focal_loss(heat_p, heat_t)
    l_box = box_loss(reg_p, reg_t, w_t)
    loss = l_heat + 2.0 * l_box
    run.opt.zero_grad()
    loss.backward()
    torch.nn.utils.clip_grad_norm_(run.model.parameters(), 10.0)
    run.opt.step()
    run.step += 1
    return l_heat.item(), l_box.item()


def checkpoint_and_export(run: TrainingRun, args: argparse.Namespace, val: CanonicalSet, elapsed: float) -> float:
    """Save a checkpoint, export ONNX, validate it; keep it at ``args.out`` when it is the best so
    far. Returns the best validation mAP50."""
    import torch

    if val.refresh():
        print(f"{len(val)} validation crops", flush=True)
    latest = args.workdir / "latest.onnx"
    try:
        diffs = export_onnx(build_decoding_copy(run.model), latest, METADATA, check_image=val.images[0] if len(val) else None)
    except AssertionError as exc:  # keep training; this export is not shipped
        print(f"export at {elapsed / 60:.1f} min failed its onnxruntime check: {exc}", flush=True)
        return run.best
    t0 = time.time()
    map50, per_class = validate_onnx(latest, val) if len(val) else (0.0, {})
    record = {"step": run.step, "minutes": round(elapsed / 60, 2), "val_map50": round(map50, 4),
              "per_class_ap50": {CATEGORIES[c][0]: round(v, 4) for c, v in per_class.items()},
              "ort_vs_torch": diffs, "val_seconds": round(time.time() - t0, 1), "params": run.n_params}
    run.history.append(record)
    best = run.best
    if map50 > best:
        best = map50
        write_bytes(args.out, latest.read_bytes())
        record["shipped"] = True
    torch.save({"model": run.model.state_dict(), "opt": run.opt.state_dict(), "elapsed_s": elapsed, "step": run.step,
                "best": best, "history": run.history, "frozen_bn": run.frozen_bn}, args.workdir / "checkpoint.pt")
    from hazviz.eval.provenance import provenance

    doc = {**provenance(None, args.out if args.out.is_file() else None), "data": str(args.data),
           "arguments": {k: str(v) for k, v in vars(args).items() if k not in ("command",)}, "history": run.history}
    write_text(args.workdir / "history.json", json.dumps(doc, indent=1) + "\n")
    print(f"export at {elapsed / 60:.1f} min: val mAP50 {map50:.4f} (best {best:.4f}); ort-torch {diffs}; "
          f"per class {record['per_class_ap50']}", flush=True)
    return best

"""``hazviz sweep DATASET --grid "view.virtual_distance=0.8,1.2 tiles.overlap=0.25,0.5"``: evaluate
every point of a parameter grid with the same engine as ``hazviz eval``, and write one table and one plot.
"""

from __future__ import annotations

import argparse
import itertools
import json
import logging
import sys
from pathlib import Path
from typing import Any, Callable, Sequence

from hazviz.data.frames import labelled_frames, select_frames
from hazviz.data.sources import FrameSource, SourceRef
from hazviz.data.sources.cli import add_source_arguments, source_ref
from hazviz.errors import INTERRUPTED_EXIT, ParamError
from hazviz.eval import report as rep
from hazviz.eval.cli import (check_outputs, common_arguments, engine_options, evaluate_param_sets, open_for_eval,
                             worker_count)
from hazviz.eval.modes import mode, parse_modes
from hazviz.eval.provenance import model_path, provenance
from hazviz.eval.render import markdown_rows
from hazviz.eval.runner import FrameOutcome, mode_report, scored_floor
from hazviz.params import Params, declarations, did_you_mean, spec_for
from hazviz.params_cli import from_cli
from hazviz.safe_io import write_text

log = logging.getLogger(__name__)



def configure_sweep(parser: argparse.ArgumentParser) -> None:
    add_source_arguments(parser)
    parser.add_argument("--grid", action="append", required=True, metavar='"KEY=V1,V2 KEY2=V1,V2"',
                        help="parameter grid: space-separated KEY=values (dotted keys such as view.virtual_distance, "
                             "or a unique bare name such as virtual_distance); repeatable")
    common_arguments(parser, "rectified")
    parser.add_argument("--markdown", metavar="OUT.md", help="write the table as markdown")


def resolve_key(name: str) -> str:
    """A parameter key from a dotted key, a unique bare name (``virtual_distance``) or
    ``<stage>_<name>`` (``tile_overlap``, ``view_virtual_distance``)."""
    if "." in name:
        return spec_for(name).key
    specs = list(declarations())
    matches = [s for s in specs if s.name == name]
    if not matches:
        matches = [s for s in specs if name in (f"{s.stage}_{s.name}", f"{s.stage.rstrip('s')}_{s.name}")]
    if len(matches) == 1:
        return matches[0].key
    if matches:
        raise ParamError(f"--grid: {name!r} is ambiguous: {', '.join(s.key for s in matches)}")
    raise ParamError(f"--grid: unknown parameter {name!r}{did_you_mean(name, [s.key for s in specs])}; "
                     f"`hazviz params` lists every parameter")


def parse_grid(texts: Sequence[str], base: Params) -> tuple[list[str], list[dict[str, Any]]]:
    """``["view.virtual_distance=0.8,1.2 tiles.overlap=0.25,0.5"]`` -> (keys, every grid point).

    Each point is ``{key: validated value}``; the points are the Cartesian product in the order given.
    """
    axes: dict[str, list[Any]] = {}
    for text in texts:
        for item in text.split():
            name, sep, values = item.partition("=")
            if not sep or not values:
                raise ParamError(f"--grid {item!r}: expected KEY=V1,V2,...")
            key = resolve_key(name.strip())
            if key == "detector.model":
                raise ParamError("--grid: sweep one model at a time (use --model)")
            if key in axes:
                raise ParamError(f"--grid: {key} is given twice")
            spec = spec_for(key)
            axes[key] = [spec.validate(v) for v in values.split(",") if v.strip()]
    if not axes:
        raise ParamError("--grid: no parameter given")
    keys = list(axes)
    points = [dict(zip(keys, combo)) for combo in itertools.product(*axes.values())]
    for point in points:
        base.update(point)  # cross-parameter checks, e.g. depth_min < depth_max
    return keys, points


def sweep(dataset: str | Path | SourceRef, base: Params, keys: Sequence[str], points: Sequence[dict[str, Any]],
          modes: Sequence[str], frames: Sequence[int] | None = None, workers: int = 1, progress: bool = True,
          detector: Any = None, engine: str = "local", address: str | None = None,
          on_runs: Callable[[list[dict[str, Any]]], None] | None = None,
          opened: tuple[FrameSource, dict[str, Any]] | None = None) -> list[dict[str, Any]]:
    """Evaluate every grid point: ``[{"point": {key: value}, "modes": {mode key: mode report}}]``.

    Locally, frames go to the workers and each worker runs all points on its frame, so RANSAC
    results are shared between points that change only view, tile, detector or merge parameters.
    On Ray every (point, frame chunk) is its own task, so a cluster runs the whole grid at once.
    ``on_runs`` sees the finished points (in grid order) each time one more is scored. ``opened``:
    as :func:`evaluate_dataset`.
    """
    ds, gt = opened if opened is not None else open_for_eval(dataset, required=True)
    frames = list(range(len(ds))) if frames is None else list(frames)
    param_sets = [base.update(p) for p in points]
    runs: dict[int, dict[str, Any]] = {}
    model = detector.path if detector is not None and hasattr(detector, "path") else model_path(base)

    def score(j: int, outcomes: list[FrameOutcome]) -> None:
        if not runs:
            scored_floor(outcomes, param_sets[j], model)  # said once, for the whole grid
        runs[j] = {"point": {k: points[j][k] for k in keys},
                   "modes": {mode(m).key: mode_report(gt, outcomes, m, param_sets[j].detector.confidence)
                             for m in modes}}
        if on_runs is not None:
            on_runs([runs[i] for i in sorted(runs)])

    evaluate_param_sets(SourceRef.of(dataset), frames, param_sets, modes, base.detector.model, workers, progress, detector=detector,
                        on_cell=score, engine=engine, address=address)
    return [runs[j] for j in sorted(runs)]


def main_sweep(args: argparse.Namespace) -> int:
    base = from_cli(args)
    keys, points = parse_grid(args.grid, base)
    modes = parse_modes(args.mode)
    source = source_ref(args)
    opened = open_for_eval(source, required=True)
    ds = opened[0]
    frames = labelled_frames(ds, select_frames(args.frames, len(ds)), args.frames)
    check_outputs([args.csv, args.markdown, args.plot, args.json], ds.root)
    log.info("sweep: %d points x %d frames x %d mode(s)", len(points), len(frames), len(modes))
    finished: list[dict[str, Any]] = []
    header = {**provenance(base), "dataset": str(ds.root), "frames": len(frames), "grid": keys, "points": len(points)}

    def write_tables(runs: list[dict[str, Any]]) -> list[Path]:
        """JSON and CSV of the points finished so far: rewritten as each one finishes, so a stopped
        sweep keeps them ("runs" then holds fewer than "points")."""
        written = []
        if args.csv:
            written.append(Path(args.csv))
            rep.write_csv(rep.sweep_rows(runs, keys), args.csv)
        if args.json:
            doc = {**header, "runs": runs}
            written.append(write_text(args.json, json.dumps(doc, indent=2) + "\n"))
        return written

    def on_runs(runs: list[dict[str, Any]]) -> None:
        finished[:] = runs
        write_tables(runs)

    interrupted = False
    try:
        runs = sweep(source, base, keys, points, modes, frames, worker_count(args), not args.quiet, on_runs=on_runs,
                     opened=opened, **engine_options(args))
    except KeyboardInterrupt:
        interrupted, runs = True, list(finished)
        print(f"sweep: interrupted; {len(runs)} of {len(points)} points finished", file=sys.stderr)
        if not runs:
            return INTERRUPTED_EXIT
    rows = rep.sweep_rows(runs, keys)
    text = markdown_rows(rows)
    print(text)
    written = write_tables(runs)
    if args.markdown:
        written.append(write_text(args.markdown, text))
    if args.plot:
        written.append(rep.plot_sweep(runs, keys, args.plot, dpi=args.dpi))
    for p in written:
        log.info("wrote %s", p)
    return INTERRUPTED_EXIT if interrupted else 0

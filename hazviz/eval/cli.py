"""``hazviz eval``: COCO evaluation of baseline vs. rectified detection.

``hazviz eval [DATASET] --mode all --json OUT.json --csv OUT.csv --plot OUT.png`` prints the
paper's Table 2 layout (per angle: baseline, baseline-tiled, ours) and writes the JSON report, the
COCO results file of each mode beside it (``OUT.<mode>.results.json``), a CSV and the AP50-vs-angle
plot. AP is scored on every detection down to ``detector.score_floor``; precision, recall and F1
at the display confidence stand beside it (see ``docs/evaluation.md``). ``--diagnose`` adds the
error breakdown (:mod:`hazviz.eval.errors`). A source without ground truth gets what can be
measured without it (:mod:`hazviz.eval.unannotated`). ``hazviz sweep`` (:mod:`hazviz.eval.sweep`)
runs the same evaluation over a parameter grid.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import logging
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Sequence

from hazviz.data.sources.folder import Dataset
from hazviz.errors import DatasetError, ParamError
from hazviz.data.frames import default_workers, labelled_frames, select_frames
from hazviz.data.sources import FrameSource, SourceRef, as_source
from hazviz.data.sources.base import sidecar_annotations
from hazviz.data.sources.cli import add_source_arguments, source_ref
from hazviz.errors import TARGET_MISSED_EXIT as TARGET_MISSED
from hazviz.eval import report as rep
from hazviz.eval.render import markdown_rows
from hazviz.eval.report_errors import error_plot_paths, plot_errors
from hazviz.eval.provenance import model_path, provenance
from hazviz.eval.modes import MODE_NAMES, mode, parse_modes
from hazviz.eval.runner import FrameOutcome, evaluate_frames, mode_report, results_of, scored_floor
from hazviz.flags import plot_dpi
from hazviz.params import Params
from hazviz.params_cli import add_cli_arguments, add_model_arguments, from_cli
from hazviz.pipeline import FrameTally
from hazviz.safe_io import STDOUT, check_writable, is_stream, refuse_input_overwrite, write_text

ENGINES = ("local", "ray")
log = logging.getLogger(__name__)


def common_arguments(parser: argparse.ArgumentParser, modes_default: str) -> None:
    parser.add_argument("--mode", default=modes_default,
                        help=f"all, or a comma list of {', '.join(MODE_NAMES)} (default: {modes_default})")
    add_cli_arguments(parser)
    add_model_arguments(parser)
    parser.add_argument("--workers", type=int, default=0, metavar="N",
                        help="frames evaluated in parallel processes (default: one per core)")
    parser.add_argument("--frames", metavar="A:B",
                        help="evaluate only these frames: A:B, A:B:STEP or N (Python slice rules; -3: is the last three)")
    parser.add_argument("--csv", metavar="OUT.csv", help="write the table as CSV")
    parser.add_argument("--plot", metavar="OUT.png", help="write AP50 against angle (.png, or .svg / .pdf for slides)")
    parser.add_argument("--dpi", type=plot_dpi, default=120, help="resolution of a PNG plot (default 120; 10-1200)")
    parser.add_argument("--json", metavar="OUT.json", help="write the full report as JSON")
    parser.add_argument("--engine", choices=ENGINES, default="local",
                        help="local: a process pool on this machine; ray: one Ray task per parameter set and frame "
                             "chunk (pip install -e '.[ray]'; see README, Scaling out) (default: local)")
    parser.add_argument("--address", default=None, metavar="ADDR",
                        help="--engine ray: 'local' starts a private Ray instance with --workers CPUs (the default), "
                             "'auto' joins the cluster started on this machine, HOST:PORT or ray://HOST:PORT another")


def configure_eval(parser: argparse.ArgumentParser) -> None:
    add_source_arguments(parser)
    common_arguments(parser, "all")
    parser.add_argument("--markdown", metavar="OUT.md", help="write the printed tables as markdown")
    parser.add_argument("--diagnose", action="store_true",
                        help="break down every false positive (class confusion, localisation, both, duplicate, "
                             "background) and miss of every mode, with the AP50 each kind costs and the confusion "
                             "matrix, and follow every GT sign through plane, scale, tiles, detector and merge "
                             "(rectified mode); with --json also writes OUT.diagnosis.json, with --plot "
                             "OUT.errors.png and OUT.confusion.png")
    parser.add_argument("--log", nargs="?", const="data/eval/eval.rrd", default=None, metavar="OUT.rrd",
                        help="also record every frame as hazviz run does (same entities and layout), with the "
                             "report and the plot, to an .rrd (default file: %(const)s; runs in one process)")
    parser.add_argument("--check", action="store_true",
                        help=f"exit with status {TARGET_MISSED} when a target of the targets table is not met")



def open_for_eval(dataset: str | Path | SourceRef, required: bool = False) -> tuple[FrameSource, dict[str, Any] | None]:
    """The source and its COCO ground truth; None without one, an error when ``required`` (a sweep
    compares AP)."""
    ds = as_source(dataset)
    if ds.coco is None and required:
        if isinstance(ds, Dataset):
            raise DatasetError(f"{ds.root / 'annotations.json'}: missing; sweep needs COCO ground truth")
        raise DatasetError(f"{ds.root}: no ground truth; sweep needs COCO annotations "
                           f"({sidecar_annotations(ds.root)} or --annotations FILE)")
    return ds, ds.coco


def worker_count(args: argparse.Namespace) -> int:
    if args.workers < 0:
        raise ParamError(f"--workers {args.workers}: must be 0 (one per core) or more")
    return args.workers or default_workers()


def engine_options(args: argparse.Namespace) -> dict[str, Any]:
    if args.address is not None and args.engine != "ray":
        raise ParamError(f"--address {args.address}: only --engine ray joins a cluster")
    return {"engine": args.engine, "address": args.address}


def evaluate_param_sets(dataset: str | Path | SourceRef, frames: Sequence[int], param_sets: Sequence[Params],
                        modes: Sequence[str], model: str = "", workers: int = 1, progress: bool = True,
                        detector: Any = None, on_outcome: Any = None, on_cell: Any = None, diagnose: bool = False,
                        engine: str = "local", address: str | None = None,
                        on_result: Any = None) -> list[list[FrameOutcome]]:
    """Every parameter set on ``frames`` with ``engine``: per set, its outcomes in ``frames`` order.

    ``on_cell(j, outcomes)`` sees each set as soon as it is complete: as it finishes on Ray, all
    at the end locally (where each worker runs every set on its frame). ``workers`` is the local
    pool's size, or the CPUs of a private Ray instance; a cluster has its own.
    """
    if engine == "ray":
        if on_result is not None:
            raise ParamError("--log records every frame in this process; it does not combine with --engine ray")
        if detector is not None:
            raise ParamError("--engine ray: every worker loads the detector from --model; an in-process one cannot travel")
        from hazviz.eval import ray_engine  # without Ray, hazviz.cli names the ray extra
        with ray_engine.ray_session(address, workers):
            return ray_engine.evaluate_cells(dataset, frames, param_sets, modes, model, diagnose=diagnose,
                                             progress=progress, on_outcome=on_outcome, on_cell=on_cell)
    if engine != "local":
        raise ParamError(f"--engine {engine!r}: choose {' or '.join(ENGINES)}")
    per_frame = evaluate_frames(dataset, frames, param_sets, modes, model, workers, progress, detector=detector,
                                on_outcome=on_outcome, diagnose=diagnose, on_result=on_result)
    per_cell = [[o[j] for o in per_frame] for j in range(len(param_sets))]
    for j, outcomes in enumerate(per_cell):
        if on_cell is not None:
            on_cell(j, outcomes)
    return per_cell


def evaluate_dataset(dataset: str | Path | SourceRef, params: Params, modes: Sequence[str], frames: Sequence[int] | None = None,
                     workers: int = 1, progress: bool = True, detector: Any = None, on_outcome: Any = None,
                     diagnose: bool = False, engine: str = "local", address: str | None = None,
                     on_result: Any = None, opened: tuple[FrameSource, dict[str, Any] | None] | None = None,
                     ) -> tuple[dict[str, Any], dict[str, list[dict[str, Any]]]]:
    """Evaluate one parameter set: ``(report, {mode key: COCO results})`` (see :mod:`hazviz.eval.report`).

    With ``diagnose`` each mode's report holds its error breakdown (:mod:`hazviz.eval.errors`) and
    the results hold ``"diagnosis"``: one record per GT sign (rectified mode). Without ground truth
    the report holds what can be measured (:mod:`hazviz.eval.unannotated`). ``engine`` and
    ``address``: as :func:`evaluate_param_sets`. ``opened``: the ``(source, ground truth)`` of
    ``dataset`` when the caller has opened it already.
    """
    ds, gt = opened if opened is not None else open_for_eval(dataset)
    frames = list(range(len(ds))) if frames is None else list(frames)
    diagnose = diagnose and gt is not None
    outcomes = evaluate_param_sets(SourceRef.of(dataset), frames, [params], modes, params.detector.model, workers, progress,
                                   detector=detector, on_outcome=on_outcome, diagnose=diagnose, engine=engine,
                                   address=address, on_result=on_result)[0]
    model = detector.path if detector is not None and hasattr(detector, "path") else model_path(params)
    report = {**provenance(params, model), "dataset": str(ds.root), "frames": len(outcomes),
              "ground_truth": gt is not None, "score_floor": scored_floor(outcomes, params, model)}
    confidence = params.detector.confidence
    if gt is None:
        from hazviz.eval.unannotated import measured_modes

        report["modes"] = measured_modes(outcomes, modes, confidence, ds.categories)
    else:
        report["modes"] = {mode(m).key: mode_report(gt, outcomes, m, confidence, errors=diagnose) for m in modes}
    results = {mode(m).key: results_of(outcomes, m) for m in modes}
    if diagnose and "rectified" in modes:
        results["diagnosis"] = [r for o in outcomes for r in o.diagnosis]
    return report, results


def results_path(json_path: str | Path, key: str) -> Path:
    """``OUT.json`` -> ``OUT.<mode key>.results.json``: the COCO results file beside the report."""
    p = Path(json_path)
    return p.with_name(f"{p.stem}.{key}.results.json")


def check_outputs(paths: Sequence[str | Path | None], dataset_root: Path) -> None:
    """Before minutes of computing: every output path is writable and none is the input dataset's."""
    refuse_input_overwrite(paths, dataset_root)
    for p in paths:
        if p is not None:
            check_writable(p)


def diagnosis_path(json_path: str | Path) -> Path:
    """``OUT.json`` -> ``OUT.diagnosis.json``: the per-sign diagnosis beside the report."""
    p = Path(json_path)
    return p.with_name(f"{p.stem}.diagnosis.json")


def eval_outputs(args: argparse.Namespace, modes: Sequence[str], diagnose: bool) -> list[str | Path | None]:
    """Every file ``hazviz eval`` with ``args`` will write (None for an output not asked for)."""
    outputs: list[str | Path | None] = [args.csv, args.plot, args.markdown, args.log]
    if args.plot and diagnose:
        outputs += error_plot_paths(args.plot)
    if args.json and is_stream(args.json):  # the report alone: its side files have no name to go beside
        outputs.append(args.json)
    elif args.json:
        p = Path(args.json)
        outputs += [p, *(results_path(p, mode(m).key) for m in modes)]
        outputs += [diagnosis_path(p)] if diagnose and "rectified" in modes else []
    if args.log and not args.plot:
        outputs.append(Path(args.log).with_suffix(".png"))
    return outputs


@dataclass(frozen=True)
class EvalOutcome:
    """What ``hazviz eval`` computed, ready to print and write.

    Attributes:
        report: the report (:func:`evaluate_dataset`).
        results: mode key -> its COCO results.
        diagnosis: one record per GT sign (rectified mode, with ``--diagnose``), else None.
        text: the printed tables, as markdown.
    """

    report: dict[str, Any]
    results: dict[str, list[dict[str, Any]]]
    diagnosis: list[dict[str, Any]] | None
    text: str


def eval_text(report: dict[str, Any], diagnosis: list[dict[str, Any]] | None) -> str:
    """The tables ``hazviz eval`` prints: the report, then where the rectified pipeline loses each
    sign when a diagnosis ran."""
    text = rep.markdown_report(report)
    if diagnosis is not None:
        from hazviz.eval.diagnose import summarize

        text += "\nWhere the rectified pipeline loses each sign:\n\n" + markdown_rows(summarize(diagnosis))
    return text


def write_eval(args: argparse.Namespace, outcome: EvalOutcome, diagnose: bool,
               logger: _EvalLogger | None) -> list[Path]:
    """Write the outputs ``args`` asks for (JSON and results, CSV, markdown, plots, recording); the
    paths written, in that order."""
    report, written = outcome.report, []
    if args.json:
        written.append(write_text(args.json, json.dumps(report, indent=2) + "\n"))
    if args.json and not is_stream(args.json):
        for key, res in outcome.results.items():
            written.append(write_text(results_path(args.json, key), json.dumps(res) + "\n"))
        if outcome.diagnosis is not None:
            written.append(write_text(diagnosis_path(args.json), json.dumps(outcome.diagnosis) + "\n"))
    if args.csv:
        written.append(Path(args.csv))
        rep.write_csv(rep.csv_rows(report), args.csv)
    if args.markdown:
        written.append(write_text(args.markdown, outcome.text))
    plot = args.plot
    if plot or logger:
        plot = rep.plot_report(report, plot or Path(args.log).with_suffix(".png"), dpi=args.dpi)
        written.append(plot)
    if args.plot and diagnose:
        written += plot_errors(report, *error_plot_paths(args.plot), dpi=args.dpi)
    if logger:
        written.append(logger.finish(report, plot))
    return written


def main_eval(args: argparse.Namespace) -> int:
    params = from_cli(args)
    modes = parse_modes(args.mode)
    source = source_ref(args)
    opened = open_for_eval(source)
    ds = opened[0]
    frames = labelled_frames(ds, select_frames(args.frames, len(ds)), args.frames)
    annotated = opened[1] is not None
    if not annotated:
        log.warning("%s: no ground truth; reporting what can be measured without it (detections per frame by "
                    "class and score, planes and tiles per frame), no AP", ds.root)
    diagnose = args.diagnose and annotated
    check_outputs(eval_outputs(args, modes, diagnose), ds.root)
    logger = _EvalLogger(args.log, ds) if args.log else None
    if logger and worker_count(args) > 1:
        log.info("--log: evaluating in this process (the recording needs each frame's pipeline result)")
    tally = FrameTally()

    def on_outcome(outcomes: list) -> None:
        tally.add(outcomes[0].index, outcomes[0].plane_reason)

    try:
        report, results = evaluate_dataset(source, params, modes, frames, worker_count(args), not args.quiet,
                                           on_outcome=on_outcome, diagnose=diagnose,
                                           on_result=logger.frame if logger else None, opened=opened,
                                           **engine_options(args))
    except BaseException:
        if logger:
            logger.abandon()
        raise
    diagnosis = results.pop("diagnosis", None)
    line = tally.summary() if "rectified" in modes else None  # only the rectified mode looks for planes
    if line:
        log.warning("%s", line)
    outcome = EvalOutcome(report, results, diagnosis, eval_text(report, diagnosis))
    print(outcome.text, file=sys.stderr if args.json == STDOUT else sys.stdout)  # stdout holds the JSON then
    for p in write_eval(args, outcome, diagnose, logger):
        log.info("wrote %s", p)
    return check_status(report) if args.check else 0


def check_status(report: dict[str, Any]) -> int:
    """``eval --check``: :data:`TARGET_MISSED` when a target of the report is not met, else 0."""
    targets = rep.check_targets(report)
    missed = [name for name, ok, _ in targets if ok is False]
    if missed:
        log.error("%d target(s) not met: %s", len(missed), "; ".join(missed))
        return TARGET_MISSED
    if not targets:
        log.warning("--check: no target is measurable on these frames (they need angle_deg metadata and "
                    "the baseline and rectified modes)")
    return 0


class _EvalLogger:
    """``--log``: every frame as ``hazviz run`` records it (same entities, same blueprint), then the
    report beside the method description and the AP-vs-angle plot under :data:`PLOT`."""

    PLOT = "/eval/plot"

    def __init__(self, path: str, dataset: FrameSource):
        from hazviz.viz.recording.static import log_static
        from hazviz.viz.recording.stream import open_recording

        self.dataset = dataset
        self.recording = open_recording("eval", save=path)
        self.rec, self.path = self.recording.rec, self.recording.path
        log_static(self.rec, dataset.categories)

    def frame(self, result: Any) -> None:
        from hazviz.viz.recording.frame_logger import log_frame

        log_frame(self.rec, result, class_names=self.dataset.categories)

    def finish(self, report: dict[str, Any], plot: Path) -> Path:
        import cv2
        import rerun as rr

        from hazviz.viz.recording.paths import DESCRIPTION
        from hazviz.viz.recording.talk import description

        img = cv2.cvtColor(cv2.imread(str(plot)), cv2.COLOR_BGR2RGB)
        self.rec.log(self.PLOT, rr.Image(img).compress(jpeg_quality=90), static=True)
        text = description() + "\n\n# Evaluation\n\n" + rep.markdown_report(report)
        self.rec.log(DESCRIPTION, rr.TextDocument(text, media_type=rr.MediaType.MARKDOWN), static=True)
        self.recording.close(complete=True)  # flushes and closes the file
        return self.path

    def abandon(self) -> None:
        """Close the recording of an evaluation that did not finish: kept as NAME.partial.rrd."""
        with contextlib.suppress(Exception):
            self.recording.close(complete=False)


# ----------------------------------------------------------------------------- sweep

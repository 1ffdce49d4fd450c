"""What the detector's score floor costs: the detector, merge and baseline stages at two floors,
interleaved frame by frame so that both see the same load.

    .venv/bin/python examples/bench_floor.py [DATASET] [--frames A:B] [--floors 0.05,0.001] [--repeat 3]

For each floor it times the pipeline as a viewer runs it (``detector.confidence`` shown, the
detector at the floor) and as ``hazviz eval`` scores it (every output down to the floor, so the
merge sees every box), and counts the boxes that reach the merge. Prints medians in ms.
"""

import argparse
import statistics

from hazviz.data.sources.folder import Dataset
from hazviz.data.frames import select_frames
from hazviz.detect.loading import load_detector_for
from hazviz.eval.runner import scoring_params
from hazviz.params_cli import add_cli_arguments, from_cli
from hazviz.pipeline import Pipeline

parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
parser.add_argument("dataset", nargs="?", default=None, help="dataset folder (default: the bundled sample)")
parser.add_argument("--frames", default=None, help="A:B[:STEP] frame indices (default: all)")
parser.add_argument("--floors", default="0.05,0.001", help="comma list of detector.score_floor values")
parser.add_argument("--repeat", type=int, default=3, help="cold runs per frame and floor")
add_cli_arguments(parser)
args = parser.parse_args()
dataset, base = Dataset(args.dataset), from_cli(args)
detector = load_detector_for(base.detector)
floors = [float(f) for f in args.floors.split(",")]
STAGES = ("detector", "merge", "baseline")
times = {(f, use, s): [] for f in floors for use in ("view", "eval") for s in STAGES}
boxes = {(f, use): [] for f in floors for use in ("view", "eval")}
indices = select_frames(args.frames, len(dataset))
for index in indices:
    frame = dataset[index]
    for _ in range(args.repeat):
        for floor in floors:
            params = base.update({"detector.score_floor": floor})
            for use, run_params in (("view", params), ("eval", scoring_params(params))):
                result = Pipeline(run_params, detector=detector).run(frame, outputs=("merge", "baseline"))
                for s in STAGES:
                    times[(floor, use, s)].append(result.timings_ms[s])
                raw = result.region_detections if result.region_detections is not None else result.tile_detections
                boxes[(floor, use)].append(sum(len(d) for d in raw))
print(f"{len(indices)} frames of {dataset.root}, model {detector.path.name}: medians over frames x {args.repeat} runs")
print("| floor | run | boxes into the merge | detector ms | merge ms | baseline ms |")
print("|---:|---|---:|---:|---:|---:|")
for floor in floors:
    for use in ("view", "eval"):
        cells = [statistics.median(times[(floor, use, s)]) for s in STAGES]
        print(f"| {floor:g} | {use} | {statistics.median(boxes[(floor, use)]):.0f} | "
              + " | ".join(f"{c:.1f}" for c in cells) + " |")

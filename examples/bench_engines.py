"""Frames per second of ``eval`` on the local engine and on Ray, and Ray's cost per task (a benchmark, not a test).

    .venv/bin/python examples/bench_engines.py                        # bundled sample, all 18 frames, 2 CPUs
    .venv/bin/python examples/bench_engines.py data/paper --frames ::20 --mode rectified
    .venv/bin/python examples/bench_engines.py --address auto         # a running cluster instead of a private instance

The engines run interleaved, ``--rounds`` times each, on the same frames: the local process pool
(``--cpus`` workers, pool start and model load included, as a user's run has them), Ray with the
default chunking and Ray with one frame per task. Ray's own start and the workers' first imports
are timed apart, once. The cost per task is measured on tasks that evaluate no frame: the round
trip of one such task at a time, and the wall time per task with ``--tasks`` of them in flight.
"""

from __future__ import annotations

import argparse
import statistics
import time

from hazviz.data.sources.folder import SAMPLE_DIR, Dataset
from hazviz.data.frames import select_frames
from hazviz.eval.runner import evaluate_frames, parse_modes
from hazviz.params import Params


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("dataset", nargs="?", default=str(SAMPLE_DIR))
    parser.add_argument("--frames", default=None, help="A:B[:STEP] (default: all)")
    parser.add_argument("--mode", default="all")
    parser.add_argument("--cpus", type=int, default=2, help="local workers, and the CPUs of a private Ray instance")
    parser.add_argument("--address", default="local", help="Ray: local (a private instance), auto or HOST:PORT")
    parser.add_argument("--rounds", type=int, default=2)
    parser.add_argument("--tasks", type=int, default=200, help="empty tasks in flight for the per-task cost")
    args = parser.parse_args()

    import ray

    from hazviz.eval import ray_engine

    frames = select_frames(args.frames, len(Dataset(args.dataset)))
    modes = parse_modes(args.mode)
    params = [Params()]
    t0 = time.perf_counter()
    with ray_engine.ray_session(args.address, args.cpus) as cpus:
        print(f"ray: {cpus} CPUs, session up in {time.perf_counter() - t0:.1f} s")
        t0 = time.perf_counter()
        ray_engine.evaluate_cells(args.dataset, frames[:cpus], params, modes, progress=False)
        print(f"ray: first {min(cpus, len(frames))} frames (worker start, imports, model) in {time.perf_counter() - t0:.1f} s")

        runs = {
            "local": lambda: evaluate_frames(args.dataset, frames, params, modes, workers=args.cpus, progress=False),
            "ray": lambda: ray_engine.evaluate_cells(args.dataset, frames, params, modes, progress=False),
            "ray, 1 frame/task": lambda: ray_engine.evaluate_cells(args.dataset, frames, params, modes, progress=False,
                                                                  chunk_size=1),
        }
        fps: dict[str, list[float]] = {name: [] for name in runs}
        for _ in range(args.rounds):
            for name, run in runs.items():
                t0 = time.perf_counter()
                run()
                fps[name].append(len(frames) / (time.perf_counter() - t0))
        chunks = len(ray_engine.chunk_frames(frames, 1, cpus))
        print(f"{len(frames)} frames, modes {','.join(modes)}, {args.rounds} rounds interleaved (median frames/s):")
        for name, values in fps.items():
            tasks = {"local": "", "ray": f" ({chunks} tasks)", "ray, 1 frame/task": f" ({len(frames)} tasks)"}[name]
            print(f"  {name:<18} {statistics.median(values):6.2f} frames/s{tasks}   rounds: "
                  + " ".join(f"{v:.2f}" for v in values))

        job = ray_engine.put_job(args.dataset, params, modes)
        ray.get([ray_engine.evaluate_chunk.remote([job], 0, []) for _ in range(2 * cpus)])  # workers hold the job
        t0 = time.perf_counter()
        for _ in range(50):
            ray.get(ray_engine.evaluate_chunk.remote([job], 0, []))
        latency = (time.perf_counter() - t0) / 50 * 1e3
        t0 = time.perf_counter()
        ray.get([ray_engine.evaluate_chunk.remote([job], 0, []) for _ in range(args.tasks)])
        amortised = (time.perf_counter() - t0) / args.tasks * 1e3
        print(f"per task (no frame): {latency:.1f} ms round trip one at a time, "
              f"{amortised:.1f} ms of wall time each with {args.tasks} in flight on {cpus} CPUs")


if __name__ == "__main__":
    main()

"""Median milliseconds per geometry stage on a 1280x720 frame (a benchmark, not a test).

    .venv/bin/python examples/bench_geometry.py                 # rendered board + wall + floor, default params
    .venv/bin/python examples/bench_geometry.py --params paper  # the paper-faithful settings
    .venv/bin/python examples/bench_geometry.py --dataset hazviz/samples/hazmat_sample --frame 3
    .venv/bin/python examples/bench_geometry.py --open3d        # also time Open3D's RANSAC on the same cloud
    .venv/bin/python examples/bench_geometry.py --sweep         # robustness: is the board found? (216 renders)

Each stage is timed on its own (the pipeline's cache is bypassed), repeated ``--repeat`` times.
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "tests"))  # the tests' tiny renderer

from hazviz.data.sources.folder import Dataset  # noqa: E402
from hazviz.geometry.cloud import backproject  # noqa: E402
from hazviz.geometry.dense import dense_regions, warp_regions  # noqa: E402
from hazviz.geometry.planes import find_planes  # noqa: E402
from hazviz.geometry.tiles import make_tiles, warp_tiles  # noqa: E402
from hazviz.geometry.viewpoint import virtual_view  # noqa: E402
from hazviz.params import Params  # noqa: E402
from hazviz.params_cli import add_cli_arguments, from_cli  # noqa: E402


def rendered_frame(yaw: float):
    import scenes

    K = scenes.intrinsics(1280, 720)
    rgb, depth, _ = scenes.render(scenes.board_wall_floor(yaw, 1.5, 0.5, camera_height=0.6), K, (1280, 720),
                                  noise=0.0025, dropout=0.05)
    return scenes.frame(rgb, depth, K)


CPU_MS: dict[str, float] = {}  # per stage: median CPU ms of this process (all its threads)
MIN_MS: dict[str, float] = {}  # per stage: fastest wall ms (what an idle machine would give)


def timed(fn, repeat: int, name: str = ""):
    """(value, median wall ms); the median CPU ms goes to CPU_MS[name]."""
    times, cpu, value = [], [], None
    for _ in range(repeat):
        t0, c0 = time.perf_counter(), time.process_time()
        value = fn()
        times.append((time.perf_counter() - t0) * 1e3)
        cpu.append((time.process_time() - c0) * 1e3)
    if name:
        CPU_MS[name], MIN_MS[name] = float(np.median(cpu)), float(np.min(times))
    return value, float(np.median(times))


def bench(frame, params: Params, repeat: int) -> dict[str, float]:
    ms: dict[str, float] = {}
    cloud, ms["cloud"] = timed(lambda: backproject(frame.depth, frame.K, frame.rgb, params.cloud), repeat, "cloud")
    # the stages' arguments are those Pipeline.run passes (geometry only, so dense follows tiles.dense)
    gravity = frame.gravity
    planes, ms["planes"] = timed(lambda: find_planes(cloud, params.planes, gravity, frame.rgb, frame.K), repeat, "planes")
    views, ms["view"] = timed(lambda: tuple(virtual_view(i, planes.planes[i], frame.K, frame.size, params.view,
                                                         planes.up) for i in planes.accepted), repeat, "view")
    surfaces = [(p.support, p.support_stride) for p in planes.planes]
    tiles, ms["tiles"] = timed(lambda: make_tiles(views, frame.size, params.tiles, frame.rgb, surfaces), repeat, "tiles")
    if params.tiles.dense:
        _, ms["warp"] = timed(lambda: warp_regions(frame.rgb, dense_regions(tiles, views)), repeat, "warp")
    else:
        _, ms["warp"] = timed(lambda: warp_tiles(frame.rgb, tiles), repeat, "warp")
    print(f"cloud {len(cloud)} points; {len(planes.accepted)} planes accepted of {len(planes.planes)}"
          f"{f' ({planes.reason})' if planes.reason else ''}; {len(tiles)} tiles"
          f"{f' (capped from {tiles.requested})' if tiles.capped else ''}")
    return ms


def compare_open3d(frame, params: Params, repeat: int) -> None:
    """Our RANSAC against Open3D's on the same cloud: time and agreement of the first plane."""
    import open3d as o3d

    from hazviz.geometry.ransac import ransac_plane

    cloud = backproject(frame.depth, frame.K, frame.rgb, params.cloud)
    pts = np.ascontiguousarray(cloud.points, np.float32)
    thr, it = params.planes.distance_threshold, params.planes.iterations
    rng = np.random.default_rng(0)
    ours, t_ours = timed(lambda: ransac_plane(pts, np.full(len(pts), thr, np.float32), it, rng), repeat)
    legacy = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(pts.astype(np.float64)))
    tensor = o3d.t.geometry.PointCloud(o3d.core.Tensor(pts))
    (m_legacy, _), t_legacy = timed(lambda: legacy.segment_plane(thr, 3, it), repeat)
    (m_tensor, _), t_tensor = timed(lambda: tensor.segment_plane(thr, 3, it), repeat)
    m_tensor = m_tensor.numpy()

    def inliers(n, d):
        return int((np.abs(pts @ np.asarray(n, np.float32) + np.float32(d)) <= thr).sum())

    print(f"RANSAC on {len(pts)} points, {it} iterations, threshold {thr} m (first plane; inliers found):")
    print(f"  hazviz numpy        {t_ours:7.2f} ms  {inliers(*ours)}")
    print(f"  open3d legacy       {t_legacy:7.2f} ms  {inliers(m_legacy[:3], m_legacy[3])}")
    print(f"  open3d tensor (t.)  {t_tensor:7.2f} ms  {inliers(m_tensor[:3], m_tensor[3])}")


def sweep(params: Params) -> None:
    """How often the defaults find the board in front of a wall above a floor: rendered 1280x720
    scenes, yaw -75..75, distance 1-2.5 m, boards of 0.3 and 0.5 m, realistic noise, 3 seeds each."""
    import scenes

    K = scenes.intrinsics(1280, 720)
    found, total, cpu, missed = 0, 0, 0.0, []
    for yaw in (-75, -60, -45, -30, 0, 30, 45, 60, 75):
        for distance in (1.0, 1.5, 2.0, 2.5):
            for side in (0.3, 0.5):
                specs = scenes.board_wall_floor(yaw, distance, side, camera_height=0.6)
                rgb, depth, _ = scenes.render(specs, K, (1280, 720), noise=0.0025, dropout=0.05,
                                              seed=int(1000 + 7 * yaw + 10 * distance))
                cloud = backproject(depth, K, rgb, params.cloud)
                for seed in range(3):
                    c0 = time.process_time()
                    planes = find_planes(cloud, params.replace(planes__seed=seed).planes)
                    cpu += time.process_time() - c0
                    ok = any(abs(planes.planes[i].normal @ specs[0].normal) > 0.99
                             and np.linalg.norm(planes.planes[i].centroid - specs[0].center) < 0.25
                             for i in planes.accepted)
                    found, total = found + ok, total + 1
                    if not ok:
                        missed.append(f"{yaw}deg {distance}m {side}m seed {seed}")
    print(f"board found in {found}/{total} scenes; planes {cpu / total * 1e3:.1f} CPU ms per frame")
    if missed:
        print("  missed: " + ", ".join(missed))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--dataset", help="dataset folder; default: a rendered 1280x720 board + wall + floor")
    parser.add_argument("--frame", type=int, default=0)
    parser.add_argument("--yaw", type=float, default=45.0, help="yaw of the rendered board and wall")
    add_cli_arguments(parser)  # --params FILE|preset, --set stage.name=value
    parser.add_argument("--repeat", type=int, default=15)
    parser.add_argument("--open3d", action="store_true", help="also compare with Open3D's segment_plane")
    parser.add_argument("--sweep", action="store_true", help="only: how often the board is found over 216 renders")
    args = parser.parse_args()
    params = from_cli(args)
    if args.sweep:
        sweep(params)
        return
    frame = Dataset(args.dataset)[args.frame] if args.dataset else rendered_frame(args.yaw)
    print(f"frame {frame.size[0]}x{frame.size[1]}, params {args.params or 'defaults'} {' '.join(args.set_params)}, "
          f"median of {args.repeat}; "
          f"load average {os.getloadavg()[0]:.1f} on {os.cpu_count()} cores")
    ms = bench(frame, params, args.repeat)
    print(f"  {'stage':<7} {'median':>9} {'min':>9} {'cpu':>9}   (ms; median and min wall, median CPU)")
    for stage, value in ms.items():
        print(f"  {stage:<7} {value:9.2f} {MIN_MS[stage]:9.2f} {CPU_MS[stage]:9.2f}")
    print(f"  {'total':<7} {sum(ms.values()):9.2f} {sum(MIN_MS.values()):9.2f} {sum(CPU_MS.values()):9.2f}"
          "   cloud + planes + view + tiles + warp")
    if args.open3d:
        compare_open3d(frame, params, args.repeat)


if __name__ == "__main__":
    main()

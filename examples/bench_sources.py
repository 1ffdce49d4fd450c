"""Open and fetch times of recorded frame sources on 1000-frame bags, and Open3D's RSBagReader
against hazviz's RealSense reader.

Part 1 writes 1000-frame recordings with the tests' writers (``tests/bags.py``, rosbags' own
writers) and times ``open_source`` (index only, plus decoding frame 0 to validate it) and
``source[i]`` for random i (what stepping and jumping in the app costs):

    PYTHONPATH=. python examples/bench_sources.py                       # 640x480, ros1 sqlite3 mcap realsense
    PYTHONPATH=. python examples/bench_sources.py --formats ros1 --frames 200

Part 2 (``--librealsense``) compares Open3D's ``t.io.RSBagReader`` with hazviz on one recording
librealsense itself wrote (pyrealsense2 < 2.57 writes ROS 1 .bag files, which is all Open3D
0.20 reads; see tests/data/realsense/make_recordings.py):

    pip install --target /tmp/rs256 pyrealsense2==2.56.5.9235
    PYTHONPATH=.:/tmp/rs256 python examples/bench_sources.py --formats none --librealsense 300
"""

from __future__ import annotations

import argparse
import shutil
import sys
import tempfile
import time
from pathlib import Path

import cv2
import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT / "tests"))  # the tests' renderer and bag writers
sys.path.insert(0, str(ROOT / "tests" / "data" / "realsense"))

import bags  # noqa: E402
import scenes  # noqa: E402
from hazviz.data.sources import open_source  # noqa: E402

DISTINCT = 8  # distinct rendered frames, cycled: content does not change the timings


def ms(seconds: float) -> str:
    return f"{seconds * 1e3:8.1f} ms"


def write_recording(fmt: str, out: Path, n: int, size: tuple[int, int]) -> Path:
    K = scenes.intrinsics(*size, f=size[0] * 0.9)
    if fmt == "realsense":
        K_d = scenes.intrinsics(*size, f=size[0] * 0.7)
        T = bags.rs_depth_from_color()
        color, depth = [], []
        for yaw in np.linspace(-30, 30, DISTINCT):
            planes = bags.board_scene(yaw)
            color.append(scenes.render(planes, K, size)[0])
            depth.append(scenes.render(bags.planes_in(planes, T), K_d, size)[1])
        return bags.write_realsense_bag(out / "realsense.bag", [color[i % DISTINCT] for i in range(n)],
                                        [depth[i % DISTINCT] for i in range(n)], K, K_d, np.linalg.inv(T))
    frames = bags.render_frames(DISTINCT, K, size)
    frames = [frames[i % DISTINCT] for i in range(n)]
    kw = {"compressed": "jpeg"} if fmt == "mcap" else {}
    name = "ros1.bag" if fmt == "ros1" else fmt
    return bags.write_rgbd_bag(out / name, "ros1" if fmt == "ros1" else fmt, frames, K,
                               depth_offsets_ns=(5_000_000, 9_000_000, 15_000_000), **kw)


def size_of(path: Path) -> float:
    files = [path] if path.is_file() else list(path.rglob("*"))
    return sum(f.stat().st_size for f in files if f.is_file()) / 1e6


def time_source(path: Path, fetches: int, seed: int = 0) -> None:
    opens = []
    for _ in range(3):
        t = time.perf_counter()
        source = open_source(path)
        opens.append(time.perf_counter() - t)
        source.close()
    source = open_source(path)
    n = len(source)
    rng = np.random.default_rng(seed)
    order = rng.integers(0, n, fetches)
    times = []
    for i in order:
        t = time.perf_counter()
        source[int(i)]
        times.append(time.perf_counter() - t)
    first = min(_timed(lambda: source[0]) for _ in range(3))
    last = min(_timed(lambda: source[n - 1]) for _ in range(3))
    print(f"  open (median of 3)          {ms(float(np.median(opens)))}   ({n} frames)")
    print(f"  fetch, {fetches} random frames   {ms(float(np.median(times)))} median, {ms(float(np.percentile(times, 90)))} p90")
    print(f"  fetch frame 0 / frame {n - 1}   {ms(first)} / {ms(last)}   (no replay: the last costs what the first does)")
    source.close()


def _timed(fn) -> float:
    t = time.perf_counter()
    fn()
    return time.perf_counter() - t


def compare_open3d(frames: int, out: Path) -> None:
    import make_recordings
    import open3d as o3d

    yaws = list(np.linspace(-30, 30, frames))
    path = out / "librealsense.bag"
    t = time.perf_counter()
    make_recordings.write(str(path), yaws=yaws)
    print(f"\nlibrealsense recording: {frames} frames (colour 320x240, depth 256x192 unaligned), "
          f"{size_of(path):.1f} MB, written in {time.perf_counter() - t:.0f} s")
    def board_error(depth: np.ndarray, i: int) -> tuple[float, float]:
        """Median |depth - exact| on the board (mm) and the share of the board with depth, frame i."""
        _, _, z, label = bags.rs_frames([yaws[i]])[0]
        board = cv2.erode((label == 0).astype(np.uint8), np.ones((5, 5), np.uint8)) > 0
        valid = board & (depth > 0)
        return float(np.median(np.abs(depth - z)[valid]) * 1e3), float(valid.sum() / board.sum())

    # Open3D: sequential reading (next_frame) is its access pattern; seek_timestamp jumps.
    reader = o3d.t.io.RSBagReader()
    t = time.perf_counter()
    assert reader.open(str(path)), "Open3D could not open the recording"
    o3d_open = time.perf_counter() - t
    o3d_times, o3d_frames, errs = [], 0, []
    while not reader.is_eof():
        t = time.perf_counter()
        f = reader.next_frame()
        o3d_times.append(time.perf_counter() - t)
        if f.is_empty():
            break
        o3d_frames += 1
    length_us = reader.metadata.stream_length_usec
    seeks = []
    for target in np.random.default_rng(0).uniform(0, length_us, 10):
        t = time.perf_counter()
        reader.seek_timestamp(int(target))
        reader.next_frame()
        seeks.append(time.perf_counter() - t)
    reader.close()
    # Accuracy on the first 20 frames Open3D delivers; its timestamp (us) names the frame, which the
    # recorder stamped i / 30 s.
    reader = o3d.t.io.RSBagReader()
    reader.open(str(path))
    checked = []
    for _ in range(20):
        f = reader.next_frame()
        if f.is_empty():
            break
        i = int(round(reader.get_timestamp() * 30 / 1e6))
        depth = np.asarray(f.depth).reshape(f.depth.rows, f.depth.columns).astype(np.float32) / 1000.0
        errs.append(board_error(depth, i))
        checked.append(i)
    reader.close()

    source_t = time.perf_counter()
    source = open_source(path)
    ours_open = time.perf_counter() - source_t
    ours_seq = [_timed(lambda i=i: source[i]) for i in range(len(source))]
    ours_rand = [_timed(lambda i=int(i): source[i]) for i in np.random.default_rng(0).integers(0, len(source), 50)]
    ours_err = [board_error(source[i].depth, i) for i in checked]
    print(f"  {'':26}{'open':>12}{'next frame':>14}{'random frame':>15}{'frames read':>13}{'board |dz| median':>19}{'board covered':>15}")
    print(f"  {'Open3D RSBagReader':26}{ms(o3d_open):>12}{ms(float(np.median(o3d_times))):>14}{ms(float(np.median(seeks))):>15}"
          f"{o3d_frames:>8}/{frames:<4}{np.median([e[0] for e in errs]) if errs else float('nan'):>15.2f} mm"
          f"{np.median([e[1] for e in errs]) if errs else float('nan'):>14.1%}")
    print(f"  {'hazviz (rosbags + own)':26}{ms(ours_open):>12}{ms(float(np.median(ours_seq))):>14}{ms(float(np.median(ours_rand))):>15}"
          f"{len(source):>8}/{frames:<4}{np.median([e[0] for e in ours_err]):>15.2f} mm{np.median([e[1] for e in ours_err]):>14.1%}")


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--frames", type=int, default=1000)
    parser.add_argument("--size", default="640x480", help="WxH of the part-1 recordings")
    parser.add_argument("--formats", default="ros1,sqlite3,mcap,realsense", help="comma list, or none")
    parser.add_argument("--fetches", type=int, default=100, help="random frames fetched per source")
    parser.add_argument("--librealsense", type=int, default=0, metavar="N",
                        help="also compare with Open3D on an N-frame librealsense recording (needs pyrealsense2 < 2.57)")
    parser.add_argument("--keep", metavar="DIR", help="write the recordings here and keep them")
    args = parser.parse_args()
    size = tuple(int(v) for v in args.size.lower().split("x"))
    out = Path(args.keep) if args.keep else Path(tempfile.mkdtemp(prefix="hazviz-bench-sources-"))
    out.mkdir(parents=True, exist_ok=True)
    print("Timings on a shared machine are noisy; compare rows of one run only.")
    try:
        for fmt in [f for f in args.formats.split(",") if f and f != "none"]:
            t = time.perf_counter()
            path = write_recording(fmt, out, args.frames, size)
            print(f"\n{fmt}: {args.frames} frames {size[0]}x{size[1]}, {size_of(path):.0f} MB, written in {time.perf_counter() - t:.0f} s")
            time_source(path, args.fetches)
            if not args.keep:
                shutil.rmtree(path) if path.is_dir() else path.unlink()
        if args.librealsense:
            compare_open3d(args.librealsense, out)
    finally:
        if not args.keep:
            shutil.rmtree(out, ignore_errors=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())

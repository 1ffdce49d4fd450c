"""What hazviz writes and reads at the edges: special files at an output path, an output onto its own
input, full disks and signals during a recording, size limits on every read, and the readers' one
lines (libpng's own noise, a 1x1 frame, a bag without metadata.yaml, another dataset's annotations,
a partly downloaded TUM sequence, depth markers).

Every fault runs against the real CLI in a subprocess where it can: a real device node (mknod), a
FIFO and a socket, a real small tmpfs for the full disk, real SIGINT and SIGTERM. A child that
could eat the machine's memory runs under an address-space limit.
"""

from __future__ import annotations

import json
import os
import re
import resource
import signal
import socket
import stat
import struct
import subprocess
import sys
import time
import zlib
from pathlib import Path

import cv2
import numpy as np
import pytest

import bags
import scenes
from app_scene import write_dataset
from hazviz.data.sources import open_source
from hazviz.data.sources.folder import write_intrinsics
from hazviz.errors import DatasetError, OutputError
from hazviz.safe_io import INCOMPLETE_MARKER, staged_folder, write_text

REPO = Path(__file__).resolve().parent.parent
ENV = {**os.environ, "PYTHONPATH": str(REPO)}
RERUN_LOG = re.compile(r"\bre_\w+::")  # rerun's own log lines (a full disk makes it speak)
MEMORY_CAP = 8 << 30  # a child past this fails with MemoryError instead of taking the machine


def _capped() -> None:
    resource.setrlimit(resource.RLIMIT_AS, (MEMORY_CAP, MEMORY_CAP))


def hazviz(*args: str, timeout: float = 120, **kw) -> subprocess.CompletedProcess:
    """The CLI in a fresh process, under :data:`MEMORY_CAP`."""
    return subprocess.run([sys.executable, "-m", "hazviz.cli", *args], env=ENV, capture_output=True, text=True,
                          timeout=timeout, preexec_fn=_capped, **kw)


def error_line(proc: subprocess.CompletedProcess, code: int = 1) -> str:
    """The one line a refused command prints (rerun's own log lines aside), checking its exit code."""
    lines = [ln for ln in proc.stderr.splitlines() if ln.strip() and not RERUN_LOG.search(ln)]
    assert "Traceback" not in proc.stderr, proc.stderr
    assert proc.returncode == code, (proc.returncode, proc.stderr)
    assert len(lines) == 1, proc.stderr
    return lines[0]


def root_only(reason: str):
    return pytest.mark.skipif(os.geteuid() != 0, reason=f"{reason} needs root")


@pytest.fixture
def ds(tmp_path) -> Path:
    return write_dataset(tmp_path / "ds")


def annotate(ds: Path) -> None:
    images = [{"id": i + 1, "file_name": f"color/{p.name}", "width": 320, "height": 240}
              for i, p in enumerate(sorted((ds / "color").glob("*.png")))]
    coco = {"images": images, "annotations": [{"id": 1, "image_id": 1, "category_id": 1, "bbox": [100, 80, 60, 60]}],
            "categories": [{"id": 1, "name": "explosive"}]}
    (ds / "annotations.json").write_text(json.dumps(coco))


# ---- 1. only regular files are replaced ----------------------------------------------------------
def _special_files(tmp_path: Path) -> dict[str, Path]:
    """A device node like /dev/full (root only), a FIFO and a listening unix socket."""
    made: dict[str, Path] = {}
    if os.geteuid() == 0:
        made["device"] = tmp_path / "full"
        os.mknod(made["device"], 0o666 | stat.S_IFCHR, os.makedev(1, 7))
    made["FIFO"] = tmp_path / "fifo"
    os.mkfifo(made["FIFO"])
    made["socket"] = tmp_path / "sock"
    sock = socket.socket(socket.AF_UNIX)
    sock.bind(str(made["socket"]))
    sock.close()  # the socket file stays
    return made


def test_a_device_fifo_or_socket_at_an_output_path_is_refused_and_stays(ds, tmp_path):
    annotate(ds)
    specials = _special_files(tmp_path)
    assert os.geteuid() != 0 or "device" in specials
    for kind, path in specials.items():
        mode = os.stat(path).st_mode
        commands = [["eval", str(ds), "--quiet", "--json", str(path)],
                    ["run", str(ds), "--frames", "0:1", "--quiet", "--save", str(path)]]
        if kind == "FIFO":  # one kind is enough for the third command's check
            commands.append(["export", str(ds), "--frames", "0:1", "--quiet", "--no-stills", "--video", str(path)])
        for args in commands:
            line = error_line(hazviz(*args))
            assert str(path) in line and f"is a {kind}" in line and "regular file" in line, line
            assert os.stat(path).st_mode == mode  # still the device, FIFO or socket it was
    with pytest.raises(OutputError, match="is a FIFO"):
        write_text(specials["FIFO"], "x")


def test_json_dash_streams_the_report_to_stdout(ds, tmp_path):
    annotate(ds)
    proc = hazviz("eval", str(ds), "--quiet", "--workers", "1", "--mode", "baseline", "--json", "-", cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    report = json.loads(proc.stdout)  # the JSON alone: the tables went to stderr
    assert "baseline" in json.dumps(report)
    assert list(tmp_path.iterdir()) == [ds]  # no file named "-" or "-.baseline.results.json"


def test_a_new_file_mode_follows_the_umask_not_the_old_file(tmp_path):
    old = os.umask(0o027)
    try:
        target = tmp_path / "report.json"
        target.write_text("{}")
        target.chmod(0o666)
        write_text(target, "{}\n")
        assert stat.S_IMODE(target.stat().st_mode) == 0o640
        write_text(tmp_path / "new.json", "{}\n")
        assert stat.S_IMODE((tmp_path / "new.json").stat().st_mode) == 0o640
    finally:
        os.umask(old)


# ---- 2. an input is never an output --------------------------------------------------------------
def _tree(root: Path) -> dict[str, bytes]:
    return {str(p.relative_to(root)): p.read_bytes() for p in sorted(root.rglob("*")) if p.is_file()}


@pytest.mark.parametrize("force", [False, True])
def test_import_never_writes_onto_into_or_around_its_input(tmp_path, force):
    outer = tmp_path / "outer"
    src = write_dataset(outer / "src")
    before = _tree(outer)
    flag = ["--force"] if force else []
    for out, says in ((src, "is the input"), (src / "color" / "sub", "inside the input"), (outer, "holds the input")):
        line = error_line(hazviz("import", str(src), str(out), "--quiet", *flag))
        assert str(out) in line and says in line, line
        assert _tree(outer) == before


# ---- 3. a recording is under its name only when complete -----------------------------------------
@pytest.fixture
def small_disk(tmp_path):
    """A 300 kB tmpfs: room for the start of a recording, not for all of it."""
    mnt = tmp_path / "small"
    mnt.mkdir()
    proc = subprocess.run(["mount", "-t", "tmpfs", "-o", "size=300k", "tmpfs", str(mnt)], capture_output=True, text=True)
    if proc.returncode != 0:
        pytest.skip(f"cannot mount a tmpfs here ({proc.stderr.strip() or proc.returncode})")
    try:
        yield mnt
    finally:
        subprocess.run(["umount", "-l", str(mnt)], check=False)


def test_full_disk_during_run_keeps_the_recording_as_partial(ds, small_disk):
    out = small_disk / "r.rrd"
    proc = hazviz("run", str(ds), "--quiet", "--save", str(out), timeout=180)
    assert proc.returncode == 1 and "Traceback" not in proc.stderr, proc.stderr
    assert not out.exists()
    assert (small_disk / "r.partial.rrd").exists()
    last = proc.stderr.strip().splitlines()[-1]
    assert last.startswith("hazviz run: error:") and "kept as" in last and "r.partial.rrd" in last, proc.stderr


def _signal_midway(args: list[str], out: Path, signum: int) -> str:
    """Run ``hazviz ARGS`` (which records to ``out``), send ``signum`` a second after the recording's
    hidden temp file has its first bytes; its stderr, after checking it exits 130."""
    proc = subprocess.Popen([sys.executable, "-m", "hazviz.cli", *args], env=ENV, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, preexec_fn=_capped)
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline and not any(p.stat().st_size > 0 for p in out.parent.glob(f".{out.name}.*.partial")):
        time.sleep(0.2)
    assert proc.poll() is None, proc.communicate()
    time.sleep(1.0)  # a few frames into it
    proc.send_signal(signum)
    _, err = proc.communicate(timeout=90)
    assert proc.returncode == 130, err
    assert not out.exists()
    assert not list(out.parent.glob(f".{out.name}.*")), "the hidden temp file is left"
    assert (out.parent / f"{out.stem}.partial.rrd").stat().st_size > 0
    return err


@pytest.fixture
def long_ds(tmp_path) -> Path:
    ds = write_dataset(tmp_path / "ds", yaws=tuple(np.linspace(10, 50, 24)))
    annotate(ds)
    return ds


@pytest.mark.parametrize("signum", [signal.SIGINT, signal.SIGTERM])
def test_a_signal_during_run_keeps_the_recording_as_partial(long_ds, tmp_path, signum):
    out = tmp_path / "r.rrd"
    err = _signal_midway(["run", str(long_ds), "--quiet", "--save", str(out)], out, signum)
    assert f"{tmp_path / 'r.partial.rrd'} holds the frames recorded so far" in err, err


def test_sigterm_during_eval_log_keeps_the_recording_as_partial(long_ds, tmp_path):
    out = tmp_path / "e.rrd"
    err = _signal_midway(["eval", str(long_ds), "--quiet", "--workers", "1", "--log", str(out)], out, signal.SIGTERM)
    assert f"kept as {tmp_path / 'e.partial.rrd'}" in err, err


def test_an_export_the_app_stops_is_kept_as_partial(tmp_path):
    from hazviz.data.sources.folder import Dataset
    from hazviz.params import Params
    from hazviz.viz.app.export import export_recording
    from hazviz.viz.app.worker import AppWorker

    ds = write_dataset(tmp_path / "ds")
    worker = AppWorker(Dataset(ds), Params())

    def frames():
        yield 0
        worker.stop()  # what SIGTERM to the app does, the export still running
        yield 1
        yield 2

    out = tmp_path / "export.rrd"
    export_recording(worker, out, frames())
    assert not out.exists() and (tmp_path / "export.partial.rrd").stat().st_size > 0
    worker2 = AppWorker(Dataset(ds), Params())
    assert export_recording(worker2, out, [0]) == "1 frames" and out.exists()


APP_EXPORTING = """
import signal, sys, time
from hazviz.viz.app.launch import _interrupt, start_app
app = start_app(sys.argv[1], viewer="none", port=0, out_dir=sys.argv[2])
with app:
    signal.signal(signal.SIGTERM, _interrupt)  # as hazviz app does
    app.panel.export("export.rrd", 0, 23)
    print("exporting", flush=True)
    try:
        while True:
            time.sleep(0.2)
    except KeyboardInterrupt:
        pass
"""


def test_sigterm_to_the_app_during_an_export_keeps_it_as_partial(long_ds, tmp_path):
    out_dir = tmp_path / "out"
    proc = subprocess.Popen([sys.executable, "-c", APP_EXPORTING, str(long_ds), str(out_dir)], env=ENV,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, preexec_fn=_capped)
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline and not any(p.stat().st_size > 0 for p in out_dir.glob(".export.rrd.*.partial")):
        time.sleep(0.2)
    assert proc.poll() is None, proc.communicate()
    time.sleep(1.0)
    proc.send_signal(signal.SIGTERM)
    _, err = proc.communicate(timeout=90)
    assert proc.returncode == 0, err
    assert not (out_dir / "export.rrd").exists(), "an export cut short has its final name"
    assert (out_dir / "export.partial.rrd").stat().st_size > 0 and "kept as" in err, err


# ---- 10. full disk during import leaves no .partial folder; stale ones are cleaned or named --------
def test_a_full_disk_during_import_leaves_no_partial_folder(ds, small_disk):
    with open(small_disk / "filler", "wb") as f:  # the disk full before the import starts
        with pytest.raises(OSError):
            while True:
                f.write(b"\0" * 65536)
                f.flush()
    line = error_line(hazviz("import", str(ds), str(small_disk / "imp"), "--quiet"))
    assert "No space left" in line and "libpng" not in line
    assert sorted(p.name for p in small_disk.iterdir()) == ["filler"]
    (small_disk / "filler").unlink()
    with open(small_disk / "filler", "wb") as f:
        f.write(b"\0" * (200 << 10))  # room for the folder and a frame or two, not for all of it
    proc = hazviz("import", str(ds), str(small_disk / "imp"), "--quiet")
    line = error_line(proc)
    assert "No space left" in line, line
    assert "libpng" not in proc.stderr  # libpng's own "Write Error" line, printed before hazviz's
    assert sorted(p.name for p in small_disk.iterdir()) == ["filler"]


def test_stale_partial_folders_are_removed_or_named_by_info(ds, tmp_path, capsys):
    from hazviz.cli import main
    from hazviz.safe_io import stale_partials

    dead = subprocess.run([sys.executable, "-c", "import os; print(os.getpid())"], capture_output=True, text=True)
    gone = tmp_path / ".out.gone1234.partial"
    gone.mkdir()
    (gone / INCOMPLETE_MARKER).write_text(f"pid={dead.stdout.strip()} host={socket.gethostname()}\n")
    empty = tmp_path / ".out.empty123.partial"
    empty.mkdir()
    alive = tmp_path / ".out.alive123.partial"  # a writer still at work (this process)
    alive.mkdir()
    (alive / INCOMPLETE_MARKER).write_text(f"pid={os.getpid()} host={socket.gethostname()}\n")
    assert stale_partials(tmp_path / "out") == sorted([gone, empty, alive])
    with staged_folder(tmp_path / "out") as stage:
        write_dataset(stage)
    assert not gone.exists() and not empty.exists() and alive.exists()
    assert main(["info", str(tmp_path / "out")]) == 0
    out = capsys.readouterr().out
    assert f"stale       {alive}" in out and f"rm -r '{alive}'" in out


# ---- 6 / 8. size limits on every read --------------------------------------------------------------
@pytest.mark.parametrize("flag,limit", [("--names", "1 MB"), ("--params", "1 MB")])
def test_names_or_params_from_dev_zero_are_refused_in_one_line(ds, flag, limit):
    t0 = time.monotonic()
    line = error_line(hazviz("run", str(ds), "--frames", "0:1", "--quiet", "--save", str(ds.parent / "r.rrd"),
                             flag, "/dev/zero"))
    assert "/dev/zero" in line and f"larger than {limit}" in line, line
    assert time.monotonic() - t0 < 60


def test_an_oversized_annotations_file_is_refused_before_reading(ds, tmp_path):
    huge = tmp_path / "huge.json"
    with open(huge, "wb") as f:
        f.truncate(600 << 20)  # sparse: no disk used, 600 MB to read
    t0 = time.monotonic()
    line = error_line(hazviz("info", str(ds), "--annotations", str(huge)))
    assert str(huge) in line and "larger than 512 MB" in line, line
    assert time.monotonic() - t0 < 30


def test_a_model_file_larger_than_onnx_allows_is_refused_unread(ds, tmp_path):
    model = tmp_path / "huge.onnx"
    with open(model, "wb") as f:
        f.truncate(3 << 30)  # sparse: 3 GB to read, no disk used
    t0 = time.monotonic()
    line = error_line(hazviz("run", str(ds), "--frames", "0:1", "--quiet", "--save", str(tmp_path / "r.rrd"),
                             "--model", str(model)))
    assert str(model) in line and "3.0 GB" in line and "2 GB" in line, line
    assert time.monotonic() - t0 < 30


def test_read_bytes_limited_reads_no_more_than_its_limit(tmp_path):
    from hazviz.safe_io import read_bytes_limited

    with pytest.raises(DatasetError, match="larger than 1 kB"):
        read_bytes_limited("/dev/zero", 1024, "test file")
    (tmp_path / "f").write_bytes(b"x" * 2000)
    with pytest.raises(DatasetError, match="larger than 1 kB"):
        read_bytes_limited(tmp_path / "f", 1024)
    assert read_bytes_limited(tmp_path / "f", 2000) == b"x" * 2000


def _grey_png(path: Path, width: int, height: int, bit_depth: int = 8) -> None:
    """A real, whole grey PNG of any size, written row by row (no array of that size is made)."""
    def chunk(kind: bytes, data: bytes) -> bytes:
        return struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(kind + data))

    row = b"\0" + b"\x03\xe8" * width if bit_depth == 16 else b"\0" * (width + 1)  # filter byte + pixels
    rows_per_block = 500
    assert height % rows_per_block == 0
    block = row * rows_per_block
    # Raw deflate of one block, ending byte-aligned with no reference back: repeated, it inflates to
    # the block repeated, so 1.2 GB of pixels cost one block's compression (and an Adler-32 pass).
    z = zlib.compressobj(1, zlib.DEFLATED, -15)
    deflated = z.compress(block) + z.flush(zlib.Z_FULL_FLUSH)
    adler = 1
    for _ in range(height // rows_per_block):
        adler = zlib.adler32(block, adler)
    final_empty_block = b"\x03\x00"
    idat = (b"\x78\x01" + deflated * (height // rows_per_block) + final_empty_block + struct.pack(">I", adler))
    ihdr = struct.pack(">IIBBBBB", width, height, bit_depth, 0, 0, 0, 0)
    path.write_bytes(b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", ihdr) + chunk(b"IDAT", idat) + chunk(b"IEND", b""))


@pytest.fixture(scope="module")
def huge_pngs(tmp_path_factory) -> tuple[Path, Path]:
    """(colour, depth) 20000 x 20000 PNGs: 8-bit grey, 16-bit grey."""
    folder = tmp_path_factory.mktemp("huge")
    _grey_png(folder / "color.png", 20000, 20000)
    _grey_png(folder / "depth.png", 20000, 20000, bit_depth=16)
    return folder / "color.png", folder / "depth.png"


def test_a_20000_square_frame_is_refused_from_its_header(ds, huge_pngs, tmp_path):
    huge_color, huge_depth = huge_pngs
    big = tmp_path / "big"
    (big / "color").mkdir(parents=True)
    (big / "depth").mkdir()
    os.link(huge_color, big / "color" / "000000.png")
    os.link(huge_depth, big / "depth" / "000000.png")
    write_intrinsics(big / "camera_intrinsic.json", 20000, 20000, np.array([[9000.0, 0, 10000], [0, 9000, 10000], [0, 0, 1]]))
    t0 = time.monotonic()
    line = error_line(hazviz("info", str(big)))
    assert "20000x20000" in line and "16384" in line, line
    # the intrinsics say 320x240, the file says otherwise: refused from the header before decoding
    (ds / "color" / "000001.png").unlink()
    os.link(huge_color, ds / "color" / "000001.png")
    out = tmp_path / "r.rrd"
    proc = hazviz("run", str(ds), "--quiet", "--fail-fast", "--save", str(out))
    line = error_line(proc)
    assert "000001.png" in line and "20000x20000" in line and "16384" in line, line
    assert not out.exists()
    assert time.monotonic() - t0 < 40  # two process starts; no 1.2 GB decode


def test_dpi_has_a_range(ds, tmp_path):
    annotate(ds)
    report = tmp_path / "report.json"
    report.write_text("{}")
    for args in (["eval", str(ds), "--quiet", "--workers", "1", "--plot", str(tmp_path / "p.png"), "--dpi", "100000"],
                 ["export", "--report", str(report), "--out", str(tmp_path / "out"), "--dpi", "100000"],
                 ["eval", "--dpi", "0"]):
        proc = hazviz(*args)
        assert proc.returncode == 2 and "Traceback" not in proc.stderr, proc.stderr
        last = proc.stderr.splitlines()[-1]
        assert "--dpi" in last and "10-1200" in last, last
    assert not (tmp_path / "out").exists() and not (tmp_path / "p.png").exists()


# ---- 10. the readers' one lines ---------------------------------------------------------------------
def test_a_corrupt_png_gets_hazviz_line_only(ds):
    path = ds / "depth" / "000001.png"
    good = path.read_bytes()
    data = bytearray(good)
    data[100] ^= 0xFF  # inside IDAT: its CRC fails
    path.write_bytes(bytes(data))
    line = error_line(hazviz("run", str(ds), "--quiet", "--fail-fast", "--save", str(ds.parent / "r.rrd")))
    assert "000001.png" in line and "CRC" in line, line
    path.write_bytes(good[: len(good) // 2])
    line = error_line(hazviz("run", str(ds), "--quiet", "--fail-fast", "--save", str(ds.parent / "r.rrd")))
    assert "000001.png" in line and "incomplete" in line, line


def test_a_1x1_colour_frame_is_reported_as_1x1(tmp_path):
    root = tmp_path / "tiny"
    (root / "color").mkdir(parents=True)
    (root / "depth").mkdir()
    write_intrinsics(root / "camera_intrinsic.json", 1280, 720, scenes.intrinsics(1280, 720, f=900.0))
    ok, jpg = cv2.imencode(".jpg", np.zeros((1, 1, 3), np.uint8))
    (root / "color" / "000000.jpg").write_bytes(jpg.tobytes())
    cv2.imwrite(str(root / "depth" / "000000.png"), np.full((1, 1), 1000, np.uint16))
    line = error_line(hazviz("info", str(root)))
    assert "000000.jpg: colour is 1x1" in line and "says 1280x720" in line, line


def test_a_ros2_bag_folder_without_metadata_yaml_says_so(tmp_path):
    folder = tmp_path / "bag"
    folder.mkdir()
    (folder / "bag_0.db3").write_bytes(b"SQLite format 3\0")
    line = error_line(hazviz("info", str(folder)))
    assert "metadata.yaml" in line and "bag_0.db3" in line and "camera_intrinsic.json" not in line, line


def test_annotations_of_another_dataset_name_the_source_read(tmp_path):
    a = write_dataset(tmp_path / "a")
    b = write_dataset(tmp_path / "b", yaws=(30.0,))
    for p in (b / "color").glob("*.png"):
        p.rename(p.with_name("other_" + p.name))
    for p in (b / "depth").glob("*.png"):
        p.rename(p.with_name("other_" + p.name))
    coco = {"images": [{"id": 1, "file_name": "color/other_000000.png", "width": 320, "height": 240}],
            "annotations": [], "categories": [{"id": 1, "name": "explosive"}]}
    (b / "annotations.json").write_text(json.dumps(coco))
    line = error_line(hazviz("info", str(a), "--annotations", str(b / "annotations.json")))
    assert f"not a colour frame of {a}" in line and "another dataset" in line, line


SIZE = (320, 240)
K = scenes.intrinsics(*SIZE, f=300.0)


@pytest.fixture(scope="module")
def frames():
    return bags.render_frames(3, K, SIZE, (-20, 0, 20))


def test_a_tum_sequence_missing_frames_on_disk_skips_them_with_one_line(frames, tmp_path):
    root = bags.write_tum(tmp_path / "rgbd_dataset_freiburg3_partial", frames, K=K)
    listed = [ln.split()[1] for ln in (root / "rgb.txt").read_text().splitlines() if not ln.startswith("#")]
    (root / listed[1]).unlink()  # a partial download
    proc = hazviz("info", str(root))
    assert proc.returncode == 0, proc.stderr
    warnings = [ln for ln in proc.stderr.splitlines() if "not on disk" in ln]
    assert len(warnings) == 1 and "1 colour and 0 depth frames" in warnings[0] and listed[1] in warnings[0]
    assert "frames      2 " in proc.stdout
    for name in listed:
        (root / name).unlink(missing_ok=True)
    line = error_line(hazviz("info", str(root)))
    assert "rgb.txt" in line and "none of its 3 files is on disk" in line, line


# ---- 10. depth markers: 65535 is no measurement, in every reader -----------------------------------
MARKED = (slice(0, 6), slice(0, 8))  # the pixels set to the 65535 marker


def _marked(frames, units_per_metre: float):
    out = []
    for rgb, depth in frames:
        d = depth.copy()
        d[MARKED] = 65535 / units_per_metre
        out.append((rgb, d))
    return out


def _assert_no_marker_read_as_distance(source):
    for i in range(len(source)):
        depth = source[i].depth
        assert np.all(depth[MARKED] == 0), depth[MARKED]
        assert depth.max() < 10.0  # no 13.1 m or 65.5 m anywhere


def test_depth_marker_65535_is_no_measurement_in_the_folder_layout(frames, tmp_path):
    root = scenes.write_dataset(tmp_path / "ds", frames, K)
    for p in (root / "depth").glob("*.png"):
        raw = cv2.imread(str(p), cv2.IMREAD_UNCHANGED)
        raw[MARKED] = 65535
        cv2.imwrite(str(p), raw)
    _assert_no_marker_read_as_distance(open_source(root))


def test_depth_marker_65535_is_no_measurement_in_tum(frames, tmp_path):
    root = bags.write_tum(tmp_path / "rgbd_dataset_freiburg3_x", _marked(frames, 5000.0), K=K)
    _assert_no_marker_read_as_distance(open_source(root))


@pytest.mark.parametrize("storage,depth_encoding", [("ros1", "16UC1"), ("sqlite3", "16UC1"), ("mcap", "compressedDepth")])
def test_depth_marker_65535_is_no_measurement_in_ros_bags(frames, tmp_path, storage, depth_encoding):
    path = tmp_path / ("rec.bag" if storage == "ros1" else "rec")
    bags.write_rgbd_bag(path, storage, _marked(frames, 1000.0), K, depth_encoding=depth_encoding)
    source = open_source(path)
    try:
        _assert_no_marker_read_as_distance(source)
    finally:
        source.close()


def test_depth_marker_65535_is_no_measurement_in_a_realsense_bag(tmp_path):
    rs = bags.rs_frames()
    depth = [d.copy() for _, d, _, _ in rs]
    for d in depth:
        d[:, :] = np.where(np.arange(d.shape[1]) % 7 == 0, 65.535, d)  # every 7th column a marker
    path = bags.write_realsense_bag(tmp_path / "rs.bag", [c for c, _, _, _ in rs], depth, bags.RS_K_COLOR,
                                    bags.RS_K_DEPTH, bags.rs_depth_from_color())
    source = open_source(path)
    try:
        for i in range(len(source)):
            assert source[i].depth.max() < 10.0  # registered into colour: no 65.5 m point anywhere
    finally:
        source.close()

"""``eval`` and ``sweep`` on Ray, against the local engine: a private two-CPU Ray instance, the
bundled sample and the shipped model. Results must be equal to the last digit, whatever the
chunking, a worker killed mid-run, or a sweep stopped with Ctrl-C."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

ray = pytest.importorskip("ray")
psutil = pytest.importorskip("psutil")

from hazviz.data.sources.folder import SAMPLE_DIR  # noqa: E402
from hazviz.data.sources import SourceRef  # noqa: E402
from hazviz.errors import INTERRUPTED_EXIT, DatasetError, ModelError  # noqa: E402
from hazviz.eval import ray_engine  # noqa: E402
from hazviz.eval.cli import results_path  # noqa: E402
from hazviz.eval.sweep import sweep  # noqa: E402
from hazviz.eval.modes import MODE_NAMES as MODES, mode  # noqa: E402
from hazviz.eval.runner import evaluate_frames, results_of  # noqa: E402
from hazviz.params import Params  # noqa: E402

pytestmark = pytest.mark.ray

ROOT = Path(__file__).resolve().parents[1]
FRAMES = [0, 1, 2]
GRID = "view.virtual_distance=1.0,1.2 detector.confidence=0.3,0.9"
SWEEP_FRAMES = "0:2"


@pytest.fixture(scope="module")
def cluster():
    """A private Ray instance of two CPUs for the module; yields its address for subprocesses."""
    with ray_engine.ray_session("local", num_cpus=2) as cpus:
        assert cpus == 2
        yield ray.get_runtime_context().gcs_address


@pytest.fixture(scope="module")
def local_outcomes():
    """The local engine in this process (one worker, the detector on its default threads)."""
    return [o[0] for o in evaluate_frames(SAMPLE_DIR, FRAMES, [Params()], MODES, workers=1, progress=False)]


def without_times(runs: list[dict]) -> list[dict]:
    """A sweep's runs with the wall times taken out: everything else must match exactly."""
    return [{"point": r["point"], "modes": {k: {"overall": m["overall"], "by": m["by"]} for k, m in r["modes"].items()}}
            for r in runs]


def test_eval_on_ray_equals_local(cluster, local_outcomes, tmp_path):
    """``hazviz eval --engine ray`` writes the same results files and metrics as the local pool."""
    from hazviz.cli import main

    outs = {}
    for engine in ("local", "ray"):
        out = outs[engine] = tmp_path / f"{engine}.json"
        assert main(["eval", str(SAMPLE_DIR), "--frames", "0:3", "--workers", "2", "--engine", engine, "--quiet",
                     "--json", str(out)]) == 0
    local, remote = (json.loads(outs[e].read_text()) for e in ("local", "ray"))
    assert local["frames"] == remote["frames"] == 3
    for key in (mode(m).key for m in MODES):
        assert results_path(outs["ray"], key).read_bytes() == results_path(outs["local"], key).read_bytes(), key
        assert json.loads(results_path(outs["ray"], key).read_text()) == results_of(local_outcomes, key)
        assert remote["modes"][key]["overall"] == local["modes"][key]["overall"], key
        assert remote["modes"][key]["by"] == local["modes"][key]["by"], key
        assert remote["modes"][key]["ms_per_frame"] > 0
    assert remote["modes"]["rectified"]["overall"]["AP50"] > 0.5  # real detections, not an empty agreement
    # at least one box per frame over the modes (the F1-tuned display confidence keeps few at 0.45)
    assert sum(len(json.loads(results_path(outs["ray"], k).read_text())) for k in (mode(m).key for m in MODES)) >= 3


@pytest.mark.parametrize("chunk_size", [1, 2])
def test_any_chunking_gives_the_local_results_in_frame_order(cluster, local_outcomes, chunk_size):
    per_cell = ray_engine.evaluate_cells(SAMPLE_DIR, FRAMES, [Params()], MODES, progress=False, chunk_size=chunk_size)
    assert [o.index for o in per_cell[0]] == FRAMES
    for name in MODES:
        assert results_of(per_cell[0], name) == results_of(local_outcomes, name), name


def _running_chunk_workers() -> list[psutil.Process]:
    """This test's Ray workers (descendants of this process) running an evaluate_chunk task now."""
    found = []
    for p in psutil.Process().children(recursive=True):
        try:
            if p.cmdline()[:1] and p.cmdline()[0].startswith("ray::evaluate_chunk"):
                found.append(p)
        except psutil.Error:
            pass
    return found


def test_a_killed_worker_loses_nothing(cluster, local_outcomes):
    """SIGKILL one worker while it runs a chunk: Ray reruns the chunk and the results still match."""
    killed: list[int] = []

    def kill_one(_outcomes) -> None:
        deadline = time.monotonic() + 20
        while not killed and time.monotonic() < deadline:
            for p in _running_chunk_workers():
                p.kill()
                killed.append(p.pid)
                break
            time.sleep(0.02)

    per_cell = ray_engine.evaluate_cells(SAMPLE_DIR, FRAMES, [Params()], ["rectified"], progress=False, chunk_size=1,
                                         on_outcome=kill_one)
    assert killed, "no worker was running a chunk to kill"
    assert not psutil.pid_exists(killed[0]) or psutil.Process(killed[0]).status() == psutil.STATUS_ZOMBIE
    assert results_of(per_cell[0], "rectified") == results_of(local_outcomes, "rectified")


def test_a_dataset_the_workers_cannot_read_is_one_line(cluster, tmp_path):
    with pytest.raises(DatasetError) as err:  # the driver reads it first, as its workers will
        ray_engine.evaluate_cells(tmp_path / "elsewhere", [0], [Params()], ["baseline"], progress=False)
    message = str(err.value)
    assert "\n" not in message and str(tmp_path / "elsewhere") in message
    # a worker on a node that does not see the driver's path names the path and the node
    job = ray_engine._Job(dataset=SourceRef(str(tmp_path / "elsewhere")), param_dicts=(Params().to_dict(),),
                          modes=("baseline",), model_name="m.onnx", model_bytes=b"", diagnose=False)
    with pytest.raises(DatasetError) as err:
        ray_engine._WorkerJob(job)
    message = str(err.value)
    assert "\n" not in message and str(tmp_path / "elsewhere") in message and "Ray node" in message


def test_the_driver_refuses_a_detector_its_workers_could_not_load(cluster, tmp_path):
    """The driver loads the model as every worker will, class names included, so a names file
    that disagrees with the model's own names fails before any task is submitted."""
    names = tmp_path / "names.txt"
    names.write_text("person\ncar\n")
    with pytest.raises(ModelError, match=r"stores the class names .* but detector.names \(--names\) gives \['person', 'car'\]"):
        ray_engine.put_job(SAMPLE_DIR, [Params().update({"detector.names": str(names)})], ["baseline"])


@pytest.fixture(scope="module")
def local_sweep():
    from hazviz.eval.sweep import parse_grid

    keys, points = parse_grid([GRID], Params())
    return sweep(SAMPLE_DIR, Params(), keys, points, ["rectified"], frames=[0, 1], workers=1, progress=False)


def _sweep_command(cluster: str, out: Path) -> list[str]:
    return [sys.executable, "-m", "hazviz.cli", "sweep", str(SAMPLE_DIR), "--frames", SWEEP_FRAMES, "--grid", GRID,
            "--engine", "ray", "--address", cluster, "--quiet", "--json", str(out)]


def test_sweep_on_ray_joins_a_running_cluster_and_equals_local(cluster, local_sweep, tmp_path):
    """A second process joins the cluster by address; the 2x2 grid's metrics equal the local sweep's."""
    out = tmp_path / "sweep.json"
    proc = subprocess.run(_sweep_command(cluster, out), cwd=ROOT, capture_output=True, text=True, timeout=300,
                          env={**os.environ, "PYTHONPATH": str(ROOT)})
    assert proc.returncode == 0, proc.stderr
    doc = json.loads(out.read_text())
    assert doc["points"] == 4 and len(doc["runs"]) == 4
    assert without_times(doc["runs"]) == without_times(local_sweep)
    assert len({json.dumps(r["modes"]["rectified"]["overall"]) for r in doc["runs"]}) > 1  # the grid matters


def test_ctrl_c_stops_a_sweep_and_keeps_the_finished_points(cluster, local_sweep, tmp_path):
    out = tmp_path / "stopped.json"
    proc = subprocess.Popen(_sweep_command(cluster, out), cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True, env={**os.environ, "PYTHONPATH": str(ROOT)})
    try:
        deadline = time.monotonic() + 240
        while not out.is_file() and proc.poll() is None and time.monotonic() < deadline:
            time.sleep(0.05)
        assert out.is_file(), "no point finished"
        proc.send_signal(signal.SIGINT)
        stdout, stderr = proc.communicate(timeout=120)
    finally:
        proc.kill()
    doc = json.loads(out.read_text())
    if proc.returncode == 0:  # the last points finished before the signal landed: nothing to stop
        assert len(doc["runs"]) == 4
        pytest.skip("the sweep finished before Ctrl-C arrived")
    assert proc.returncode == INTERRUPTED_EXIT, stderr
    assert 1 <= len(doc["runs"]) < 4 and doc["points"] == 4
    assert f"{len(doc['runs'])} of 4 points finished" in stderr
    finished = without_times(doc["runs"])
    assert finished == [r for r in without_times(local_sweep) if r["point"] in [f["point"] for f in finished]]
    assert "Traceback" not in stderr and stdout.strip()  # the table of the finished points, no stack

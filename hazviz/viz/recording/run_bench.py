"""What ``hazviz bench`` measures of ``hazviz run`` as a whole: frames per second with a file
recording, the logging time on the pipeline's thread and in the logging thread, megabytes per
frame, the file's chunks against rerun's lower bound, and a live replay's kept and dropped frames."""

from __future__ import annotations

import re
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path
from typing import Any, Sequence

import numpy as np

from hazviz.data.sources import FrameSource
from hazviz.data.sources.replay import DEFAULT_REPLAY_FPS, replay_source
from hazviz.pipeline import Pipeline
from hazviz.viz.recording.run import RunStats, record
from hazviz.viz.recording.stream import open_recording

STATS_TIMEOUT_S = 120.0


def rerun_cli() -> str | None:
    """The ``rerun`` command of this environment (beside its Python), or on the PATH; None without one."""
    beside = Path(sys.executable).with_name("rerun")
    return str(beside) if beside.is_file() else shutil.which("rerun")


def chunk_stats(path: str | Path) -> dict[str, Any] | None:
    """``rerun rrd stats`` of a recording: its chunks, rerun's lower bound for them and whether
    rerun calls it unoptimised; None where the ``rerun`` command is missing or says nothing."""
    cli = rerun_cli()
    if cli is None:
        return None
    try:
        proc = subprocess.run([cli, "rrd", "stats", str(path)], capture_output=True, text=True, timeout=STATS_TIMEOUT_S)
    except (OSError, subprocess.TimeoutExpired):
        return None
    text = proc.stdout + proc.stderr

    def number(label: str) -> int | None:
        m = re.search(label + r":\s+([\d\s\u202f\u00a0,]+?) chunks", text)
        return int(re.sub(r"\D", "", m.group(1))) if m else None

    lower, effective = number("theoretical lower bound"), number("effective")
    if lower is None or effective is None:
        return None
    return {"chunks": effective, "lower_bound": lower, "ratio": round(effective / max(lower, 1), 2),
            "unoptimised": "may be unoptimized" in text}


def percentiles(values: Sequence[float]) -> dict[str, float]:
    if not len(values):
        return {"p50": float("nan"), "p95": float("nan")}
    a = np.asarray(values, np.float64)
    return {"p50": round(float(np.percentile(a, 50)), 3), "p95": round(float(np.percentile(a, 95)), 3)}


def _summary(stats: RunStats, path: Path) -> dict[str, Any]:
    size = path.stat().st_size if path.exists() else 0
    return {"frames": stats.frames, "fps": round(stats.fps, 2), "seconds": round(stats.seconds, 2),
            "logging_ms": percentiles(stats.log_ms), "logging_thread_ms": percentiles(stats.thread_log_ms),
            "mb_per_frame": round(size / 1e6 / max(stats.frames, 1), 3), "dropped": stats.dropped}


def measure_run(dataset: FrameSource, frames: Sequence[int], pipeline: Pipeline, *, overlap: bool = True,
                folder: str | Path | None = None, chunks: bool = True) -> dict[str, Any]:
    """``hazviz run``'s own loop (:func:`record`) over ``frames`` into a file recording, cold cache:
    frames per second, logging ms on the pipeline's thread and in the logging thread (p50, p95),
    MB per frame and, with ``chunks``, :func:`chunk_stats` of the file."""
    with tempfile.TemporaryDirectory(dir=folder) as tmp:
        path = Path(tmp) / "bench.rrd"
        pipeline.clear()
        recording = open_recording("bench-run", save=path, frames=len(frames))
        try:
            stats = record(recording.rec, dataset, frames, pipeline, progress=False, overlap=overlap)
        finally:
            recording.close()
        out = _summary(stats, path)
        if chunks:
            out["chunks"] = chunk_stats(path)
        return out


def measure_replay(dataset: FrameSource, pipeline: Pipeline, frames: int, fps: float = DEFAULT_REPLAY_FPS,
                   folder: str | Path | None = None) -> dict[str, Any]:
    """``hazviz run --source replay:...`` for ``frames`` frames at ``fps`` in real time into a file:
    the frames kept, those the camera dropped (the run was slower than the camera) and the share
    shown."""
    source = replay_source(dataset, fps)
    with tempfile.TemporaryDirectory(dir=folder) as tmp:
        path = Path(tmp) / "replay.rrd"
        pipeline.clear()
        recording = open_recording("bench-replay", save=path, frames=frames)
        try:
            stats = record(recording.rec, source, range(frames), pipeline, progress=False)
        finally:
            recording.close()
        out = _summary(stats, path)
    seen = stats.frames + stats.camera_dropped
    out.update({"replay_fps": fps, "kept": stats.frames, "camera_dropped": stats.camera_dropped,
                "shown_share": round(stats.frames / seen, 3) if seen else float("nan")})
    return out


def run_lines(report: dict[str, Any]) -> list[str]:
    """The lines on ``hazviz run`` as a whole and on the live replay for ``hazviz bench``'s printout."""
    run, serial, replay, lines = report.get("run"), report.get("run_serial"), report.get("replay"), []
    if run:
        lines.append(f"hazviz run to a file    {run['fps']:.1f} frames/s overlapped, {serial['fps']:.1f} serial; logging "
                     f"{run['logging_ms']['p50']:.2f} ({run['logging_ms']['p95']:.2f}) ms on the pipeline's thread, "
                     f"{run['logging_thread_ms']['p50']:.1f} ({run['logging_thread_ms']['p95']:.1f}) in the logging thread; "
                     f"{run['mb_per_frame']} MB/frame")
        ch = run.get("chunks")
        if ch:
            lines.append(f"recording chunks        {ch['chunks']} against rerun's lower bound of {ch['lower_bound']} "
                         f"({ch['ratio']}x{', unoptimised' if ch['unoptimised'] else ''})")
    if replay:
        lines.append(f"live replay, {replay['replay_fps']:g} frames/s  {replay['kept']} frames kept, {replay['camera_dropped']} "
                     f"dropped by the camera and counted ({replay['shown_share']:.0%} shown)")
    return lines


def run_rows(report: dict[str, Any], fps_goal: float, logging_goal: float) -> list[str]:
    """The rows on ``hazviz run`` and the live replay for ``hazviz bench --markdown``'s targets table."""
    run, replay, rows = report.get("run"), report.get("replay"), []
    ok = lambda met: "met" if met else "missed"
    if run:
        log_ms, ch = run["logging_ms"], run.get("chunks")
        rows += [f"| `hazviz run` to a file, overlapped / serial | ≥ {fps_goal:g} frames/s | **{run['fps']:.1f}** / "
                 f"{report['run_serial']['fps']:.1f} frames/s | {ok(run['fps'] >= fps_goal)} |",
                 f"| `hazviz run`: logging on the pipeline's thread, p50 (p95) | ≤ {logging_goal:g} ms | "
                 f"**{log_ms['p50']:.2f}** ({log_ms['p95']:.2f}) ms | {ok(log_ms['p50'] <= logging_goal)} |",
                 f"| `hazviz run`: the logging thread per frame, p50 (p95); MB per frame | | "
                 f"{run['logging_thread_ms']['p50']:.1f} ({run['logging_thread_ms']['p95']:.1f}) ms; "
                 f"{run['mb_per_frame']:.2f} MB | |"]
        if ch:
            rows.append(f"| recording chunks / rerun's lower bound | | {ch['chunks']} / {ch['lower_bound']} "
                        f"({ch['ratio']:.1f}×) | {'unoptimised' if ch['unoptimised'] else 'not flagged'} |")
    if replay:
        rows.append(f"| live replay at {replay['replay_fps']:g} frames/s: kept / dropped (counted) | ≥ 95 % shown, or "
                    f"every drop counted | {replay['kept']} / {replay['camera_dropped']} ({replay['shown_share']:.0%} shown) | "
                    f"{'met' if replay['shown_share'] >= 0.95 else 'counted'} |")
    return rows

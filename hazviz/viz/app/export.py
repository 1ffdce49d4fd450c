"""The panel's "export recording": the worker's current parameters over a frame range into a new .rrd."""

from __future__ import annotations

from pathlib import Path
from typing import Iterable

from hazviz.viz.app.worker import AppWorker
from hazviz.viz.recording.sink import RerunSink


def export_recording(worker: AppWorker, path: str | Path, frames: Iterable[int]) -> str:
    """Run the worker's current parameters over ``frames`` into a new .rrd at ``path``.

    Runs on the worker thread (the panel submits it as a job), so it shares the pipeline cache and
    rerun's per-thread time context stays with the thread that owns it. Frames that fail are logged
    as errors in the recording and skipped. Returns a summary like ``"12 frames (1 failed)"``. An
    export cut short (the app quitting) is kept as ``NAME.partial.rrd``.
    """
    path = Path(path).expanduser()
    params, revision = worker.params, worker.status.requested.revision
    sink = RerunSink.to_file(path, worker.dataset)
    done = failed = 0
    complete = False
    try:
        for index in frames:
            if worker.stopping:  # the app is quitting (Ctrl-C, SIGTERM): keep what is done as NAME.partial.rrd
                break
            try:
                result = worker.pipeline.run(worker.dataset[index], params)
            except Exception as exc:  # one bad frame must not lose the export
                sink.log_error(f"frame {index}: {exc}", index, revision)
                failed += 1
                continue
            sink.log_result(result, revision)
            done += 1
        else:
            complete = True
    finally:
        sink.close(complete=complete)
    return f"{done} frames" + (f" ({failed} failed)" if failed else "")

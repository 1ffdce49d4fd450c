"""``None`` as a recording means rerun's current one, as in rerun's own logging functions."""

from __future__ import annotations

import threading

import rerun as rr

from hazviz.errors import RecordingError

# recording id -> the one stream object hazviz logs that recording through: rerun hands out a new
# wrapper on every look-up, and a FrameLogger is kept on its stream object.
_STREAMS: dict[tuple[str | None, str | None], rr.RecordingStream] = {}
_LOCK = threading.Lock()


def current_recording(rec: rr.RecordingStream | None) -> rr.RecordingStream:
    """``rec`` itself, or for None the recording rerun's functions would log to: the thread-local
    one, else the global one (``rr.init``). Raises RecordingError when there is none."""
    if rec is not None:
        return rec
    found = rr.get_data_recording()
    if found is None:
        raise RecordingError("no current rerun recording to log to: call rr.init('hazviz', spawn=True) "
                             "(or rr.init and rr.save) first, or pass a recording (hazviz.new_stream)")
    key = (found.get_application_id(), found.get_recording_id())
    with _LOCK:
        return _STREAMS.setdefault(key, found)

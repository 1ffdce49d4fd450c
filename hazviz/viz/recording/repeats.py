"""What a recording need not log again: an entity whose value is the one the frame before logged.

The viewer shows, at each frame, the latest value logged at or before it. A run that logs every
frame once, in increasing frame order, can therefore leave out a value that has not changed (a
camera's pinhole, a mask, an empty view slot) and every frame still shows it. The live app re-logs
frames with other parameters and in any order: there a value left out at one frame would be
replaced, for that frame, by a later re-log of an earlier one, so :class:`Repeats` leaves nothing
out unless told that the frames come in order.

Series (rerun's scalars) and text logs draw one mark per logged frame and are never left out.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import pyarrow as pa
import rerun as rr

# what draws one mark per logged frame (a series point, a log line) or acts on its own (a clear)
ALWAYS_LOGGED = (rr.Scalars, rr.TextLog, rr.Clear)


def same_value(a: Any, b: Any) -> bool:
    """Whether two keys are equal: arrays by shape and contents, anything else by ``==``."""
    if isinstance(a, np.ndarray) or isinstance(b, np.ndarray):
        return isinstance(a, np.ndarray) and isinstance(b, np.ndarray) and a.shape == b.shape \
            and a.dtype == b.dtype and np.array_equal(a, b)
    if isinstance(a, pa.Array) or isinstance(b, pa.Array):
        return isinstance(a, pa.Array) and isinstance(b, pa.Array) and a.equals(b)
    if isinstance(a, tuple) and isinstance(b, tuple):
        return len(a) == len(b) and all(same_value(x, y) for x, y in zip(a, b))
    return a == b


class Repeats:
    """The value each entity path holds in the viewer, by a key, for a recording logged in order.

    Two kinds of key are held apart: those a caller gives for a value it has not built yet
    (:meth:`changed`), and the logged components themselves (:class:`UnchangedLeftOut`).

    Attributes:
        in_order: the frames come once each, in increasing frame order (``hazviz run``); False
            (the default) logs everything. A frame that does not come after the last one turns it off.
    """

    def __init__(self, in_order: bool = False):
        self.in_order = in_order
        self._held: dict[tuple[str, str], Any] = {}  # (kind, path) -> key
        self._time: int | None = None

    def start_frame(self, time: int) -> None:
        """The frame logged next is at ``time`` on the frame timeline."""
        if self._time is not None and time <= self._time:
            self.in_order = False
            self._held.clear()
        self._time = time

    def changed(self, path: str, key: Any, kind: str = "caller") -> bool:
        """Whether ``path`` must be logged to show the value ``key`` stands for; True records that
        it is (the caller logs it)."""
        if self.in_order and (kind, path) in self._held and same_value(self._held[kind, path], key):
            return False
        if self.in_order:
            self._held[kind, path] = key
        return True

    def forget(self, path: str) -> None:
        """``path`` is being logged with a value no key stands for: it must be logged next time."""
        self._held.pop(("caller", path), None)

    def forget_under(self, path: str) -> None:
        """``path`` and every entity below it were cleared."""
        prefix = path.rstrip("/") + "/"
        for held in [k for k in self._held if k[1] == path or k[1].startswith(prefix)]:
            del self._held[held]


class UnchangedLeftOut:
    """A recording's ``log`` that leaves out a value equal, component by component, to the one
    its path holds (while :attr:`Repeats.in_order`); series, log lines, clears and static values
    are always logged. The archetype is built by then: this saves rerun's own logging of it."""

    def __init__(self, rec: rr.RecordingStream, repeats: Repeats):
        self.rec, self.repeats = rec, repeats

    def log(self, path: str, *archetypes: Any, static: bool = False) -> None:
        if static or not self.repeats.in_order or any(isinstance(a, ALWAYS_LOGGED) for a in archetypes):
            if any(isinstance(a, rr.Clear) for a in archetypes):
                self.repeats.forget_under(path)
            self.rec.log(path, *archetypes, static=static)
            return
        key = tuple((str(b.component_descriptor()), b.as_arrow_array())
                    for a in archetypes for b in a.as_component_batches())
        if self.repeats.changed(path, key, kind="logged"):
            self.rec.log(path, *archetypes)

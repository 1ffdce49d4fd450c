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


def same_value(a: Any, b: Any) -> bool:
    """Whether two keys are equal: arrays by shape and contents, anything else by ``==``."""
    if isinstance(a, np.ndarray) or isinstance(b, np.ndarray):
        return isinstance(a, np.ndarray) and isinstance(b, np.ndarray) and a.shape == b.shape \
            and a.dtype == b.dtype and np.array_equal(a, b)
    if isinstance(a, tuple) and isinstance(b, tuple):
        return len(a) == len(b) and all(same_value(x, y) for x, y in zip(a, b))
    return a == b


class Repeats:
    """The value each entity path holds in the viewer, by a key, for a recording logged in order.

    Attributes:
        in_order: the frames come once each, in increasing frame order (``hazviz run``); False
            (the default) logs everything. A frame that does not come after the last one turns it off.
    """

    def __init__(self, in_order: bool = False):
        self.in_order = in_order
        self._held: dict[str, Any] = {}
        self._time: int | None = None

    def start_frame(self, time: int) -> None:
        """The frame logged next is at ``time`` on the frame timeline."""
        if self._time is not None and time <= self._time:
            self.in_order = False
            self._held.clear()
        self._time = time

    def changed(self, path: str, key: Any) -> bool:
        """Whether ``path`` must be logged to show the value ``key`` stands for; True records that
        it is (the caller logs it)."""
        if self.in_order and path in self._held and same_value(self._held[path], key):
            return False
        self._held[path] = key
        return True

    def forget(self, path: str) -> None:
        """``path`` is being logged with a value no key stands for: it must be logged next time."""
        self._held.pop(path, None)

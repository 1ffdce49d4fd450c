"""JPEG images for a recording: encoded on a few threads of the recording's own while the rest of a
frame is logged (OpenCV releases the GIL), then logged in the order they were posted."""

from __future__ import annotations

from concurrent.futures import Future, ThreadPoolExecutor

import cv2
import numpy as np
import rerun as rr

JPEG_THREADS = 2   # images of one frame are JPEG-encoded in parallel; 0: inline
JPEG_QUALITY = 80  # colour, rectified and tile images


def jpeg(rgb: np.ndarray, quality: int) -> rr.EncodedImage:
    """(H, W, 3) uint8 RGB -> a JPEG-encoded image at ``quality``."""
    ok, buf = cv2.imencode(".jpg", cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR), [cv2.IMWRITE_JPEG_QUALITY, quality])
    if not ok:
        raise ValueError("JPEG encoding failed")
    return rr.EncodedImage(contents=buf.tobytes(), media_type=rr.MediaType.JPEG)


class JpegEncoder:
    """The JPEG images of one recording, at :data:`JPEG_QUALITY`.

    :meth:`post` hands an image to the encoder threads (``threads``; 0 encodes and logs it at once),
    :meth:`flush` logs what was posted, in order; :meth:`close` ends the threads.
    """

    def __init__(self, rec: rr.RecordingStream, threads: int = JPEG_THREADS):
        self.rec = rec
        self.threads = threads
        self._pool: ThreadPoolExecutor | None = None
        self._pending: list[tuple[str, Future]] = []
        self._black: dict[tuple[int, int], rr.EncodedImage] = {}

    def post(self, path: str, rgb: np.ndarray) -> None:
        if self.threads < 1:
            self.rec.log(path, jpeg(rgb, JPEG_QUALITY))
            return
        if self._pool is None:
            self._pool = ThreadPoolExecutor(self.threads, thread_name_prefix="hazviz-jpeg")
        self._pending.append((path, self._pool.submit(jpeg, rgb, JPEG_QUALITY)))

    def flush(self) -> None:
        for path, future in self._pending:
            self.rec.log(path, future.result())
        self._pending.clear()

    def black(self, width: int, height: int) -> rr.EncodedImage:
        """A black image of a stream's size, encoded once: rerun shows JPEG entities as a video
        stream, which ignores Clear (the last frame would stay) and warns when the size changes."""
        image = self._black.get((width, height))
        if image is None:
            image = self._black[width, height] = jpeg(np.zeros((height, width, 3), np.uint8), JPEG_QUALITY)
        return image

    def close(self) -> None:
        if self._pool is not None:
            self._pool.shutdown(wait=False)
            self._pool = None

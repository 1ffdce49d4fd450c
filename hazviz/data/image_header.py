"""What an image file says about itself before it is decoded: its size, and whether it is whole.

Every colour and depth image hazviz reads (dataset folders, TUM sequences, compressed bag
messages) passes :func:`checked_image` first, so that

- a frame larger than :data:`MAX_IMAGE_SIDE` on a side is refused from its header, before OpenCV
  allocates gigabytes for it;
- a PNG that is cut short or corrupt (a chunk's CRC, no IEND) is refused with hazviz's own line,
  instead of libpng printing its own ``libpng error: ...`` before it;
- a JPEG without its end-of-image marker (which libjpeg would decode half grey) is refused.
"""

from __future__ import annotations

import struct
import zlib
from dataclasses import dataclass

from hazviz.errors import DatasetError

MAX_IMAGE_SIDE = 16384
"""Largest width or height of a frame hazviz decodes (16k x 16k RGB is already 800 MB)."""

PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"
_JPEG_SOF = {0xC0, 0xC1, 0xC2, 0xC3, 0xC5, 0xC6, 0xC7, 0xC9, 0xCA, 0xCB, 0xCD, 0xCE, 0xCF}  # start-of-frame markers


@dataclass(frozen=True)
class ImageHeader:
    """What a header gives: ``format`` ("png", "jpeg"), size, and the PNG's bit depth and colour type."""

    format: str
    width: int
    height: int
    bit_depth: int = 8
    color_type: int | None = None


def png_header(head: bytes, where: str) -> ImageHeader:
    """The IHDR of a PNG from its first 33 bytes; DatasetError naming ``where`` when it is no PNG."""
    if len(head) < 33 or head[:8] != PNG_SIGNATURE or head[12:16] != b"IHDR":
        raise DatasetError(f"{where}: not a PNG file (corrupt or another format)")
    width, height, bit_depth, color_type = struct.unpack(">IIBB", head[16:26])
    return ImageHeader("png", width, height, bit_depth, color_type)


def png_problem(data: bytes) -> str | None:
    """Why the PNG bytes ``data`` are not whole (a chunk cut short, a CRC mismatch, no IEND), or None.

    Walks the chunks and checks each CRC (zlib's crc32, about 1 ms per MB), so a corrupt file never
    reaches libpng, whose default handler prints to stderr.
    """
    pos, n = len(PNG_SIGNATURE), len(data)
    view = memoryview(data)  # slices of it are not copies
    while pos + 12 <= n:
        length = int.from_bytes(data[pos:pos + 4], "big")
        kind = data[pos + 4:pos + 8]
        end = pos + 12 + length
        if end > n:
            return f"cut short inside its {kind.decode('latin-1')!r} chunk (the file is incomplete)"
        crc = int.from_bytes(data[end - 4:end], "big")
        if zlib.crc32(view[pos + 4:end - 4]) != crc:
            return f"its {kind.decode('latin-1')!r} chunk fails its CRC (the file is corrupt)"
        if kind == b"IEND":
            return None
        pos = end
    return "no IEND chunk (the file is incomplete)"


def jpeg_is_truncated(data: bytes) -> bool:
    """True for JPEG bytes (FF D8 ...) that lack the end-of-image marker FF D9 (some cameras pad after it)."""
    return data[:2] == b"\xff\xd8" and not data[-4096:].rstrip(b"\x00").endswith(b"\xff\xd9")


def jpeg_header(data: bytes, where: str) -> ImageHeader:
    """The size in a JPEG's start-of-frame segment; DatasetError naming ``where`` when there is none."""
    pos, n = 2, len(data)
    while pos + 4 <= n:
        if data[pos] != 0xFF:
            break
        marker = data[pos + 1]
        if marker == 0xFF:  # fill byte
            pos += 1
            continue
        if marker in (0xD8, 0x01) or 0xD0 <= marker <= 0xD7:  # no length field
            pos += 2
            continue
        length = int.from_bytes(data[pos + 2:pos + 4], "big")
        if marker in _JPEG_SOF:
            if pos + 9 > n:
                break
            height, width = struct.unpack(">HH", data[pos + 5:pos + 9])
            return ImageHeader("jpeg", width, height, data[pos + 4])
        if marker == 0xDA or length < 2:  # scan data before any frame header
            break
        pos += 2 + length
    raise DatasetError(f"{where}: JPEG without a readable frame header (corrupt or cut short)")


def checked_image(data: bytes, where: str, max_side: int = MAX_IMAGE_SIDE) -> ImageHeader | None:
    """Check encoded image bytes before they are decoded: a PNG whole, a JPEG with its end marker,
    both at most ``max_side`` pixels on a side. Returns the header (None for another format, which
    the decoder judges).

    Raises:
        DatasetError: naming ``where`` (the file, or the bag topic and message).
    """
    if data[:8] == PNG_SIGNATURE:
        header = png_header(data[:33], where)
        problem = png_problem(data)
        if problem:
            raise DatasetError(f"{where}: cannot decode the PNG, {problem}")
    elif data[:2] == b"\xff\xd8":
        if jpeg_is_truncated(data):
            # libjpeg decodes a cut file anyway, grey below the cut, with only a warning on stderr
            raise DatasetError(f"{where}: truncated JPEG (no end-of-image marker); the file is incomplete")
        header = jpeg_header(data, where)
    else:
        return None
    check_size(header.width, header.height, where, max_side)
    return header


def check_size(width: int, height: int, where: str, max_side: int = MAX_IMAGE_SIDE) -> None:
    """DatasetError naming ``where`` unless both sides are between 1 and ``max_side`` pixels."""
    if not (0 < width <= max_side and 0 < height <= max_side):
        raise DatasetError(f"{where}: image is {width}x{height}; hazviz reads frames of 1 to {max_side} pixels a side")

"""argparse value types shared by the commands: a malformed value is a usage error naming the flag
(argparse's exit code 2), before any work starts."""

from __future__ import annotations

import argparse
import re


def port_number(text: str) -> int:
    """A TCP port, 1-65535."""
    try:
        port = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a port number") from None
    if not 1 <= port <= 65535:
        raise argparse.ArgumentTypeError(f"port {port} is out of range (1-65535)")
    return port


def positive_int(text: str) -> int:
    """An integer of at least 1 (a count)."""
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a whole number") from None
    if value < 1:
        raise argparse.ArgumentTypeError(f"{value} must be at least 1")
    return value


DPI_RANGE = (10.0, 1200.0)  # 1200 dpi makes a slide plot about 10000 px wide; far more runs out of memory


def plot_dpi(text: str) -> float:
    """A plot's resolution in dots per inch, within :data:`DPI_RANGE`."""
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a number") from None
    low, high = DPI_RANGE
    if not low <= value <= high:  # NaN fails too
        raise argparse.ArgumentTypeError(f"{text} is out of range ({low:g}-{high:g} dpi)")
    return value


MEMORY_SIZE = re.compile(r"\d+(\.\d+)?\s*(%|B|[kKMGT]i?B)?")


def memory_size(text: str) -> str:
    """A rerun memory limit: bytes with a unit (``2GB``, ``512MiB``) or a share of RAM (``25%``)."""
    if not MEMORY_SIZE.fullmatch(text.strip()):
        raise argparse.ArgumentTypeError(f"{text!r} is not a memory size (e.g. 2GB, 512MiB, 25%)")
    return text.strip()

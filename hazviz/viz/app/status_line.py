"""The panel's status line: the shown result's counts (and how they moved since the last
revision) above the worker's status, and the same text as a notification's title and body."""

from __future__ import annotations

from hazviz.viz.app.worker import Status
from hazviz.viz.outcomes import Outcomes, counts_line


def split_status(markdown: str) -> tuple[str, str]:
    """A notification's (title, body) from the status markdown: its first line, then the rest, as plain text."""
    lines = [line.replace("**", "").replace("_", "").strip() for line in markdown.split("  \n")]
    return lines[0], " · ".join(lines[1:])  # a notification's body is one paragraph


def status_text(status: Status, outcomes: Outcomes | None, change: str = "") -> str:
    """The status markdown: the outcome of the shown result first (and ``change``, how it moved
    since the last revision), then the worker's status."""
    head = ""
    if outcomes is not None and outcomes.ours.ran:
        head = f"**{counts_line(outcomes)}**" + (f" of {outcomes.signs} signs" if outcomes.has_gt else "") + "  \n"
        if change:
            head += f"{change}  \n"
    return head + status.markdown()

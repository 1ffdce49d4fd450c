"""What every report table and plot of the evaluation shares: number cells, dict rows as markdown,
and matplotlib figures written through :mod:`hazviz.safe_io`."""

from __future__ import annotations

import io
from pathlib import Path
from typing import Any, Mapping, Sequence

from hazviz.params_text import markdown_cell as md_cell
from hazviz.safe_io import write_bytes


def fmt(value: float | None, digits: int = 3) -> str:
    return "–" if value is None else f"{value:.{digits}f}"


def markdown_rows(rows: Sequence[Mapping[str, Any]]) -> str:
    """Dict rows as a markdown table (floats to 3 digits)."""
    if not rows:
        return ""
    fields: list[str] = []
    for r in rows:
        fields += [k for k in r if k not in fields]

    def cell(v: Any) -> str:
        if isinstance(v, float) and abs(v) >= 10:
            return f"{v:.1f}"  # pixels, milliseconds
        return fmt(v) if isinstance(v, float) or v is None else str(v)

    lines = ["| " + " | ".join(map(md_cell, fields)) + " |", "|" + "---|" * len(fields)]
    lines += ["| " + " | ".join(md_cell(cell(r.get(k))) for k in fields) + " |" for r in rows]
    return "\n".join(lines) + "\n"


def pyplot():
    import matplotlib

    matplotlib.use("Agg")  # files only, never a window
    import matplotlib.pyplot as plt

    return plt


def save_figure(fig: Any, path: str | Path, dpi: float) -> Path:
    """Write a matplotlib figure in the format of ``path``'s suffix (``.png``, ``.svg``, ``.pdf``),
    ``dpi`` setting a raster's resolution, and close it."""
    path = Path(path)
    buf = io.BytesIO()
    fig.savefig(buf, format=path.suffix.lstrip(".").lower() or "png", dpi=dpi)
    pyplot().close(fig)
    return write_bytes(path, buf.getvalue())

"""The parameter table as text: what ``hazviz params`` prints and the document a recording shows.

One table, built from the declarations in :mod:`hazviz.params`: every parameter with its
default (or its value in a parameter set, beside the default), range, unit and help, as aligned
text or as markdown.
"""

from __future__ import annotations

from typing import Any

from hazviz.params import ParamSpec, Params, declarations, toml_value


def markdown_cell(text: Any) -> str:
    """``text`` safe inside a markdown table cell: a ``|`` would end the cell, a newline the row."""
    return str(text).replace("\\", "\\\\").replace("|", "\\|").replace("\n", " ")


def range_text(spec: ParamSpec) -> str:
    """What a parameter may take: its choices, ``true / false``, or ``min .. max (step s)``."""
    if spec.choices:
        return " / ".join(spec.choices)
    if spec.type is bool:
        return "true / false"
    if spec.min is None and spec.max is None:
        return ""
    text = f"{toml_value(spec.min)} .. {toml_value(spec.max)}"
    return text + (f" (step {toml_value(spec.step)})" if spec.step is not None else "")


def describe(markdown: bool = False, params: Params | None = None) -> str:
    """Every declaration with its default, range, unit and help: an aligned text listing, or a
    markdown table.

    With ``params``, the second column holds its values and a ``default`` column follows; in
    markdown a value that differs from its default is bold.
    """
    head = ["parameter", "default"] if params is None else ["parameter", "value", "default"]
    head += ["range", "unit", "help"]
    rows = [_row(spec, params) for spec in declarations()]
    if markdown:
        lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
        for row, changed in rows:
            cells = [f"`{row[0]}`"] + [markdown_cell(c) for c in row[1:]]
            if changed:
                cells[1] = f"**{cells[1]}**"
            lines.append("| " + " | ".join(cells) + " |")
        return "\n".join(lines) + "\n"
    table = [head] + [row for row, _ in rows]
    widths = [max(len(r[i]) for r in table) for i in range(len(head) - 1)]
    return "\n".join("  ".join(c.ljust(w) for c, w in zip(r[:-1], widths)) + "  " + r[-1] for r in table) + "\n"


def _row(spec: ParamSpec, params: Params | None) -> tuple[list[str], bool]:
    """One table row (every cell as text) and whether ``params`` changed this value."""
    default = toml_value(spec.default)
    if params is None:
        return [spec.key, default, range_text(spec), spec.unit, spec.help], False
    value = params.get(spec.key)
    return [spec.key, toml_value(value), default, range_text(spec), spec.unit, spec.help], value != spec.default

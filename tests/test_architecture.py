"""The architecture as a checked contract: layers that run one way, and a pipeline free of I/O adapters."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def test_import_layers_contract_is_kept():
    """params -> data -> geometry -> detect -> pipeline -> viz -> eval -> bench/training -> cli, never up;
    inside viz, app -> recording | slides -> outcomes | canvas -> style."""
    lint = Path(sys.executable).with_name("lint-imports")
    proc = subprocess.run([str(lint), "--no-cache", str(ROOT / "pyproject.toml")], cwd=ROOT,
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert "3 kept, 0 broken" in proc.stdout, proc.stdout


def test_pipeline_import_loads_no_viewer_or_runtime():
    """The pure pipeline must run where rerun, viser and onnxruntime are absent or unwanted."""
    code = ("import sys, hazviz.pipeline; "
            "print(sorted(m for m in ('rerun', 'viser', 'onnxruntime', 'open3d', 'torch') if m in sys.modules))")
    proc = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.strip() == "[]", proc.stdout


MAX_FILE_LINES, MAX_FUNCTION_LINES = 450, 60


def test_rooms_and_functions_stay_small_enough_to_read():
    """No module over 450 lines, no function over 60: past that a file holds two concerns, and a
    function wants names for its steps."""
    import ast

    too_long = []
    for path in sorted((ROOT / "hazviz").rglob("*.py")):
        text = path.read_text(encoding="utf-8")
        name = path.relative_to(ROOT)
        if text.count("\n") > MAX_FILE_LINES:
            too_long.append(f"{name}: {text.count(chr(10))} lines")
        for node in ast.walk(ast.parse(text)):
            if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
                length = node.end_lineno - node.lineno + 1
                if length > MAX_FUNCTION_LINES:
                    too_long.append(f"{name}:{node.lineno} {node.name}: {length} lines")
    assert not too_long, too_long

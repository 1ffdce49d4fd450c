"""The Python API: ``from hazviz import ...``, the README's API section and the example notebook, run."""

from __future__ import annotations

import re
import subprocess
import sys
from pathlib import Path

import pytest

import hazviz

ROOT = Path(__file__).resolve().parents[1]


def test_import_hazviz_stays_light():
    code = ("import sys, hazviz; "
            "print(sorted(m for m in ('rerun', 'onnxruntime', 'cv2', 'numpy', 'hazviz.pipeline', 'hazviz.viz') "
            "if m in sys.modules))")
    proc = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.strip() == "[]"


def test_every_public_name_resolves_to_its_defining_object():
    from hazviz.data.sources.folder import Dataset
    from hazviz.detect.loading import load_detector_for
    from hazviz.params import Params
    from hazviz.pipeline import Pipeline
    from hazviz.viz.recording.frame_logger import log_frame

    assert (hazviz.Dataset, hazviz.Params, hazviz.Pipeline, hazviz.load_detector_for, hazviz.log_frame) == \
        (Dataset, Params, Pipeline, load_detector_for, log_frame)
    for name in hazviz.__all__:
        assert getattr(hazviz, name) is not None
    assert set(hazviz.__all__) <= set(dir(hazviz))
    with pytest.raises(AttributeError, match="no attribute 'Piepline'"):
        hazviz.Piepline  # noqa: B018
    from hazviz import Params as P2  # the from-import form goes through the same hook
    assert P2 is Params


def readme_section(title: str) -> str:
    text = (ROOT / "README.md").read_text(encoding="utf-8")
    match = re.search(rf"^## {re.escape(title)}\n(.*?)(?=^## )", text, re.S | re.M)
    assert match, f"README has no '## {title}' section"
    return match.group(1)


def test_readme_python_api_example_runs(tmp_path):
    blocks = re.findall(r"```python\n(.*?)```", readme_section("Python API"), re.S)
    assert blocks, "the Python API section has no python example"
    script = tmp_path / "api_example.py"
    script.write_text("\n".join(blocks), encoding="utf-8")
    proc = subprocess.run([sys.executable, str(script)], cwd=tmp_path, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert re.search(r"\d+ planes? .*tiles.*, \d+ detections", proc.stdout), proc.stdout


@pytest.mark.slow
def test_example_notebook_runs_headless():
    notebook = pytest.importorskip("rerun_notebook", reason="needs the notebook extra: pip install -e '.[notebook]'")
    import rerun

    if notebook.__version__ != rerun.__version__:
        pytest.skip(f"rerun-notebook {notebook.__version__} does not match rerun-sdk {rerun.__version__}")
    import nbclient  # the dev extra installs nbclient and ipykernel
    import nbformat
    nb = nbformat.read(ROOT / "examples" / "notebook.ipynb", as_version=4)
    nbclient.NotebookClient(nb, timeout=300, kernel_name="python3", resources={"metadata": {"path": str(ROOT)}}).execute()
    outputs = [o for cell in nb.cells if cell.cell_type == "code" for o in cell.outputs]
    assert not [o for o in outputs if o.output_type == "error"]
    text = "".join(o.get("text", "") for o in outputs if o.output_type == "stream")
    assert "frames; frame 000000" in text
    assert re.search(r"re-ran: \[.*'tiles'.*\]", text) and re.search(r"from cache: \[.*'planes'.*\]", text)
    # the last cell embeds rerun's viewer widget
    last = nb.cells[-1].outputs
    assert any("application/vnd.jupyter.widget-view+json" in o.get("data", {}) for o in last), last

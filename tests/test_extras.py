"""The lean core and its extras: every command that needs an extra, run without it, ends with one
line naming the extra and how to install it; the core commands run with every extra missing.

Each command runs in a subprocess whose ``sys.modules`` holds None for the extra's modules, which
makes their import fail exactly as it does where the extra is not installed."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

from hazviz.data.sources.folder import SAMPLE_DIR
from hazviz.detect.onnx import DEFAULT_MODEL
from hazviz.errors import USER_ERROR_EXIT
from hazviz.extras import EXTRA_OF_MODULE, install_command

ROOT = Path(__file__).resolve().parents[1]
PYPROJECT = ROOT / "pyproject.toml"


def _without(modules: list[str], argv: list[str], cwd: Path) -> subprocess.CompletedProcess:
    code = (f"import sys\nfor m in {modules!r}: sys.modules[m] = None\n"
            f"from hazviz.cli import main\nsys.exit(main({argv!r}))")
    return subprocess.run([sys.executable, "-c", code], cwd=cwd, capture_output=True, text=True, timeout=300,
                          env={**os.environ, "PYTHONPATH": str(ROOT)})


def _modules_of(extra: str) -> list[str]:
    return sorted(m for m, e in EXTRA_OF_MODULE.items() if e == extra)


needs_sample = pytest.mark.skipif(not (SAMPLE_DIR.is_dir() and DEFAULT_MODEL.is_file()),
                                  reason="needs the bundled sample and shipped model")

# (extra, argv): one invocation of each command that an extra gates
GATED = [
    ("app", ["app", "--viewer", "none"]),
    ("bags", ["info", "{tmp}/recording.bag"]),
    ("bags", ["run", "{tmp}/recording.bag", "--save", "{tmp}/out.rrd"]),
    ("plots", ["eval", str(SAMPLE_DIR), "--frames", "0", "--mode", "baseline", "--workers", "1", "-q",
               "--plot", "{tmp}/ap.png"]),
    ("synth", ["synth", "{tmp}/synth", "--protocol", "paper", "--count", "1"]),
    ("realsense", ["info", "--source", "realsense"]),
    ("ray", ["eval", str(SAMPLE_DIR), "--frames", "0", "--engine", "ray", "-q"]),
    ("ray", ["sweep", str(SAMPLE_DIR), "--grid", "tiles.overlap=0.25,0.5", "--engine", "ray", "-q"]),
    ("train", ["train", "--out", "{tmp}/best.onnx"]),
]


@needs_sample
@pytest.mark.parametrize(("extra", "argv"), GATED, ids=[f"{a[0]}-{e}" for e, a in GATED])
def test_a_command_without_its_extra_says_which_in_one_line(extra, argv, tmp_path):
    (tmp_path / "recording.bag").write_bytes(b"#ROSBAG V2.0\n")
    argv = [a.replace("{tmp}", str(tmp_path)) for a in argv]
    proc = _without(_modules_of(extra), argv, tmp_path)
    assert proc.returncode == USER_ERROR_EXIT, proc.stderr[-2000:]
    lines = [line for line in proc.stderr.splitlines() if not line.startswith("hazviz: ")]  # progress logging
    assert lines == [f"hazviz {argv[0]} needs the {extra} extra: {install_command(extra)}"], proc.stderr[-2000:]


def test_the_train_hint_takes_torch_from_pytorchs_cpu_index():
    assert install_command("train").startswith("pip install torch==2.13.0 --index-url https://download.pytorch.org/whl/cpu && ")
    assert install_command("app") == "pip install 'hazviz[app]'"


@needs_sample
def test_the_core_commands_run_with_every_extra_missing(tmp_path):
    every = sorted(EXTRA_OF_MODULE)
    proc = _without(every, ["run", str(SAMPLE_DIR), "--frames", "0", "--save", str(tmp_path / "core.rrd"), "-q"], tmp_path)
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert (tmp_path / "core.rrd").stat().st_size > 10_000
    proc = _without(every, ["eval", str(SAMPLE_DIR), "--frames", "0", "--mode", "baseline", "--workers", "1", "-q",
                            "--json", str(tmp_path / "eval.json")], tmp_path)
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert (tmp_path / "eval.json").is_file()
    for argv in (["info"], ["params"]):
        proc = _without(every, argv, tmp_path)
        assert proc.returncode == 0, (argv, proc.stderr[-2000:])


def test_every_extra_module_belongs_to_an_extra_of_pyproject():
    from hazviz.compat import tomllib

    extras = tomllib.loads(PYPROJECT.read_text(encoding="utf-8"))["project"]["optional-dependencies"]
    assert set(EXTRA_OF_MODULE.values()) <= set(extras)
    everything = " ".join(extras["all"])
    assert all(extra in everything for extra in set(EXTRA_OF_MODULE.values())), extras["all"]
    core = " ".join(tomllib.loads(PYPROJECT.read_text(encoding="utf-8"))["project"]["dependencies"])
    for heavy in ("viser", "rosbags", "matplotlib", "resvg", "ghs-hazard", "pyrealsense2", "ray", "torch"):
        assert heavy not in core, heavy

"""Choosing the engine of ``eval`` and ``sweep``: the local default never loads Ray, and asking for
Ray where it is not installed, or for a cluster without Ray, is one line. Runs without the [ray] extra."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

from hazviz.data.sources.folder import SAMPLE_DIR
from hazviz.errors import USER_ERROR_EXIT

ROOT = Path(__file__).resolve().parents[1]


def _python(code: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, timeout=300)


def test_the_local_engine_imports_no_ray():
    proc = _python("import sys; from hazviz.cli import main; "
                   f"rc = main(['eval', {str(SAMPLE_DIR)!r}, '--frames', '0', '--mode', 'baseline', '--workers', '1', "
                   "'--quiet']); print('ray loaded' if 'ray' in sys.modules else 'no ray'); sys.exit(rc)")
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.strip().splitlines()[-1] == "no ray"


def test_engine_ray_without_ray_installed_is_one_line():
    # sys.modules["ray"] = None makes `import ray` fail as it does where the extra is not installed
    proc = _python("import sys; sys.modules['ray'] = None; from hazviz.cli import main; "
                   f"sys.exit(main(['sweep', {str(SAMPLE_DIR)!r}, '--grid', 'tiles.overlap=0.25,0.5', "
                   "'--engine', 'ray', '--quiet']))")
    assert proc.returncode == USER_ERROR_EXIT, proc.stderr
    last = proc.stderr.strip().splitlines()[-1]
    assert last == "hazviz sweep needs the ray extra: pip install 'hazviz[ray]'"


def test_address_needs_the_ray_engine(capsys):
    from hazviz.cli import main

    assert main(["eval", str(SAMPLE_DIR), "--address", "auto", "--quiet"]) == USER_ERROR_EXIT
    assert capsys.readouterr().err.strip() == "hazviz eval: error: --address auto: only --engine ray joins a cluster"

"""Conventions every command shares: --version, -v/-q, and a training run that never overwrites the shipped model."""

from __future__ import annotations

from pathlib import Path

import pytest

import hazviz
from hazviz.cli import main


def test_version_and_verbosity_flags(capsys):
    with pytest.raises(SystemExit) as exit_:
        main(["--version"])
    assert exit_.value.code == 0 and capsys.readouterr().out.strip() == f"hazviz {hazviz.__version__}"
    import logging

    from hazviz.cli import configure_logging

    assert configure_logging() == logging.INFO
    assert configure_logging(verbose=1) == logging.DEBUG and configure_logging(quiet=1) == logging.WARNING
    assert configure_logging(quiet=2) == logging.ERROR
    assert main(["params", "-q"]) == 0 and main(["-v", "params", "--markdown"]) == 0


def test_train_writes_outside_the_package_and_never_over_the_shipped_model(tmp_path, capsys):
    from hazviz.detect.onnx import DEFAULT_MODEL
    from hazviz.errors import OutputError
    from hazviz.training.cli import output_path

    assert output_path(None, tmp_path) == tmp_path / "best.onnx"
    assert output_path(tmp_path / "mine.onnx", Path("data/train")) == tmp_path / "mine.onnx"
    with pytest.raises(OutputError, match="shipped model"):
        output_path(DEFAULT_MODEL, tmp_path)
    before = DEFAULT_MODEL.read_bytes()
    assert main(["train", "--out", str(DEFAULT_MODEL), "--workdir", str(tmp_path)]) == 1
    assert "shipped model inside the package" in capsys.readouterr().err
    assert DEFAULT_MODEL.read_bytes() == before

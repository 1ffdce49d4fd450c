"""Conventions every command shares: exit status of eval --check, what every JSON report records,
defaults to the bundled sample."""

from __future__ import annotations

import hashlib
import json
import re
from pathlib import Path
from datetime import datetime, timezone

import pytest

import hazviz
from hazviz.cli import main
from hazviz.detect.onnx import DEFAULT_MODEL
from hazviz.eval.cli import TARGET_MISSED, check_status
from test_eval_cli import constant_onnx, make_red_dataset
from test_eval_report import fake_report


@pytest.fixture(scope="module")
def red_dataset(tmp_path_factory):
    return make_red_dataset(tmp_path_factory.mktemp("red"))


def check_provenance(doc: dict, model) -> None:
    assert doc["hazviz_version"] == hazviz.__version__
    created = datetime.fromisoformat(doc["created"])
    assert abs((datetime.now(timezone.utc) - created).total_seconds()) < 600
    assert doc["model"] == str(model)
    assert doc["model_sha256"] == hashlib.sha256(model.read_bytes()).hexdigest()
    assert set(doc["params"]) == {"cloud", "planes", "view", "tiles", "detector", "merge"}


def test_eval_check_fails_when_a_target_is_missed_and_the_report_says_what_made_it(red_dataset, tmp_path, capsys):
    model = constant_onnx(tmp_path / "constant.onnx")  # one fixed box per image: misses the targets
    out = tmp_path / "r.json"
    args = ["eval", str(red_dataset), "--model", str(model), "--workers", "1", "--json", str(out)]
    assert main(args) == 0  # without --check the targets table only reports
    assert f"hazviz: wrote {out}" in capsys.readouterr().err
    assert main(["-q"] + args + ["--check"]) == TARGET_MISSED
    err = capsys.readouterr().err
    assert re.search(r"hazviz: error: \d target\(s\) not met", err) and "wrote" not in err and "eval:" not in err  # no bar
    check_provenance(json.loads(out.read_text()), model)


def test_check_status_passes_when_every_target_is_met(caplog):
    assert check_status(fake_report(rectified=0.7, baseline=0.1)) == 0
    assert check_status(fake_report(rectified=0.2, baseline=0.1)) == TARGET_MISSED
    assert re.search(r"not met: .*0\.6 at ±75°", caplog.text)


def test_sweep_defaults_to_the_bundled_sample_and_records_provenance(tmp_path):
    out = tmp_path / "sweep.json"
    rc = main(["sweep", "--grid", "tiles.overlap=0.25,0.5", "--frames", "0:1", "--workers", "1", "--quiet",
               "--json", str(out)])
    assert rc == 0
    doc = json.loads(out.read_text())
    assert doc["dataset"].endswith("hazmat_sample") and len(doc["runs"]) == 2
    check_provenance(doc, DEFAULT_MODEL)


def test_sweep_grid_suggests_the_closest_key(capsys):
    assert main(["sweep", "--grid", "tiles.overlapp=0.25", "--frames", "0:1"]) == 2
    assert "did you mean 'tiles.overlap'" in capsys.readouterr().err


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
    from hazviz.cli import main
    from hazviz.detect.onnx import DEFAULT_MODEL
    from hazviz.params import ParamError

    from hazviz.detect.train import output_path

    assert output_path(None, tmp_path) == tmp_path / "best.onnx"
    assert output_path(tmp_path / "mine.onnx", Path("data/train")) == tmp_path / "mine.onnx"
    with pytest.raises(ParamError, match="shipped model"):
        output_path(DEFAULT_MODEL, tmp_path)
    before = DEFAULT_MODEL.read_bytes()
    assert main(["train", "--out", str(DEFAULT_MODEL), "--workdir", str(tmp_path)]) == 2
    assert "shipped model inside the package" in capsys.readouterr().err
    assert DEFAULT_MODEL.read_bytes() == before

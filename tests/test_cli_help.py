"""The command line helps: ``python -m hazviz``, no abbreviated flags, "did you mean" under the
subcommand's own usage, ``info --json`` and shell completion."""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

import hazviz
from hazviz.cli import COMMANDS, build_parser, main

ROOT = Path(__file__).resolve().parents[1]


def usage_error(argv: list[str], capsys) -> str:
    with pytest.raises(SystemExit) as exit_:
        main(argv)
    assert exit_.value.code == 2
    return capsys.readouterr().err


def test_python_dash_m_hazviz_is_the_command():
    proc = subprocess.run([sys.executable, "-m", "hazviz", "--version"], cwd=ROOT, capture_output=True, text=True,
                          timeout=120)
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.strip() == f"hazviz {hazviz.__version__}"
    proc = subprocess.run([sys.executable, "-m", "hazviz", "params", "--markdown"], cwd=ROOT, capture_output=True,
                          text=True, timeout=120)
    assert proc.returncode == 0 and "tiles.overlap" in proc.stdout, proc.stderr


@pytest.mark.parametrize("argv,flag,meant", [
    (["run", "--frame", "0:2"], "--frame", "--frames"),            # an abbreviation is not taken
    (["eval", "--mdoe", "rectified"], "--mdoe", "--mode"),          # a typo
    (["eval", "--mode=rectified", "--work", "2"], "--work", "--workers"),
    (["info", "--jsn"], "--jsn", "--json"),
])
def test_unknown_flags_are_refused_under_the_subcommands_usage_with_a_suggestion(capsys, argv, flag, meant):
    err = usage_error(argv, capsys)
    command = argv[0]
    assert err.startswith(f"usage: hazviz {command} ")
    assert f"hazviz {command}: error: unrecognized arguments: {flag}" in err
    assert err.rstrip().endswith(f"(did you mean {meant!r}?)"), err


def test_no_parser_takes_abbreviations(capsys):
    parser = build_parser(every=True)
    assert parser.allow_abbrev is False
    assert all(p.allow_abbrev is False for p in parser.commands.values())
    assert set(parser.commands) == set(COMMANDS)
    assert "--vers" in usage_error(["--vers"], capsys)  # the top level too


def test_an_unknown_command_suggests_the_closest(capsys):
    err = usage_error(["evl", "--mode", "rectified"], capsys)
    assert err.startswith("usage: hazviz ")
    assert "hazviz: error: unknown command 'evl' (did you mean 'eval'?); choose from info, import" in err
    assert "hazviz: error: a command is needed: choose from info, import" in usage_error(["-v"], capsys)


def test_info_json_says_what_the_text_says(capsys):
    assert main(["info", "--sample", "3"]) == 0
    text = capsys.readouterr().out
    assert main(["info", "--sample", "3", "--json"]) == 0
    doc = json.loads(capsys.readouterr().out)
    assert doc["kind"] == "dataset" and doc["name"] == "hazmat_sample" and doc["frames"] == 18
    assert doc["stems"] == ["000000", "000017"] and doc["image"] == {"width": 1280, "height": 720}
    assert f"fx={doc['intrinsics']['fx']:.2f}" in text and doc["depth"]["frames"] == 3
    assert f"median {doc['depth']['median']:.3f} m" in text
    ann = doc["annotations"]
    assert f"annotations {ann['boxes']} boxes on {ann['annotated_images']} of {ann['images']} images" in text
    assert sum(ann["per_class"].values()) == ann["boxes"] and ann["per_class"]["poison"] > 0
    assert doc["ground_truth"].endswith("annotations.json") and doc["hazviz_version"] == hazviz.__version__
    assert doc["metadata"]["wall"] == [[False, 9], [True, 9]] and "wall: False (9), True (9)" in text


@pytest.mark.skipif(shutil.which("bash") is None, reason="needs bash to run the completion script")
def test_bash_completion_completes_commands_and_their_flags(tmp_path, capsys):
    pytest.importorskip("shtab", reason="shell completion needs shtab (a core dependency)")
    assert main(["--print-completion", "bash"]) == 0
    script = tmp_path / "hazviz.bash"
    script.write_text(capsys.readouterr().out)

    def complete(line: str) -> list[str]:
        words = line.split(" ")
        probe = (f"source {script}; COMP_WORDS=({' '.join(words)}); COMP_CWORD={len(words) - 1}; "
                 f"COMP_LINE='{line}'; COMP_POINT=${{#COMP_LINE}}; _shtab_hazviz; echo \"${{COMPREPLY[@]}}\"")
        proc = subprocess.run(["bash", "-c", probe], capture_output=True, text=True, timeout=60)
        assert proc.returncode == 0, proc.stderr
        return proc.stdout.split()

    assert complete("hazviz ev") == ["eval"]
    assert complete("hazviz eval --mo") == ["--mode", "--model"]
    assert "--frames" in complete("hazviz run --fr")
    assert "--json" in complete("hazviz info --js")

"""Parameter declarations: validation, files, CLI overrides, presets."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import pytest

from hazviz.errors import ParamError
from hazviz.params import STAGES, Params, declarations, spec_for, stage_chain
from hazviz.params_cli import add_cli_arguments, from_cli
from hazviz.params_text import describe


def test_every_declaration_is_complete_and_its_default_valid():
    specs = list(declarations())
    assert len({s.key for s in specs}) == len(specs)
    for spec in specs:
        assert spec.help, spec.key
        assert spec.validate(spec.default) == spec.default
        if spec.type in (int, float) and spec.min is not None:
            assert spec.min <= spec.default <= spec.max, spec.key
            assert spec.step is not None and spec.step > 0, spec.key


def test_update_validates_and_names_the_parameter():
    p = Params().update({"tiles.overlap": "0.25", "planes.max_planes": 2.0, "detector.baseline": "false"})
    assert (p.tiles.overlap, p.planes.max_planes, p.detector.baseline) == (0.25, 2, False)
    with pytest.raises(ParamError, match="tiles.overlap.*maximum"):
        Params().update({"tiles.overlap": 0.95})
    with pytest.raises(ParamError, match="planes.max_planes"):
        Params().update({"planes.max_planes": 1.5})
    with pytest.raises(ParamError, match="unknown parameter 'tiles.nope'"):
        Params().update({"tiles.nope": 1})
    with pytest.raises(ParamError, match="view.homography"):
        Params().update({"view.homography": "magic"})
    with pytest.raises(ParamError, match="depth_min"):
        Params().update({"cloud.depth_min": 5.0, "cloud.depth_max": 1.0})


def test_params_are_hashable_values_so_the_cache_can_key_on_them():
    a = Params().replace(tiles__overlap=0.3)
    b = Params().update({"tiles.overlap": 0.3})
    assert a == b and hash(a.tiles) == hash(b.tiles)
    assert a.planes is not None and a.planes == Params().planes


@pytest.mark.parametrize("suffix", [".toml", ".json"])
def test_save_load_round_trip(tmp_path, suffix):
    p = Params().update({"view.virtual_distance": 1.6, "tiles.cover": "original", "detector.model": "m.onnx"})
    path = p.save(tmp_path / f"tuned{suffix}")
    assert Params.load(path) == p


def test_bad_params_files_name_the_file(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text("[tiles]\noverlap = 2.0\n")
    with pytest.raises(ParamError, match=r"bad\.toml.*tiles\.overlap"):
        Params.load(bad)
    broken = tmp_path / "broken.json"
    broken.write_text("{not json")
    with pytest.raises(ParamError, match=r"broken\.json.*not valid json"):
        Params.load(broken)
    unknown = tmp_path / "unknown.toml"
    unknown.write_text("[ransac]\nx = 1\n")
    with pytest.raises(ParamError, match=r"unknown stage \[ransac\]"):
        Params.load(unknown)
    with pytest.raises(ParamError, match="cannot read"):
        Params.load(tmp_path / "missing.toml")


def test_presets_load_and_paper_matches_the_original_code():
    assert Params.load("default") == Params()
    paper = Params.load("paper")
    assert paper.planes.distance_threshold == 0.08
    assert paper.planes.iterations == 1000
    assert paper.planes.max_planes == 1
    assert (paper.planes.outlier_removal, paper.planes.sor_neighbors, paper.planes.sor_sigma) == (True, 100, 3.0)
    assert paper.view.virtual_distance == 1.2
    assert paper.tiles.overlap == 0.5 and paper.tiles.cover == "original" and not paper.tiles.dense
    assert paper.cloud.stride == 1


def test_cli_overrides_apply_on_top_of_a_file(tmp_path):
    path = Params().update({"tiles.overlap": 0.25}).save(tmp_path / "p.toml")
    parser = argparse.ArgumentParser()
    add_cli_arguments(parser)
    args = parser.parse_args(["--params", str(path), "--set", "view.virtual_distance=0.8"])
    p = from_cli(args)
    assert p.tiles.overlap == 0.25 and p.view.virtual_distance == 0.8
    with pytest.raises(ParamError, match="expected stage.name=value"):
        from_cli(parser.parse_args(["--set", "tiles.overlap"]))


def test_a_model_flag_overrides_the_params_file_and_set(tmp_path):
    path = Params().update({"detector.model": "file.onnx"}).save(tmp_path / "p.toml")
    parser = argparse.ArgumentParser()
    add_cli_arguments(parser)
    parser.add_argument("--model", default=None)
    assert from_cli(parser.parse_args(["--params", str(path)])).detector.model == "file.onnx"
    args = parser.parse_args(["--params", str(path), "--set", "detector.model=set.onnx", "--model", "flag.onnx"])
    assert from_cli(args).detector.model == "flag.onnx"
    assert from_cli(parser.parse_args(["--model", ""])).detector.model == ""  # "" = the shipped model


def test_stage_vocabulary_names_real_blocks_and_keeps_the_file_sections():
    names = [s.name for s in STAGES]
    assert names == ["cloud", "planes", "view", "tiles", "warp", "detector", "merge", "baseline", "baseline_tiled"]
    blocks = {s.block for s in STAGES if s.block is not None}
    assert blocks == set(Params().to_dict()) == {spec.stage for spec in declarations()}
    assert all(s.title and s.title[0].isupper() for s in STAGES)
    assert {s.name for s in STAGES if s.block is None} == {"warp", "baseline", "baseline_tiled"}
    assert {s.name: s.output for s in STAGES if s.output} == \
        {"merge": "detections", "baseline": "baseline", "baseline_tiled": "baseline_tiled"}
    assert stage_chain("merge") == ("cloud", "planes", "view", "tiles", "warp", "detector", "merge")
    assert stage_chain("baseline") == ("baseline",)
    with pytest.raises(KeyError, match="no pipeline stage 'nope'"):
        stage_chain("nope")
    assert [spec.type for spec in declarations("planes")][:3] == [float, int, float]


def test_markdown_marks_changed_values():
    md = describe(markdown=True, params=Params().update({"tiles.overlap": 0.25}))
    assert md.splitlines()[0] == "| parameter | value | default | range | unit | help |"
    line = next(l for l in md.splitlines() if "`tiles.overlap`" in l)
    assert "| **0.25** | 0.5 |" in line
    assert "**" not in next(l for l in md.splitlines() if "`tiles.tile_size`" in l)
    assert spec_for("tiles.overlap").unit == ""
    json.dumps(Params().to_dict())  # serialisable


@pytest.mark.parametrize("key,suggestion", [("tiles.overlapp", "'tiles.overlap'"), ("overlap", "'tiles.overlap'"),
                                             ("planes.distance", "'planes.distance_threshold'")])
def test_unknown_keys_suggest_the_closest(key, suggestion):
    with pytest.raises(ParamError, match=rf"unknown parameter '{key}' \(did you mean {suggestion}"):
        Params().update({key: 1})
    with pytest.raises(ParamError, match=r"unknown stage \[tile\] \(did you mean 'tiles'\?\)"):
        Params.from_dict({"tile": {"overlap": 0.2}})
    with pytest.raises(ParamError, match=r"unknown parameter 'zzz'; `hazviz params`"):
        Params().update({"zzz": 1})


def test_params_listing_has_every_declaration_with_default_range_unit_and_help():
    text = describe()
    lines = text.splitlines()
    assert len(lines) == 1 + len(list(declarations()))
    stride = next(line for line in lines if line.startswith("cloud.stride "))
    assert stride.split()[:3] == ["cloud.stride", "6", "1"] and " px " in stride and "pixel stride" in stride
    table = describe(markdown=True).splitlines()
    assert table[0] == "| parameter | default | range | unit | help |"
    for spec, row in zip(declarations(), table[2:]):
        cells = [c.strip() for c in __import__("re").split(r"(?<!\\)\|", row)[1:-1]]
        assert len(cells) == 5 and cells[0] == f"`{spec.key}`" and cells[3] == spec.unit
    choice = next(r for r in table if "`view.homography`" in r)
    assert "closed_form / dlt" in choice
    paper = describe(params=Params.load("paper"))
    assert next(line for line in paper.splitlines() if line.startswith("planes.preserve_ratio")).split()[1:3] == ["0.9", "0.995"]


def test_params_markdown_escapes_a_pipe_in_a_value():
    table = describe(markdown=True, params=Params().update({"detector.model": "runs/a|b.onnx"}))
    row = next(line for line in table.splitlines() if "`detector.model`" in line)
    assert r"a\|b.onnx" in row and len(__import__("re").split(r"(?<!\\)\|", row)) == 8


def test_the_parameter_page_is_the_declarations():
    """docs/parameters.md is generated from the declarations; regenerate it when one changes:
    ``hazviz params --markdown`` prints the table below its heading."""
    page = (Path(__file__).parents[1] / "docs" / "parameters.md").read_text(encoding="utf-8")
    assert page.endswith(describe(True)), "docs/parameters.md is stale: regenerate it with `hazviz params --markdown`"

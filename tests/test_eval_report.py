"""The evaluation report's tables: the paper's every cell beside ours, and markdown that stays a table."""

from __future__ import annotations

import re

import pytest

from hazviz.eval import paper
from hazviz.eval.report import markdown_report, paper_comparison, targets_markdown
from hazviz.params_text import markdown_cell as md_cell

ANGLES = ("-75", "-60", "-45", "-30", "0", "30", "45", "60", "75")


def fake_report(rectified: float = 0.7, baseline: float = 0.1, dataset: str = "data|set") -> dict:
    def cell(v):
        return {"AP50": v, "AP75": v / 2, "AP": v / 3, "AR": v / 1.5, "R50": v, "R30": v}

    modes = {m: {"overall": cell(v), "by": {"angle_deg": {a: cell(v) for a in ANGLES}}, "ms_per_frame": 10.0}
             for m, v in (("baseline", baseline), ("baseline_tiled", baseline), ("rectified", rectified))}
    return {"dataset": dataset, "frames": 9, "model": "m.onnx", "params": {}, "modes": modes}


def table_rows(markdown: str) -> list[list[str]]:
    """Cells of every table row, split on unescaped pipes only."""
    rows = []
    for line in markdown.splitlines():
        if line.startswith("|"):
            rows.append([c.strip() for c in re.split(r"(?<!\\)\|", line)[1:-1]])
    return rows


def test_paper_tables_hold_every_published_cell():
    assert len(paper.TABLE2) == 9 and all(len(v) == 2 for v in paper.TABLE2.values())
    # the two ends differ: -75° and +75° are separate rows of Table 2
    assert paper.TABLE2[-75]["baseline"]["AP50"] == 0.009 and paper.TABLE2[75]["baseline"]["AP50"] == 0.026
    assert paper.TABLE2[-75]["rectified"]["AP50"] == 0.132 and paper.TABLE2[75]["rectified"]["AP50"] == 0.530
    assert paper.TABLE1["rectified"] == {"AP50": 0.530, "AP75": 0.193, "AP": 0.246, "AR": 0.351}
    assert paper.table2_cell("60.0", "rectified", "AR") == 0.351 and paper.table2_cell("10", "rectified", "AP") is None


def test_comparison_shows_all_four_metrics_of_the_paper_at_every_angle():
    report = fake_report()
    ours = {a: round(0.5 + i / 100, 3) for i, a in enumerate(ANGLES)}  # a different value per angle
    for a, v in ours.items():
        report["modes"]["rectified"]["by"]["angle_deg"][a]["AP50"] = v
    rows = table_rows(paper_comparison(report))
    header, body = rows[0], rows[2:]
    assert header == ["angle (°)", "method", "AP50", "AP75", "AP", "AR"]
    got = {(r[0], r[1]): r[2:] for r in body}
    for angle, modes in paper.TABLE2.items():
        for mode, cells in modes.items():
            label = "paper baseline" if mode == "baseline" else "paper ours (rectified)"
            assert got[(str(angle), label)] == [f"{cells[m]:.3f}" for m in ("AP50", "AP75", "AP", "AR")]
        assert got[(str(angle), "ours (rectified)")][0] == f"{ours[str(angle)]:.3f}"  # each angle's own row
    assert got[("all", "paper baseline")] == ["0.236", "0.053", "0.088", "0.150"]


def test_markdown_escapes_pipes_so_every_row_keeps_its_columns():
    assert md_cell("|angle| ≥ 60°") == r"\|angle\| ≥ 60°"
    text = markdown_report(fake_report())
    assert "data|set" in text  # the inline-code header line is no table cell: shown as is
    for table in re.split(r"\n\n+", text):
        rows = table_rows(table)
        if rows:
            assert len({len(r) for r in rows}) == 1, table
    targets = table_rows(targets_markdown(fake_report()))
    assert targets[0] == ["target", "met", "detail"]
    assert any(r[0] == r"\|angle\| ≥ 60°: rectified ≥ 3 × baseline" for r in targets)


@pytest.mark.parametrize("rectified,met", [(0.7, "yes"), (0.2, "no")])
def test_targets_say_whether_they_are_met(rectified, met):
    rows = table_rows(targets_markdown(fake_report(rectified=rectified)))
    at75 = [r for r in rows if r[0].startswith("rectified AP50 ≥ 0.6")]
    assert at75 and at75[0][1] == met


def test_check_status_passes_when_every_target_is_met(caplog):
    from hazviz.eval.cli import TARGET_MISSED, check_status

    assert check_status(fake_report(rectified=0.7, baseline=0.1)) == 0
    assert check_status(fake_report(rectified=0.2, baseline=0.1)) == TARGET_MISSED
    assert re.search(r"not met: .*0\.6 at ±75°", caplog.text)

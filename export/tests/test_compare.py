"""``crownsmith-train compare``: the sheet of generated crowns next to the real ones."""

from __future__ import annotations

from pathlib import Path

import pytest
import trimesh

from crownsmith_train.data import procedural
from crownsmith_train.data.case_io import CaseError, write_case
from crownsmith_train.data.compare import compare_sheet, main


def _cases(root: Path) -> Path:
    cases = root / "cases"
    for fdi, seed in ((36, 3), (11, 4)):
        case = procedural.generate_case(fdi, seed, crop_mm=16)
        write_case(case, cases / case.case_id)
        # stand-in for `crownsmith batch --out crowns`: the real crown written as the generated one
        crown = root / "crowns" / "cases" / case.case_id / "crown.stl"
        crown.parent.mkdir(parents=True)
        assert case.crown_gt is not None and case.crown_gt.faces is not None
        trimesh.Trimesh(case.crown_gt.vertices, case.crown_gt.faces, process=False).export(crown)
    return cases


def test_sheet_draws_every_case_with_a_crown(tmp_path: Path):
    cases = _cases(tmp_path)
    out = tmp_path / "sheet.png"
    drawn = compare_sheet(cases, tmp_path / "crowns", out)
    assert drawn == ["procedural-11-4", "procedural-36-3"]
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert compare_sheet(cases, tmp_path / "crowns", tmp_path / "one.png", fdis=[36]) == ["procedural-36-3"]


def test_no_matching_crown_is_an_error(tmp_path: Path, capsys):
    cases = _cases(tmp_path)
    with pytest.raises(CaseError, match="crown.stl"):
        compare_sheet(cases, tmp_path / "elsewhere", tmp_path / "x.png")
    assert main(["--cases", str(cases), "--crowns", str(tmp_path / "crowns"), "--out", str(tmp_path / "y.png"),
                 "--fdi", "47"]) == 2
    assert "47" in capsys.readouterr().err

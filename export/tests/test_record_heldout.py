"""``crownsmith-train record-heldout``: issue 7's targets from the held-out reports, into the manifest."""

from __future__ import annotations

import json
from pathlib import Path

from crownsmith_train.heldout import heldout_record, main_record

ROOT = Path(__file__).resolve().parents[2]


def _python_report(model_cd: float) -> dict:
    def row(cd: float) -> dict:
        return {"n_cases": 4, "cd_l1_mm": cd, "fscore_0.3mm": 0.4, "margin_mean_mm": 0.3, "penetration_rate": 0.1}

    groups = {g: {"model": row(model_cd), "baseline": row(0.8)} for g in ("incisors", "molars", "all")}
    groups["molars"]["model"] = row(0.9)  # worse than its template
    return {"data": "generated/heldout-real", "groups": groups, "per_case": []}


PIPELINE = {"spec": "metrics-v1", "mean": {"cd_l1_mm": 0.45, "f_score_0_3": 0.52, "abs_d_md_mm": 0.4,
                                           "abs_d_bl_mm": 0.7, "abs_d_height_mm": 0.5, "relief_ratio": 1.1}}


def test_targets_are_judged_against_their_bounds():
    rec = heldout_record(_python_report(0.5), PIPELINE)
    t = rec["targets"]
    assert t["cd_l1_mm"]["met"] and t["fscore_0.3mm"]["met"] and t["abs_d_md_mm"]["met"]
    assert t["abs_d_height_mm"]["met"]  # the bound itself passes
    assert not t["abs_d_bl_mm"]["met"]
    assert abs(t["cd_l1_vs_template"]["value"] - 0.45 / 0.8) < 1e-12 and t["cd_l1_vs_template"]["met"]
    assert not heldout_record(_python_report(0.6), None)["targets"]["points_cd_l1_vs_template"]["met"]  # 0.75
    assert t["groups_worse_than_template"] == {"value": ["molars"], "max": [], "met": False}
    assert rec["pipeline"]["mean"]["relief_ratio"] == 1.1
    only_points = heldout_record(_python_report(0.5), None)
    assert "cd_l1_mm" not in only_points["targets"] and "pipeline" not in only_points


def test_command_writes_a_valid_manifest(tmp_path: Path):
    model = tmp_path / "model"
    model.mkdir()
    manifest = json.loads((ROOT / "models/default/manifest.json").read_text())
    (model / "manifest.json").write_text(json.dumps(manifest))
    (model / manifest["onnx"]["file"]).symlink_to(ROOT / "models/default" / manifest["onnx"]["file"])
    py, pipe = tmp_path / "py.json", tmp_path / "pipe.json"
    py.write_text(json.dumps(_python_report(0.5)))
    pipe.write_text(json.dumps(PIPELINE))
    assert main_record(["--manifest", str(model / "manifest.json"), "--python-report", str(py),
                        "--pipeline-report", str(pipe)]) == 0
    written = json.loads((model / "manifest.json").read_text())
    assert written["heldout_real"]["targets"]["fscore_0.3mm"]["met"] is True
    assert written["onnx"] == manifest["onnx"]
    # a report without model rows is refused, the manifest left as it was
    bad = _python_report(0.5)
    for by in bad["groups"].values():
        by.pop("model")
    py.write_text(json.dumps(bad))
    assert main_record(["--manifest", str(model / "manifest.json"), "--python-report", str(py)]) == 2
    assert json.loads((model / "manifest.json").read_text()) == written

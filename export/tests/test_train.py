"""Training loop smoke test on a few procedural cases: runs, checkpoints, resumes, is seeded."""

from __future__ import annotations

from pathlib import Path

import pytest
import torch

from crownsmith_train.train import deep_merge, load_config, train

procedural = pytest.importorskip("crownsmith_train.data.procedural")


@pytest.fixture(scope="module")
def cases(tmp_path_factory: pytest.TempPathFactory) -> Path:
    from crownsmith_train.data.case_io import write_case

    root = tmp_path_factory.mktemp("cases")
    for i, fdi in enumerate((36, 46, 11, 26)):
        write_case(procedural.generate_case(fdi, 10 + i, crop_mm=16), root / f"c{i}")
    return root


def tiny_cfg(steps: int) -> dict:
    cfg = load_config("tiny.yaml")
    cfg["train"].update({"max_steps": steps, "log_every": 1, "ckpt_every": 2, "val_every": 2, "batch_size": 2})
    cfg["data"]["val_fraction"] = 0.0
    return cfg


def test_config_layering() -> None:
    base = load_config()
    tiny = load_config("tiny.yaml")
    assert tiny["model"]["params"]["trans_dim"] == 64
    assert tiny["model"]["params"]["knn_k"] == base["model"]["params"]["knn_k"]  # inherited
    assert deep_merge({"a": {"b": 1, "c": 2}}, {"a": {"b": 3}}) == {"a": {"b": 3, "c": 2}}
    # `extends:` layers a config over another one (v2_ft.yaml over v2.yaml over default.yaml)
    v2, ft = load_config("v2.yaml"), load_config("v2_ft.yaml")
    assert "extends" not in ft
    assert ft["model"] == v2["model"] and ft["train"] == v2["train"]
    assert ft["losses"]["extent"] > 0 and "extent" not in v2["losses"]
    assert ft["losses"]["penetration"] == v2["losses"]["penetration"]
    pose = load_config("v2_pose.yaml")  # a chain of two: v2_pose → v2_ft → v2
    assert pose["train"]["max_steps"] == 4000 > ft["train"]["max_steps"]
    assert pose["losses"] == ft["losses"] and pose["model"] == v2["model"]


def test_config_extends_cycle_and_missing_file(tmp_path: Path) -> None:
    (tmp_path / "a.yaml").write_text("extends: b.yaml\n")
    (tmp_path / "b.yaml").write_text("extends: a.yaml\n")
    with pytest.raises(ValueError, match="cycle"):
        load_config(tmp_path / "a.yaml")
    (tmp_path / "c.yaml").write_text("extends: nowhere.yaml\n")
    with pytest.raises(FileNotFoundError, match="nowhere.yaml"):
        load_config(tmp_path / "c.yaml")


def test_train_resume_and_seed(cases: Path, tmp_path: Path) -> None:
    run = tmp_path / "run"
    ck = train(tiny_cfg(2), cases, run, val_data=cases)
    assert ck.exists() and (run / "loss_curves.png").exists() and (run / "best.pt").exists()
    first = torch.load(ck, weights_only=False)
    assert first["step"] == 2
    ck2 = train(tiny_cfg(4), cases, run, resume=True, val_data=cases)
    second = torch.load(ck2, weights_only=False)
    assert second["step"] == 4 and len(second["history"]["step"]) == 4
    # same seed, same config → same first losses
    again = train(tiny_cfg(2), cases, tmp_path / "run2", val_data=cases)
    h1, h2 = first["history"]["train"]["total"], torch.load(again, weights_only=False)["history"]["train"]["total"]
    assert h1 == pytest.approx(h2, rel=1e-4)
    assert second["provenance"]["n_train_cases"] == 4


def test_intersection_loss_trains(cases: Path, tmp_path: Path) -> None:
    cfg = tiny_cfg(2)
    cfg["losses"].update({"intersection": 1.0, "intersection_start_fraction": 0.0})
    cfg["data"]["dense_gt_points"] = 3000
    ck = train(cfg, cases, tmp_path / "run_int", val_data=cases)
    hist = torch.load(ck, weights_only=False)["history"]["train"]
    assert "intersection" in hist and all(v == v for v in hist["intersection"])  # present, not NaN


def test_v2_tiny_run_trains_all_losses_and_exports(cases: Path, tmp_path: Path) -> None:
    """Model 2.0 path end to end in Python: v2 losses (InfoCD fine + base, normal, smoothness,
    DPSR, antagonist, penetration, intersection late) → checkpoint → export (contract v2)."""
    from crownsmith_train.export import main as export_main
    from crownsmith_train.manifest import read_manifest

    cfg = deep_merge(load_config("v2.yaml"), {"model": {"params": load_config("tiny.yaml")["model"]["params"]}})
    cfg["model"]["params"].update({"num_queries": 32, "fold_points": 64})
    cfg["data"].update({"dense_gt_points": 3000, "val_fraction": 0.0, "gt_points": 2048})
    cfg["dpsr"]["loss_resolution"] = 16
    cfg["train"].update({"max_steps": 4, "batch_size": 2, "log_every": 1, "ckpt_every": 2, "val_every": 4,
                         "warmup_steps": 1, "max_minutes": 5.0})
    cfg["losses"]["intersection_start_fraction"] = 0.5  # on from step 2 of 4
    ck = train(cfg, cases, tmp_path / "run", val_data=cases)
    hist = torch.load(ck, weights_only=False)["history"]["train"]
    for k in ("infocd", "base_infocd", "normal", "normal_consistency", "tangent_plane", "dpsr", "antagonist",
              "intersection", "classify"):
        assert k in hist and all(v == v for v in hist[k]), k
    assert hist["intersection"][0] == 0.0 and hist["intersection"][-1] > 0.0  # switched on late
    assert export_main(["--checkpoint", str(ck), "--out", str(tmp_path / "model"), "--version", "2.0.0-dev"]) == 0
    man = read_manifest(tmp_path / "model" / "manifest.json")
    assert man["contract"] == "crown-completion-v2" and man["outputs"][0]["shape"][1] == 8192

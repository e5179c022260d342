"""Evaluation metrics against hand-worked cases."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from crownsmith_train.context import ContextSpec
from crownsmith_train.evaluate import aggregate, crown_metrics, margin_region, signed_distance

S = ContextSpec().scale_per_mm


def item(seed: int = 0) -> dict[str, np.ndarray]:
    rng = np.random.default_rng(seed)
    t = np.linspace(0, 2 * np.pi, 128, endpoint=False)
    margin = np.stack([0.4 * np.cos(t), 0.4 * np.sin(t), np.zeros_like(t)], -1)
    # a cylinder wall from the margin up to 0.6 (6 mm)
    a = rng.uniform(0, 2 * np.pi, 2048)
    z = rng.uniform(0, 0.6, 2048)
    gt = np.stack([0.4 * np.cos(a), 0.4 * np.sin(a), z], -1)
    ant = np.stack([rng.uniform(-1, 1, 3000), rng.uniform(-1, 1, 3000), np.full(3000, 0.7)], -1)
    ant_n = np.tile([0.0, 0.0, -1.0], (3000, 1))  # antagonist occlusal surface facing down (outward)
    return {"gt_points": gt, "margin": margin, "ant_points": ant, "ant_normals": ant_n, "fdi": np.asarray(36)}


def test_perfect_prediction() -> None:
    it = item()
    m = crown_metrics(it["gt_points"], it, S)
    assert m["cd_l1_mm"] == 0.0 and m["cd_l2_mm2"] == 0.0 and m["fscore_0.3mm"] == 1.0
    assert m["penetration"] == 0.0
    assert m["min_clearance_mm"] == pytest.approx(1.0, abs=0.05)  # 0.1 units from 0.6 to 0.7


def test_shift_gives_known_chamfer_and_penetration() -> None:
    it = item()
    pred = it["gt_points"] + np.array([0.0, 0.0, 0.15])  # 1.5 mm up: top at 0.75 > antagonist 0.7
    m = crown_metrics(pred, it, S)
    assert 0.3 < m["cd_l1_mm"] < 1.5
    assert m["penetration"] == 1.0 and m["heavy_penetration"] == 1.0
    assert -0.75 < m["min_clearance_mm"] < -0.45  # nearest sample of a sampled plane


def test_margin_region_and_fit() -> None:
    it = item()
    reg = margin_region(it["gt_points"], it["margin"], S)
    assert (reg[:, 2] <= 0.05 + 1e-12).all() and len(reg) > 100
    lifted = it["gt_points"].copy()
    lifted[:, 2] += 0.02  # crown starts 0.2 mm above the margin
    m = crown_metrics(lifted, it, S)
    assert m["margin_min_mm"] == pytest.approx(0.2, abs=0.02)


def test_signed_distance_sign_and_far() -> None:
    surf = np.array([[0.0, 0.0, 0.0]])
    n = np.array([[0.0, 0.0, 1.0]])
    d = signed_distance(np.array([[0, 0, 0.1], [0, 0, -0.1], [0, 0, 5.0]]), surf, n, far=1.0)
    assert np.allclose(d, [0.1, -0.1, 1.0])


def test_aggregate_rates() -> None:
    rows = [{"cd_l1_mm": 1.0, "penetration": 1.0}, {"cd_l1_mm": 3.0, "penetration": 0.0}]
    a = aggregate(rows)
    assert a["cd_l1_mm"] == 2.0 and a["penetration_rate"] == 0.5 and a["n_cases"] == 2


def test_predictor_from_a_model_folder_and_clear_errors(tmp_path: Path) -> None:
    from crownsmith_train.evaluate import predictor_from_path

    with pytest.raises(FileNotFoundError, match="no such file"):
        predictor_from_path(tmp_path / "nope.onnx")
    with pytest.raises(FileNotFoundError, match="without manifest.json"):
        predictor_from_path(tmp_path)
    (tmp_path / "manifest.json").write_text('{"onnx": {"file": "model.onnx"}}')
    with pytest.raises(FileNotFoundError, match="not in the folder"):
        predictor_from_path(tmp_path)
    default = Path(__file__).resolve().parents[2] / "models" / "default"
    if not (default / "manifest.json").is_file():
        pytest.skip("models/default is not in this checkout")
    _, desc = predictor_from_path(default)
    assert desc.endswith("model.onnx")
    from crownsmith_train.evaluate import spec_for_model

    assert spec_for_model(default) == spec_for_model(default / "model.onnx") is not None

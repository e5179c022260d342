"""ONNX export: parity torch ↔ onnxruntime (≤ 1e−4), dynamic batch, manifest validity."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import torch

from crownsmith_train.export import example_inputs, export_model, onnx_session
from crownsmith_train.manifest import read_manifest, sha256_file, validate_manifest
from crownsmith_train.models import build_model

SMALL = {"trans_dim": 48, "num_heads": 4, "enc_depth": 1, "dec_depth": 1, "num_queries": 32,
         "fold_points": 64, "global_dim": 64, "fold_dim": 32, "group_dim": 32}
REPO = Path(__file__).resolve().parents[2]


def test_export_parity_and_manifest(tmp_path: Path) -> None:
    torch.manual_seed(0)
    model = build_model("pointr_lite", SMALL)
    man = export_model(model, tmp_path, name="t", version="0.0.0", training={"data_source": "none", "steps": 0, "seed": 0, "config": {}},
                       trained=False, notes="test")
    onnx_path = tmp_path / "model.onnx"
    assert man["onnx"]["sha256"] == sha256_file(onnx_path)
    assert man["onnx"]["opset"] >= 17
    assert man["export_checks"]["parity"]["max_abs_error"] <= 1e-4
    assert man["export_checks"]["latency"]["median_ms"] > 0
    assert validate_manifest(read_manifest(tmp_path / "manifest.json"), onnx_path) == []
    # independent parity check on fresh inputs, batch 1 and 4 (dynamic axis)
    sess = onnx_session(onnx_path)
    model.eval()
    for b, seed in ((1, 11), (4, 12)):
        ctx, mg = example_inputs(b, seed=seed)
        with torch.no_grad():
            out = model(ctx, mg)
        pts, nrm = sess.run(["points", "normals"], {"context": ctx.numpy(), "margin": mg.numpy()})
        assert pts.shape == (b, 2048, 3)
        assert np.abs(pts - out["points"].numpy()).max() <= 1e-4
        assert np.abs(nrm - out["normals"].numpy()).max() <= 1e-4
        assert np.allclose(np.linalg.norm(nrm, axis=-1), 1.0, atol=1e-4)


def test_committed_default_model_matches_its_manifest() -> None:
    folder = REPO / "models" / "default"
    if not (folder / "manifest.json").exists():
        import pytest

        pytest.skip("models/default not committed yet")
    man = json.loads((folder / "manifest.json").read_text())
    assert validate_manifest(man, folder / man["onnx"]["file"]) == []
    assert (folder / man["onnx"]["file"]).stat().st_size <= 25e6

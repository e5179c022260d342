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


def test_v2_export_has_the_fdi_input_with_parity(tmp_path: Path) -> None:
    """crown-completion-v2: `fdi` int64 [batch] in the graph and the manifest; parity with known,
    unknown (0) and template-less (38) FDIs; the FDI changes the output."""
    import numpy as np

    torch.manual_seed(0)
    m = build_model("pointr_lite", {**SMALL, "template_prior": True, "fdi_input": True, "up_factor": 4})
    rng = np.random.default_rng(0)
    bank = {}
    for fdi, size in ((36, 0.5), (11, 0.35)):
        p = rng.normal(size=(2048, 3)) * [size, 0.8 * size, 0.3] + [0, 0, 0.35]
        t = np.linspace(0, 2 * np.pi, 48, endpoint=False)
        bank[fdi] = (p, p / np.linalg.norm(p, axis=1, keepdims=True), np.stack([size * np.cos(t), 0.8 * size * np.sin(t), 0 * t], -1))
    m.set_templates(bank)
    torch.nn.init.normal_(m.res_mlp[-1].weight, std=0.05)
    torch.nn.init.normal_(m.refiner.head[-1].weight, std=0.05)
    man = export_model(m, tmp_path, name="t2", version="2.0.0-dev", trained=False,
                       training={"data_source": "none", "steps": 0, "seed": 0, "config": {}})
    onnx_path = tmp_path / "model.onnx"
    assert man["contract"] == "crown-completion-v2"
    assert man["inputs"][2] == {"name": "fdi", "dtype": "int64", "shape": ["batch"]}
    assert man["outputs"][0]["shape"] == ["batch", 8192, 3]
    assert man["export_checks"]["parity"]["max_abs_error"] <= 1e-4
    assert validate_manifest(read_manifest(tmp_path / "manifest.json"), onnx_path) == []
    sess = onnx_session(onnx_path)
    ctx, mg = example_inputs(1, seed=21)
    ctx, mg = ctx.expand(4, -1, -1).contiguous(), mg.expand(4, -1, -1).contiguous()
    fdi = torch.tensor([36, 11, 0, 38])
    pts, nrm = sess.run(["points", "normals"], {"context": ctx.numpy(), "margin": mg.numpy(), "fdi": fdi.numpy()})
    m.eval()
    with torch.no_grad():
        out = m(ctx, mg, m.fdi_slot(fdi))
    assert np.abs(pts - out["points"].numpy()).max() <= 1e-4
    assert np.abs(nrm - out["normals"].numpy()).max() <= 1e-4
    assert np.abs(pts[0] - pts[1]).max() > 1e-3  # the FDI reaches the graph
    # a v1 manifest (no fdi) does not describe this graph
    v1 = read_manifest(tmp_path / "manifest.json")
    v1["contract"], v1["inputs"] = "crown-completion-v1", v1["inputs"][:2]
    assert any("names" in p for p in validate_manifest(v1, onnx_path))


def test_schema_range_of_dpsr_resolution(tmp_path: Path) -> None:
    """The schema states the one DPSR range (even, 32–256) that Rust and the pipeline use."""
    man = json.loads((REPO / "crates/model/tests/data/manifest.json").read_text())
    assert validate_manifest(man) == []
    for bad in (16, 30, 129, 258, 512, 1024):
        man["dpsr"]["resolution"] = bad
        assert any("resolution" in p for p in validate_manifest(man)), bad

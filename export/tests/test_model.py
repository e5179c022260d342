"""Model shapes, unit normals, kNN/gather helpers against naive references, registry."""

from __future__ import annotations

import pytest
import torch

from crownsmith_train.export import example_inputs
from crownsmith_train.models import build_model
from crownsmith_train.models.pointr_lite import gather_rows, knn_indices

SMALL = {"trans_dim": 48, "num_heads": 4, "enc_depth": 2, "dec_depth": 2, "num_queries": 32,
         "fold_points": 64, "global_dim": 64, "fold_dim": 32, "group_dim": 32}


def test_knn_matches_naive() -> None:
    g = torch.Generator().manual_seed(0)
    q = torch.rand(2, 7, 3, generator=g)
    r = torch.rand(2, 20, 3, generator=g)
    idx = knn_indices(q, r, 4)
    for b in range(2):
        for i in range(7):
            d = ((r[b] - q[b, i]) ** 2).sum(-1)
            assert idx[b, i].tolist() == torch.argsort(d)[:4].tolist()


def test_gather_rows_matches_indexing() -> None:
    x = torch.randn(3, 10, 5)
    idx = torch.randint(0, 10, (3, 4, 2))
    out = gather_rows(x, idx)
    for b in range(3):
        assert torch.equal(out[b], x[b][idx[b]])


def test_forward_shapes_unit_normals_and_grad() -> None:
    torch.manual_seed(0)
    m = build_model("pointr_lite", SMALL)
    ctx, mg = example_inputs(2)
    out = m(ctx, mg)
    assert out["points"].shape == (2, 2048, 3)
    assert out["normals"].shape == (2, 2048, 3)
    assert out["coarse"].shape == (2, 32, 3)
    assert torch.allclose(out["normals"].norm(dim=-1), torch.ones(2, 2048), atol=1e-5)
    (out["points"].sum() + out["normals"][..., 2].sum()).backward()
    grads = [p.grad for p in m.parameters() if p.requires_grad]
    assert sum(g is not None and bool(g.abs().sum() > 0) for g in grads) > 0.9 * len(grads)


def test_batch_items_are_independent() -> None:
    torch.manual_seed(0)
    m = build_model("pointr_lite", SMALL).eval()
    ctx, mg = example_inputs(3, seed=4)
    with torch.no_grad():
        both = m(ctx, mg)["points"]
        one = m(ctx[1:2], mg[1:2])["points"]
    assert torch.allclose(both[1:2], one, atol=1e-5)


def test_default_size_is_cpu_friendly() -> None:
    m = build_model("pointr_lite")
    n = sum(p.numel() for p in m.parameters())
    assert n * 4 < 25e6  # ONNX ≤ 25 MB


def test_rejects_bad_inputs_and_unknown_params() -> None:
    m = build_model("pointr_lite", SMALL)
    with pytest.raises(ValueError, match=r"\[B, 2048, 6\]"):
        m(torch.zeros(1, 100, 6), torch.zeros(1, 128, 3))
    with pytest.raises(TypeError, match="unknown params"):
        build_model("pointr_lite", {"nope": 1})
    with pytest.raises(KeyError, match="registered"):
        build_model("nope")


def _template_model() -> torch.nn.Module:
    import numpy as np

    torch.manual_seed(0)
    m = build_model("pointr_lite", {**SMALL, "template_prior": True, "num_queries": 64, "fold_points": 32})
    rng = np.random.default_rng(0)
    bank = {}
    for fdi, size in ((36, 0.5), (11, 0.35)):
        p = rng.normal(size=(2048, 3)) * [size, 0.8 * size, 0.3] + [0, 0, 0.35]
        n = p / np.linalg.norm(p, axis=1, keepdims=True)
        t = np.linspace(0, 2 * np.pi, 48, endpoint=False)
        ring = np.stack([size * np.cos(t), 0.8 * size * np.sin(t), 0 * t], -1)
        bank[fdi] = (p, n, ring)
    assert m.set_templates(bank) == [11, 36]
    return m


def test_template_prior_starts_at_the_fitted_template() -> None:
    from crownsmith_train.models.pointr_lite import FDI_SLOTS, fdi_to_slot

    m = _template_model().eval()
    assert int(m.tpl_valid.sum()) == 4  # 11, 36 and their mirrors 21, 46
    ctx, mg = example_inputs(2)
    slot = fdi_to_slot(torch.tensor([36, 11]))
    assert FDI_SLOTS[int(slot[0])] == 36
    with torch.no_grad():
        out = m(ctx, mg, slot)
    # residual head is zero-initialised: output = template scaled onto the margin
    tpl = m.tpl_points[slot[0]]
    assert out["points"].shape == (2, 2048, 3) and out["logits"].shape == (2, 28)
    mc = mg[0].mean(0)
    scale = (out["points"][0] - mc).std(0) / (tpl - tpl.mean(0)).std(0)
    assert scale[0] == pytest.approx(scale[1], rel=0.5)
    assert torch.allclose(out["normals"].norm(dim=-1), torch.ones(2, 2048), atol=1e-5)
    # invalid slots are never chosen by the classifier
    with torch.no_grad():
        chosen = m(ctx, mg)["logits"].argmax(-1)
    assert all(float(m.tpl_valid[c]) == 1.0 for c in chosen)


def test_template_prior_exports_with_parity(tmp_path) -> None:  # type: ignore[no-untyped-def]
    from crownsmith_train.export import export_model

    m = _template_model()
    torch.nn.init.normal_(m.res_mlp[-1].weight, std=0.05)
    man = export_model(m, tmp_path, name="t", version="0", trained=False,
                       training={"data_source": "none", "steps": 0, "seed": 0, "config": {}})
    assert man["export_checks"]["parity"]["max_abs_error"] <= 1e-4


V2 = {**SMALL, "template_prior": True, "fdi_input": True, "num_queries": 32, "fold_points": 64, "up_factor": 4}


def _v2_model() -> torch.nn.Module:
    import numpy as np

    torch.manual_seed(0)
    m = build_model("pointr_lite", V2)
    rng = np.random.default_rng(0)
    bank = {}
    for fdi, size in ((36, 0.5), (11, 0.35)):
        p = rng.normal(size=(2048, 3)) * [size, 0.8 * size, 0.3] + [0, 0, 0.35]
        n = p / np.linalg.norm(p, axis=1, keepdims=True)
        t = np.linspace(0, 2 * np.pi, 48, endpoint=False)
        bank[fdi] = (p, n, np.stack([size * np.cos(t), 0.8 * size * np.sin(t), 0 * t], -1))
    m.set_templates(bank)
    return m


def test_v2_outputs_8192_points_and_uses_the_given_fdi() -> None:
    m = _v2_model().eval()
    ctx, mg = example_inputs(1, seed=3)
    ctx, mg = ctx.expand(4, -1, -1), mg.expand(4, -1, -1)
    # 36 and 11 have templates; 0 (unknown) and 38 (third molar: no slot) fall back to the classifier
    fdi = torch.tensor([36, 11, 0, 38])
    with torch.no_grad():
        out = m(ctx, mg, m.fdi_slot(fdi))
    assert out["points"].shape == (4, 8192, 3) and out["base_points"].shape == (4, 2048, 3)
    assert torch.allclose(out["normals"].norm(dim=-1), torch.ones(4, 8192), atol=1e-5)
    assert not torch.allclose(out["points"][0], out["points"][1])  # 36 and 11: different templates
    assert torch.allclose(out["points"][2], out["points"][3])  # both by the classifier, same input
    choice = out["logits"][2].argmax()
    assert float(m.tpl_valid[choice]) == 1.0  # the classifier picks a filled slot …
    with torch.no_grad():
        forced = m(ctx[:1], mg[:1], choice.view(1))["points"]
    assert torch.allclose(forced[0], out["points"][2], atol=1e-6)  # … and that slot is what ran


def test_untrained_refiner_spreads_children_on_the_tangent_plane() -> None:
    m = _v2_model().eval()
    ctx, mg = example_inputs(1, seed=5)
    with torch.no_grad():
        out = m(ctx, mg, m.fdi_slot(torch.tensor([36])))
    base, bn = out["base_points"][0], out["base_normals"][0]  # [2048, 3]
    kids = out["points"][0].view(2048, 4, 3)
    off = kids - base.unsqueeze(1)
    along_normal = (off * bn.unsqueeze(1)).sum(-1).abs()
    assert float(along_normal.max()) < 1e-5  # zero-initialised head: on the tangent plane
    assert float(off.norm(dim=-1).min()) > 0  # … but spread, not duplicated
    assert torch.allclose(out["normals"][0].view(2048, 4, 3), bn.unsqueeze(1).expand(-1, 4, -1), atol=1e-5)


def test_tangent_basis_is_orthonormal() -> None:
    from crownsmith_train.models.pointr_lite import _tangent_basis

    n = torch.nn.functional.normalize(torch.randn(500, 3), dim=-1)
    n[0] = torch.tensor([1.0, 0.0, 0.0])  # the switch case
    t1, t2 = _tangent_basis(n)
    for a, b in ((t1, n), (t2, n), (t1, t2)):
        assert float((a * b).sum(-1).abs().max()) < 1e-5
    assert torch.allclose(t1.norm(dim=-1), torch.ones(500), atol=1e-5)
    assert torch.allclose(t2.norm(dim=-1), torch.ones(500), atol=1e-5)


def test_fdi_input_needs_the_template_prior() -> None:
    with pytest.raises(ValueError, match="template_prior"):
        build_model("pointr_lite", {**SMALL, "fdi_input": True})

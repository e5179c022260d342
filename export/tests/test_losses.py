"""Losses against naive loops (values and gradients) and the InfoCD identity."""

from __future__ import annotations

import math

import pytest
import torch

from crownsmith_train import losses as L
from crownsmith_train.dpsr import dpsr


def cloud(b: int, n: int, seed: int, dtype: torch.dtype = torch.float64) -> torch.Tensor:
    g = torch.Generator().manual_seed(seed)
    return torch.rand(b, n, 3, generator=g, dtype=dtype)


def naive_nn(x: torch.Tensor, y: torch.Tensor) -> torch.Tensor:
    """[N,3],[M,3] → [N] Euclidean NN distance by a python loop."""
    out = []
    for i in range(x.shape[0]):
        out.append(min(((x[i] - y[j]) ** 2).sum().sqrt() for j in range(y.shape[0])))
    return torch.stack(out)


def naive_cd_l1(x: torch.Tensor, y: torch.Tensor) -> torch.Tensor:
    return torch.stack([0.5 * (naive_nn(a, b).mean() + naive_nn(b, a).mean()) for a, b in zip(x, y)]).mean()


def naive_cd_l2(x: torch.Tensor, y: torch.Tensor) -> torch.Tensor:
    return torch.stack([(naive_nn(a, b) ** 2).mean() + (naive_nn(b, a) ** 2).mean() for a, b in zip(x, y)]).mean()


def naive_infocd(x: torch.Tensor, y: torch.Tensor, tau: float = 2.0, lam: float = 1e-7) -> torch.Tensor:
    total = 0
    for a, b in zip(x, y):
        for d in (naive_nn(a, b), naive_nn(b, a)):
            d = torch.sqrt(torch.clamp(d**2, min=1e-9))
            e = torch.exp(-d / tau)
            denom = torch.sum(e + 1e-7)
            total = total + torch.sum(-torch.log(e / denom**lam))
    return total / 2


@pytest.mark.parametrize("fn,ref", [(L.chamfer_l1, naive_cd_l1), (L.chamfer_l2, naive_cd_l2), (L.infocd, naive_infocd)])
def test_chamfer_family_values_and_gradients(fn, ref) -> None:  # type: ignore[no-untyped-def]
    x = cloud(2, 9, 0).requires_grad_(True)
    y = cloud(2, 7, 1).requires_grad_(True)
    a = fn(x, y)
    gx, gy = torch.autograd.grad(a, (x, y))
    b = ref(x, y)
    rx, ry = torch.autograd.grad(b, (x, y))
    assert a.item() == pytest.approx(b.item(), rel=1e-10)
    assert torch.allclose(gx, rx, atol=1e-10) and torch.allclose(gy, ry, atol=1e-10)


def test_infocd_is_half_n_cd_l1_with_defaults() -> None:
    x = cloud(1, 256, 2, torch.float32)
    y = cloud(1, 256, 3, torch.float32)
    info = L.infocd(x, y).item()
    cd = L.chamfer_l1(x, y).item()
    assert info == pytest.approx(0.5 * 256 * cd, rel=1e-3)
    assert L.infocd(x, y, reduction="mean").item() == pytest.approx(0.5 * cd, rel=1e-3)


def test_chamfer_zero_on_identical_sets() -> None:
    x = cloud(3, 50, 4)
    assert L.chamfer_l2(x, x).item() == 0.0
    assert L.chamfer_l1(x, x).item() < 1e-5


def test_margin_line_loss_matches_naive() -> None:
    pred = cloud(2, 40, 5).requires_grad_(True)
    margin = cloud(2, 12, 6)
    k = 10
    got = L.margin_line_loss(pred, margin, k=k)
    (g,) = torch.autograd.grad(got, pred)
    ref = 0
    for p, m in zip(pred, margin):
        dist = naive_nn(p, m)
        sel = p[torch.argsort(dist)[:k]]
        ref = ref + (naive_nn(m, sel) ** 2).mean() + (naive_nn(sel, m) ** 2).mean()
    ref = ref / 2
    (rg,) = torch.autograd.grad(ref, pred)
    assert got.item() == pytest.approx(ref.item(), rel=1e-10)
    assert torch.allclose(g, rg, atol=1e-10)


def test_dpsr_mse_uses_tanh() -> None:
    a = torch.randn(2, 4, 4, 4, dtype=torch.float64)
    b = torch.randn(2, 4, 4, 4, dtype=torch.float64)
    assert L.dpsr_mse(a, b).item() == pytest.approx(((a.tanh() - b.tanh()) ** 2).mean().item())
    assert L.dpsr_mse(a, b, use_tanh=False).item() == pytest.approx(((a - b) ** 2).mean().item())
    with pytest.raises(ValueError, match=r"\[B, r, r, r\]"):
        L.dpsr_mse(a, b[:, :3])


def test_antagonist_loss_matches_naive_and_vanishes_at_gt() -> None:
    pred = cloud(2, 10, 7).requires_grad_(True)
    gt = cloud(2, 11, 8)
    ant = cloud(2, 8, 9) + 0.5
    got = L.antagonist_loss(pred, gt, ant)
    ref = torch.stack([(naive_cd_l1(p[None], a[None]) - naive_cd_l1(q[None], a[None])).abs()
                       for p, q, a in zip(pred, gt, ant)]).mean()
    assert got.item() == pytest.approx(ref.item(), rel=1e-10)
    (g,) = torch.autograd.grad(got, pred)
    (rg,) = torch.autograd.grad(ref, pred)
    assert torch.allclose(g, rg, atol=1e-10)
    assert L.antagonist_loss(gt, gt, ant).item() == 0.0


def test_shape_errors_name_the_expected_shape() -> None:
    with pytest.raises(ValueError, match=r"\[B, N, 3\]"):
        L.chamfer_l1(torch.rand(5, 3), torch.rand(1, 5, 3))
    with pytest.raises(ValueError, match="batch"):
        L.chamfer_l2(torch.rand(2, 5, 3), torch.rand(1, 5, 3))


def _sphere(c: tuple[float, float, float], r: float, n: int, seed: int) -> tuple[torch.Tensor, torch.Tensor]:
    g = torch.Generator().manual_seed(seed)
    nrm = torch.randn(1, n, 3, generator=g)
    nrm = nrm / nrm.norm(dim=-1, keepdim=True)
    return torch.tensor(c).view(1, 1, 3) + r * nrm, nrm


def test_intersection_measures_hard_limit_and_sides() -> None:
    res = 32
    # context: two spheres left and right (x axis); crown in the middle overlapping both
    pl, nl = _sphere((0.3, 0.5, 0.5), 0.12, 3000, 0)
    pr, nr = _sphere((0.7, 0.5, 0.5), 0.12, 3000, 1)
    psi_ctx = torch.minimum(dpsr(pl, nl, res, 0.0), dpsr(pr, nr, res, 0.0))
    pc, nc = _sphere((0.5, 0.5, 0.5), 0.14, 3000, 2)
    psi_c = dpsr(pc, nc, res, 0.0)
    axis = torch.tensor([[1.0, 0.0, 0.0]])
    origin = torch.tensor([[0.5, 0.5, 0.5]])
    m = L.soft_intersection_measures(psi_c, psi_ctx, axis, origin, temperature=1e-4)
    # hard reference: nodes where both ≤ τ, split by x, OBB by PCA extents of a box fit
    ax = torch.arange(res) / res
    nodes = torch.stack(torch.meshgrid(ax, ax, ax, indexing="ij"), -1).reshape(-1, 3)
    mask = (psi_c.reshape(-1) <= 0.1) & (psi_ctx.reshape(-1) <= 0.1)
    for side, sel in enumerate((nodes[:, 0] < 0.5, nodes[:, 0] >= 0.5)):
        pts = nodes[mask & sel]
        cov = torch.cov(pts.T, correction=0)
        ext = 2 * math.sqrt(3) * torch.linalg.eigvalsh(cov).sqrt()
        assert m[0, side].item() == pytest.approx(ext[0].item(), rel=0.02)
        assert m[0, 2 + side].item() == pytest.approx((ext[1] * ext[2]).item(), rel=0.02)
    # symmetric setup → left ≈ right
    assert m[0, 0].item() == pytest.approx(m[0, 1].item(), rel=0.1)


def test_intersection_loss_is_differentiable_and_zero_at_gt() -> None:
    res = 16
    pl, nl = _sphere((0.35, 0.5, 0.5), 0.15, 1500, 0)
    psi_ctx = dpsr(pl, nl, res, 0.0)
    pc, nc = _sphere((0.55, 0.5, 0.5), 0.15, 1500, 2)
    axis = torch.tensor([[1.0, 0.0, 0.0]])
    origin = pc.mean(1)
    gt = L.soft_intersection_measures(dpsr(pc, nc, res, 2.0), psi_ctx, axis, origin)
    pts = pc.clone().requires_grad_(True)
    loss0 = L.intersection_loss(pts, nc, psi_ctx, axis, origin, gt)
    assert loss0.item() < 1e-10
    moved = (pc + torch.tensor([0.05, 0.0, 0.0])).requires_grad_(True)
    loss = L.intersection_loss(moved, nc, psi_ctx, axis, origin, gt)
    (g,) = torch.autograd.grad(loss, moved)
    assert loss.item() > 0 and torch.isfinite(g).all() and g.abs().sum() > 0


def test_normal_loss_matches_naive() -> None:
    pred = cloud(2, 9, 10)
    gt = cloud(2, 13, 11)
    pn = torch.nn.functional.normalize(torch.randn(2, 9, 3, dtype=torch.float64), dim=-1).requires_grad_(True)
    gn = torch.nn.functional.normalize(torch.randn(2, 13, 3, dtype=torch.float64), dim=-1)
    got = L.normal_loss(pred, pn, gt, gn)
    ref = 0
    for b in range(2):
        for i in range(9):
            j = int(torch.argmin(((gt[b] - pred[b, i]) ** 2).sum(-1)))
            ref = ref + 1 - (pn[b, i] * gn[b, j]).sum()
    ref = ref / 18
    assert got.item() == pytest.approx(ref.item(), rel=1e-10)
    (g,) = torch.autograd.grad(got, pn)
    (rg,) = torch.autograd.grad(ref, pn)
    assert torch.allclose(g, rg, atol=1e-12)
    assert L.normal_loss(gt, gn, gt, gn).item() == pytest.approx(0.0, abs=1e-12)


def test_penetration_loss_matches_naive() -> None:
    g = torch.Generator().manual_seed(12)
    ant = torch.rand(2, 30, 3, generator=g, dtype=torch.float64) * torch.tensor([1.0, 1.0, 0.0]) + torch.tensor([0, 0, 0.5])
    an = torch.tensor([0.0, 0.0, -1.0], dtype=torch.float64).expand(2, 30, 3).contiguous()
    pred = (torch.rand(2, 20, 3, generator=g, dtype=torch.float64) * torch.tensor([1.0, 1.0, 0.2]) + torch.tensor([0, 0, 0.42])).requires_grad_(True)
    got = L.penetration_loss(pred, ant, an, clearance=0.01, far=0.3)
    ref = 0
    for b in range(2):
        for i in range(20):
            d = ((ant[b] - pred[b, i]) ** 2).sum(-1)
            j = int(torch.argmin(d))
            sd = ((pred[b, i] - ant[b, j]) * an[b, j]).sum()
            if d[j] < 0.09:
                ref = ref + torch.relu(0.01 - sd)
    ref = ref / 40
    assert got.item() == pytest.approx(ref.item(), rel=1e-10)
    (gg,) = torch.autograd.grad(got, pred)
    (rg,) = torch.autograd.grad(ref, pred)
    assert torch.allclose(gg, rg, atol=1e-12)
    assert got.item() > 0  # points above z = 0.5 are inside (normals face down)


def test_nn_index_kdtree_path_matches_dense() -> None:
    from crownsmith_train.losses import KDTREE_MIN_PAIRS, nn_index

    g = torch.Generator().manual_seed(3)
    x = torch.rand(2, 1500, 3, generator=g)
    y = torch.rand(2, 800, 3, generator=g)
    assert x.shape[1] * y.shape[1] >= KDTREE_MIN_PAIRS  # k-d tree path
    dense = torch.cdist(x, y).argmin(dim=2)
    assert torch.equal(nn_index(x, y), dense)


def test_local_smoothness_flat_is_zero_lumps_and_bad_normals_are_not() -> None:
    from crownsmith_train.losses import local_smoothness

    g = torch.Generator().manual_seed(0)
    xy = torch.rand(1, 2000, 2, generator=g)
    flat = torch.cat([xy, torch.zeros(1, 2000, 1)], -1)
    up = torch.tensor([0.0, 0.0, 1.0]).expand(1, 2000, 3).contiguous()
    cons, plane = local_smoothness(flat, up, k=8, anchors=500)
    assert float(cons) < 1e-6 and float(plane) < 1e-6
    # lumps: random heights of ±0.02 on a ~0.02 spacing → large tangent-plane term
    bumpy = flat.clone()
    bumpy[..., 2] = 0.02 * torch.rand(1, 2000, generator=g)
    _, plane_b = local_smoothness(bumpy, up, k=8, anchors=500)
    assert float(plane_b) > 0.05
    # noisy normals → normal consistency term grows
    noisy = torch.nn.functional.normalize(up + 0.5 * torch.randn(1, 2000, 3, generator=g), dim=-1)
    cons_n, _ = local_smoothness(flat, noisy, k=8, anchors=500)
    assert float(cons_n) > 0.05
    # gradient reaches points and normals
    p = bumpy.clone().requires_grad_(True)
    n = noisy.clone().requires_grad_(True)
    c, pl = local_smoothness(p, n, k=8, anchors=500)
    (c + pl).backward()
    assert p.grad is not None and float(p.grad.abs().sum()) > 0 and n.grad is not None
    with pytest.raises(ValueError, match="k must"):
        local_smoothness(flat, up, k=2000)


def test_extent_loss_matches_naive_ends_and_vanishes_at_gt() -> None:
    pred = cloud(2, 200, 11).requires_grad_(True)
    gt = cloud(2, 100, 12) * torch.tensor([1.2, 0.8, 1.1], dtype=torch.float64)
    got = L.extent_loss(pred, gt, fraction=0.05)

    def ends(x: torch.Tensor, k: int) -> torch.Tensor:  # [N, 3] → [5] by sorting each axis
        s = [torch.sort(x[:, a]).values for a in range(3)]
        return torch.stack([s[0][-k:].mean(), s[1][-k:].mean(), s[2][-k:].mean(), s[0][:k].mean(), s[1][:k].mean()])

    ref = torch.stack([(ends(p, 10) - ends(q, 5)).abs().mean() for p, q in zip(pred, gt)]).mean()
    assert got.item() == pytest.approx(ref.item(), rel=1e-12)
    (g,) = torch.autograd.grad(got, pred)
    assert int((g.abs().sum(-1) > 0).sum()) <= 2 * 5 * 10  # only the extreme points get a gradient
    assert L.extent_loss(gt, gt).item() == 0.0
    # a crown scaled down by 10 % in x and y has ends 10 % nearer the centre: a positive loss
    centred = gt - gt.mean(1, keepdim=True)
    shrunk = centred * torch.tensor([0.9, 0.9, 1.0], dtype=torch.float64)
    assert L.extent_loss(shrunk, centred).item() > 0.01
    with pytest.raises(ValueError, match="fraction"):
        L.extent_loss(pred, gt, fraction=0.0)

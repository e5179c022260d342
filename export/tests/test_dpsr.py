"""Torch DPSR against a naive numpy reference, the golden fixtures, and SAP invariants."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch

from crownsmith_train.dpsr import dpsr, grid_interp, rasterize

GOLDEN = Path(__file__).resolve().parents[2] / "tests" / "data" / "dpsr"


def naive_dpsr(points: np.ndarray, normals: np.ndarray, res: int, sigma: float) -> np.ndarray:
    """Loop-based numpy reference of the SAP forward pass (float64 throughout). [N,3] → [r,r,r]."""
    raster = np.zeros((3, res, res, res))
    stencils = []
    for p, n in zip(points, normals):
        s = p * res
        i0 = np.floor(s).astype(int)
        f = s - i0
        st = []
        for c in range(8):
            bits = ((c >> 2) & 1, (c >> 1) & 1, c & 1)
            idx = tuple((i0[d] + bits[d]) % res for d in range(3))
            w = np.prod([f[d] if bits[d] else 1 - f[d] for d in range(3)])
            raster[(slice(None),) + idx] += w * n
            st.append((idx, w))
        stencils.append(st)
    spec = np.fft.rfftn(raster, axes=(1, 2, 3))
    kf = np.fft.fftfreq(res, d=1 / res)
    kh = np.fft.rfftfreq(res, d=1 / res)
    k = np.stack(np.meshgrid(kf, kf, kh, indexing="ij"))
    g = np.exp(-2 * sigma**2 * (k**2).sum(0) / res**2)
    om = 2 * np.pi * k
    phi_hat = (-1j * om * g * spec).sum(0) / (-(om**2).sum(0) + 1e-6)
    phi_hat[0, 0, 0] = 0
    h = res // 2
    for i in (0, h):
        for j in (0, h):
            for kk in (0, h):
                phi_hat[i, j, kk] = phi_hat[i, j, kk].real
    phi = np.fft.irfftn(phi_hat, s=(res, res, res), axes=(0, 1, 2))
    fv = np.array([sum(w * phi[idx] for idx, w in st) for st in stencils])
    m = fv.mean()
    return -0.5 * (phi - m) / abs(phi[0, 0, 0] - m)


def sphere(n: int, seed: int = 0) -> tuple[torch.Tensor, torch.Tensor]:
    g = torch.Generator().manual_seed(seed)
    nrm = torch.randn(1, n, 3, generator=g)
    nrm = nrm / nrm.norm(dim=-1, keepdim=True)
    return 0.5 + 0.3 * nrm, nrm


@pytest.mark.parametrize("sigma", [0.0, 2.0])
def test_matches_naive_reference(sigma: float) -> None:
    rng = np.random.default_rng(1)
    pts = rng.uniform(0.05, 0.95, size=(60, 3))
    nrm = rng.normal(size=(60, 3))
    nrm /= np.linalg.norm(nrm, axis=1, keepdims=True)
    ref = naive_dpsr(pts, nrm, 16, sigma)
    got = dpsr(torch.tensor(pts[None]), torch.tensor(nrm[None]), 16, sigma, dtype=torch.float64)
    assert np.abs(got[0].numpy() - ref).max() / np.abs(ref).max() < 1e-9
    got32 = dpsr(torch.tensor(pts[None], dtype=torch.float32), torch.tensor(nrm[None], dtype=torch.float32), 16, sigma)
    assert got32.dtype == torch.float32
    assert np.abs(got32[0].numpy() - ref).max() / np.abs(ref).max() < 1e-4


def test_sphere_invariants() -> None:
    p, n = sphere(4000)
    psi = dpsr(p, n, 32, 2.0)
    assert psi.shape == (1, 32, 32, 32)
    assert psi[0, 0, 0, 0].item() == pytest.approx(0.5, abs=1e-6)
    assert abs(grid_interp(psi, p).mean().item()) < 1e-5
    centre = psi[0, 16, 16, 16].item()
    assert -0.75 < centre < -0.45  # inside negative
    # sign pattern: nodes well outside the sphere are positive, well inside negative
    ax = torch.arange(32) / 32
    gx, gy, gz = torch.meshgrid(ax, ax, ax, indexing="ij")
    rad = ((gx - 0.5) ** 2 + (gy - 0.5) ** 2 + (gz - 0.5) ** 2).sqrt()
    assert (psi[0][rad < 0.22] < 0).all()
    assert (psi[0][rad > 0.38] > 0).all()


def test_batched_equals_single() -> None:
    p1, n1 = sphere(500, 1)
    p2, n2 = sphere(500, 2)
    p2 = 0.5 + (p2 - 0.5) * 0.7
    both = dpsr(torch.cat([p1, p2]), torch.cat([n1, n2]), 16, 2.0)
    assert torch.allclose(both[0], dpsr(p1, n1, 16, 2.0)[0], atol=1e-6)
    assert torch.allclose(both[1], dpsr(p2, n2, 16, 2.0)[0], atol=1e-6)


def test_rasterize_conserves_mass() -> None:
    p, n = sphere(300)
    r = rasterize(p, n, 8)
    assert torch.allclose(r.sum((2, 3, 4)), n.sum(1), atol=1e-4)


def test_gradients_match_finite_differences() -> None:
    g = torch.Generator().manual_seed(3)
    pts = (0.2 + 0.6 * torch.rand(1, 12, 3, generator=g, dtype=torch.float64)).requires_grad_(True)
    nrm = torch.randn(1, 12, 3, generator=g, dtype=torch.float64).requires_grad_(True)
    w = torch.randn(1, 8, 8, 8, generator=g, dtype=torch.float64)

    def f(p: torch.Tensor, n: torch.Tensor) -> torch.Tensor:
        return (dpsr(p, n, 8, 2.0, dtype=torch.float64) * w).sum()

    assert torch.autograd.gradcheck(f, (pts, nrm), eps=1e-6, atol=1e-5)


def test_rejects_bad_shapes() -> None:
    with pytest.raises(ValueError, match=r"\[B, N, 3\]"):
        dpsr(torch.rand(10, 3), torch.rand(10, 3), 16)
    with pytest.raises(ValueError, match="normals"):
        dpsr(torch.rand(1, 10, 3), torch.rand(1, 9, 3), 16)


@pytest.mark.parametrize("name,res,sigma", [("psi_r32_s0", 32, 0.0), ("psi_r32_s2", 32, 2.0),
                                            ("psi_r64_s0", 64, 0.0), ("psi_r64_s2", 64, 2.0)])
def test_golden_fixtures(name: str, res: int, sigma: float) -> None:
    if not (GOLDEN / "points.npy").exists():
        pytest.skip(f"golden DPSR fixtures not present at {GOLDEN} (written by the lead's numpy reference)")
    pts = torch.from_numpy(np.load(GOLDEN / "points.npy").astype(np.float32))[None]
    nrm = torch.from_numpy(np.load(GOLDEN / "normals.npy").astype(np.float32))[None]
    gold = np.load(GOLDEN / f"{name}.npy")
    assert gold.shape == (res, res, res)
    psi = dpsr(pts, nrm, res, sigma)[0].numpy()
    rel = np.abs(psi - gold).max() / np.abs(gold).max()
    assert rel <= 1e-4, f"{name}: max rel error {rel:.2e}"

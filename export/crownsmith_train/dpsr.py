"""Differentiable Poisson surface reconstruction (DPSR, spectral method of Shape as Points).

Batched torch forward pass with the conventions of the public SAP implementation (see
``../shared/design/ANCHORS.md``):

* points ``p`` live in the unit cube ``[0, 1)^3``; the grid has ``r^3`` nodes, node ``i`` sits at
  ``i / r`` and the grid is periodic (index ``r`` wraps to 0);
* each normal component is scattered to the 8 surrounding nodes with trilinear weights;
* ``Φ̂ = Σ_d (−i ω_d G V̂_d) / (−|ω|² + 1e−6)``, ``Φ̂[0,0,0] = 0``, ``ω = 2πk``, Gaussian
  ``G(k) = exp(−2 σ² |k|² / r²)`` (built in float64, used in float32);
* ``ψ = −0.5 (φ − m) / |φ[0,0,0] − m|`` with ``m`` the mean of ``φ`` interpolated at the points:
  ψ ≈ 0 on the surface, +0.5 at the corner (outside), **negative inside**.

Array layout: grids are ``[B, r, r, r]`` float32 with axis 1 = x, axis 2 = y, axis 3 = z
(``grid[b, i, j, k]`` is the node at ``(i, j, k) / r``).

Everything is differentiable with respect to the points and the normals (the floor of the cell
index is piecewise constant; gradients flow through the trilinear weights).
"""

from __future__ import annotations

import math
from functools import lru_cache

import torch

__all__ = [
    "trilinear_weights",
    "rasterize",
    "grid_interp",
    "gaussian_filter",
    "frequencies",
    "dpsr",
    "DPSR",
]


def _check_points(points: torch.Tensor, name: str = "points") -> None:
    if points.dim() != 3 or points.shape[-1] != 3:
        raise ValueError(f"{name} must have shape [B, N, 3], got {tuple(points.shape)}")


def trilinear_weights(points: torch.Tensor, res: int) -> tuple[torch.Tensor, torch.Tensor]:
    """Periodic trilinear stencil of each point.

    Args:
        points: ``[B, N, 3]`` in ``[0, 1)`` (values outside wrap periodically).
        res: grid resolution ``r``.

    Returns:
        ``(flat_index, weight)``: ``[B, N, 8]`` int64 flattened node indices ``(i·r + j)·r + k``
        and ``[B, N, 8]`` weights (sum 1 per point). Corner ``c`` (bits x, y, z from high to low)
        uses ``i1 = (i0 + 1) mod r`` where its bit is set, weight ``∏ (bit ? f : 1 − f)``.
    """
    _check_points(points)
    scaled = points * res  # [B, N, 3]
    i0 = torch.floor(scaled)  # [B, N, 3]
    frac = scaled - i0  # [B, N, 3]
    i0 = i0.long() % res  # [B, N, 3]
    i1 = (i0 + 1) % res  # [B, N, 3]
    idx = []
    wts = []
    for c in range(8):
        bits = ((c >> 2) & 1, (c >> 1) & 1, c & 1)
        ix = [i1[..., d] if bits[d] else i0[..., d] for d in range(3)]  # 3 × [B, N]
        w = [frac[..., d] if bits[d] else 1.0 - frac[..., d] for d in range(3)]
        idx.append((ix[0] * res + ix[1]) * res + ix[2])  # [B, N]
        wts.append(w[0] * w[1] * w[2])  # [B, N]
    return torch.stack(idx, dim=-1), torch.stack(wts, dim=-1)


def rasterize(points: torch.Tensor, values: torch.Tensor, res: int) -> torch.Tensor:
    """Scatter-add per-point values to a periodic grid with trilinear weights.

    Args:
        points: ``[B, N, 3]`` in ``[0, 1)``.
        values: ``[B, N, C]`` (e.g. normals, C = 3).
        res: grid resolution ``r``.

    Returns:
        ``[B, C, r, r, r]`` grid.
    """
    _check_points(points)
    if values.dim() != 3 or values.shape[:2] != points.shape[:2]:
        raise ValueError(
            f"values must have shape [B, N, C] matching points {tuple(points.shape[:2])}, "
            f"got {tuple(values.shape)}"
        )
    b, n, _ = points.shape
    c = values.shape[-1]
    idx, w = trilinear_weights(points, res)  # [B, N, 8] ×2
    contrib = values.unsqueeze(2) * w.unsqueeze(-1)  # [B, N, 8, C]
    offset = (torch.arange(b, device=points.device) * res**3).view(b, 1, 1)
    flat_idx = (idx + offset).reshape(-1)  # [B·N·8]
    grid = torch.zeros(b * res**3, c, dtype=values.dtype, device=values.device)
    grid = grid.index_add(0, flat_idx, contrib.reshape(-1, c))  # [B·r³, C]
    return grid.view(b, res, res, res, c).permute(0, 4, 1, 2, 3).contiguous()


def grid_interp(grid: torch.Tensor, points: torch.Tensor) -> torch.Tensor:
    """Trilinear periodic interpolation of a scalar grid at points.

    Args:
        grid: ``[B, r, r, r]``.
        points: ``[B, N, 3]`` in ``[0, 1)``.

    Returns:
        ``[B, N]`` interpolated values.
    """
    _check_points(points)
    if grid.dim() != 4 or grid.shape[0] != points.shape[0]:
        raise ValueError(f"grid must have shape [B, r, r, r], got {tuple(grid.shape)}")
    b, res = grid.shape[0], grid.shape[1]
    idx, w = trilinear_weights(points, res)  # [B, N, 8]
    flat = grid.reshape(b, -1)  # [B, r³]
    vals = torch.gather(flat, 1, idx.reshape(b, -1)).view_as(w)  # [B, N, 8]
    return (vals * w).sum(-1)  # [B, N]


@lru_cache(maxsize=16)
def _freqs64(res: int) -> torch.Tensor:
    full = torch.fft.fftfreq(res, d=1.0 / res, dtype=torch.float64)  # [r], Nyquist −r/2
    half = torch.fft.rfftfreq(res, d=1.0 / res, dtype=torch.float64)  # [r//2+1], Nyquist +r/2
    kx, ky, kz = torch.meshgrid(full, full, half, indexing="ij")
    return torch.stack([kx, ky, kz], dim=0)  # [3, r, r, r//2+1]


def frequencies(res: int) -> torch.Tensor:
    """Integer frequencies ``k`` of the rfftn layout: ``[3, r, r, r//2+1]`` float64."""
    return _freqs64(res).clone()


def gaussian_filter(res: int, sigma: float) -> torch.Tensor:
    """Spectral Gaussian ``G(k) = exp(−2 σ² |k|² / r²)``: ``[r, r, r//2+1]``, float64."""
    k2 = (_freqs64(res) ** 2).sum(0)  # [r, r, r//2+1]
    return torch.exp(-2.0 * sigma**2 * k2 / res**2)


def dpsr(
    points: torch.Tensor,
    normals: torch.Tensor,
    res: int,
    sigma: float = 2.0,
    normalize: bool = True,
    dtype: torch.dtype = torch.float32,
) -> torch.Tensor:
    """Indicator grid ψ of oriented points by the spectral Poisson solve.

    Args:
        points: ``[B, N, 3]`` float32 in ``[0, 1)^3`` (unit cube; see the manifest's DPSR cube).
        normals: ``[B, N, 3]`` float32 (unit outward normals; their length weights the splat).
        res: grid resolution ``r`` (even).
        sigma: Gaussian filter width in SAP units (0 = no filter).
        normalize: apply the SAP shift/scale (ψ = 0 at the points on average, ψ(0,0,0) = 0.5).
        dtype: compute dtype (float32 as SAP; float64 for gradient checks).

    Returns:
        ``[B, r, r, r]`` float32 ψ (axis 1 = x), negative inside.
    """
    _check_points(points)
    if normals.shape != points.shape:
        raise ValueError(
            f"normals must have the shape of points {tuple(points.shape)}, got {tuple(normals.shape)}"
        )
    if res % 2 != 0 or res < 4:
        raise ValueError(f"res must be an even integer ≥ 4, got {res}")
    device = points.device
    points = points.to(dtype)
    normals = normals.to(dtype)
    raster = rasterize(points, normals, res)  # [B, 3, r, r, r]
    spec = torch.fft.rfftn(raster, dim=(2, 3, 4))  # [B, 3, r, r, r//2+1] complex64
    g = gaussian_filter(res, sigma).to(dtype=dtype, device=device)  # [r, r, r//2+1]
    omega = (_freqs64(res) * (2.0 * math.pi)).to(dtype=dtype, device=device)  # [3, r, r, r//2+1]
    lap = -(omega**2).sum(0) + 1e-6  # [r, r, r//2+1]
    # Σ_d −i ω_d G V̂_d: (−i)(a + ib) = b − ia
    weighted = (spec * (omega * g).unsqueeze(0)).sum(1)  # [B, r, r, r//2+1]
    div = torch.complex(weighted.imag, -weighted.real)  # −i · weighted
    phi_hat = div / lap  # [B, r, r, r//2+1]
    phi_hat = _zero_self_conjugate_imag(phi_hat, res)
    phi = torch.fft.irfftn(phi_hat, s=(res, res, res), dim=(1, 2, 3))  # [B, r, r, r]
    if not normalize:
        return phi
    fv = grid_interp(phi, points)  # [B, N]
    m = fv.mean(-1).view(-1, 1, 1, 1)  # [B, 1, 1, 1]
    phi = phi - m
    fv0 = phi[:, 0, 0, 0].view(-1, 1, 1, 1)  # [B, 1, 1, 1]
    return -0.5 * phi / fv0.abs()


def _zero_self_conjugate_imag(spec: torch.Tensor, res: int) -> torch.Tensor:
    """Zero DC: Φ̂[0,0,0] = 0, and drop the imaginary part of the 8 self-conjugate bins
    (each index 0 or r/2), whose value must be real for a real signal."""
    mask = torch.ones(res, res, res // 2 + 1, dtype=spec.real.dtype, device=spec.device)
    h = res // 2
    for i in (0, h):
        for j in (0, h):
            for k in (0, h):
                mask[i, j, k] = 0.0
    real = spec.real
    imag = spec.imag * mask
    out = torch.complex(real, imag)
    dc = torch.ones_like(mask)
    dc[0, 0, 0] = 0.0
    return out * dc


class DPSR(torch.nn.Module):
    """Module wrapper of :func:`dpsr` with fixed ``res`` and ``sigma``."""

    def __init__(self, res: int, sigma: float = 2.0, normalize: bool = True) -> None:
        super().__init__()
        self.res = res
        self.sigma = sigma
        self.normalize = normalize

    def forward(self, points: torch.Tensor, normals: torch.Tensor) -> torch.Tensor:
        """``[B, N, 3]`` points in the unit cube + normals → ``[B, r, r, r]`` ψ."""
        return dpsr(points, normals, self.res, self.sigma, self.normalize)

"""PoinTr/AdaPoinTr-style crown completion network, sized for CPU and exportable to ONNX.

Contract ``crown-completion-v1``: ``context [B, 2048, 6]`` (model frame xyz + one-hot source) and
``margin [B, 128, 3]`` → ``points [B, 2048, 3]`` and unit ``normals [B, 2048, 3]`` (model frame).

Pipeline (shapes for the default config, ``d = trans_dim``):

1. **Point proxies.** The context rows of each block (master 1280, die 256, antagonist 512) are
   already in farthest-point-sampling order (contract §2.2, FPS from index 0), so the FPS sample
   of ``k`` points of a block *is* its first ``k`` rows: proxies are plain slices (128 master +
   32 die + 64 antagonist = 224), FPS is "computed outside the graph" by the context builder.
   The margin (equal arc-length resampled) gives 32 proxies by stride 4. → 256 tokens.
2. **DGCNN-lite grouping.** Per proxy, kNN (pairwise distance + TopK, k = ``group_k``) in its own
   point set; EdgeConv on ``[p_j − p_i, e_j, e_i]`` (``e`` a per-point embedding) with max pooling;
   a second EdgeConv over the 256 tokens (kNN k = ``knn_k`` by proxy position) lifts to ``d``.
   Margin tokens are concatenated with the context tokens; a learned type embedding (master / die
   / antagonist / margin) and a positional MLP of the proxy xyz are added.
3. **Geometry-aware transformer encoder** (``enc_depth`` blocks; the first mixes self-attention with
   a kNN EdgeConv branch, as PoinTr).
4. **Query generator.** Global max-pooled feature → coarse centres ``[B, Q, 3]``; candidates are the
   coarse centres plus the margin proxies (AdaPoinTr-style: a scorer ranks them, TopK keeps Q, and
   the query features are scaled by the score so the scorer gets a gradient).
5. **Decoder** (``dec_depth`` blocks: self-attention, kNN branch in the first, cross-attention to
   the encoder memory).
6. **Folding head.** Each query folds ``fold_points`` 2-D seeds into 3-D offsets around its centre
   and predicts a normal per point; normals are normalised in the graph. Q × F = 2048.

7. **Refinement** (``up_factor`` > 1, model 2.0): every base point gets ``up_factor`` children on
   its tangent plane plus learned offsets and normals (:class:`Refiner`), 2048 × 4 = 8192 oriented
   points, so fissure-scale relief survives DPSR.

Contract ``crown-completion-v2`` (``fdi_input``, model 2.0): the eval graph also takes
``fdi [B]`` int64 (0 = unknown). A known FDI whose template slot is filled picks that template;
otherwise the in-graph classifier does (:meth:`PointrLite.fdi_slot`, :meth:`template_stage`).

Only ONNX-friendly ops: MatMul/Linear, Softmax, TopK, Gather (flattened indices), LayerNorm,
ReduceMax, Sigmoid, Sqrt, Div, Slice, Concat, Where.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field

import torch
from torch import nn

__all__ = ["PointrLiteConfig", "PointrLite", "knn_indices", "gather_rows"]


@dataclass
class PointrLiteConfig:
    """Hyper-parameters (defaults: ~3.6 M parameters, ≈ 15 MB ONNX)."""

    trans_dim: int = 192
    num_heads: int = 6
    enc_depth: int = 4
    dec_depth: int = 4
    mlp_ratio: float = 2.0
    knn_k: int = 8
    group_k: int = 16
    embed_dim: int = 32
    group_dim: int = 128
    global_dim: int = 512
    num_queries: int = 64
    fold_points: int = 32
    fold_dim: int = 128
    adaptive_queries: bool = True
    # (first row, rows, proxies) of the master, die and antagonist blocks of `context`
    context_blocks: list[list[int]] = field(default_factory=lambda: [[0, 1280, 128], [1280, 256, 32], [1536, 512, 64]])
    context_points: int = 2048
    margin_points: int = 128
    margin_proxies: int = 32
    offset_scale: float = 0.1  # folding offsets are tanh(·)·offset_scale model units (1 mm)
    # template prior: a bank of per-FDI mean crowns (model frame, filled from the training set by
    # `set_templates`); a classifier picks one (argmax in the eval graph), it is fitted to the margin
    # in-graph (per-axis scale of the cervical ring), and the head predicts residuals on it
    template_prior: bool = False
    num_templates: int = 28
    residual_scale: float = 0.15  # residual offsets are tanh(·)·residual_scale model units (1.5 mm)
    ring_points: int = 48  # cervical ring points per template (for the in-graph ring-fit prior)
    ring_tau: float = 0.01  # ring-fit residual (model units) → logit prior: −residual / ring_tau
    # crown-completion-v2: the eval graph takes the request's FDI (`fdi [B]` int64, 0 = unknown);
    # a known FDI with a filled template slot picks that template, otherwise the classifier does
    fdi_input: bool = False
    # refinement stage (v2): every point of the Q·F base cloud gets `up_factor` children, offset by
    # tanh(·)·up_scale model units (0.03 = 0.3 mm) from a local kNN feature; 1 = no refinement
    up_factor: int = 1
    up_scale: float = 0.03
    up_knn: int = 8  # neighbourhood width of the refiner: h² = up_knn / 4 squared point spacings
    up_dim: int = 64
    up_normal_scale: float = 0.5  # child normal = normalise(parent normal + tanh(·)·up_normal_scale)

    @property
    def base_points(self) -> int:
        """Points of the base (template / folding) stage, Q·F."""
        return self.num_queries * self.fold_points

    @property
    def output_points(self) -> int:
        """Points of the output, Q·F·up_factor."""
        return self.num_queries * self.fold_points * self.up_factor

    def to_dict(self) -> dict:
        return asdict(self)


def knn_indices(query: torch.Tensor, ref: torch.Tensor, k: int) -> torch.Tensor:
    """Indices of the ``k`` nearest ``ref`` points of each query point.

    Args:
        query: ``[B, Q, 3]``; ref: ``[B, R, 3]``; k ≤ R.

    Returns:
        ``[B, Q, k]`` int64, nearest first (squared distances by expansion + TopK).
    """
    d = (
        (query * query).sum(-1, keepdim=True)
        - 2.0 * torch.matmul(query, ref.transpose(1, 2))
        + (ref * ref).sum(-1).unsqueeze(1)
    )  # [B, Q, R]
    return torch.topk(d, k, dim=-1, largest=False, sorted=True).indices


def gather_rows(x: torch.Tensor, idx: torch.Tensor) -> torch.Tensor:
    """``x [B, R, C]``, ``idx [B, Q, k]`` → ``[B, Q, k, C]`` (flattened-index Gather, ONNX-safe)."""
    b, r, c = x.shape[0], x.shape[1], x.shape[2]
    q, k = idx.shape[1], idx.shape[2]
    offset = (torch.arange(b, device=x.device) * r).view(-1, 1, 1)  # [B, 1, 1]
    flat = (idx + offset).reshape(-1)  # [B·Q·k]
    return x.reshape(-1, c)[flat].view(b, q, k, c)


def _mlp(dims: list[int], final_act: bool = False) -> nn.Sequential:
    layers: list[nn.Module] = []
    for i in range(len(dims) - 1):
        layers.append(nn.Linear(dims[i], dims[i + 1]))
        if i < len(dims) - 2 or final_act:
            layers.append(nn.GELU())
    return nn.Sequential(*layers)


class EdgeConv(nn.Module):
    """``max_k MLP([f_j − f_i, f_i])``: ``center [B, Q, C]``, ``neigh [B, Q, k, C]`` → ``[B, Q, out]``."""

    def __init__(self, in_dim: int, out_dim: int) -> None:
        super().__init__()
        self.lin = nn.Linear(2 * in_dim, out_dim)
        self.norm = nn.LayerNorm(out_dim)
        self.act = nn.LeakyReLU(0.2)

    def forward(self, center: torch.Tensor, neigh: torch.Tensor) -> torch.Tensor:
        c = center.unsqueeze(2).expand_as(neigh)
        h = self.act(self.norm(self.lin(torch.cat([neigh - c, c], dim=-1))))  # [B, Q, k, out]
        return h.max(dim=2).values


class Grouper(nn.Module):
    """Stage-1 local features of proxies in one point set.

    ``points [B, P, 3]``, ``feats [B, P, F]`` (per-point input channels), ``centers [B, Q, 3]``,
    centre features ``[B, Q, F]`` → ``[B, Q, group_dim]``. The first edge layer
    ``W [p_j − p_i, e_j, e_i]`` is evaluated as ``W_r (p_j − p_i) + (W_e e)_j + W_c e_i`` so that
    the per-point projection is computed once and gathered (no ``[B, Q, k, ·]`` concatenation).
    """

    def __init__(self, in_feats: int, embed_dim: int, group_dim: int, k: int) -> None:
        super().__init__()
        self.k = k
        self.embed = nn.Sequential(nn.Linear(3 + in_feats, embed_dim), nn.GELU())
        self.w_rel = nn.Linear(3, 64)
        self.w_nb = nn.Linear(embed_dim, 64, bias=False)
        self.w_ctr = nn.Linear(embed_dim, 64, bias=False)
        self.norm1 = nn.LayerNorm(64)
        self.edge2 = nn.Sequential(nn.Linear(64, group_dim), nn.LayerNorm(group_dim), nn.LeakyReLU(0.2))
        self.act = nn.LeakyReLU(0.2)

    def forward(
        self, points: torch.Tensor, feats: torch.Tensor, centers: torch.Tensor, center_feats: torch.Tensor
    ) -> torch.Tensor:
        e = self.embed(torch.cat([points, feats], dim=-1))  # [B, P, E]
        ec = self.embed(torch.cat([centers, center_feats], dim=-1))  # [B, Q, E]
        idx = knn_indices(centers, points, self.k)  # [B, Q, k]
        rel = gather_rows(points, idx) - centers.unsqueeze(2)  # [B, Q, k, 3]
        h = self.w_rel(rel) + gather_rows(self.w_nb(e), idx) + self.w_ctr(ec).unsqueeze(2)  # [B, Q, k, 64]
        h = self.edge2(self.act(self.norm1(h)))  # [B, Q, k, G]
        return h.max(dim=2).values  # [B, Q, G]


class Attention(nn.Module):
    """Multi-head attention written with MatMul + Softmax (exports to plain ONNX ops)."""

    def __init__(self, dim: int, heads: int) -> None:
        super().__init__()
        self.heads = heads
        self.scale = (dim // heads) ** -0.5
        self.q = nn.Linear(dim, dim)
        self.kv = nn.Linear(dim, 2 * dim)
        self.proj = nn.Linear(dim, dim)

    def forward(self, x: torch.Tensor, mem: torch.Tensor) -> torch.Tensor:
        """``x [B, N, d]`` attends to ``mem [B, M, d]`` → ``[B, N, d]``."""
        b, n, d = x.shape
        m = mem.shape[1]
        h = self.heads
        q = self.q(x).view(b, n, h, d // h).transpose(1, 2)  # [B, H, N, dh]
        kv = self.kv(mem).view(b, m, 2, h, d // h).permute(2, 0, 3, 1, 4)  # [2, B, H, M, dh]
        att = torch.softmax(torch.matmul(q, kv[0].transpose(-1, -2)) * self.scale, dim=-1)  # [B, H, N, M]
        out = torch.matmul(att, kv[1]).transpose(1, 2).reshape(b, n, d)
        return self.proj(out)


class KnnBranch(nn.Module):
    """PoinTr's geometry-aware branch: EdgeConv over kNN token features, merged with attention."""

    def __init__(self, dim: int) -> None:
        super().__init__()
        self.knn_map = nn.Sequential(nn.Linear(2 * dim, dim), nn.LeakyReLU(0.2))
        self.merge = nn.Linear(2 * dim, dim)

    def forward(self, attn_out: torch.Tensor, normed: torch.Tensor, idx: torch.Tensor) -> torch.Tensor:
        nb = gather_rows(normed, idx)  # [B, N, k, d]
        c = normed.unsqueeze(2).expand_as(nb)
        knn_f = self.knn_map(torch.cat([nb - c, c], dim=-1)).max(dim=2).values  # [B, N, d]
        return self.merge(torch.cat([attn_out, knn_f], dim=-1))


class EncoderBlock(nn.Module):
    def __init__(self, dim: int, heads: int, mlp_ratio: float, use_knn: bool) -> None:
        super().__init__()
        self.norm1 = nn.LayerNorm(dim)
        self.attn = Attention(dim, heads)
        self.knn = KnnBranch(dim) if use_knn else None
        self.norm2 = nn.LayerNorm(dim)
        self.mlp = _mlp([dim, int(dim * mlp_ratio), dim])

    def forward(self, x: torch.Tensor, knn_idx: torch.Tensor | None) -> torch.Tensor:
        h = self.norm1(x)
        a = self.attn(h, h)
        if self.knn is not None and knn_idx is not None:
            a = self.knn(a, h, knn_idx)
        x = x + a
        return x + self.mlp(self.norm2(x))


class DecoderBlock(nn.Module):
    def __init__(self, dim: int, heads: int, mlp_ratio: float, use_knn: bool) -> None:
        super().__init__()
        self.norm1 = nn.LayerNorm(dim)
        self.self_attn = Attention(dim, heads)
        self.knn = KnnBranch(dim) if use_knn else None
        self.norm_q = nn.LayerNorm(dim)
        self.norm_m = nn.LayerNorm(dim)
        self.cross = Attention(dim, heads)
        self.norm2 = nn.LayerNorm(dim)
        self.mlp = _mlp([dim, int(dim * mlp_ratio), dim])

    def forward(self, q: torch.Tensor, mem: torch.Tensor, knn_idx: torch.Tensor | None) -> torch.Tensor:
        h = self.norm1(q)
        a = self.self_attn(h, h)
        if self.knn is not None and knn_idx is not None:
            a = self.knn(a, h, knn_idx)
        q = q + a
        q = q + self.cross(self.norm_q(q), self.norm_m(mem))
        return q + self.mlp(self.norm2(q))


def _fold_seeds(n: int) -> torch.Tensor:
    """``[n, 2]`` regular 2-D grid in ``[-1, 1]²`` (rows × cols with rows ≤ cols, rows·cols = n)."""
    rows = int(math.sqrt(n))
    while n % rows:
        rows -= 1
    cols = n // rows
    ys = torch.linspace(-1.0, 1.0, rows)
    xs = torch.linspace(-1.0, 1.0, cols)
    gy, gx = torch.meshgrid(ys, xs, indexing="ij")
    return torch.stack([gx, gy], dim=-1).reshape(n, 2)


#: template slots of the bank: FDI 11–17, 21–27, 31–37, 41–47 (no third molars)
FDI_SLOTS: list[int] = [q * 10 + t for q in (1, 2, 3, 4) for t in range(1, 8)]


def fdi_to_slot(fdi: torch.Tensor) -> torch.Tensor:
    """``[B]`` FDI numbers → ``[B]`` slot indices (−1 for unknown / third molars)."""
    table = torch.full((50,), -1, dtype=torch.long)
    for i, f in enumerate(FDI_SLOTS):
        table[f] = i
    return table[fdi.long().clamp(0, 49)]


def patch_order(points: "np.ndarray", groups: int) -> "np.ndarray":
    """Permutation of ``(N, 3)`` points into ``groups`` spatially compact equal-size patches
    (recursive median split along the axis of largest variance); ``groups`` a power of 2."""
    import numpy as np

    def split(idx: "np.ndarray", n: int) -> list:
        if n == 1:
            return [idx]
        p = points[idx]
        ax = int(np.argmax(p.var(0)))
        o = idx[np.argsort(p[:, ax], kind="stable")]
        h = len(o) // 2
        return split(o[:h], n // 2) + split(o[h:], n // 2)

    return np.concatenate(split(np.arange(points.shape[0]), groups))


def _tangent_basis(n: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Two unit vectors ⊥ the unit normals ``n [..., 3]`` (and ⊥ each other), ONNX-friendly:
    ``t1 = normalise(n × a)`` with ``a`` = x̂, or ŷ where ``|n_x| > 0.9``; ``t2 = n × t1``."""
    nx, ny, nz = n[..., 0:1], n[..., 1:2], n[..., 2:3]
    use_y = (nx.abs() > 0.9).to(n.dtype)  # [..., 1]
    # n × x̂ = (0, nz, −ny);  n × ŷ = (−nz, 0, nx)
    t1 = torch.cat([-nz * use_y, nz * (1.0 - use_y), nx * use_y - ny * (1.0 - use_y)], dim=-1)
    t1 = t1 / torch.sqrt((t1 * t1).sum(-1, keepdim=True) + 1e-12)
    t2 = torch.cat(
        [ny * t1[..., 2:3] - nz * t1[..., 1:2], nz * t1[..., 0:1] - nx * t1[..., 2:3], nx * t1[..., 1:2] - ny * t1[..., 0:1]],
        dim=-1,
    )
    return t1, t2


class Refiner(nn.Module):
    """Refinement / up-sampling stage of crown-completion-v2 (own design, PU-Net-like).

    Every base point ``p_i`` (normal ``n_i``, feature ``f_i``) gets ``U`` children. The base cloud
    comes in ``Q`` spatially compact patches of ``F`` points (template patches / folding queries);
    the local feature of ``p_i`` is a Gaussian-weighted aggregate over the points of its patch,
    ``w_ij = softmax_j(−|p_j − p_i|² / h²)`` with ``h² = 2 · (2π · msd / F)`` (``msd`` = mean
    squared distance of the patch to its centroid, so ``2π·msd/F`` ≈ the squared point spacing of
    a disc-like patch): the weighted mean offset, mean normal, mean feature and the weighted second
    moments of the offsets (a local curvature cue), all by ``[F, F]`` matrix products. Unlike a
    kNN (TopK) this is continuous in the inputs, so torch and ONNX Runtime cannot pick different
    neighbours at a near tie (parity), and it costs no TopK (latency); smoothness across patch
    borders is left to the training losses.

    Child ``u`` starts on the tangent plane of ``p_i`` at ``s · (cos θ_u t1 + sin θ_u t2)``
    (``θ_u = 2πu/U``, ``s`` = 0.3 × the patch's point spacing, so children spread evenly at any
    density) and adds a learned offset ``tanh(·)·up_scale``; its normal is
    ``normalise(n_i + tanh(·)·up_normal_scale)``. The last layer is zero-initialised: an untrained
    refiner returns the evenly spread tangent-plane children with the parent's normal (a smooth,
    lump-free start).

    ``points, normals [B, Q, F, 3]``, ``feats [B, Q, F, C]`` → ``[B, Q·F·U, 3]`` twice (children
    of base point ``i`` at rows ``i·U … i·U + U − 1``).
    """

    def __init__(
        self, feat_dim: int, dim: int, k: int, factor: int, scale: float, normal_scale: float, patch_points: int
    ) -> None:
        super().__init__()
        self.factor, self.scale, self.normal_scale = factor, scale, normal_scale
        self.patch_points = patch_points
        self.width = float(k) / 4.0  # h² in squared spacings (k = 8 → 2)
        self.feat = nn.Linear(feat_dim, dim)
        self.w_geo = nn.Linear(13, dim)
        self.w_nb = nn.Linear(dim, dim, bias=False)
        self.norm = nn.LayerNorm(dim)
        self.mix = nn.Sequential(nn.Linear(2 * dim, dim), nn.LeakyReLU(0.2))
        ang = torch.arange(factor, dtype=torch.float32) * (2.0 * math.pi / factor)
        codes = torch.stack([torch.cos(ang), torch.sin(ang)], dim=-1) if factor > 1 else torch.zeros(1, 2)
        self.register_buffer("codes", codes, persistent=False)  # [U, 2]
        self.code = nn.Linear(2, dim, bias=False)
        self.head = nn.Sequential(nn.LeakyReLU(0.2), nn.Linear(dim, dim), nn.LeakyReLU(0.2), nn.Linear(dim, 6))
        nn.init.zeros_(self.head[-1].weight)
        nn.init.zeros_(self.head[-1].bias)
        self.act = nn.LeakyReLU(0.2)

    def forward(
        self, points: torch.Tensor, normals: torch.Tensor, feats: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor]:
        b, q, fp = points.shape[0], points.shape[1], points.shape[2]
        n, u = q * fp, self.factor
        p = points.reshape(b * q, fp, 3)  # one row per patch
        nr = normals.reshape(b * q, fp, 3)
        f = self.feat(feats.reshape(b * q, fp, feats.shape[-1]))  # [BQ, F, D]
        cen = p - p.mean(1, keepdim=True)
        spacing2 = (2.0 * math.pi / self.patch_points) * (cen * cen).sum(-1).mean(-1, keepdim=True)  # [BQ, 1]
        c = cen  # centred coordinates: translation-free, better float32 precision below
        sq = (
            (c * c).sum(-1, keepdim=True) - 2.0 * torch.matmul(c, c.transpose(1, 2)) + (c * c).sum(-1).unsqueeze(1)
        )  # [BQ, F, F]
        w = torch.softmax(-torch.relu(sq) / (self.width * spacing2.unsqueeze(-1) + 1e-12), dim=-1)
        mc = torch.matmul(w, c)  # [BQ, F, 3] weighted mean position (centred)
        off = mc - c
        # weighted second moments of the offsets, Σ_j w_ij (c_j − c_i)(c_j − c_i)ᵀ (6 entries):
        # W·(c cᵀ) − (c_i m_iᵀ + m_i c_iᵀ) + c_i c_iᵀ, since Σ_j w_ij = 1
        x, y, z = c[..., 0:1], c[..., 1:2], c[..., 2:3]
        mx, my, mz = mc[..., 0:1], mc[..., 1:2], mc[..., 2:3]
        cc = torch.cat([x * x, y * y, z * z, x * y, x * z, y * z], -1)  # [BQ, F, 6]
        cm = torch.cat([2 * x * mx, 2 * y * my, 2 * z * mz, x * my + mx * y, x * mz + mx * z, y * mz + my * z], -1)
        mom = torch.matmul(w, cc) - cm + cc  # [BQ, F, 6]
        geo = torch.cat([off * 10.0, torch.matmul(w, nr), mom * 100.0, (off * nr).sum(-1, keepdim=True) * 10.0], -1)
        local = self.act(self.norm(self.w_geo(geo) + self.w_nb(torch.matmul(w, f))))  # [BQ, F, D]
        g = self.mix(torch.cat([f, local], dim=-1))  # [BQ, F, D]
        spread = 0.3 * torch.sqrt(spacing2 + 1e-12).unsqueeze(-1)  # [BQ, 1, 1]
        t1, t2 = _tangent_basis(nr)  # [BQ, F, 3]
        cd = self.codes  # [U, 2]
        seed = (cd[:, 0].view(1, 1, u, 1) * t1.unsqueeze(2) + cd[:, 1].view(1, 1, u, 1) * t2.unsqueeze(2)) * spread.unsqueeze(2)
        r = self.head(g.unsqueeze(2) + self.code(cd).view(1, 1, u, -1))  # [BQ, F, U, 6]
        pts = p.unsqueeze(2) + seed + torch.tanh(r[..., :3]) * self.scale
        nrm = nr.unsqueeze(2) + torch.tanh(r[..., 3:]) * self.normal_scale
        nrm = nrm / torch.sqrt((nrm * nrm).sum(-1, keepdim=True) + 1e-12)
        return pts.reshape(b, n * u, 3), nrm.reshape(b, n * u, 3)


class PointrLite(nn.Module):
    """See the module docstring. ``forward(context, margin)`` → dict with ``points``, ``normals``
    ``[B, Q·F, 3]`` and ``coarse`` ``[B, Q, 3]`` (query centres, for the coarse loss)."""

    def __init__(self, cfg: PointrLiteConfig | None = None) -> None:
        super().__init__()
        cfg = cfg or PointrLiteConfig()
        self.cfg = cfg
        d = cfg.trans_dim
        self.ctx_group = Grouper(3, cfg.embed_dim, cfg.group_dim, cfg.group_k)
        self.mrg_group = Grouper(0, cfg.embed_dim, cfg.group_dim, min(cfg.group_k, cfg.margin_points))
        self.lift = EdgeConv(cfg.group_dim, d)
        self.type_embed = nn.Linear(4, d, bias=False)
        self.pos_embed = _mlp([3, 128, d])
        self.encoder = nn.ModuleList(
            [EncoderBlock(d, cfg.num_heads, cfg.mlp_ratio, use_knn=(i == 0)) for i in range(cfg.enc_depth)]
        )
        self.enc_norm = nn.LayerNorm(d)
        self.global_map = nn.Linear(d, cfg.global_dim)
        self.coarse_head = _mlp([cfg.global_dim, 512, 3 * cfg.num_queries])
        self.query_map = _mlp([cfg.global_dim + 3, d, d])
        self.scorer = _mlp([d, 64, 1])
        self.decoder = nn.ModuleList(
            [DecoderBlock(d, cfg.num_heads, cfg.mlp_ratio, use_knn=(i == 0)) for i in range(cfg.dec_depth)]
        )
        self.dec_norm = nn.LayerNorm(d)
        fd = cfg.fold_dim
        # folding MLPs, first layers split into a per-query and a per-seed part (broadcast add)
        self.fold1_q = nn.Linear(d, fd)
        self.fold1_s = nn.Linear(2, fd, bias=False)
        self.fold1 = nn.Sequential(nn.LeakyReLU(0.2), nn.Linear(fd, fd), nn.LeakyReLU(0.2), nn.Linear(fd, 3))
        self.fold2_q = nn.Linear(d, fd)
        self.fold2_o = nn.Linear(3, fd, bias=False)
        self.fold2 = nn.Sequential(nn.LeakyReLU(0.2), nn.Linear(fd, fd), nn.LeakyReLU(0.2), nn.Linear(fd, 6))
        self.register_buffer("seeds", _fold_seeds(cfg.fold_points), persistent=False)
        if cfg.template_prior:
            n_out = cfg.num_queries * cfg.fold_points
            k = cfg.num_templates
            self.register_buffer("tpl_points", torch.zeros(k, n_out, 3))
            self.register_buffer("tpl_normals", torch.zeros(k, n_out, 3))
            self.register_buffer("tpl_ring_center", torch.zeros(k, 3))
            self.register_buffer("tpl_ring_rms", torch.ones(k, 2))
            self.register_buffer("tpl_valid", torch.zeros(k))
            self.register_buffer("tpl_ring", torch.zeros(k, cfg.ring_points, 3))
            self.classifier = _mlp([cfg.global_dim + k, 256, k])
            self.res_q = nn.Linear(d, fd)
            self.res_p = nn.Linear(12, fd, bias=False)
            self.res_mlp = nn.Sequential(nn.LeakyReLU(0.2), nn.Linear(fd, fd), nn.LeakyReLU(0.2), nn.Linear(fd, 6))
            nn.init.zeros_(self.res_mlp[-1].weight)
            nn.init.zeros_(self.res_mlp[-1].bias)
        if cfg.fdi_input and not cfg.template_prior:
            raise ValueError("fdi_input needs template_prior: true (the FDI picks the template)")
        if cfg.up_factor < 1:
            raise ValueError(f"up_factor must be ≥ 1, got {cfg.up_factor}")
        self.refiner = (
            Refiner(fd, cfg.up_dim, cfg.up_knn, cfg.up_factor, cfg.up_scale, cfg.up_normal_scale, cfg.fold_points)
            if cfg.up_factor > 1
            else None
        )
        lut = torch.full((50,), -1, dtype=torch.long)
        for i, f in enumerate(FDI_SLOTS):
            lut[f] = i
        self.register_buffer("fdi_lut", lut, persistent=False)
        n_tok = sum(b[2] for b in cfg.context_blocks) + cfg.margin_proxies
        types = torch.zeros(n_tok, 4)
        row = 0
        for t, blk in enumerate(cfg.context_blocks):
            types[row : row + blk[2], t] = 1.0
            row += blk[2]
        types[row:, 3] = 1.0
        self.register_buffer("token_types", types, persistent=False)

    # -- stages -----------------------------------------------------------------------------
    def tokens(self, context: torch.Tensor, margin: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """``context [B, 2048, 6]``, ``margin [B, 128, 3]`` → token features ``[B, T, d]`` and
        token centres ``[B, T, 3]`` (T = 256)."""
        cfg = self.cfg
        pts, feats = context[..., :3], context[..., 3:]
        cen = [context[:, s : s + p] for s, _, p in cfg.context_blocks]  # proxies: FPS prefixes
        ctx_cen = torch.cat(cen, dim=1)  # [B, 224, 6]
        f_ctx = self.ctx_group(pts, feats, ctx_cen[..., :3], ctx_cen[..., 3:])  # [B, 224, G]
        stride = cfg.margin_points // cfg.margin_proxies
        m_cen = margin[:, ::stride][:, : cfg.margin_proxies]  # [B, 32, 3]
        empty = margin[..., :0]
        f_m = self.mrg_group(margin, empty, m_cen, m_cen[..., :0])  # [B, 32, G]
        centers = torch.cat([ctx_cen[..., :3], m_cen], dim=1)  # [B, T, 3]
        f = torch.cat([f_ctx, f_m], dim=1)  # [B, T, G]
        idx = knn_indices(centers, centers, cfg.knn_k)  # [B, T, k]
        x = self.lift(f, gather_rows(f, idx))  # [B, T, d]
        x = x + self.pos_embed(centers) + self.type_embed(self.token_types).unsqueeze(0)
        return x, centers

    @torch.no_grad()
    def set_templates(self, templates: dict[int, tuple["np.ndarray", "np.ndarray", "np.ndarray"]]) -> list[int]:
        """Fill the template bank from ``{fdi: (points (T,3), normals (T,3), ring (R,3))}`` (model
        frame). Points are resampled to Q·F by index cycling and ordered into Q patches. Missing
        slots take the mirrored tooth of the other side (x → −x) when present, else stay invalid
        (masked out of the classifier). Returns the FDIs filled from data."""
        import numpy as np

        cfg = self.cfg
        if not cfg.template_prior:
            raise RuntimeError("set_templates needs model.params.template_prior: true")
        n_out = cfg.num_queries * cfg.fold_points
        have = {f: v for f, v in templates.items() if f in FDI_SLOTS}
        for i, f in enumerate(FDI_SLOTS):
            mirror = False
            src = have.get(f)
            if src is None:
                partner = {1: 2, 2: 1, 3: 4, 4: 3}[f // 10] * 10 + f % 10
                src, mirror = have.get(partner), True
            if src is None:
                self.tpl_valid[i] = 0.0
                continue
            pts, nrm, ring = (np.asarray(a, np.float64).copy() for a in src)
            if mirror:
                for a in (pts, nrm, ring):
                    a[:, 0] *= -1.0
            idx = np.arange(n_out) % pts.shape[0]
            pts, nrm = pts[idx], nrm[idx]
            order = patch_order(pts, cfg.num_queries)
            self.tpl_points[i] = torch.from_numpy(pts[order]).float()
            self.tpl_normals[i] = torch.from_numpy(nrm[order]).float()
            rc = ring.mean(0)
            self.tpl_ring[i] = torch.from_numpy(ring[np.arange(cfg.ring_points) % ring.shape[0]]).float()
            self.tpl_ring_center[i] = torch.from_numpy(rc).float()
            self.tpl_ring_rms[i] = torch.from_numpy(np.sqrt(((ring[:, :2] - rc[:2]) ** 2).mean(0)) + 1e-4).float()
            self.tpl_valid[i] = 1.0
        return sorted(have)

    def template_stage(
        self, g: torch.Tensor, margin: torch.Tensor, slot: torch.Tensor | None
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
        """Pick and fit a template. ``g [B, Gd]``, ``margin [B, M, 3]``, ``slot [B]`` (teacher
        forcing, −1 = use the classifier) → fitted points ``[B, Q, F, 3]``, normals ``[B, Q, F, 3]``,
        patch centres ``[B, Q, 3]``, logits ``[B, K]``."""
        cfg = self.cfg
        k = cfg.num_templates
        mc = margin.mean(1, keepdim=True)  # [B, 1, 3]
        mr = torch.sqrt(((margin[..., :2] - mc[..., :2]) ** 2).mean(1) + 1e-8)  # [B, 2]
        # ring-fit prior: every template's cervical ring, scaled per axis onto the margin
        s_all = mr.unsqueeze(1) / self.tpl_ring_rms.unsqueeze(0)  # [B, K, 2]
        s_all = torch.cat([s_all, torch.sqrt(s_all[..., :1] * s_all[..., 1:])], dim=-1)  # [B, K, 3]
        rings = (self.tpl_ring - self.tpl_ring_center.unsqueeze(1)).unsqueeze(0) * s_all.unsqueeze(2) + mc.unsqueeze(1)
        b = margin.shape[0]
        sq = (
            (rings * rings).sum(-1, keepdim=True)
            - 2.0 * torch.matmul(rings, margin.unsqueeze(1).transpose(-1, -2))
            + (margin * margin).sum(-1).unsqueeze(1).unsqueeze(2)
        )  # [B, K, R, M]
        d = torch.sqrt(torch.clamp(sq, min=1e-12))
        res = 0.5 * (d.min(dim=3).values.mean(-1) + d.min(dim=2).values.mean(-1))  # [B, K]
        prior = -res / cfg.ring_tau  # [B, K]
        logits = self.classifier(torch.cat([g, prior], dim=-1)) + prior + (self.tpl_valid - 1.0) * 1e4
        choice = torch.argmax(logits, dim=-1)  # [B]
        if slot is not None:
            # a given slot wins when it holds a template; unknown (−1) or empty → the classifier
            given = (slot >= 0) & (self.tpl_valid[slot.clamp(min=0)] > 0.5)
            choice = torch.where(given, slot, choice)
        tp = self.tpl_points[choice]  # [B, N, 3]
        tn = self.tpl_normals[choice]
        rc = self.tpl_ring_center[choice].unsqueeze(1)  # [B, 1, 3]
        scale = torch.gather(s_all, 1, choice.view(b, 1, 1).expand(b, 1, 3))  # [B, 1, 3]
        fitted = (tp - rc) * scale + mc  # [B, N, 3]
        nrm = tn / scale
        nrm = nrm / torch.sqrt((nrm * nrm).sum(-1, keepdim=True) + 1e-12)
        q, f = cfg.num_queries, cfg.fold_points
        fitted = fitted.view(-1, q, f, 3)
        nrm = nrm.view(-1, q, f, 3)
        return fitted, nrm, fitted.mean(2), logits

    def fdi_slot(self, fdi: torch.Tensor) -> torch.Tensor:
        """``fdi [B]`` int64 (0 = unknown) → template slot ``[B]`` (−1 = none: third molars,
        unknown, out of range), in-graph (a Gather of a 50-entry table)."""
        return self.fdi_lut[fdi.clamp(0, 49)]

    def forward(
        self, context: torch.Tensor, margin: torch.Tensor, fdi_slot: torch.Tensor | None = None
    ) -> dict[str, torch.Tensor]:
        """``context [B, 2048, 6]``, ``margin [B, 128, 3]`` (and, in training with the template prior,
        the GT template ``fdi_slot [B]``) → dict (see the class docstring; ``logits`` with the prior)."""
        cfg = self.cfg
        if not torch.jit.is_tracing():
            if context.dim() != 3 or tuple(context.shape[1:]) != (cfg.context_points, 6):
                raise ValueError(f"context must be [B, {cfg.context_points}, 6], got {tuple(context.shape)}")
            if margin.dim() != 3 or tuple(margin.shape[1:]) != (cfg.margin_points, 3):
                raise ValueError(f"margin must be [B, {cfg.margin_points}, 3], got {tuple(margin.shape)}")
        x, centers = self.tokens(context, margin)
        idx = knn_indices(centers, centers, cfg.knn_k)
        for blk in self.encoder:
            x = blk(x, idx)
        mem = self.enc_norm(x)  # [B, T, d]
        g = self.global_map(mem).max(dim=1).values  # [B, Gd]
        qn = cfg.num_queries
        if cfg.template_prior:
            tpl, tpl_n, qc, logits = self.template_stage(g, margin, fdi_slot)
            qf = self.query_map(torch.cat([g.unsqueeze(1).expand(-1, qn, -1), qc], dim=-1))  # [B, Q, d]
        else:
            coarse = self.coarse_head(g).view(-1, cfg.num_queries, 3)  # [B, Q, 3]
            qn = cfg.num_queries
            if cfg.adaptive_queries:
                cand = torch.cat([coarse, centers[:, -cfg.margin_proxies :]], dim=1)  # [B, Q+Mp, 3]
            else:
                cand = coarse
            gq = g.unsqueeze(1).expand(-1, cand.shape[1], -1)
            qf = self.query_map(torch.cat([gq, cand], dim=-1))  # [B, C, d]
            if cfg.adaptive_queries:
                score = torch.sigmoid(self.scorer(qf))  # [B, C, 1]
                top = torch.topk(score.squeeze(-1), qn, dim=1).indices  # [B, Q]
                # keep candidate order (not score order): a float-level swap of two close scores
                # between torch and onnxruntime must not permute the output points
                top = torch.sort(top, dim=1).values.unsqueeze(-1)  # [B, Q, 1]
                qf = gather_rows(qf * score, top).squeeze(2)  # [B, Q, d]
                qc = gather_rows(cand, top).squeeze(2)  # [B, Q, 3]
            else:
                qc = cand
        qidx = knn_indices(qc, qc, min(cfg.knn_k, qn))
        q = qf
        for blk in self.decoder:
            q = blk(q, mem, qidx)
        q = self.dec_norm(q)  # [B, Q, d]
        if cfg.template_prior:
            flat = tpl.reshape(-1, qn * cfg.fold_points, 3)  # [B, N, 3]
            # per template point: offset to the nearest margin point and to the nearest antagonist
            # point of the context (direct cues for the margin fit and the occlusal clearance)
            a0, an, _ = cfg.context_blocks[2]
            near_m = gather_rows(margin, knn_indices(flat, margin, 1)).squeeze(2) - flat  # [B, N, 3]
            ant = context[:, a0 : a0 + an, :3]
            near_a = gather_rows(ant, knn_indices(flat, ant, 1)).squeeze(2) - flat  # [B, N, 3]
            cues = torch.cat([near_m, near_a], dim=-1).view(-1, qn, cfg.fold_points, 6)
            local = torch.cat([(tpl - qc.unsqueeze(2)) * 10.0, tpl_n, torch.tanh(cues * 10.0)], dim=-1)  # [B, Q, F, 12]
            hid = self.res_q(q).unsqueeze(2) + self.res_p(local)  # [B, Q, F, fd]
            r = self.res_mlp(hid)  # [B, Q, F, 6]
            pts = (tpl + torch.tanh(r[..., :3]) * cfg.residual_scale).reshape(-1, qn * cfg.fold_points, 3)
            nrm = (tpl_n + r[..., 3:]).reshape(-1, qn * cfg.fold_points, 3)
            nrm = nrm / torch.sqrt((nrm * nrm).sum(-1, keepdim=True) + 1e-12)
            return self._refine({"points": pts, "normals": nrm, "coarse": qc, "logits": logits}, hid)
        fq1 = self.fold1_q(q).unsqueeze(2)  # [B, Q, 1, fd]
        o1 = self.fold1(fq1 + self.fold1_s(self.seeds).view(1, 1, cfg.fold_points, -1))  # [B, Q, F, 3]
        hid = self.fold2_q(q).unsqueeze(2) + self.fold2_o(o1)  # [B, Q, F, fd]
        o2 = self.fold2(hid)  # [B, Q, F, 6]
        offset = torch.tanh(o1 + o2[..., :3]) * cfg.offset_scale
        pts = (qc.unsqueeze(2) + offset).reshape(-1, qn * cfg.fold_points, 3)
        nrm = o2[..., 3:].reshape(-1, qn * cfg.fold_points, 3)
        nrm = nrm / torch.sqrt((nrm * nrm).sum(-1, keepdim=True) + 1e-12)
        return self._refine({"points": pts, "normals": nrm, "coarse": qc}, hid)

    def _refine(self, out: dict[str, torch.Tensor], hid: torch.Tensor) -> dict[str, torch.Tensor]:
        """Apply the refinement stage (when ``up_factor`` > 1): the base cloud moves to
        ``base_points`` / ``base_normals`` and ``points`` / ``normals`` become the children."""
        if self.refiner is None:
            return out
        shape = (hid.shape[0], hid.shape[1], hid.shape[2], 3)  # [B, Q, F, 3]
        pts, nrm = self.refiner(out["points"].reshape(shape), out["normals"].reshape(shape), hid)
        return {**out, "base_points": out["points"], "base_normals": out["normals"], "points": pts, "normals": nrm}

"""Training losses (pure functions; each checks its input shapes).

All point sets are ``[B, N, 3]`` float tensors in the same frame (normally the model frame,
``frame.scale_per_mm`` of the context spec units per mm: 0.1 in crown-completion-v1; thresholds given in
model units below assume that scale). Conventions (``../shared/design/ANCHORS.md``, thesis ch. 6–7):

* ``d(x, Y) = min_y |x − y|₂`` (Euclidean nearest-neighbour distance);
* **CD-L1** ``= ½ (mean_x d(x, Y) + mean_y d(y, X))`` (the PoinTr / InfoCD convention);
* **CD-L2** ``= mean_x d(x, Y)² + mean_y d(y, X)²``;
* **InfoCD** exactly as its authors' code (``calc_cd_like_InfoV2``): with ``d = sqrt(max(d², 1e−9))``
  per point ``ℓ = 0.5·d + λ·log(Σ_j exp(−0.5 d_j) + N·1e−7)`` (τ = 2), summed over points and
  batch in both directions and halved — ≈ ``0.5·N·CD-L1`` for a single pair of N-point clouds.

Batch reductions: every loss returns a scalar; "mean" means the mean over the batch.
"""

from __future__ import annotations

import numpy as np
import torch

from .dpsr import dpsr

__all__ = [
    "pairwise_sq_dist",
    "nn_index",
    "nn_sq_dist",
    "chamfer_l1",
    "chamfer_l2",
    "infocd",
    "margin_line_loss",
    "normal_loss",
    "local_smoothness",
    "dpsr_mse",
    "antagonist_loss",
    "penetration_loss",
    "extent_loss",
    "soft_intersection_measures",
    "intersection_loss",
]


def _check_cloud(x: torch.Tensor, name: str) -> None:
    if x.dim() != 3 or x.shape[-1] != 3:
        raise ValueError(f"{name} must have shape [B, N, 3], got {tuple(x.shape)}")


def _check_pair(x: torch.Tensor, y: torch.Tensor, xn: str = "x", yn: str = "y") -> None:
    _check_cloud(x, xn)
    _check_cloud(y, yn)
    if x.shape[0] != y.shape[0]:
        raise ValueError(f"{xn} and {yn} must share the batch size, got {x.shape[0]} and {y.shape[0]}")


def pairwise_sq_dist(x: torch.Tensor, y: torch.Tensor) -> torch.Tensor:
    """Squared Euclidean distances ``[B, N, M]`` between ``x [B, N, 3]`` and ``y [B, M, 3]``.

    Computed as an explicit difference (not the ``|x|² − 2x·y + |y|²`` expansion) so that tiny
    distances keep their precision and the gradient matches a naive loop.
    """
    _check_pair(x, y)
    diff = x.unsqueeze(2) - y.unsqueeze(1)  # [B, N, M, 3]
    return (diff * diff).sum(-1)


def _gather_points(y: torch.Tensor, idx: torch.Tensor) -> torch.Tensor:
    """``y [B, M, 3]``, ``idx [B, N]`` → ``[B, N, 3]``."""
    return torch.gather(y, 1, idx.unsqueeze(-1).expand(-1, -1, y.shape[-1]))


KDTREE_MIN_PAIRS = 1 << 20  # N·M from which nearest neighbours come from a k-d tree


def nn_index(x: torch.Tensor, y: torch.Tensor) -> torch.Tensor:
    """Index of the nearest ``y`` point of every ``x`` point, ``[B, N]`` int64, no gradient.

    Small problems use one ``torch.cdist`` matrix; from ``N·M ≥ 2²⁰`` a SciPy k-d tree per batch
    item (exact, float64): on 2 CPU cores it is ~50× faster than the dense ``[N, M]`` matrix for
    the 8,192-point outputs of crown-completion-v2 and needs no ``N·M`` memory. Ties may resolve
    differently between the two paths (both are exact nearest neighbours).
    """
    _check_pair(x, y)
    with torch.no_grad():
        if x.shape[1] * y.shape[1] < KDTREE_MIN_PAIRS:
            return torch.cdist(x, y).argmin(dim=2)
        from scipy.spatial import cKDTree

        xs = x.detach().to("cpu", torch.float64).numpy()
        ys = y.detach().to("cpu", torch.float64).numpy()
        idx = [cKDTree(ys[b]).query(xs[b], k=1)[1] for b in range(xs.shape[0])]
        return torch.as_tensor(np.stack(idx), dtype=torch.long, device=x.device)


def nn_sq_dist(x: torch.Tensor, y: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Nearest-neighbour squared distances both ways.

    The neighbour indices come from :func:`nn_index` without gradient, then the distances to the
    chosen neighbours are recomputed exactly, so values and gradients equal a naive loop (up to
    exact ties).

    Returns ``(d_xy [B, N], d_yx [B, M])``: for each point of ``x`` the squared distance to the
    nearest point of ``y`` and vice versa.
    """
    _check_pair(x, y)
    with torch.no_grad():
        i_xy = nn_index(x, y)  # [B, N]
        i_yx = nn_index(y, x)  # [B, M]
    d_xy = ((x - _gather_points(y, i_xy)) ** 2).sum(-1)
    d_yx = ((y - _gather_points(x, i_yx)) ** 2).sum(-1)
    return d_xy, d_yx


def chamfer_l1(x: torch.Tensor, y: torch.Tensor) -> torch.Tensor:
    """CD-L1 ``½ (mean d(x, Y) + mean d(y, X))``, batch mean. ``x [B, N, 3]``, ``y [B, M, 3]``."""
    dxy, dyx = nn_sq_dist(x, y)
    dxy = torch.sqrt(dxy.clamp_min(1e-12))
    dyx = torch.sqrt(dyx.clamp_min(1e-12))
    return 0.5 * (dxy.mean(-1) + dyx.mean(-1)).mean()


def chamfer_l2(x: torch.Tensor, y: torch.Tensor) -> torch.Tensor:
    """CD-L2 ``mean d(x, Y)² + mean d(y, X)²``, batch mean. ``x [B, N, 3]``, ``y [B, M, 3]``."""
    dxy, dyx = nn_sq_dist(x, y)
    return (dxy.mean(-1) + dyx.mean(-1)).mean()


def _info_term(d2: torch.Tensor, tau: float, lam: float) -> torch.Tensor:
    """Per-point InfoCD term of one direction. ``d2 [B, N]`` squared NN distances → ``[B, N]``."""
    d = torch.sqrt(d2.clamp_min(1e-9))  # [B, N]
    e = torch.exp(-d / tau)  # [B, N]
    denom = (e + 1e-7).sum(-1, keepdim=True)  # [B, 1]
    # −log(e / denom^λ) = d/τ + λ·log(denom)
    return d / tau + lam * torch.log(denom)


def infocd(
    pred: torch.Tensor,
    gt: torch.Tensor,
    tau: float = 2.0,
    lam: float = 1e-7,
    reduction: str = "authors",
) -> torch.Tensor:
    """InfoCD contrastive Chamfer loss.

    Args:
        pred: ``[B, N, 3]``.
        gt: ``[B, M, 3]``.
        tau: temperature (the authors use 2, i.e. ``exp(−0.5 d)``).
        lam: λ exponent of the normaliser (authors: 1e−7).
        reduction: ``"authors"`` — sum over batch and points of both directions, halved (the
            authors' code; ≈ ``0.5·N·CD-L1`` for B = 1, N = M); ``"mean"`` — the same divided by
            ``B·(N + M)/2`` (≈ ``CD-L1 / τ``, independent of batch size and point count).

    Returns:
        scalar loss.
    """
    _check_pair(pred, gt, "pred", "gt")
    d_pg, d_gp = nn_sq_dist(pred, gt)
    total = 0.5 * (_info_term(d_pg, tau, lam).sum() + _info_term(d_gp, tau, lam).sum())
    if reduction == "authors":
        return total
    if reduction == "mean":
        b, n, m = pred.shape[0], pred.shape[1], gt.shape[1]
        return total / (b * (n + m) / 2.0)
    raise ValueError(f"reduction must be 'authors' or 'mean', got {reduction!r}")


def margin_line_loss(pred: torch.Tensor, gt_margin: torch.Tensor, k: int = 300) -> torch.Tensor:
    """Margin-line loss (thesis eq. 6.7): CD-L2 between the GT margin and the ``k`` predicted
    points nearest to it.

    Args:
        pred: ``[B, N, 3]`` predicted crown points.
        gt_margin: ``[B, M, 3]`` ground-truth margin line points.
        k: number of predicted points kept (≈ 300; clipped to N).

    Returns:
        scalar, batch mean of ``mean_{x∈S1} min_{y∈S2} |x−y|² + mean_{y∈S2} min_{x∈S1} |y−x|²``.
    """
    _check_pair(pred, gt_margin, "pred", "gt_margin")
    k = min(k, pred.shape[1])
    d = pairwise_sq_dist(pred, gt_margin)  # [B, N, M]
    to_margin = d.min(dim=2).values  # [B, N]
    idx = torch.topk(to_margin, k, dim=1, largest=False).indices  # [B, k]
    d_sel = torch.gather(d, 1, idx.unsqueeze(-1).expand(-1, -1, d.shape[2]))  # [B, k, M]
    return (d_sel.min(dim=2).values.mean(-1) + d_sel.min(dim=1).values.mean(-1)).mean()


def normal_loss(
    pred: torch.Tensor, pred_normals: torch.Tensor, gt: torch.Tensor, gt_normals: torch.Tensor
) -> torch.Tensor:
    """Oriented normal loss: batch mean of ``1 − n_pred · n_gt(nearest GT point)``.

    Args:
        pred, pred_normals: ``[B, N, 3]``; gt, gt_normals: ``[B, M, 3]`` (unit normals).
    The nearest-neighbour assignment carries no gradient; the loss acts on the normals only.
    """
    _check_pair(pred, gt, "pred", "gt")
    if pred_normals.shape != pred.shape or gt_normals.shape != gt.shape:
        raise ValueError("normals must have the shapes of their points ([B, N, 3] / [B, M, 3])")
    idx = nn_index(pred, gt)  # [B, N]
    target = _gather_points(gt_normals, idx)  # [B, N, 3]
    return (1.0 - (pred_normals * target).sum(-1)).mean()


def local_smoothness(
    points: torch.Tensor, normals: torch.Tensor, k: int = 8, anchors: int = 1024
) -> tuple[torch.Tensor, torch.Tensor]:
    """Local smoothness of an oriented cloud (crown-completion-v2 training; own formulation).

    For ``anchors`` points (a strided subset, every ``⌈N / anchors⌉``-th) and their ``k`` nearest
    other points ``j`` of the cloud (choice without gradient):

    * **normal consistency** ``mean(1 − n_i · n_j)`` — neighbouring normals agree, so DPSR gets
      a smooth normal field;
    * **tangent-plane term** ``mean(((p_j − p_i) · n_i)² / |p_j − p_i|²)`` — the squared sine of
      the angle between a neighbour offset and the anchor's tangent plane: 0 on a locally flat
      patch whose normal matches it, large for lumps, spikes and normals that do not fit the
      points. Scale-free (dimensionless); on a smooth surface of curvature κ it is ≈ (κ r / 2)²
      at neighbour distance r (≈ 1e−3 for a 0.3 mm spacing on a 2 mm radius), so it does not
      flatten real cusps and fissures at the neighbourhood scale.

    Args:
        points, normals: ``[B, N, 3]`` (unit normals).
        k: neighbours per anchor (< N).
        anchors: number of anchors (≤ N).

    Returns:
        ``(normal_consistency, tangent_plane)``, scalars (means over batch, anchors, neighbours).
    """
    _check_cloud(points, "points")
    if normals.shape != points.shape:
        raise ValueError(f"normals must have the shape of points {tuple(points.shape)}, got {tuple(normals.shape)}")
    b, n = points.shape[0], points.shape[1]
    if not 0 < k < n:
        raise ValueError(f"k must be in 1..{n - 1}, got {k}")
    stride = max(1, -(-n // max(1, anchors)))
    a, an = points[:, ::stride], normals[:, ::stride]  # [B, A, 3]
    m = a.shape[1]
    with torch.no_grad():
        if m * n < KDTREE_MIN_PAIRS:
            idx = torch.cdist(a, points).topk(k + 1, dim=-1, largest=False).indices[..., 1:]  # [B, A, k]
        else:
            from scipy.spatial import cKDTree

            ps = points.detach().to("cpu", torch.float64).numpy()
            qs = a.detach().to("cpu", torch.float64).numpy()
            nb_i = [cKDTree(ps[i]).query(qs[i], k=k + 1)[1][:, 1:] for i in range(b)]
            idx = torch.as_tensor(np.stack(nb_i), dtype=torch.long, device=points.device)
    flat = idx.reshape(b, m * k, 1).expand(-1, -1, 3)
    nb = torch.gather(points, 1, flat).view(b, m, k, 3)
    nbn = torch.gather(normals, 1, flat).view(b, m, k, 3)
    cons = (1.0 - (an.unsqueeze(2) * nbn).sum(-1)).mean()
    rel = nb - a.unsqueeze(2)  # [B, A, k, 3]
    plane = ((rel * an.unsqueeze(2)).sum(-1) ** 2 / ((rel * rel).sum(-1) + 1e-10)).mean()
    return cons, plane


def dpsr_mse(psi_pred: torch.Tensor, psi_gt: torch.Tensor, use_tanh: bool = True) -> torch.Tensor:
    """MSE between indicator grids ``[B, r, r, r]`` (tanh applied to both, as the authors)."""
    if psi_pred.dim() != 4 or psi_pred.shape != psi_gt.shape:
        raise ValueError(
            f"psi_pred and psi_gt must both be [B, r, r, r], got {tuple(psi_pred.shape)} and "
            f"{tuple(psi_gt.shape)}"
        )
    if use_tanh:
        psi_pred, psi_gt = torch.tanh(psi_pred), torch.tanh(psi_gt)
    return ((psi_pred - psi_gt) ** 2).mean()


def _cd_l1_per_case(x: torch.Tensor, y: torch.Tensor) -> torch.Tensor:
    dxy, dyx = nn_sq_dist(x, y)
    return 0.5 * (torch.sqrt(dxy.clamp_min(1e-12)).mean(-1) + torch.sqrt(dyx.clamp_min(1e-12)).mean(-1))


def antagonist_loss(pred: torch.Tensor, gt: torch.Tensor, antagonist: torch.Tensor) -> torch.Tensor:
    """Antagonist interaction loss (thesis eq. 7.2): batch mean of
    ``|CD_L1(pred, A) − CD_L1(gt, A)|``.

    Args:
        pred: ``[B, N, 3]``; gt: ``[B, M, 3]``; antagonist: ``[B, K, 3]`` (an FPS sample).
    """
    _check_pair(pred, antagonist, "pred", "antagonist")
    _check_pair(gt, antagonist, "gt", "antagonist")
    return (_cd_l1_per_case(pred, antagonist) - _cd_l1_per_case(gt, antagonist)).abs().mean()


def penetration_loss(
    pred: torch.Tensor,
    ant_points: torch.Tensor,
    ant_normals: torch.Tensor,
    clearance: float = 0.0,
    far: float = 0.1,
) -> torch.Tensor:
    """Hinge on the signed distance of predicted points to the antagonist surface.

    ``sd = (p − a)·n_a`` with ``a`` the nearest antagonist sample (no gradient through the choice)
    and ``n_a`` its outward normal; loss = batch mean of ``mean_p relu(clearance − sd)`` over points
    whose nearest sample is closer than ``far`` (model units; 0.1 = 1 mm).

    Args:
        pred: ``[B, N, 3]``; ant_points, ant_normals: ``[B, K, 3]`` (dense antagonist samples).
    """
    _check_pair(pred, ant_points, "pred", "ant_points")
    if ant_normals.shape != ant_points.shape:
        raise ValueError("ant_normals must have the shape of ant_points [B, K, 3]")
    idx = nn_index(pred, ant_points)  # [B, N]
    a = _gather_points(ant_points, idx)
    n = _gather_points(ant_normals, idx)
    diff = pred - a
    sd = (diff * n).sum(-1)  # [B, N]
    near = ((diff * diff).sum(-1) < far * far).to(pred.dtype)
    return (torch.relu(clearance - sd) * near).mean()


def _soft_ends(x: torch.Tensor, k: int) -> torch.Tensor:
    """``[B, N, 3]`` → ``[B, 5]``: mean of the ``k`` largest and of the ``k`` smallest x and y, and of the
    ``k`` largest z (the crown's mesial/distal, lingual/buccal and occlusal ends in the model frame)."""
    top = torch.topk(x, k, dim=1).values.mean(1)  # [B, 3]
    low = -torch.topk(-x[..., :2], k, dim=1).values.mean(1)  # [B, 2]
    return torch.cat([top, low], dim=-1)


def extent_loss(pred: torch.Tensor, gt: torch.Tensor, fraction: float = 0.01) -> torch.Tensor:
    """Extent loss: batch mean of the mean absolute difference between the soft ends of the predicted
    and the ground-truth crown along the model frame's axes — ±x (mesio-distal), ±y (bucco-lingual)
    and +z (occlusal top); each end is the mean coordinate of the ``fraction`` most extreme points
    (at least one). Chamfer terms reward the conditional mean shape, whose extremes regress inwards
    (crowns too narrow and too low); this term holds the widths and the height (metrics spec §6) to
    the ground truth's. Zero at ``pred == gt``; model units.

    Args:
        pred: ``[B, N, 3]``; gt: ``[B, M, 3]`` (both in the model frame).
        fraction: share of points averaged per end, in (0, 0.5].
    """
    _check_pair(pred, gt, "pred", "gt")
    if not 0.0 < fraction <= 0.5:
        raise ValueError(f"fraction must be in (0, 0.5], got {fraction}")
    kp = max(1, int(round(fraction * pred.shape[1])))
    kg = max(1, int(round(fraction * gt.shape[1])))
    return (_soft_ends(pred, kp) - _soft_ends(gt, kg)).abs().mean()


def _grid_nodes(res: int, device: torch.device) -> torch.Tensor:
    ax = torch.arange(res, dtype=torch.float32, device=device) / res
    gx, gy, gz = torch.meshgrid(ax, ax, ax, indexing="ij")
    return torch.stack([gx, gy, gz], dim=-1).reshape(-1, 3)  # [r³, 3], node i at i/r


def soft_intersection_measures(
    psi_crown: torch.Tensor,
    psi_context: torch.Tensor,
    split_axis: torch.Tensor,
    split_origin: torch.Tensor,
    tau: float = 0.1,
    temperature: float = 0.02,
) -> torch.Tensor:
    """Left/right interpenetration depth and area of two indicator fields (soft, differentiable).

    The thesis (ch. 7, alg. 2) takes the grid nodes where both fields are ``≤ τ``, splits them into
    left/right by the context's principal axis, and fits an oriented bounding box per side:
    depth = smallest extent, area = product of the two larger. A hard mask has no gradient, so
    here each node gets the weight ``w = σ((τ − ψ_c)/T)·σ((τ − ψ_x)/T)`` and the OBB extents
    come from the weighted covariance of the node positions (extent = ``2·√3·√eigenvalue``, exact
    for a uniformly filled box); as ``T → 0`` this tends to the hard version.

    Args:
        psi_crown, psi_context: ``[B, r, r, r]`` indicator grids in the same unit cube.
        split_axis: ``[B, 3]`` unit vector (major principal axis of the context).
        split_origin: ``[B, 3]`` split point in unit-cube coordinates (e.g. the crown centroid).
        tau: solid threshold (thesis: 0.1).
        temperature: softness ``T`` of the mask.

    Returns:
        ``[B, 4]``: ``(d_L, d_R, A_L, A_R)`` in unit-cube units (lengths, areas).
    """
    if psi_crown.dim() != 4 or psi_crown.shape != psi_context.shape:
        raise ValueError(
            f"psi_crown and psi_context must both be [B, r, r, r], got {tuple(psi_crown.shape)} and "
            f"{tuple(psi_context.shape)}"
        )
    b, res = psi_crown.shape[0], psi_crown.shape[1]
    if split_axis.shape != (b, 3) or split_origin.shape != (b, 3):
        raise ValueError(f"split_axis and split_origin must be [{b}, 3]")
    nodes = _grid_nodes(res, psi_crown.device)  # [r³, 3]
    w = torch.sigmoid((tau - psi_crown.reshape(b, -1)) / temperature) * torch.sigmoid(
        (tau - psi_context.reshape(b, -1)) / temperature
    )  # [B, r³]
    side = ((nodes.unsqueeze(0) - split_origin.unsqueeze(1)) * split_axis.unsqueeze(1)).sum(-1)  # [B, r³]
    out = []
    for sel in (side < 0, side >= 0):  # left, right
        ws = w * sel.to(w.dtype)  # [B, r³]
        mass = ws.sum(-1, keepdim=True) + 1e-6  # [B, 1]
        mean = (ws.unsqueeze(-1) * nodes).sum(1) / mass  # [B, 3]
        cen = nodes.unsqueeze(0) - mean.unsqueeze(1)  # [B, r³, 3]
        cov = torch.einsum("bn,bni,bnj->bij", ws, cen, cen) / mass.unsqueeze(-1)  # [B, 3, 3]
        cov = cov + 1e-9 * torch.eye(3, device=cov.device)
        ev = torch.linalg.eigvalsh(cov).clamp_min(0.0)  # [B, 3] ascending
        ext = 2.0 * (3.0**0.5) * torch.sqrt(ev + 1e-12)  # [B, 3]
        present = (mass.squeeze(-1) > 1.0).to(ext.dtype)  # fewer than ~1 node: no intersection
        out.append((ext[:, 0] * present, ext[:, 1] * ext[:, 2] * present))
    (d_l, a_l), (d_r, a_r) = out
    return torch.stack([d_l, d_r, a_l, a_r], dim=-1)


def intersection_loss(
    crown_points: torch.Tensor,
    crown_normals: torch.Tensor,
    psi_context: torch.Tensor,
    split_axis: torch.Tensor,
    split_origin: torch.Tensor,
    gt_measures: torch.Tensor,
    sigma: float = 2.0,
    tau: float = 0.1,
    alpha: float = 0.01,
    temperature: float = 0.02,
) -> torch.Tensor:
    """Intersection loss (thesis eq. 7.3) with the soft measures of
    :func:`soft_intersection_measures`:
    ``MSE(d_L) + MSE(d_R) + α·(MSE(A_L) + MSE(A_R))``.

    Args:
        crown_points: ``[B, N, 3]`` predicted crown points in the unit cube of ``psi_context``.
        crown_normals: ``[B, N, 3]`` their unit normals.
        psi_context: ``[B, r, r, r]`` precomputed context (neighbour teeth) indicator field.
        split_axis, split_origin: ``[B, 3]`` (see :func:`soft_intersection_measures`).
        gt_measures: ``[B, 4]`` the same measures of the ground-truth crown.
    """
    _check_cloud(crown_points, "crown_points")
    if crown_normals.shape != crown_points.shape:
        raise ValueError("crown_normals must have the shape of crown_points")
    if gt_measures.dim() != 2 or gt_measures.shape != (crown_points.shape[0], 4):
        raise ValueError(f"gt_measures must be [B, 4], got {tuple(gt_measures.shape)}")
    res = psi_context.shape[1]
    psi_crown = dpsr(crown_points.clamp(0.0, 1.0 - 1e-6), crown_normals, res, sigma)
    pred = soft_intersection_measures(psi_crown, psi_context, split_axis, split_origin, tau, temperature)
    se = (pred - gt_measures) ** 2  # [B, 4]
    return se[:, 0].mean() + se[:, 1].mean() + alpha * (se[:, 2].mean() + se[:, 3].mean())

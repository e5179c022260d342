"""Shared numpy geometry helpers (no torch).

Conventions: points are ``(N, 3)`` float64 arrays in millimetres unless a docstring says otherwise;
faces are ``(F, 3)`` int64 vertex indices; indices returned are int64. All functions are pure and
deterministic; the ones that draw random numbers take a ``seed`` and use
``numpy.random.default_rng(seed)``.

The farthest point sampling and the closed-polyline resampling are part of the model contract
(``models-spec/crown-completion-v1.md`` §1.1 and §2.2); the Rust side reimplements them from that
text, so change them only together with the spec.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

F64 = NDArray[np.float64]
I64 = NDArray[np.int64]


def as_points(points: ArrayLike, name: str = "points") -> F64:
    """Return ``points`` as a C-contiguous ``(N, 3)`` float64 array or raise ``ValueError``."""
    arr = np.ascontiguousarray(np.asarray(points, dtype=np.float64))
    if arr.ndim != 2 or arr.shape[1] != 3:
        raise ValueError(f"{name} must have shape (N, 3), got {arr.shape}")
    return arr


def apply_linear(points: ArrayLike, matrix: ArrayLike) -> F64:
    """``points @ matrix.T`` for ``(..., 3)`` points and a ``(3, 3)`` matrix, evaluated as three
    broadcast multiply-adds (a tall-skinny BLAS matmul is ~10x slower on a busy 2-core machine)."""
    p = np.asarray(points, dtype=np.float64)
    m = np.asarray(matrix, dtype=np.float64)
    return p[..., 0:1] * m[:, 0] + p[..., 1:2] * m[:, 1] + p[..., 2:3] * m[:, 2]


def squared_distances_to(points: F64, q: F64) -> F64:
    """Squared Euclidean distances ``(N,)`` float64 from each row of ``points`` (N, 3) to ``q`` (3,).

    Evaluated exactly as the contract states: ``(px-qx)**2 + (py-qy)**2 + (pz-qz)**2``, summed left to
    right in float64 (no fused or pairwise summation), so that another implementation gets bit-equal
    values and therefore the same ties.
    """
    d = points - q
    return d[:, 0] * d[:, 0] + d[:, 1] * d[:, 1] + d[:, 2] * d[:, 2]


def farthest_point_sampling(points: ArrayLike, count: int) -> I64:
    """Deterministic farthest point sampling (contract §2.2).

    Args:
        points: ``(N, 3)`` coordinates (any unit; converted to float64), ``N >= 1``.
        count: number of indices wanted, ``>= 1``.

    Returns:
        ``(count,)`` int64 indices into ``points``. The first is 0; each next one is the arg-max of the
        running minimum squared distance to the already chosen points (ties: lowest index; chosen points
        are excluded, which matters only for duplicate points). When ``N < count`` all ``N`` indices
        are produced in FPS order and that order is repeated cyclically up to ``count``.

    Raises:
        ValueError: for an empty point set or ``count < 1``.
    """
    pts = as_points(points)
    n = pts.shape[0]
    if n == 0:
        raise ValueError("farthest_point_sampling: empty point set")
    if count < 1:
        raise ValueError(f"farthest_point_sampling: count must be >= 1, got {count}")
    k = min(n, count)
    order = np.empty(k, dtype=np.int64)
    xs, ys, zs = (np.ascontiguousarray(pts[:, c]) for c in range(3))
    running = np.full(n, np.inf, dtype=np.float64)
    dx = np.empty(n)
    dy = np.empty(n)
    current = 0
    for i in range(k):
        order[i] = current
        if i + 1 == k:
            break
        np.subtract(xs, xs[current], out=dx)
        np.subtract(ys, ys[current], out=dy)
        np.multiply(dx, dx, out=dx)
        np.multiply(dy, dy, out=dy)
        np.add(dx, dy, out=dx)
        np.subtract(zs, zs[current], out=dy)
        np.multiply(dy, dy, out=dy)
        np.add(dx, dy, out=dx)  # (dx^2 + dy^2) + dz^2, left to right
        np.minimum(running, dx, out=running)
        running[current] = -1.0  # chosen points never win again (matters for duplicates)
        current = int(np.argmax(running))  # numpy argmax returns the lowest index among ties
    if k == count:
        return order
    return order[np.arange(count) % k]


def polyline_segment_lengths(points: ArrayLike, closed: bool = True) -> F64:
    """Lengths ``(N,)`` (closed) or ``(N-1,)`` (open) of the segments of a polyline ``(N, 3)``.

    For a closed polyline the last entry is the closing segment from point ``N-1`` back to point 0.
    """
    pts = as_points(points)
    nxt = np.roll(pts, -1, axis=0) if closed else pts[1:]
    cur = pts if closed else pts[:-1]
    d = nxt - cur
    return np.sqrt(d[:, 0] * d[:, 0] + d[:, 1] * d[:, 1] + d[:, 2] * d[:, 2])


def resample_closed_polyline(points: ArrayLike, count: int) -> F64:
    """Resample a closed polyline at equal arc-length spacing (contract §1.1).

    Args:
        points: ``(N, 3)`` ordered vertices, ``N >= 2``; the curve is closed (point ``N-1`` joins 0).
        count: number of output points ``M >= 1``.

    Returns:
        ``(M, 3)`` float64. With segment ``i`` from ``p[i]`` to ``p[(i+1) % N]`` of length ``L_i``,
        cumulative starts ``S_0 = 0, S_{i+1} = S_i + L_i`` and total ``L = S_N``, output ``k`` is at
        arc length ``t_k = k * L / M``: on the segment ``i`` = the largest index with ``S_i <= t_k``
        and ``L_i > 0``, at ``p[i] + ((t_k - S_i) / L_i) * (p[i+1] - p[i])``. Output 0 is ``p[0]``.

    Raises:
        ValueError: fewer than 2 points or a curve of zero length.
    """
    pts = as_points(points)
    n = pts.shape[0]
    if n < 2:
        raise ValueError("resample_closed_polyline: need at least 2 points")
    seg = polyline_segment_lengths(pts, closed=True)
    starts = np.zeros(n, dtype=np.float64)
    for i in range(1, n):  # sequential cumulative sum (same rounding as a plain loop)
        starts[i] = starts[i - 1] + seg[i - 1]
    total = starts[-1] + seg[-1]
    if not total > 0.0:
        raise ValueError("resample_closed_polyline: the polyline has zero length")
    t = np.arange(count, dtype=np.float64) * total / count
    out = np.empty((count, 3), dtype=np.float64)
    valid = np.nonzero(seg > 0.0)[0]
    # largest valid segment index i with starts[i] <= t
    pos = np.searchsorted(starts[valid], t, side="right") - 1
    pos = np.clip(pos, 0, valid.size - 1)
    seg_idx = valid[pos]
    frac = (t - starts[seg_idx]) / seg[seg_idx]
    a = pts[seg_idx]
    b = pts[(seg_idx + 1) % n]
    out[:] = a + frac[:, None] * (b - a)
    out[0] = pts[0]
    return out


def resample_polyline_spacing(points: ArrayLike, spacing: float, min_points: int = 16) -> F64:
    """Resample a closed polyline ``(N, 3)`` to about ``spacing`` (same unit) between points.

    Returns ``(M, 3)`` float64 with ``M = max(min_points, round(length / spacing))``.
    """
    pts = as_points(points)
    length = float(polyline_segment_lengths(pts, closed=True).sum())
    m = max(min_points, int(round(length / spacing)))
    return resample_closed_polyline(pts, m)


def signed_area_xy(points: ArrayLike) -> float:
    """Signed area of the closed polygon ``(N, 3)`` projected on its first two coordinates.

    Shoelace formula ``0.5 * sum(x_i * y_{i+1} - x_{i+1} * y_i)``; positive = counter-clockwise seen
    from +z.
    """
    pts = as_points(points)
    x, y = pts[:, 0], pts[:, 1]
    xn, yn = np.roll(x, -1), np.roll(y, -1)
    return 0.5 * float(np.sum(x * yn - xn * y))


def triangle_areas(vertices: ArrayLike, faces: ArrayLike) -> F64:
    """Areas ``(F,)`` float64 (unit²) of the triangles ``faces`` (F, 3) over ``vertices`` (V, 3)."""
    v = as_points(vertices, "vertices")
    f = np.asarray(faces, dtype=np.int64)
    cross = np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]])
    return 0.5 * np.linalg.norm(cross, axis=1)


def face_normals(vertices: ArrayLike, faces: ArrayLike) -> tuple[F64, NDArray[np.bool_]]:
    """Unit face normals ``(F, 3)`` (right-hand rule on the vertex order) and a validity mask ``(F,)``.

    Degenerate (zero-area) faces get a zero normal and ``False`` in the mask.
    """
    v = as_points(vertices, "vertices")
    f = np.asarray(faces, dtype=np.int64)
    cross = np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]])
    norm = np.linalg.norm(cross, axis=1)
    valid = norm > 1e-300
    out = np.zeros_like(cross)
    out[valid] = cross[valid] / norm[valid, None]
    return out, valid


def vertex_normals(vertices: ArrayLike, faces: ArrayLike) -> tuple[F64, NDArray[np.bool_]]:
    """Area-weighted unit vertex normals ``(V, 3)`` and a validity mask ``(V,)``.

    Each vertex normal is the normalised sum of the (unnormalised, i.e. area-weighted) cross products
    of its incident faces. Vertices without faces, or whose sum vanishes, get a zero normal and
    ``False``.
    """
    v = as_points(vertices, "vertices")
    f = np.asarray(faces, dtype=np.int64)
    cross = np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]])
    acc = np.zeros_like(v)
    for c in range(3):
        np.add.at(acc, f[:, c], cross)
    norm = np.linalg.norm(acc, axis=1)
    valid = norm > 1e-300
    out = np.zeros_like(acc)
    out[valid] = acc[valid] / norm[valid, None]
    return out, valid


def sample_surface(
    vertices: ArrayLike, faces: ArrayLike, count: int, seed: int
) -> tuple[F64, F64, I64]:
    """Area-weighted uniform random points on a triangle mesh, with the face normals there.

    Method: choose faces with probability proportional to area, then a uniform point in the triangle
    by the square-root barycentric rule (Osada et al. 2002, "Shape distributions").

    Args:
        vertices: ``(V, 3)``; faces: ``(F, 3)`` int; count: number of samples; seed: RNG seed.

    Returns:
        points ``(count, 3)`` float64, normals ``(count, 3)`` float64 unit (right-hand rule of the
        face winding), face index ``(count,)`` int64.

    Raises:
        ValueError: when the mesh has no area.
    """
    v = as_points(vertices, "vertices")
    f = np.asarray(faces, dtype=np.int64)
    areas = triangle_areas(v, f)
    total = float(areas.sum())
    if not total > 0.0:
        raise ValueError("sample_surface: mesh has zero area")
    rng = np.random.default_rng(seed)
    cdf = np.cumsum(areas)
    fi = np.searchsorted(cdf, rng.random(count) * cdf[-1], side="right")
    fi = np.minimum(fi, f.shape[0] - 1).astype(np.int64)
    r1 = np.sqrt(rng.random(count))
    r2 = rng.random(count)
    a, b, c = v[f[fi, 0]], v[f[fi, 1]], v[f[fi, 2]]
    pts = (1.0 - r1)[:, None] * a + (r1 * (1.0 - r2))[:, None] * b + (r1 * r2)[:, None] * c
    fn, _ = face_normals(v, f)
    return pts, fn[fi], fi


def bounding_box(points: ArrayLike) -> tuple[F64, F64]:
    """Axis-aligned bounding box ``(lo (3,), hi (3,))`` of ``(N, 3)`` points, ``N >= 1``."""
    pts = as_points(points)
    if pts.shape[0] == 0:
        raise ValueError("bounding_box: empty point set")
    return pts.min(axis=0), pts.max(axis=0)


def bounding_box_extent(points: ArrayLike) -> float:
    """Largest side length of the axis-aligned bounding box of ``(N, 3)`` points (same unit)."""
    lo, hi = bounding_box(points)
    return float(np.max(hi - lo))


def rotation_matrix(rotvec: ArrayLike) -> F64:
    """Rotation matrix ``(3, 3)`` of a rotation vector ``(3,)`` (axis × angle in radians, Rodrigues)."""
    r = np.asarray(rotvec, dtype=np.float64)
    angle = float(np.linalg.norm(r))
    if angle < 1e-15:
        return np.eye(3)
    k = r / angle
    kx = np.array([[0.0, -k[2], k[1]], [k[2], 0.0, -k[0]], [-k[1], k[0], 0.0]])
    return np.eye(3) + np.sin(angle) * kx + (1.0 - np.cos(angle)) * (kx @ kx)


def closest_points_on_triangles(p: ArrayLike, a: ArrayLike, b: ArrayLike, c: ArrayLike) -> F64:
    """Closest points ``(N, 3)`` on triangles ``(a[i], b[i], c[i])`` to points ``p[i]`` (all ``(N, 3)``).

    Region-based method of Ericson, "Real-Time Collision Detection", §5.1.5, vectorised.
    """
    p, a, b, c = (np.asarray(x, dtype=np.float64) for x in (p, a, b, c))
    ab, ac, ap = b - a, c - a, p - a
    d1 = np.einsum("ij,ij->i", ab, ap)
    d2 = np.einsum("ij,ij->i", ac, ap)
    bp = p - b
    d3 = np.einsum("ij,ij->i", ab, bp)
    d4 = np.einsum("ij,ij->i", ac, bp)
    cp = p - c
    d5 = np.einsum("ij,ij->i", ab, cp)
    d6 = np.einsum("ij,ij->i", ac, cp)
    va = d3 * d6 - d5 * d4
    vb = d5 * d2 - d1 * d6
    vc = d1 * d4 - d3 * d2
    denom = va + vb + vc
    with np.errstate(divide="ignore", invalid="ignore"):
        v = np.where(denom != 0, vb / denom, 0.0)
        w = np.where(denom != 0, vc / denom, 0.0)
    out = a + v[:, None] * ab + w[:, None] * ac  # interior by default
    done = np.zeros(p.shape[0], dtype=bool)

    def put(mask: NDArray[np.bool_], value: F64) -> None:
        m = mask & ~done
        out[m] = value[m]
        done[m] = True

    put((d1 <= 0) & (d2 <= 0), a)
    put((d3 >= 0) & (d4 <= d3), b)
    with np.errstate(divide="ignore", invalid="ignore"):
        t_ab = np.where(d1 - d3 != 0, d1 / (d1 - d3), 0.0)
        put((vc <= 0) & (d1 >= 0) & (d3 <= 0), a + t_ab[:, None] * ab)
        put((d6 >= 0) & (d5 <= d6), c)
        t_ac = np.where(d2 - d6 != 0, d2 / (d2 - d6), 0.0)
        put((vb <= 0) & (d2 >= 0) & (d6 <= 0), a + t_ac[:, None] * ac)
        den_bc = (d4 - d3) + (d5 - d6)
        t_bc = np.where(den_bc != 0, (d4 - d3) / den_bc, 0.0)
        put((va <= 0) & ((d4 - d3) >= 0) & ((d5 - d6) >= 0), b + t_bc[:, None] * (c - b))
    return out


def closest_points_on_mesh(
    points: ArrayLike, vertices: ArrayLike, faces: ArrayLike, k: int = 8
) -> tuple[F64, F64, I64]:
    """Approximate closest points on a triangle mesh (no spatial index package needed).

    For each query point, the candidate triangles are those incident to its ``k`` nearest mesh
    vertices; exact point–triangle distances (:func:`closest_points_on_triangles`) decide among them.
    Exact when the closest triangle touches one of those vertices, which holds for meshes whose
    triangles are small compared with the distances queried.

    Args:
        points: ``(N, 3)``; vertices: ``(V, 3)``; faces: ``(F, 3)`` int; k: vertices per query.

    Returns:
        closest ``(N, 3)`` float64, distance ``(N,)`` float64, face index ``(N,)`` int64.
    """
    from scipy.spatial import cKDTree

    p = as_points(points)
    v = as_points(vertices, "vertices")
    f = np.asarray(faces, dtype=np.int64)
    k = min(k, v.shape[0])
    # vertex -> incident faces (CSR)
    flat = f.ravel()
    order = np.argsort(flat, kind="stable")
    counts = np.bincount(flat, minlength=v.shape[0])
    starts = np.concatenate([[0], np.cumsum(counts)])
    face_of = order // 3
    _, nn = cKDTree(v).query(p, k=k)
    nn = np.asarray(nn).reshape(p.shape[0], -1)
    q_idx, f_idx = [], []
    for col in range(nn.shape[1]):
        vid = nn[:, col]
        c = counts[vid]
        q_idx.append(np.repeat(np.arange(p.shape[0]), c))
        offs = np.concatenate([np.arange(s, s + n) for s, n in zip(starts[vid], c)]) if c.sum() else np.zeros(0, np.int64)
        f_idx.append(face_of[offs])
    qi = np.concatenate(q_idx)
    fi = np.concatenate(f_idx)
    cp = closest_points_on_triangles(p[qi], v[f[fi, 0]], v[f[fi, 1]], v[f[fi, 2]])
    d = np.linalg.norm(cp - p[qi], axis=1)
    best = np.full(p.shape[0], np.inf)
    np.minimum.at(best, qi, d)
    win = d <= best[qi]
    out_p = np.zeros_like(p)
    out_f = np.full(p.shape[0], -1, dtype=np.int64)
    out_p[qi[win]] = cp[win]
    out_f[qi[win]] = fi[win]
    return out_p, best, out_f

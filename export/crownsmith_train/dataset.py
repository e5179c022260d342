"""Training / evaluation tensors of case folders, cached to ``.npz``.

For every case folder under ``root`` (``*/case.json``, sorted by folder name) :func:`prepare_case`
computes, in the **model frame** of the contract (``settings.spec.scale_per_mm`` units per mm):

==================  ==================  ==========================================================
key                 shape, dtype        meaning
==================  ==================  ==========================================================
context             (2048, 6) f32       model input (``build_context``)
margin              (128, 3) f32        model input; also the GT margin line
gt_points           (G, 3) f32          area-weighted samples of ``crown_gt`` (G = 2048)
gt_normals          (G, 3) f32          their unit outward normals
gt_psi              (r, r, r) f32       GT DPSR grid, σ = 0, from D dense samples, manifest cube
antagonist          (K, 3) f32          FPS sample of the cropped antagonist (= first K context rows
                                        of the antagonist block, which are FPS-ordered)
ant_points          (A, 3) f32          dense antagonist surface samples near the crown (evaluation)
ant_normals         (A, 3) f32          their normals
fdi                 () i64              tooth FDI number (0 unknown)
==================  ==================  ==========================================================

The cache file name holds a hash of the settings, so changing ``gt_points`` or the grid
resolution recomputes it. Augmented copies (``augment_copies`` > 0) are extra cached entries made
from a random similarity of the whole case (thesis ranges: ±0.2 mm, ×0.8–1.2, ±0.35 rad).
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch

from .context import ContextSpec, build_context
from .data.case_io import Case, Mesh, read_case
from .dpsr import dpsr
from .geometry import rotation_matrix, sample_surface
from .manifest import DpsrCube

__all__ = ["DataSettings", "list_cases", "prepare_case", "load_cached", "warm_cache", "CrownDataset", "collate"]

CACHE_VERSION = 2
LEGACY_SPEC = ContextSpec(lingual_reference="master_all")
"""The context spec every cache was computed with before ``DataSettings.spec`` existed."""
ANT_DENSE = 2048


@dataclass(frozen=True)
class DataSettings:
    """What :func:`prepare_case` computes (part of the cache key)."""

    gt_points: int = 2048
    dense_gt_points: int = 20000
    antagonist_points: int = 512
    ant_dense_points: int = 6000
    dpsr_resolution: int = 32
    seed: int = 0
    intersection: bool = False  # also compute psi_context, split axis/origin and GT measures
    context_dense_points: int = 20000
    spec: ContextSpec = ContextSpec()  # the model contract's frame / context numbers (one source of truth)

    def key(self) -> str:
        d = asdict(self)
        if not self.intersection:  # keep the keys of caches written before the option existed
            d.pop("intersection")
            d.pop("context_dense_points")
        if self.spec == LEGACY_SPEC:  # caches written before the spec was part of the key used it
            d.pop("spec")
        blob = json.dumps({**d, "v": CACHE_VERSION}, sort_keys=True).encode()
        return hashlib.sha1(blob).hexdigest()[:10]


def list_cases(root: str | Path) -> list[Path]:
    """Case folders under ``root`` (those holding a ``case.json``), sorted by path."""
    root = Path(root)
    if (root / "case.json").exists():
        return [root]
    return sorted(p.parent for p in root.glob("*/case.json"))


def _surface_samples(mesh: Mesh, count: int, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """``count`` samples (mm) with unit normals of a mesh (area-weighted) or an oriented point set."""
    if not mesh.is_point_cloud:
        pts, nrm, _ = sample_surface(mesh.vertices, mesh.faces, count, seed)
        return pts, nrm
    if mesh.normals is None:
        raise ValueError("a point-set ground truth needs per-vertex normals")
    rng = np.random.default_rng(seed)
    idx = rng.choice(mesh.vertices.shape[0], size=count, replace=mesh.vertices.shape[0] < count)
    return mesh.vertices[idx], mesh.normals[idx]


def prepare_case(
    case: Case,
    settings: DataSettings = DataSettings(),
    spec: ContextSpec | None = None,
    cube: DpsrCube | None = None,
) -> dict[str, np.ndarray]:
    """All tensors of one case (see the module table). Raises ``ValueError`` without ``crown_gt``.

    ``spec`` defaults to ``settings.spec``; ``cube`` to the contract cube at that spec's scale."""
    spec = settings.spec if spec is None else spec
    cube = DpsrCube(scale_per_mm=spec.scale_per_mm) if cube is None else cube
    if case.crown_gt is None:
        raise ValueError(f"case {case.case_id}: no crown_gt (needed for training / evaluation)")
    mi = build_context(case, spec)
    fr = mi.frame
    gp, gn = _surface_samples(case.crown_gt, settings.gt_points, settings.seed)
    dp, dn = _surface_samples(case.crown_gt, settings.dense_gt_points, settings.seed + 1)
    dq = fr.to_model(dp).astype(np.float32)
    dnq = fr.dirs_to_model(dn).astype(np.float32)
    u = np.clip(cube.to_unit(dq), 0.0, 1.0 - 1e-6)
    with torch.no_grad():
        psi = dpsr(torch.from_numpy(u)[None], torch.from_numpy(dnq)[None], settings.dpsr_resolution, 0.0)[0]
    a0 = spec.master_points + spec.die_points
    ant = mi.context[a0 : a0 + min(settings.antagonist_points, spec.antagonist_points), :3]
    # dense antagonist surface near the crown, for the signed distance / penetration measures
    am = case.antagonist
    near = np.linalg.norm(am.vertices - fr.origin, axis=1) <= spec.crop_radius_mm
    if not am.is_point_cloud:
        keep = near[am.faces].all(axis=1)
        sub = Mesh(am.vertices, am.faces[keep]) if keep.any() else am
        ap, an = _surface_samples(sub, settings.ant_dense_points, settings.seed + 2)
    else:
        ap = am.vertices[near]
        an = am.normals[near] if am.normals is not None else np.zeros_like(ap)
    out_extra: dict[str, np.ndarray] = {}
    if settings.intersection:
        out_extra = intersection_targets(case, fr, dq, dnq, settings, cube)
    return {
        **out_extra,
        "context": mi.context.astype(np.float32),
        "margin": mi.margin.astype(np.float32),
        "gt_points": fr.to_model(gp).astype(np.float32),
        "gt_normals": fr.dirs_to_model(gn).astype(np.float32),
        "gt_psi": psi.numpy().astype(np.float32),
        "antagonist": ant.astype(np.float32),
        "ant_points": fr.to_model(ap).astype(np.float32),
        "ant_normals": fr.dirs_to_model(an).astype(np.float32),
        "fdi": np.asarray(case.tooth_fdi, dtype=np.int64),
    }


def intersection_targets(
    case: Case, frame: Any, crown_q: np.ndarray, crown_n: np.ndarray, settings: DataSettings, cube: DpsrCube
) -> dict[str, np.ndarray]:
    """Inputs of the intersection loss (thesis ch. 7) for one case, in the DPSR unit cube.

    ``psi_context`` ``(r, r, r)``: σ = 0 field of the master arch surface inside the cube (the die
    region excluded: master faces within 1 mm of the GT crown are dropped, so the field holds the
    neighbours); ``split_axis`` ``(3,)``: major principal axis of those samples (≈ along the arch);
    ``split_origin`` ``(3,)``: GT crown centroid; ``gt_measures`` ``(4,)``: the soft
    ``(d_L, d_R, A_L, A_R)`` of the GT crown (σ = 2 field, as for predictions).
    """
    from scipy.spatial import cKDTree

    from .losses import soft_intersection_measures

    m = case.master
    if m.is_point_cloud:
        raise ValueError(f"case {case.case_id}: the intersection targets need a meshed master arch")
    mq = frame.to_model(m.vertices)
    u_v = cube.to_unit(mq)
    inside = np.all((u_v > 0.0) & (u_v < 1.0), axis=1)
    d_crown, _ = cKDTree(crown_q).query(mq)
    keep = (inside & (d_crown > 1.0 * settings.spec.scale_per_mm))[m.faces].all(axis=1)  # 1 mm
    if keep.sum() < 10:
        keep = inside[m.faces].all(axis=1)
    p, n, _ = sample_surface(m.vertices, m.faces[keep], settings.context_dense_points, settings.seed + 3)
    u = np.clip(cube.to_unit(frame.to_model(p)), 0.0, 1.0 - 1e-6).astype(np.float32)
    nq = frame.dirs_to_model(n).astype(np.float32)
    res = settings.dpsr_resolution
    with torch.no_grad():
        psi_ctx = dpsr(torch.from_numpy(u)[None], torch.from_numpy(nq)[None], res, 0.0)
        uc = np.clip(cube.to_unit(crown_q), 0.0, 1.0 - 1e-6).astype(np.float32)
        psi_c = dpsr(torch.from_numpy(uc)[None], torch.from_numpy(crown_n)[None], res, 2.0)
        cen = u - u.mean(0)
        axis = np.linalg.eigh(cen.T @ cen)[1][:, -1].astype(np.float32)
        origin = uc.mean(0).astype(np.float32)
        gt = soft_intersection_measures(psi_c, psi_ctx, torch.from_numpy(axis)[None], torch.from_numpy(origin)[None])
    return {"psi_context": psi_ctx[0].numpy(), "split_axis": axis, "split_origin": origin,
            "gt_measures": gt[0].numpy().astype(np.float32)}


def random_similarity(rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray, float]:
    """Thesis augmentation: rotation ±0.35 rad per axis, translation ±0.2 mm, scale 0.8–1.2."""
    rot = np.eye(3)
    for axis in range(3):
        v = np.zeros(3)
        v[axis] = rng.uniform(-0.35, 0.35)
        rot = rotation_matrix(v) @ rot
    return rot, rng.uniform(-0.2, 0.2, size=3), float(rng.uniform(0.8, 1.2))


def load_cached(
    folder: Path,
    settings: DataSettings,
    cache_dir: Path | None = None,
    copy: int = 0,
) -> dict[str, np.ndarray]:
    """Tensors of one case folder (``copy`` > 0: an augmented copy), cached as ``.npz``."""
    cache_dir = cache_dir or folder.parent / ".cache"
    cache_dir.mkdir(parents=True, exist_ok=True)
    path = cache_dir / f"{folder.name}__{settings.key()}__{copy}.npz"
    if path.exists():
        with np.load(path) as z:
            return {k: z[k] for k in z.files}
    case = read_case(folder)
    if copy > 0:
        rng = np.random.default_rng([settings.seed, copy, int(hashlib.sha1(folder.name.encode()).hexdigest()[:8], 16)])
        rot, t, s = random_similarity(rng)
        case = case.transformed(rot, t, s)
    item = prepare_case(case, settings)
    tmp = path.with_name(path.name + ".tmp.npz")
    np.savez(tmp, **item)
    tmp.replace(path)
    return item


def _warm_one(args: tuple[str, DataSettings, str | None, int]) -> str:
    import torch as _torch

    _torch.set_num_threads(1)
    folder, settings, cache_dir, copy = args
    load_cached(Path(folder), settings, Path(cache_dir) if cache_dir else None, copy)
    return folder


def warm_cache(
    folders: list[Path], settings: DataSettings, copies: int = 0, cache_dir: Path | None = None, workers: int = 2
) -> int:
    """Compute the missing ``.npz`` caches of ``folders`` (and ``copies`` augmented copies each)
    in ``workers`` processes (1 torch thread each); returns how many were computed. Preparing a
    case (GT DPSR grid, and with the intersection loss two more grids) costs seconds, so on a
    2-core machine two processes halve the preparation time of a training run."""
    todo = []
    for f in folders:
        for c in range(copies + 1):
            cdir = cache_dir or f.parent / ".cache"
            if not (cdir / f"{f.name}__{settings.key()}__{c}.npz").exists():
                todo.append((str(f), settings, str(cache_dir) if cache_dir else None, c))
    if workers <= 1 or len(todo) <= 1:
        for t in todo:
            _warm_one(t)
        return len(todo)
    import multiprocessing as mp

    with mp.get_context("spawn").Pool(workers) as pool:
        for _ in pool.imap_unordered(_warm_one, todo):
            pass
    return len(todo)


def _split_of(name: str, val_fraction: float) -> str:
    h = int(hashlib.sha1(name.encode()).hexdigest()[:8], 16) / 0xFFFFFFFF
    return "val" if h < val_fraction else "train"


class CrownDataset(torch.utils.data.Dataset):
    """In-memory dataset of case folders.

    Args:
        root: folder of case folders.
        settings: what to compute per case.
        split: ``"all"``, ``"train"`` or ``"val"`` (deterministic hash split of folder names).
        val_fraction: share of folders in ``"val"``.
        augment_copies: extra augmented copies per case (train split only).
        cache_dir: where ``.npz`` files go (default ``root/.cache``).
        log: print progress while preparing.
    """

    def __init__(
        self,
        root: str | Path,
        settings: DataSettings = DataSettings(),
        split: str = "all",
        val_fraction: float = 0.1,
        augment_copies: int = 0,
        cache_dir: str | Path | None = None,
        log: bool = False,
    ) -> None:
        folders = list_cases(root)
        if not folders:
            raise FileNotFoundError(f"no case folders (*/case.json) under {root}; generate some with "
                                    "`crownsmith-train generate-data`")
        if split != "all":
            folders = [f for f in folders if _split_of(f.name, val_fraction) == split]
        self.folders = folders
        self.items: list[dict[str, np.ndarray]] = []
        copies = augment_copies if split in ("train", "all") else 0
        cdir = Path(cache_dir) if cache_dir else None
        for i, f in enumerate(folders):
            for c in range(copies + 1):
                self.items.append(load_cached(f, settings, cdir, c))
            if log and (i + 1) % 25 == 0:
                print(f"  prepared {i + 1}/{len(folders)} cases", flush=True)

    def __len__(self) -> int:
        return len(self.items)

    def __getitem__(self, i: int) -> dict[str, torch.Tensor]:
        return {k: torch.from_numpy(np.asarray(v)) for k, v in self.items[i].items()}


def collate(batch: list[dict[str, torch.Tensor]]) -> dict[str, Any]:
    """Stack the fixed-size keys; ``ant_points``/``ant_normals`` (variable size) stay lists, and
    ``ant_dense``/``ant_dense_n`` ``[B, ≤2048, 3]`` hold equal-size prefixes of them."""
    out: dict[str, Any] = {}
    for k in batch[0]:
        if k in ("ant_points", "ant_normals"):
            out[k] = [b[k] for b in batch]
        else:
            out[k] = torch.stack([b[k] for b in batch])
    # fixed-size dense antagonist samples (the first ANT_DENSE of the area-weighted random samples
    # are themselves a uniform sample) for the penetration loss
    n = min(ANT_DENSE, min(b["ant_points"].shape[0] for b in batch))
    if n > 0:
        out["ant_dense"] = torch.stack([b["ant_points"][:n] for b in batch])
        out["ant_dense_n"] = torch.stack([b["ant_normals"][:n] for b in batch])
    return out

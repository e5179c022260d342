"""Assemble a training case from two synthetic jaws (used by ``procedural`` and ``ssm``).

Steps: proximal contacts closed along each arch, bite (upper jaw moved vertically until the first contacts are ``gap_mm`` apart), gingiva band
per jaw, preparation of the chosen tooth (``prep.py``), scan surfaces (teeth above the gum + band),
optional crop around the die.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np
from numpy.typing import NDArray

from crownsmith_train.data.case_io import Case, Mesh
from crownsmith_train.data.dentition import (
    Tooth,
    arch_curve_from_teeth,
    arch_surface_mesh,
    bite_offset,
    close_contacts,
    is_upper,
    keep_faces,
    merge_meshes,
    settle_lower_teeth,
    settle_teeth,
)
from crownsmith_train.data.prep import PrepParams, prepare

F64 = NDArray[np.float64]


def crop_mesh(mesh: Mesh, centre: F64, radius_mm: float) -> Mesh:
    """Faces with all vertices within ``radius_mm`` of ``centre`` (vertex order kept)."""
    inside = np.linalg.norm(mesh.vertices - centre, axis=1) <= radius_mm
    if mesh.faces is None:
        return Mesh(mesh.vertices[inside], None, None if mesh.normals is None else mesh.normals[inside])
    return keep_faces(mesh, np.all(inside[mesh.faces], axis=1))


def assemble_case(
    upper: list[Tooth],
    lower: list[Tooth],
    fdi: int,
    rng: np.random.Generator,
    case_id: str,
    provenance: str,
    gap_mm: float | None = None,
    crop_mm: float = 0.0,
    tooth_grid: tuple[int, int] = (48, 32),
    scan_noise_mm: float = 0.01,
    prep_grid: tuple[int, int] | None = None,
    close: bool = True,
    min_rise_mm: float = 0.0,
    margin_above_mm: tuple[float, float] = (0.3, 0.8),
    prep_override: dict[str, float] | None = None,
) -> Case:
    """Build a :class:`Case` with the tooth ``fdi`` prepared.

    Args:
        upper, lower: the teeth of each jaw (scanner frame, mm), not yet in occlusion.
        fdi: the tooth to prepare (must be in ``upper`` or ``lower``).
        rng: randomness for the bite gap and the preparation parameters.
        gap_mm: distance of the first contacts (default: uniform 0.05–0.1 mm).
        crop_mm: when > 0, keep only the scan faces within this radius of the margin centroid.
        tooth_grid: (n_theta, n_phi) of the tooth meshes of the arches.
        scan_noise_mm: std of Gaussian noise added to the scan vertices (master, antagonist, die; the
            die shares the master's noisy vertices), not to the ground truth.
        prep_grid: (n_theta, n_rows) of the ground-truth crown grid (default: ``PrepParams``' 128 × 40;
            the anatomical crowns use a finer grid so that fissures survive the resampling).
        close: close the proximal contacts along each arch (``False`` keeps a real arrangement).
        min_rise_mm: ``PrepParams.min_rise_mm`` of the die (0 = off, the data of models 2.0–2.3).
        margin_above_mm: range of the margin's height above the gingiva line (uniform), mm.
        prep_override: ``PrepParams`` fields set after the parameters are drawn (the draw itself,
            and so the rest of the case, unchanged).
    """
    gap = float(rng.uniform(0.05, 0.1)) if gap_mm is None else gap_mm
    if close:
        upper = close_contacts(upper)
        lower = close_contacts(lower)
    dy = bite_offset(upper, lower, gap)
    upper = [t.translated(np.array([0.0, dy, 0.0])) for t in upper]
    upper = settle_teeth(upper, lower, gap)
    lower = settle_lower_teeth(upper, lower, gap)
    cu = arch_curve_from_teeth(upper)
    cl = arch_curve_from_teeth(lower)
    master_teeth, antag_teeth = (upper, lower) if is_upper(fdi) else (lower, upper)
    master_curve, antag_curve = (cu, cl) if is_upper(fdi) else (cl, cu)
    tooth = next((t for t in master_teeth if t.fdi == fdi), None)
    if tooth is None:
        raise ValueError(f"tooth {fdi} is not part of the generated dentition")
    params = PrepParams.sample(rng, margin_above_mm)
    if prep_grid is not None:
        params = replace(params, n_theta=prep_grid[0], n_rows=prep_grid[1])
    params = replace(params, min_rise_mm=min_rise_mm, **(prep_override or {}))
    prep = prepare(tooth, master_curve, params)
    band_m, teeth_m = arch_surface_mesh(master_teeth, master_curve, *tooth_grid, skip_fdi=fdi)
    band_a, teeth_a = arch_surface_mesh(antag_teeth, antag_curve, *tooth_grid)
    master = merge_meshes([band_m, teeth_m, prep.die])
    antagonist = merge_meshes([band_a, teeth_a])
    if scan_noise_mm > 0:  # scanner noise; also breaks the exact symmetries of the synthetic shapes
        for m in (master, antagonist):
            m.vertices = m.vertices + rng.normal(0.0, scan_noise_mm, m.vertices.shape)
    n_die = prep.die.vertices.shape[0]
    die_start = master.vertices.shape[0] - n_die  # the die is the last part of the master arch
    die = Mesh(master.vertices[die_start:].copy(), prep.die.faces, prep.die.normals)
    if crop_mm > 0:
        c = prep.margin.mean(axis=0)
        master = crop_mesh(master, c, crop_mm)
        antagonist = crop_mesh(antagonist, c, crop_mm)
    return Case(
        case_id=case_id,
        tooth_fdi=fdi,
        master=master,
        antagonist=antagonist,
        die=die,
        margin=prep.margin,
        crown_gt=prep.crown_gt,
        provenance=provenance,
        extra={"generator": {"bite_gap_mm": gap, "crop_mm": crop_mm}},
    )

"""Write the cross-language context fixture ``tests/data/context_fixture/``.

Cases: the PLY case under both ``frame.lingual_reference`` values, and an STL variant (``stl/``) whose die
is a binary STL triangle soup (welded on reading, contract §1).

The folder holds a small procedural case (``crownsmith-case/1``, arches cropped around the die, all
three scans written as PLY point clouds — vertices only — to keep it small; no ground truth) and
``expected.json``: the model frame, the chosen vertex indices per block (into the original vertex
arrays of ``master_arch.ply``, ``die.ply`` and ``antagonist_arch.ply``), and the full ``context``
(2048 × 6) and ``margin`` (128 × 3) float32 arrays as nested lists (each value is the float32 number
written as the shortest decimal that reads back to the same float64, so it round-trips exactly).
The Rust context builder must reproduce the indices exactly and the coordinates within 1e-6.

The case is chosen so that the test is not decided by rounding: no vertex lies within 1e-6 mm of the
crop sphere, the lingual projection is far from its 1 mm threshold, and every FPS step wins by a
relative margin above 1e-9 (these are checked and written to ``expected.json`` under ``robustness``).

Regenerate (from the repository root)::

    .venv/bin/python -m crownsmith_train.data.fixture               # the context fixture
    .venv/bin/python -m crownsmith_train.data.fixture --sample-case # tests/data/sample_case (needs the SSM)
"""

from __future__ import annotations

import argparse
import json
import shutil
from pathlib import Path

import numpy as np

from crownsmith_train.context import BLOCKS, ContextSpec, build_context, crop_indices
from crownsmith_train.data.case_io import read_case, write_case
from crownsmith_train.geometry import squared_distances_to

DEFAULT_OUT = Path(__file__).resolve().parents[3] / "tests" / "data" / "context_fixture"
FIXTURE_FDI = 43  # a canine: both lingual references sit far from their 1 mm threshold on a 22 mm crop
FIXTURE_SEED = 7
CROP_MM = 22.0


def _fps_margins(points: np.ndarray, count: int) -> float:
    """Smallest relative gap between the winner and the runner-up over the FPS steps."""
    n = points.shape[0]
    running = np.full(n, np.inf)
    current = 0
    worst = np.inf
    for i in range(min(n, count) - 1):
        running = np.minimum(running, squared_distances_to(points, points[current]))
        running[current] = -1.0
        order = np.argsort(-running, kind="stable")
        best, second = running[order[0]], running[order[1]] if n > 1 else -1.0
        if second >= 0:
            worst = min(worst, (best - second) / max(best, 1e-300))
        current = int(order[0])
    return float(worst)


def robustness(case, spec: ContextSpec) -> dict:
    """Distances from the decision thresholds of the contract for this case."""
    mi = build_context(case, spec)
    c = mi.frame.origin
    out = {}
    for name, mesh in (("master", case.master), ("die", case.die), ("antagonist", case.antagonist)):
        d = np.sqrt(squared_distances_to(mesh.vertices, c))
        out[f"{name}_min_distance_to_crop_sphere_mm"] = float(np.min(np.abs(d - spec.crop_radius_mm)))
        idx = crop_indices(mesh.vertices, c, spec.crop_radius_mm)
        count = {"master": spec.master_points, "die": spec.die_points, "antagonist": spec.antagonist_points}[name]
        out[f"{name}_cropped_vertices"] = int(idx.size)
        out[f"{name}_fps_min_relative_win"] = _fps_margins(mesh.vertices[idx], count)
    g = case.master.vertices.mean(axis=0)
    z = mi.frame.rotation[2]
    h = (g - c) - np.dot(g - c, z) * z
    if spec.lingual_reference == "crop_tangent":
        # the side test |(g − c)·y| against the threshold, and the eigen-gap of the crop's PCA
        out["lingual_projection_mm"] = float(abs(np.dot(g - c, mi.frame.rotation[1])))
        idx = crop_indices(case.master.vertices, c, spec.crop_radius_mm)
        p = case.master.vertices[idx]
        w = np.linalg.eigvalsh(np.cov((p - p.mean(0)).T, bias=True))
        out["crop_pca_major_relative_gap"] = float((w[2] - w[1]) / w[2])
    else:
        out["lingual_projection_mm"] = float(np.linalg.norm(h))
    return out


def _expectation(case, spec: ContextSpec) -> dict:
    """Frame, indices, tensors and robustness of ``case`` under ``spec`` (raises near a decision threshold)."""
    mi = build_context(case, spec)
    rob = robustness(case, spec)
    if rob["lingual_projection_mm"] < spec.min_lingual_projection_mm + 0.5:
        raise RuntimeError("fixture too close to the lingual-axis fallback threshold; pick another seed")
    for name in BLOCKS:
        if rob[f"{name}_min_distance_to_crop_sphere_mm"] < 1e-6 or rob[f"{name}_fps_min_relative_win"] < 1e-9 \
                or rob.get("crop_pca_major_relative_gap", 1.0) < 1e-3:
            raise RuntimeError(f"fixture {name} block too close to a tie; pick another seed")
    return {
        "spec": {**spec.to_manifest()},
        "frame": {
            "origin_mm": [float(v) for v in mi.frame.origin],
            "rotation_rows_xyz": [[float(v) for v in row] for row in mi.frame.rotation],
            "scale_per_mm": mi.frame.scale,
        },
        "indices": {name: mi.indices[name].tolist() for name in BLOCKS},
        "margin_mm": [[float(v) for v in row] for row in mi.margin_mm],
        "context": [[float(v) for v in row] for row in mi.context],
        "margin": [[float(v) for v in row] for row in mi.margin],
        "robustness": rob,
    }


def write_stl(vertices: np.ndarray, faces: np.ndarray, path: Path) -> None:
    """Binary STL (float32, facet normals from the corners), as a CAD export writes it: 3 corners per facet."""
    t = np.asarray(vertices, np.float32)[np.asarray(faces, np.int64)]
    n = np.cross(t[:, 1] - t[:, 0], t[:, 2] - t[:, 0])
    ln = np.linalg.norm(n, axis=1, keepdims=True)
    n = np.where(ln > 0, n / np.where(ln > 0, ln, 1), 0).astype(np.float32)
    rec = np.zeros(len(t), dtype=[("n", "<f4", 3), ("v", "<f4", (3, 3)), ("attr", "<u2")])
    rec["n"], rec["v"] = n, t
    with open(path, "wb") as fh:
        fh.write(b"crownsmith context fixture (binary STL)".ljust(80, b" "))
        fh.write(np.uint32(len(t)).tobytes())
        fh.write(rec.tobytes())


def write_fixture(out: Path, fdi: int = FIXTURE_FDI, seed: int = FIXTURE_SEED) -> dict:
    """Generate the case, write it and ``expected.json`` to ``out`` (replaced); return the expectation.

    The top level of ``expected.json`` is the PLY case under ``lingual_reference = master_all`` (the frame
    of models ≤ 1.x); ``variants`` holds the same case under ``crop_tangent`` and an STL case
    (``stl/``: the die as a binary STL triangle soup, welded on reading) under ``crop_tangent``.
    """
    from dataclasses import replace

    from crownsmith_train.data.procedural import generate_case

    spec_all = ContextSpec(lingual_reference="master_all")
    spec_crop = replace(spec_all, lingual_reference="crop_tangent")
    case = generate_case(fdi, seed, case_id="context-fixture", crop_mm=CROP_MM)
    case.provenance = (f"crownsmith procedural generator v1 (seed {seed}, tooth {fdi}), arches cropped to "
                       f"{CROP_MM:g} mm around the margin centroid; cross-language context fixture")
    die_faces = case.die.faces
    die_vertices = case.die.vertices.copy()
    # point clouds keep the folder small; the context uses vertices only
    for m in (case.master, case.antagonist, case.die):
        m.faces = None
        m.normals = None
    case.crown_gt = None
    if out.exists():
        shutil.rmtree(out)
    write_case(case, out)
    # the STL variant: same master / antagonist point clouds and margin, the die as an STL soup
    stl_dir = out / "stl"
    stl_dir.mkdir()
    for name in ("master_arch.ply", "antagonist_arch.ply", "margin_line.xyz"):
        shutil.copyfile(out / name, stl_dir / name)
    meta = json.loads((out / "case.json").read_text())
    meta["die"] = "die.stl"
    meta["case_id"] = "context-fixture-stl"
    (stl_dir / "case.json").write_text(json.dumps(meta, indent=2) + "\n")
    # the first 1500 die facets keep the folder small (the crop and FPS need no closed die)
    write_stl(die_vertices, np.asarray(die_faces)[:1500], stl_dir / "die.stl")

    case = read_case(out)  # what the Rust side reads: float32 vertices, float64 margin
    main = _expectation(case, spec_all)
    stl_case = read_case(stl_dir)
    n_corners = 3 * min(1500, int(np.asarray(die_faces).shape[0]))
    # variants carry no ``context`` tensor (it is the frame applied to the indexed vertices; the top level
    # checks that step) to keep the folder small
    variants = [
        {"name": "crop_tangent", "case": ".", **_expectation(case, spec_crop)},
        {"name": "stl_die_crop_tangent", "case": "stl", **_expectation(stl_case, spec_crop),
         "die_vertices_welded": int(stl_case.die.vertices.shape[0]), "die_stl_corners": n_corners},
    ]
    for v in variants:
        del v["context"]
    if not stl_case.die.vertices.shape[0] < n_corners:
        raise RuntimeError("the STL die did not weld: no shared corners")
    expected = {
        "contract": "crown-completion-v1",
        "case": ".",
        **main,
        "variants": variants,
        "tolerance": {"indices": "exact", "context": 1e-6, "margin": 1e-6, "frame": 1e-9},
        "regenerate": "python -m crownsmith_train.data.fixture --out tests/data/context_fixture",
    }
    (out / "expected.json").write_text(json.dumps(expected) + "\n")
    return expected


SAMPLE_OUT = Path(__file__).resolve().parents[3] / "tests" / "data" / "sample_case"
SAMPLE_FDI = 36
SAMPLE_SEED = 2026
SAMPLE_TOOTH_GRID = (32, 24)


def write_sample_case(out: Path = SAMPLE_OUT, seed: int = SAMPLE_SEED) -> Path:
    """The README demo case: an SSM-generated lower first molar (FDI 36), whole arches.

    The arches are not cropped: the contract's lingual axis (§1.4) uses the centroid of the whole
    master scan, and a 25 mm crop around a molar turns the model frame by ~40° about z compared with the
    whole arch the model is trained on. The folder is kept under 2 MB by meshing the other teeth on a
    coarser 32 × 24 polar grid instead.
    """
    from crownsmith_train.data import ssm

    case = ssm.generate_case(SAMPLE_FDI, seed, case_id=f"sample-ssm-{SAMPLE_FDI}", tooth_grid=SAMPLE_TOOTH_GRID)
    case.provenance = (
        f"synthetic: crownsmith SSM generator v1 (seed {seed}, tooth {SAMPLE_FDI}) from the teeth SSM of "
        "'3D Teeth Reconstruction from Five Intra-oral Images' (CHEN Yizhou 2023, MIT; built from ~130 "
        "orthodontic patients); synthetic bite, gingiva band and preparation; whole arches, other teeth meshed "
        f"on a {SAMPLE_TOOTH_GRID[0]}x{SAMPLE_TOOTH_GRID[1]} polar grid. Regenerate: python -m crownsmith_train.data.fixture --sample-case"
    )
    if out.exists():
        shutil.rmtree(out)
    write_case(case, out)
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m crownsmith_train.data.fixture", description=__doc__.splitlines()[0])
    ap.add_argument("--out", default=str(DEFAULT_OUT), help=f"output folder (default {DEFAULT_OUT})")
    ap.add_argument("--seed", type=int, default=FIXTURE_SEED)
    ap.add_argument("--fdi", type=int, default=FIXTURE_FDI)
    ap.add_argument("--sample-case", action="store_true",
                    help=f"write the README sample case (SSM, FDI 36) to {SAMPLE_OUT} instead")
    args = ap.parse_args(argv)
    if args.sample_case:
        out = write_sample_case()
        size = sum(p.stat().st_size for p in out.iterdir())
        print(f"wrote {out} ({size / 1024:.0f} KiB)")
        return 0
    exp = write_fixture(Path(args.out), args.fdi, args.seed)
    size = sum(p.stat().st_size for p in Path(args.out).iterdir())
    print(f"wrote {args.out} ({size / 1024:.0f} KiB); robustness: {json.dumps(exp['robustness'])}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

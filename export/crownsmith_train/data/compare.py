"""``crownsmith-train compare``: generated crowns next to the real ones, one column per case.

Reads case folders that have a ``crown_gt`` and the crowns ``crownsmith batch --out OUT`` wrote for
them (``OUT/cases/<case>/crown.stl``), and draws per case the real crown and the generated one from
the occlusal side and from buccal, shaded, in the case's model frame (``context.compute_frame``: x
mesio-distal, y lingual, z occlusal; mm, origin at the margin centroid), all panels at one scale. The
generated solid's intaglio faces away from both views and is culled with the other back faces.

Example::

    crownsmith batch --cases generated/heldout-real --out out/heldout
    crownsmith-train compare --cases generated/heldout-real --crowns out/heldout --out out/compare.png \\
        --fdi 11,13,15,16,36,46
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

from crownsmith_train.context import ContextSpec, compute_frame
from crownsmith_train.data.case_io import CaseError, read_case, read_mesh
from crownsmith_train.data.sheet import VIEWS, draw_mesh

HALF_MM = 7.0
"""Half the side of every panel, mm (a molar crown is ≈ 11 mm wide)."""


def _panels(case_dir: Path, crown_path: Path, spec: ContextSpec) -> list[tuple[str, np.ndarray, np.ndarray]]:
    case = read_case(case_dir)
    if case.crown_gt is None:
        raise CaseError(f"{case_dir}: no crown_gt to compare with")
    frame, _ = compute_frame(case, spec)
    crown = read_mesh(crown_path)
    out = []
    for who, mesh in (("real", case.crown_gt), ("generated", crown)):
        if mesh.faces is None:
            raise CaseError(f"{who} crown of {case_dir.name} has no faces")
        local = frame.dirs_to_model(mesh.vertices - frame.origin)  # rotation only: mm
        out.append((who, local, mesh.faces))
    return out


def compare_sheet(cases: Path, crowns: Path, out: Path, fdis: list[int] | None = None,
                  spec: ContextSpec | None = None, dpi: int = 90) -> list[str]:
    """Write the sheet to ``out``; returns the case ids drawn (sorted, those with both crowns)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    spec = spec or ContextSpec(lingual_reference="crop_tangent")
    chosen = []
    for d in sorted(p for p in cases.iterdir() if (p / "case.json").is_file()):
        crown = crowns / "cases" / d.name / "crown.stl"
        if not crown.is_file():
            continue
        fdi = read_case(d).tooth_fdi
        if fdis is None or fdi in fdis:
            chosen.append((d, crown, fdi))
    if not chosen:
        raise CaseError(f"no case under {cases} has a crown under {crowns}/cases/<case>/crown.stl"
                        + ("" if fdis is None else f" and an FDI in {fdis}"))
    rows = [("real", "occlusal"), ("generated", "occlusal"), ("real", "side"), ("generated", "side")]
    fig, axes = plt.subplots(len(rows), len(chosen), figsize=(2.3 * len(chosen), 2.3 * len(rows)), squeeze=False)
    for j, (d, crown, fdi) in enumerate(chosen):
        meshes = {who: (v, f) for who, v, f in _panels(d, crown, spec)}
        for i, (who, view) in enumerate(rows):
            v, f = meshes[who]
            vd, up, light = VIEWS[view]
            ax = axes[i, j]
            draw_mesh(ax, v, f, vd, up, light, HALF_MM)
            ax.set_title(f"{fdi} {who}, {'occlusal' if view == 'occlusal' else 'buccal'}", fontsize=8)
    fig.suptitle(f"real crowns (reference dentition 1) and generated ones, model frame, panels {2 * HALF_MM:.0f} mm wide",
                 fontsize=9)
    fig.tight_layout()
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=dpi)
    plt.close(fig)
    return [d.name for d, _, _ in chosen]


def main(argv: list[str]) -> int:
    from crownsmith_train.data.generate import parse_fdi

    ap = argparse.ArgumentParser(prog="crownsmith-train compare",
                                 description="PNG of generated crowns next to the real ones (occlusal and buccal views).",
                                 epilog="example: crownsmith-train compare --cases generated/heldout-real "
                                        "--crowns out/heldout --out out/compare.png --fdi 11,16,36")
    ap.add_argument("--cases", type=Path, required=True, help="folder of case folders with crown_gt")
    ap.add_argument("--crowns", type=Path, required=True, help="the --out folder of `crownsmith batch` on those cases")
    ap.add_argument("--out", type=Path, required=True, help="PNG to write")
    ap.add_argument("--fdi", type=parse_fdi, default=None, help="only these teeth, e.g. 11,16,36 (default: all)")
    args = ap.parse_args(argv)
    try:
        drawn = compare_sheet(args.cases, args.crowns, args.out, args.fdi)
    except (CaseError, FileNotFoundError, ValueError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    print(f"wrote {args.out} ({len(drawn)} cases)")
    return 0

"""``crownsmith-train render --case DIR -o file.png``: draw a case folder with matplotlib.

Four panels: the whole setup from the side (master grey, antagonist blue, die orange, crown green),
the master arch seen occlusally, the die with its margin line (red), and the ground-truth crown against
the antagonist seen from the side, close up. Views are taken in the case's model frame
(``context.compute_frame``), so they are comparable between cases.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from crownsmith_train.data.case_io import Case, CaseError, Mesh, read_case

COLOURS = {"master": (0.78, 0.76, 0.72), "antagonist": (0.45, 0.62, 0.85), "die": (0.95, 0.6, 0.25),
           "crown": (0.35, 0.8, 0.45)}


def _triangles(mesh: Mesh, pts: NDArray, colour: tuple[float, float, float], view: NDArray,
               box: float | None) -> tuple[NDArray, NDArray]:
    """Triangles ``(T, 3, 3)`` of ``mesh`` (vertices ``pts``) inside ``|coord| < box`` and their shaded colours."""
    assert mesh.faces is not None
    faces = mesh.faces
    if box is not None:
        near = np.all(np.abs(pts) < box, axis=1)
        faces = faces[np.all(near[faces], axis=1)]
    tri = pts[faces]
    n = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    n /= np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-12)
    light = np.abs(n @ view) * 0.75 + 0.25
    col = np.clip(np.asarray(colour)[None, :] * light[:, None], 0, 1)
    return tri, col


def render_case(case: Case, out: str | Path, max_faces: int = 60000, dpi: int = 110) -> None:
    """Write a PNG with four views of ``case`` to ``out``."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from mpl_toolkits.mplot3d.art3d import Poly3DCollection

    from crownsmith_train.context import compute_frame

    frame, margin_mm = compute_frame(case)

    def to_f(m: Mesh) -> NDArray:
        return frame.to_model(m.vertices) * 10.0  # model frame in mm (scale removed)

    parts = {"master": case.master, "antagonist": case.antagonist, "die": case.die}
    if case.crown_gt is not None and not case.crown_gt.is_point_cloud:
        parts["crown"] = case.crown_gt
    loc = {k: to_f(m) for k, m in parts.items()}
    marg = frame.to_model(margin_mm) * 10.0
    fig = plt.figure(figsize=(14, 11))
    panels = [
        ("side (buccal) view, whole setup", ["master", "antagonist", "crown"], (5, -90), 32.0),
        ("master arch, occlusal view", ["master"], (90, -90), 32.0),
        ("die + margin line", ["die"], (35, -60), 7.0),
        ("GT crown vs antagonist (close)", ["master", "antagonist", "crown"], (8, -90), 9.0),
    ]
    for k, (title, names, (elev, azim), half) in enumerate(panels):
        ax = fig.add_subplot(2, 2, k + 1, projection="3d")
        el, az = np.radians(elev), np.radians(azim)
        view = np.array([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)])
        tris, cols = [], []
        for name in names:
            if name not in parts or parts[name].is_point_cloud:
                continue
            t, c = _triangles(parts[name], loc[name], COLOURS[name], view, half * 1.3 if half < 20 else None)
            tris.append(t)
            cols.append(c)
        if tris:
            tri = np.concatenate(tris)
            col = np.concatenate(cols)
            if len(tri) > max_faces:  # keep the faces nearest to the viewer (they hide the others)
                keep = np.argsort(-(tri.mean(axis=1) @ view))[:max_faces]
                tri, col = tri[keep], col[keep]
            # one collection so that matplotlib depth-sorts all meshes together
            ax.add_collection3d(Poly3DCollection(tri, facecolors=col, edgecolors="none"))
        if "die" in names or half < 20:
            ax.plot(*np.vstack([marg, marg[:1]]).T, color="red", lw=1.5)
        cx = 0.0 if half < 20 else 0.0
        cy = 0.0 if half < 20 else float(np.median(loc["master"][:, 1]))
        ax.set_xlim(cx - half, cx + half)
        ax.set_ylim(cy - half, cy + half)
        ax.set_zlim(-half, half)
        ax.set_box_aspect((1, 1, 1))
        ax.view_init(elev=elev, azim=azim)
        ax.set_title(title, fontsize=10)
        ax.set_xlabel("x mm")
        ax.set_ylabel("y (lingual) mm")
        ax.set_zlabel("z (occlusal) mm")
    fig.suptitle(f"{case.case_id}  FDI {case.tooth_fdi}  ({case.provenance[:90]})", fontsize=10)
    fig.tight_layout()
    fig.savefig(str(out), dpi=dpi)
    plt.close(fig)


def main(argv: list[str]) -> int:
    ap = argparse.ArgumentParser(prog="crownsmith-train render", description=__doc__.splitlines()[0],
                                 epilog="example: crownsmith-train render --case tests/data/sample_case -o case.png")
    ap.add_argument("--case", required=True, help="case folder (crownsmith-case/1)")
    ap.add_argument("-o", "--out", required=True, help="output PNG file")
    ap.add_argument("--max-faces", type=int, default=60000, help="faces drawn per mesh (default 60000)")
    args = ap.parse_args(argv)
    try:
        case = read_case(args.case)
    except CaseError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 1
    render_case(case, args.out, args.max_faces)
    print(f"wrote {args.out}")
    return 0

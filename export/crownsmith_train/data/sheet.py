"""``crownsmith-train sheet``: PNG sheets of anatomical training crowns, one per FDI, to check by eye.

Each sheet shows the source mesh (reference dentition 0, cervical cap removed), the same crown as the
generator sees it (the fine radial function of ``anatomical.tooth_from_mesh``), the SSM mean as model
1.1.0's generator built its teeth (for comparison) and ``--n`` sampled variations (SSM shape, scale and
pose), each from the occlusal side and obliquely from the side, shaded (Lambert, a light off the view
axis so that cusps and fissures cast shading). The title of each panel gives the cusp-scale occlusal
relief (``anatomical.occlusal_relief_mm``). ``overview.png`` puts the real crown and one variation of
all 28 teeth on one page.

Drawing is an orthographic painter's algorithm on a matplotlib ``PolyCollection`` (2-D, depth-sorted
triangles): much faster than matplotlib's 3-D axes for ~20k triangles, and enough for one convex-ish
crown per panel.

Example::

    crownsmith-train sheet --out export/runs/sheets --fdi all --n 5 --seed 0
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from crownsmith_train.data.dentition import UP, Tooth, grid_to_mesh, is_upper

F64 = NDArray[np.float64]

IVORY = np.array([0.93, 0.9, 0.8])


def crown_mesh(tooth: Tooth, n_theta: int = 240, n_phi: int = 80, phi_max: float = 0.58 * np.pi) -> tuple[F64, NDArray[np.int64]]:
    """The crown part of ``tooth`` as a triangle mesh in its own frame (e1, e2, e3 = occlusal), mm."""
    th = np.arange(n_theta) * (2 * np.pi / n_theta)
    ph = np.linspace(phi_max / n_phi, phi_max, n_phi)
    rows = tooth.surface(th[None, :], ph[:, None])
    top = tooth.surface(np.zeros(1), np.zeros(1))[0]
    m = grid_to_mesh(rows, top=top)
    assert m.faces is not None
    local = (m.vertices - tooth.origin) @ tooth.axes.T
    return local, m.faces


def draw_mesh(ax, verts: F64, faces: NDArray[np.int64], view: F64, up: F64, light: F64,
              half: float) -> None:
    """Orthographic shaded drawing of a mesh seen along ``-view`` (``view`` points to the viewer)."""
    from matplotlib.collections import PolyCollection

    view = view / np.linalg.norm(view)
    right = np.cross(up, view)
    right /= np.linalg.norm(right)
    up2 = np.cross(view, right)
    tri = verts[faces]
    n = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    n /= np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-12)
    facing = n @ view > 0
    tri, n = tri[facing], n[facing]
    depth = tri.mean(axis=1) @ view
    order = np.argsort(depth)
    tri, n = tri[order], n[order]
    lam = np.clip(n @ (light / np.linalg.norm(light)), 0.0, 1.0)
    shade = 0.18 + 0.82 * lam
    cols = np.clip(IVORY[None, :] * shade[:, None], 0, 1)
    xy = np.stack([tri @ right, tri @ up2], axis=-1)
    ax.add_collection(PolyCollection(xy, facecolors=cols, edgecolors=cols, linewidths=0.1))
    ax.set_xlim(-half, half)
    ax.set_ylim(-half, half)
    ax.set_aspect("equal")
    ax.set_xticks([])
    ax.set_yticks([])


VIEWS = {
    # (view direction toward the viewer, screen up, light), tooth frame
    "occlusal": (np.array([0.0, 0.0, 1.0]), np.array([0.0, 1.0, 0.0]), np.array([0.9, 0.7, 0.6])),
    "side": (np.array([0.0, -1.0, 0.45]), np.array([0.0, 0.0, 1.0]), np.array([0.6, -0.8, 0.9])),
}


def sample_teeth(fdi: int, n: int, seed: int, ssm_dir: str | None = None,
                 with_v1: bool = False, source: int = 0) -> list[tuple[str, Tooth]]:
    """The real source crown of ``fdi`` (of training source ``source``: 0 = dentition 0, 2 = the
    upper teeth of real-arch-example), optionally the SSM mean as model 1.1.0's generator built it, and
    ``n`` anatomical variations of the real crown."""
    from crownsmith_train.data import anatomical as A
    from crownsmith_train.data.dentition import ALL_FDI
    from crownsmith_train.data.ssm import load_ssm

    data = load_ssm(ssm_dir)
    m = data.teeth[fdi]
    reg = A.registration(source, fdi, ssm_dir)
    sign = -1.0 if is_upper(fdi) else 1.0
    e3, e1 = sign * UP, m.tangent
    out = [(f"real {A.source_name(source)}", A.tooth_from_mesh(fdi, reg.vertices, reg.faces, e3, e1, meta={"raw": (reg.vertices, reg.faces)}))]
    if with_v1:
        out.append(("v1 SSM mean (1.1.0)", A.v1_tooth(m, e3, e1)))
    for k in range(n):
        rng = np.random.default_rng([seed, fdi, k])
        s_eps = float(rng.multivariate_normal(np.zeros(len(ALL_FDI)), data.scale_cov, method="eigh")[ALL_FDI.index(fdi)])
        v, faces, rot = A.sample_tooth_mesh(data, fdi, rng, s_eps, source=source, ssm_dir=ssm_dir)
        out.append((f"sample {k + 1} (s {1 + s_eps:.2f})", A.tooth_from_mesh(fdi, v, faces, rot @ e3, rot @ e1)))
    return out


def render_fdi_sheet(fdi: int, teeth: list[tuple[str, Tooth]], out: str | Path, dpi: int = 90) -> Path:
    """Write the sheet of one FDI: columns = crowns, rows = occlusal / side view."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from crownsmith_train.data.anatomical import occlusal_relief_mm, tooth_crown_points

    raw = teeth[0][1].meta.get("raw")
    if raw is not None:  # the source mesh itself, first column, to compare with its radial resampling
        t0 = teeth[0][1]
        teeth = [("source mesh", t0)] + list(teeth)
    cols = len(teeth)
    fig, axes = plt.subplots(2, cols, figsize=(2.6 * cols, 5.4), squeeze=False)
    meshes = [crown_mesh(t) for _, t in teeth]
    if raw is not None:
        meshes[0] = ((raw[0] - teeth[0][1].origin) @ teeth[0][1].axes.T, raw[1])
    half = 0.6 * max(np.ptp(v[:, :2], axis=0).max() for v, _ in meshes) + 0.3
    for c, ((label, tooth), (v, f)) in enumerate(zip(teeth, meshes)):
        if c == 0 and raw is not None:
            from crownsmith_train.data.anatomical import surface_samples

            relief = occlusal_relief_mm(surface_samples(*raw), tooth.axes)
        else:
            relief = occlusal_relief_mm(tooth_crown_points(tooth), tooth.axes)
        for r, name in enumerate(("occlusal", "side")):
            view, up, light = VIEWS[name]
            ctr = v.mean(axis=0) if name == "occlusal" else v.mean(axis=0)
            draw_mesh(axes[r][c], v - ctr, f, view, up, light, half)
        axes[0][c].set_title(f"{label}\nrelief {relief:.2f} mm", fontsize=8)
    axes[0][0].set_ylabel("occlusal", fontsize=8)
    axes[1][0].set_ylabel("side", fontsize=8)
    fig.suptitle(f"FDI {fdi}: anatomical training crowns (the real crown varied by the SSM)",
                 fontsize=9)
    fig.tight_layout()
    out = Path(out)
    fig.savefig(out, dpi=dpi)
    plt.close(fig)
    return out


def render_overview(rows: dict[int, list[tuple[str, Tooth]]], out: str | Path, dpi: int = 80,
                    per_tooth: int = 2) -> Path:
    """All FDIs on one page, occlusal view: per quadrant ``per_tooth`` rows (the real crown, then
    variations), columns = positions 1–7."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    quads = sorted({f // 10 for f in rows})
    fig, axes = plt.subplots(len(quads) * per_tooth, 7, figsize=(1.7 * 7, 1.7 * len(quads) * per_tooth),
                             squeeze=False)
    view, up, light = VIEWS["occlusal"]
    for qi, q in enumerate(quads):
        for k in range(per_tooth):
            r = qi * per_tooth + k
            for pos in range(1, 8):
                ax = axes[r][pos - 1]
                crowns = rows.get(10 * q + pos, [])
                if k >= len(crowns):
                    ax.axis("off")
                    continue
                label, tooth = crowns[k]
                v, f = crown_mesh(tooth, 160, 60)
                half = 0.6 * np.ptp(v[:, :2], axis=0).max() + 0.3
                draw_mesh(ax, v - v.mean(axis=0), f, view, up, light, half)
                ax.set_title(f"{10 * q + pos} {label}", fontsize=7)
    fig.suptitle("anatomical training crowns, occlusal view (the real crown, then SSM variations)",
                 fontsize=9)
    fig.tight_layout()
    out = Path(out)
    fig.savefig(out, dpi=dpi)
    plt.close(fig)
    return out


def main(argv: list[str]) -> int:
    from crownsmith_train.data.case_io import CaseError
    from crownsmith_train.data.generate import parse_fdi
    from crownsmith_train.data.ssm import SsmMissing, load_ssm

    ap = argparse.ArgumentParser(prog="crownsmith-train sheet", description=__doc__.splitlines()[0],
                                 epilog="example: crownsmith-train sheet --out export/runs/sheets --fdi all --n 5")
    ap.add_argument("--out", required=True, help="output folder for fdi_<FDI>.png and overview.png (created)")
    ap.add_argument("--fdi", type=parse_fdi, default=None, help="'all' (default) or a list like 36,46")
    ap.add_argument("--n", type=int, default=5, help="variations per tooth (default 5)")
    ap.add_argument("--seed", type=int, default=0, help="seed (default 0)")
    ap.add_argument("--ssm-dir", default=None, help="teeth-ssm folder (default: ../shared/data/teeth-ssm)")
    ap.add_argument("--source", type=int, choices=(0, 2), default=0,
                    help="real crowns: 0 = teeth-ssm dentition 0 (default), 2 = the upper teeth of real-arch-example")
    ap.add_argument("--no-overview", action="store_true", help="skip overview.png")
    args = ap.parse_args(argv)
    if args.n < 0:
        print("error: --n must be >= 0", file=sys.stderr)
        return 2
    try:
        load_ssm(args.ssm_dir)
    except SsmMissing as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 1
    from crownsmith_train.data.dentition import ALL_FDI

    fdis = args.fdi or list(ALL_FDI)
    if args.source == 2:
        lower = [f for f in fdis if not is_upper(f)]
        if args.fdi and lower:
            print(f"error: --source 2 has upper teeth only (11–17, 21–27); not {lower[0]}", file=sys.stderr)
            return 2
        fdis = [f for f in fdis if is_upper(f)]
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    t0 = time.time()
    overview = {}
    for fdi in fdis:
        try:
            teeth = sample_teeth(fdi, args.n, args.seed, args.ssm_dir, with_v1=True, source=args.source)
        except CaseError as exc:
            print(f"error: {exc}", file=sys.stderr)
            return 1
        p = render_fdi_sheet(fdi, teeth, out / f"fdi_{fdi}.png")
        overview[fdi] = [teeth[0]] + teeth[2:3]
        print(f"wrote {p}", flush=True)
    if not args.no_overview and len(fdis) > 1:
        print(f"wrote {render_overview(overview, out / 'overview.png')}")
    print(f"{len(fdis)} sheets in {time.time() - t0:.1f} s")
    return 0


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))

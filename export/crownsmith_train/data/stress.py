"""A stress set: the held-out cases varied the way real inputs vary, and a per-check table of results.

The held-out set is built by this project's own generator, so passing it measures what the generator
knows. ``stress-data`` takes its cases and writes variants whose geometry a real lab sends but the
generator never makes:

* ``closed``  — the die's open base closed by a fan (a closed, manifold die, as lab software exports).
* ``stump``   — the base extruded 6 mm down the insertion direction and closed (a sectioned lab die).
* ``fine``    — every die triangle split in four (4× the faces, same surface: a dense scanner mesh).
* ``noise``   — the die's vertices moved along their normals by N(0, 0.015 mm) (scanner noise).
* ``rotated`` — the whole case under a random rigid motion (another scanner frame).
* ``deep1``, ``deep2`` — the antagonist moved 1.0 / 2.0 mm into the bite (a crown designed in too
  little occlusal space; the model still sees the real antagonist).
* ``overlap`` — the antagonist moved 0.15 mm into the bite: its scan overlaps the arch, as real bite
  scans do.
* ``small``, ``large`` — the whole case scaled by 0.85 / 1.15 about the margin's centroid (teeth
  15 % smaller or larger than the dentition the generator knows).
* ``tipped`` — the master arch's neighbours tipped 6° into the gap (their tops lean over the die;
  the crown must narrow below the contact).

With ``--prep-variants`` the selected teeth are also prepared again from the real dentition
(``--data``, default ``../shared/data``) with other preparation geometry, the rest of the case drawn
as the held-out set draws it:

* ``reduce0.8`` — occlusal and axial reduction 0.8 mm (too little room for a 0.5 mm wall over the
  cement gap on cusp slopes: QA should report the preparation).
* ``reduce2.0`` — occlusal reduction 2.0 mm, axial 1.5 mm (an axial 2.0 mm cuts premolar and molar
  stumps down to the margin).
* ``taper0``, ``taper12`` — axial walls converging by 0° / 12°.

``stress-table`` reads the reports ``crownsmith batch`` wrote for such a set and prints, per
variant, how many cases pass each check (the checks and their bounds are the ones of issue 23).

Usage::

    crownsmith-train stress-data --cases generated/heldout-real-v2 --out generated/stress-v1
    crownsmith batch --cases generated/stress-v1 --out out/stress
    crownsmith-train stress-table --reports out/stress [--by group] [--failures]
"""

from __future__ import annotations

import argparse
import json
import re
import sys
from collections.abc import Callable
from dataclasses import replace
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from crownsmith_train.data.case_io import Case, Mesh, read_case, write_case

F64 = NDArray[np.float64]
I64 = NDArray[np.int64]

#: the default teeth of the set: one per tooth group of both jaws
DEFAULT_TEETH = (11, 13, 14, 16, 26, 36, 45, 47)
STUMP_MM = 6.0
NOISE_SIGMA_MM = 0.015
DEEP_MM = {"deep1": 1.0, "deep2": 2.0, "overlap": 0.15}
SCALES = {"small": 0.85, "large": 1.15}
TIP_DEG = 6.0
#: preparation parameters of the ``--prep-variants`` (``PrepParams`` fields)
PREP_VARIANTS: dict[str, dict[str, float]] = {
    "reduce0.8": {"occlusal_mm": 0.8, "axial_mm": 0.8},
    "reduce2.0": {"occlusal_mm": 2.0, "axial_mm": 1.5},
    "taper0": {"taper_deg": 0.0},
    "taper12": {"taper_deg": 12.0},
}


def boundary_loops(faces: I64) -> list[list[int]]:
    """The boundary loops of a triangle mesh as ordered vertex lists, each running the way its
    faces' edges run (a directed edge ``a → b`` of a face with no face holding ``b → a``)."""
    directed = np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]])
    present = {(int(a), int(b)) for a, b in directed}
    nxt: dict[int, int] = {}
    for a, b in present:
        if (b, a) not in present:
            nxt[a] = b
    loops: list[list[int]] = []
    seen: set[int] = set()
    for start in list(nxt):
        if start in seen:
            continue
        loop = [start]
        seen.add(start)
        v = nxt[start]
        while v != start and v in nxt and v not in seen:
            loop.append(v)
            seen.add(v)
            v = nxt[v]
        loops.append(loop)
    return loops


def up_direction(case: Case) -> F64:
    """Unit normal of the margin's best-fit plane, pointing to the antagonist (occlusal)."""
    m = np.asarray(case.margin, dtype=np.float64)
    c = m.mean(axis=0)
    n = np.linalg.svd(m - c)[2][2]
    if np.dot(case.antagonist.vertices.mean(axis=0) - c, n) < 0:
        n = -n
    return n / np.linalg.norm(n)


def _base_loop(die: Mesh, up: F64) -> list[int]:
    assert die.faces is not None
    loops = boundary_loops(die.faces)
    if not loops:
        raise ValueError("the die has no open base to close")
    return min(loops, key=lambda lp: float(np.mean(die.vertices[lp] @ up)))


def close_base(die: Mesh, up: F64) -> Mesh:
    """The die with its lowest boundary loop closed by a fan at the loop's centroid."""
    assert die.faces is not None
    loop = _base_loop(die, up)
    c = len(die.vertices)
    v = np.vstack([die.vertices, die.vertices[loop].mean(axis=0)])
    fan = [[loop[(k + 1) % len(loop)], loop[k], c] for k in range(len(loop))]
    return Mesh(v, np.vstack([die.faces, np.asarray(fan, dtype=np.int64)]))


def extrude_base(die: Mesh, up: F64, length: float) -> Mesh:
    """The die with its lowest boundary loop extruded ``length`` mm along ``-up`` and closed."""
    assert die.faces is not None
    loop = _base_loop(die, up)
    n0, k = len(die.vertices), len(loop)
    low = die.vertices[loop] - length * up
    v = np.vstack([die.vertices, low, low.mean(axis=0)])
    faces: list[list[int]] = []
    for i in range(k):
        a, b = loop[i], loop[(i + 1) % k]
        a2, b2 = n0 + i, n0 + (i + 1) % k
        faces += [[b, a, a2], [b, a2, b2], [b2, a2, n0 + k]]
    return Mesh(v, np.vstack([die.faces, np.asarray(faces, dtype=np.int64)]))


def subdivide(mesh: Mesh) -> Mesh:
    """Each triangle split in four at its edge midpoints (the surface unchanged)."""
    assert mesh.faces is not None
    f = mesh.faces
    e = np.sort(np.concatenate([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]]), axis=1)
    uniq, inv = np.unique(e, axis=0, return_inverse=True)
    inv = inv.reshape(-1)
    mid = 0.5 * (mesh.vertices[uniq[:, 0]] + mesh.vertices[uniq[:, 1]])
    n0, nf = len(mesh.vertices), len(f)
    m01, m12, m20 = (n0 + inv[:nf], n0 + inv[nf : 2 * nf], n0 + inv[2 * nf :])
    a, b, c = f[:, 0], f[:, 1], f[:, 2]
    new = np.concatenate(
        [
            np.stack([a, m01, m20], 1),
            np.stack([m01, b, m12], 1),
            np.stack([m20, m12, c], 1),
            np.stack([m01, m12, m20], 1),
        ]
    )
    return Mesh(np.vstack([mesh.vertices, mid]), new)


def vertex_normals(mesh: Mesh) -> F64:
    """Area-weighted unit vertex normals."""
    assert mesh.faces is not None
    p = mesh.vertices[mesh.faces]
    fn = np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0])
    n = np.zeros_like(mesh.vertices)
    for k in range(3):
        np.add.at(n, mesh.faces[:, k], fn)
    return n / np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-12)


def random_rotation(rng: np.random.Generator) -> F64:
    """A uniformly random proper rotation (QR of a Gaussian matrix, signs fixed)."""
    q, r = np.linalg.qr(rng.normal(size=(3, 3)))
    q = q * np.sign(np.diag(r))
    if np.linalg.det(q) < 0:
        q[:, 0] = -q[:, 0]
    return q


def _smoothstep(x: F64) -> F64:
    t = np.clip(x, 0.0, 1.0)
    return t * t * (3.0 - 2.0 * t)


def tip_neighbours(master: Mesh, margin: F64, up: F64, deg: float = TIP_DEG) -> Mesh:
    """The master arch with the teeth beside the margin tipped ``deg`` degrees into the gap.

    In the margin plane the arch runs along the main horizontal direction of the scan within 12 mm
    of the margin's centroid. A vertex beside the die along it (from 0.3 mm past the margin's reach
    to 9 mm, fading out over 2 mm, and within 6 mm of that line) moves toward the die by
    ``tan(deg)`` times its height over a pivot 1 mm below the margin: a rotation of the neighbour's
    crown about its cervical line, small-angle, its shape kept. The die region does not move.
    """
    m = np.asarray(margin, dtype=np.float64)
    c = m.mean(axis=0)
    flat = lambda d: d - np.outer(d @ up, up)  # noqa: E731
    reach = float(np.linalg.norm(flat(m - c), axis=1).max())
    d = master.vertices - c
    h = flat(d)
    r = np.linalg.norm(h, axis=1)
    near = (r > reach + 1.0) & (r < reach + 12.0)
    if near.sum() < 3:
        return master
    _, _, vt = np.linalg.svd(h[near] - h[near].mean(axis=0), full_matrices=False)
    md = flat(vt[0][None, :])[0]
    md /= np.linalg.norm(md)
    along = h @ md
    side = np.linalg.norm(h - np.outer(along, md), axis=1)
    a = np.abs(along)
    w = _smoothstep((a - reach - 0.3) / 1.0) * (1.0 - _smoothstep((a - reach - 9.0) / 2.0))
    w *= 1.0 - _smoothstep((side - 6.0) / 1.0)
    lift = np.maximum(d @ up + 1.0, 0.0)
    move = -np.sign(along)[:, None] * md[None, :] * (np.tan(np.radians(deg)) * lift * w)[:, None]
    return Mesh(master.vertices + move, master.faces, None)


def variants(case: Case, rng: np.random.Generator) -> dict[str, Case]:
    """Every stress variant of ``case`` by name (the unchanged case as ``base``)."""
    up = up_direction(case)
    out: dict[str, Case] = {"base": case}
    out["closed"] = replace(case, die=close_base(case.die, up))
    out["stump"] = replace(case, die=extrude_base(case.die, up, STUMP_MM))
    out["fine"] = replace(case, die=subdivide(case.die))
    noisy = case.die.vertices + rng.normal(0.0, NOISE_SIGMA_MM, (len(case.die.vertices), 1)) * vertex_normals(case.die)
    out["noise"] = replace(case, die=Mesh(noisy, case.die.faces))
    out["rotated"] = case.transformed(random_rotation(rng), rng.uniform(-40.0, 40.0, 3))
    for name, d in DEEP_MM.items():
        ant = case.antagonist
        out[name] = replace(case, antagonist=Mesh(ant.vertices - d * up, ant.faces, ant.normals))
    c = np.asarray(case.margin, dtype=np.float64).mean(axis=0)
    for name, k in SCALES.items():
        out[name] = case.transformed(np.eye(3), c - k * c, k)
    out["tipped"] = replace(case, master=tip_neighbours(case.master, case.margin, up))
    return out


def prep_variants(fdi: int, data: Path | None, seed: int = 0, jaws=None) -> tuple[dict[str, Case], dict[str, str]]:
    """The held-out case of tooth ``fdi`` prepared again with each of :data:`PREP_VARIANTS` (the
    dentition read from ``data``/teeth-ssm unless ``jaws`` gives it), and the reason for each
    variant whose preparation failed (a 2 mm reduction that cuts through a molar's fissure)."""
    from crownsmith_train.heldout import heldout_case, heldout_dentition

    upper, lower = jaws if jaws is not None else heldout_dentition(None if data is None else str(data / "teeth-ssm"))
    cases: dict[str, Case] = {}
    failed: dict[str, str] = {}
    for name, override in PREP_VARIANTS.items():
        try:
            cases[name] = heldout_case(upper, lower, fdi, seed=seed, prep_override=override)
        except ValueError as exc:
            failed[name] = str(exc)
    return cases, failed


def main_data(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="crownsmith-train stress-data", description=__doc__.split("\n\n")[0])
    ap.add_argument("--cases", type=Path, required=True, help="folder of case folders (e.g. the held-out set v2)")
    ap.add_argument("--out", type=Path, required=True, help="folder to write <case>--<variant> case folders to")
    ap.add_argument("--teeth", default=",".join(map(str, DEFAULT_TEETH)), help="FDI numbers to take (comma list)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--prep-variants", action="store_true",
                    help="also prepare the teeth again with other reductions and tapers (needs --data)")
    ap.add_argument("--data", type=Path, default=Path("../shared/data"),
                    help="the shared data folder with teeth-ssm/ (for --prep-variants; default ../shared/data)")
    args = ap.parse_args(argv)
    teeth = {int(t) for t in args.teeth.split(",") if t}
    rng = np.random.default_rng(args.seed)
    if args.prep_variants and not (args.data / "teeth-ssm").is_dir():
        print(f"error: --prep-variants needs the dentition data: {args.data / 'teeth-ssm'} is missing "
              "(pass --data with the shared data folder)", file=sys.stderr)
        return 2
    folders = sorted(p.parent for p in args.cases.glob("*/case.json"))
    if not folders:
        print(f"error: no case folders (*/case.json) under {args.cases}", file=sys.stderr)
        return 2
    index = []
    skipped: list[dict[str, str]] = []
    jaws = None
    for folder in folders:
        case = read_case(folder)
        if case.tooth_fdi not in teeth:
            continue
        named = variants(case, rng)
        if args.prep_variants:
            if jaws is None:
                from crownsmith_train.heldout import heldout_dentition

                jaws = heldout_dentition(str(args.data / "teeth-ssm"))
            prepared, failed = prep_variants(case.tooth_fdi, args.data, jaws=jaws)
            named.update(prepared)
            for name, why in failed.items():
                print(f"{case.case_id}--{name}: not written ({why})", file=sys.stderr)
                skipped.append({"case": f"{case.case_id}--{name}", "reason": why})
        for name, var in named.items():
            cid = f"{case.case_id}--{name}"
            var = replace(var, case_id=cid, provenance=f"stress variant {name!r} of {case.case_id}: {case.provenance}")
            var.extra = {**var.extra, "stress_variant": name, "stress_of": case.case_id}
            write_case(var, args.out / cid)
            index.append({"case": cid, "variant": name, "of": case.case_id, "faces_die": 0 if var.die.faces is None else len(var.die.faces)})
    (args.out / "index.json").write_text(json.dumps({"cases": index, "skipped": skipped}, indent=1) + "\n")
    print(f"wrote {len(index)} stress cases to {args.out}")
    return 0


# ------------------------------------------------------------------------------------------ table

#: (name, predicate on a report) — a case passes the check when the predicate holds
Check = tuple[str, Callable[[dict], bool]]


def _proximal_penetration(r: dict) -> float:
    return max((-p["min_signed_distance_mm"] for p in r["qa"].get("proximal", [])), default=0.0)


def preparation_short(r: dict) -> bool:
    """QA's preparation report says the die leaves less than the cement gap + the minimum wall
    to the antagonist somewhere (by more than 0.01 mm): no crown can keep its wall and stay out of
    the bite there."""
    p = r["qa"].get("preparation") or {}
    return p.get("deepest_short_mm", 0.0) > 0.01


CHECKS: list[Check] = [
    ("accepted", lambda r: True),
    ("preparation leaves room", lambda r: not preparation_short(r)),
    ("antagonist ≤0.05 mm in", lambda r: r["qa"]["occlusal"]["penetration_depth_mm"] <= 0.05),
    (
        "antagonist ≤0.05 mm in or prep. reported",
        lambda r: r["qa"]["occlusal"]["penetration_depth_mm"] <= 0.05 or preparation_short(r),
    ),
    ("neighbours ≤0.05 mm in", lambda r: _proximal_penetration(r) <= 0.05),
    ("die inside share ≤1 %", lambda r: (r["qa"].get("die_clearance") or {}).get("share_inside", 1.0) <= 0.01),
    ("die deepest ≥−0.05 mm", lambda r: (r["qa"].get("die_clearance") or {}).get("min_mm", -1.0) >= -0.05),
    ("wall <0.5 mm ≤5 %", lambda r: r["qa"]["thickness"]["share_below_min"] <= 0.05),
    ("no self-crossing", lambda r: r["qa"]["solid"]["self_intersections"] == 0),
    ("roughness ≤1.3× shell", lambda r: (r["qa"].get("outer_roughness") or {}).get("ratio", 99.0) <= 1.3),
]


def variant_of(case_id: str) -> str:
    """The stress variant a case id names (``<case>--<variant>``; ``base`` without one)."""
    return case_id.rpartition("--")[2] if "--" in case_id else "base"


def group_of(case_id: str) -> str:
    """The tooth group of the FDI number in a case id (``…-36--…``): incisor, canine, premolar
    or molar; ``unknown`` without one."""
    m = re.search(r"-([1-4][1-8])(?:--|$)", case_id)
    if not m:
        return "unknown"
    return {1: "incisor", 2: "incisor", 3: "canine", 4: "premolar", 5: "premolar"}.get(int(m.group(1)) % 10, "molar")


def table(reports: list[dict], by_key: Callable[[str], str] = variant_of, label: str = "variant") -> str:
    """A markdown table: per variant (or per ``by_key`` of the case id), the number of cases
    passing each check / the cases."""
    by: dict[str, list[dict]] = {}
    for r in reports:
        by.setdefault(by_key(r["case"]), []).append(r)
    head = f"| {label} | cases | " + " | ".join(name for name, _ in CHECKS) + " |"
    rows = [head, "|" + "---|" * (len(CHECKS) + 2)]
    for var, rs in by.items():
        cells = []
        for _, ok in CHECKS:
            # a refused case fails every check but "accepted"
            n = sum(1 for r in rs if r.get("status") == "ok" and ok(r))
            cells.append(f"{n}/{len(rs)}")
        rows.append(f"| {var} | {len(rs)} | " + " | ".join(cells) + " |")
    return "\n".join(rows)


def main_table(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="crownsmith-train stress-table", description="per-check table of a stress batch")
    ap.add_argument("--reports", type=Path, required=True, help="the --out folder of `crownsmith batch`")
    ap.add_argument("--failures", action="store_true", help="also list each failed check with its value")
    ap.add_argument("--by", choices=("variant", "group"), default="variant", help="rows per stress variant or per tooth group")
    args = ap.parse_args(argv)
    paths = sorted(args.reports.glob("cases/*/report.json")) or sorted(args.reports.glob("*/report.json"))
    if not paths:
        print(f"error: no */report.json under {args.reports}", file=sys.stderr)
        return 2
    reports = [json.loads(p.read_text()) for p in paths]
    if args.by == "group":
        print(table(reports, group_of, "tooth group"))
    else:
        print(table(reports))
    if args.failures:
        for r in reports:
            if r.get("status") != "ok":
                print(f"{r['case']}: refused: {r.get('error')}")
                continue
            bad = [name for name, ok in CHECKS if not ok(r)]
            if bad:
                dc = r["qa"].get("die_clearance") or {}
                print(
                    f"{r['case']}: {', '.join(bad)} (antagonist {r['qa']['occlusal']['penetration_depth_mm']:.3f}, "
                    f"neighbours {_proximal_penetration(r):.3f}, die {dc.get('min_mm', float('nan')):.3f} / "
                    f"{100 * dc.get('share_inside', float('nan')):.1f} % (fold {dc.get('folded_area_mm2', 0):.1f} mm²), thin {100 * r['qa']['thickness']['share_below_min']:.1f} %, "
                    f"crossings {r['qa']['solid']['self_intersections']})"
                )
    return 0

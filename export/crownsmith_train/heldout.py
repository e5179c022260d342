"""The real held-out set: reference dentition 1 of ``teeth-ssm``, never used for training.

``crownsmith-train heldout-data --out DIR`` writes one ``crownsmith-case/1`` folder per tooth
(``real-ref1-<FDI>``, all 28 by default): the 28 real crown meshes of dentition 1
(``ref_mesh/1/byFDI``, cervical caps removed) **as they are** — own shapes, sizes and positions in their
own arches, no SSM variation, no re-spacing — turned into teeth by the same fine radial function as the
anatomical training crowns (``data/anatomical.py``). The bite is constructed (the arches of the data
are each centred on their own, not in occlusion): the upper jaw is moved vertically to a first contact
0.05–0.1 mm away, then each tooth settles on its own (≤ 1.5 mm, as in ``data/synth.py``); gingiva,
preparation (margin, die) and the ground-truth crown (the real crown above the margin) follow the
generator. The data is read from ``../shared/data`` at run time; the folder written is not to be
committed.

``crownsmith-train heldout-eval --data DIR [--model M]`` evaluates the template baseline (the SSM mean
crown placed on the margin, ``baseline.TemplateLibrary.from_ssm``) and optionally a model on it, per
FDI group (incisors, canines, premolars, molars) with the metric functions of ``evaluate.py``.
"""

from __future__ import annotations

import argparse
from dataclasses import replace
import json
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

GROUPS = ("incisors", "canines", "premolars", "molars")
#: the metrics shown in the per-group table (others are kept in the JSON report)
TABLE_KEYS = ("cd_l1_mm", "fscore_0.3mm", "margin_mean_mm", "penetration_rate")


def fdi_group(fdi: int) -> str:
    """``incisors`` (x1, x2), ``canines`` (x3), ``premolars`` (x4, x5), ``molars`` (x6–x8)."""
    pos = fdi % 10
    if pos in (1, 2):
        return "incisors"
    if pos == 3:
        return "canines"
    if pos in (4, 5):
        return "premolars"
    if pos in (6, 7, 8):
        return "molars"
    raise ValueError(f"FDI {fdi}: no tooth group (position {pos} is not 1–8)")


def heldout_dentition(ssm_dir: str | None = None, keep_cap: bool = False):
    """Upper (lifted 8 mm, as the generator) and lower jaw of dentition 1 as :class:`Tooth` lists
    (``keep_cap``: the crowns keep their cervical caps, as in held-out set v1)."""
    from crownsmith_train.data.anatomical import HELDOUT_SOURCE, real_jaw

    upper = real_jaw(HELDOUT_SOURCE, True, ssm_dir, lift=8.0, keep_cap=keep_cap)
    lower = real_jaw(HELDOUT_SOURCE, False, ssm_dir, keep_cap=keep_cap)
    return upper, lower


#: versions of the held-out construction: 1 keeps the reference crowns' cervical caps (the margin
#: of an oblique cap lands on it, under a lingual shelf of up to 4 mm), 2 drops them
HELDOUT_VERSIONS = (1, 2)
DEFAULT_HELDOUT_VERSION = 2


#: :func:`die_opening_problem`'s bound on a second opening, as a fraction of the margin's: the
#: pipeline refuses above 0.25 of its own (remeshed, cut) loops, which run shorter than these
DIE_HOLE_FRACTION = 0.1


def die_opening_problem(case, hole_fraction: float = DIE_HOLE_FRACTION) -> str | None:
    """Why the pipeline's finishing would refuse ``case``'s die, or ``None``.

    Mirrors the intaglio construction of ``crates/pipeline/src/finish/intaglio.rs``: in the model
    frame, the die's faces whose three vertices lie above the margin (height along the margin's up,
    the model z made orthogonal to the line's tangent at the nearest margin point) form pieces; the
    largest by area must have no opening besides the margin longer than ``hole_fraction`` of the
    longest one (the pipeline closes shorter ones as scan holes; this bound is stricter than its
    0.25 because these loops follow the faces' edges rather than a cut). A synthetic preparation of a
    crown whose wall leans in over a high margin can leave a die that dips to the margin's height
    inside it; such a die is redrawn, not kept.
    """
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    from crownsmith_train.context import compute_frame
    from crownsmith_train.geometry import resample_closed_polyline

    frame, _ = compute_frame(case)
    m = resample_closed_polyline(frame.to_model(case.margin) / frame.scale, 400)
    d = frame.to_model(case.die.vertices) / frame.scale
    seg = np.roll(m, -1, axis=0) - m
    l2 = np.maximum((seg * seg).sum(axis=1), 1e-18)
    best = np.full(d.shape[0], np.inf)
    h = np.zeros(d.shape[0])
    z = np.array([0.0, 0.0, 1.0])
    for k in range(m.shape[0]):
        t = np.clip(((d - m[k]) @ seg[k]) / l2[k], 0.0, 1.0)
        foot = m[k] + t[:, None] * seg[k]
        dist = np.linalg.norm(d - foot, axis=1)
        tan = seg[k] / np.sqrt(l2[k])
        up = z - float(z @ tan) * tan
        up /= np.linalg.norm(up)
        closer = dist < best
        best[closer] = dist[closer]
        h[closer] = ((d[closer] - foot[closer]) @ up)
    faces = case.die.faces[(h[case.die.faces] > 0).all(axis=1)]
    if faces.shape[0] == 0:
        return "no part of the die lies above the margin"
    nf = faces.shape[0]
    # faces sharing an edge are one piece
    e = np.sort(np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]]), axis=1)
    owner = np.tile(np.arange(nf), 3)
    key = e[:, 0] * (int(e.max()) + 1) + e[:, 1]
    order = np.argsort(key, kind="stable")
    ks, os_ = key[order], owner[order]
    same = ks[1:] == ks[:-1]
    g = coo_matrix((np.ones(int(same.sum())), (os_[:-1][same], os_[1:][same])), shape=(nf, nf))
    _, comp = connected_components(g, directed=False)
    tri = d[faces]
    area = 0.5 * np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1)
    piece = faces[comp == np.bincount(comp, weights=area).argmax()]
    # boundary edges of the piece, chained into loops by connectivity
    pe = np.sort(np.concatenate([piece[:, [0, 1]], piece[:, [1, 2]], piece[:, [2, 0]]]), axis=1)
    uniq, count = np.unique(pe, axis=0, return_counts=True)
    boundary = uniq[count == 1]
    if boundary.shape[0] == 0:
        return "the die above the margin has no opening at the margin"
    verts, inv = np.unique(boundary.ravel(), return_inverse=True)
    inv = inv.reshape(-1, 2)
    gb = coo_matrix((np.ones(inv.shape[0]), (inv[:, 0], inv[:, 1])), shape=(verts.size, verts.size))
    _, loop_of = connected_components(gb, directed=False)
    lengths = np.bincount(loop_of[inv[:, 0]], weights=np.linalg.norm(d[boundary[:, 0]] - d[boundary[:, 1]], axis=1))
    lengths = np.sort(lengths)[::-1]
    if lengths.size > 1 and lengths[1] > hole_fraction * lengths[0]:
        return (f"the prepared die dips to the margin's height inside it (a {lengths[1]:.1f} mm opening besides "
                f"the {lengths[0]:.1f} mm margin)")
    return None


def heldout_case(upper, lower, fdi: int, seed: int = 0, crop_mm: float = 0.0,
                 version: int = DEFAULT_HELDOUT_VERSION, prep_override: dict[str, float] | None = None):
    """The held-out case of tooth ``fdi`` (a ``Case``, id ``real-ref1-<fdi>``) from the jaws
    :func:`heldout_dentition` returns. The preparation parameters are redrawn (up to 4 draws) when a
    margin comes out degenerate; ``prep_override`` sets ``PrepParams`` fields after each draw (the
    stress set's reductions and tapers). Raises ``ValueError`` with the reason when every draw fails."""
    from crownsmith_train.data.anatomical import HELDOUT_SOURCE, PREP_GRID, PREP_MIN_RISE_MM, TOOTH_GRID
    from crownsmith_train.data.synth import assemble_case

    cid = f"real-ref{HELDOUT_SOURCE}-{fdi}"
    last: ValueError | None = None
    for attempt in range(4):
        rng = np.random.default_rng([seed, fdi, 3, attempt])
        try:
            case = assemble_case(upper, lower, fdi, rng, cid, "crownsmith real held-out set", crop_mm=crop_mm,
                                 tooth_grid=TOOTH_GRID, prep_grid=PREP_GRID, close=False,
                                 min_rise_mm=0.0 if version == 1 else PREP_MIN_RISE_MM, prep_override=prep_override)
            why = None if version == 1 else die_opening_problem(case)
            if why is not None:
                raise ValueError(f"tooth {fdi}: {why}")
        except ValueError as exc:
            last = exc
            continue
        case.extra["generator"].update({"shape_source": "real", "real_source": f"ref{HELDOUT_SOURCE}",
                                        "split": "heldout", "heldout_version": version})
        if prep_override:
            case.extra["generator"]["prep_override"] = dict(prep_override)
        return case
    raise ValueError(str(last))


def generate_heldout(out: str | Path, fdis: list[int] | None = None, ssm_dir: str | None = None,
                     crop_mm: float = 0.0, seed: int = 0, quiet: bool = False,
                     version: int = DEFAULT_HELDOUT_VERSION) -> list[dict[str, Any]]:
    """Write the held-out case folders to ``out``; returns the index rows (also in ``out/index.json``).

    ``version`` (:data:`HELDOUT_VERSIONS`) selects the construction: 2 (default) drops the cervical
    caps of the reference crowns (``anatomical.drop_cervical_cap``), 1 keeps them (the set of models
    2.0–2.3's records).

    A tooth whose preparation fails on 4 draws of the preparation parameters (a degenerate margin on
    an unusual real crown) is skipped and listed under ``skipped`` in ``index.json`` with the reason.
    """
    from crownsmith_train.data.anatomical import HELDOUT_SOURCE
    from crownsmith_train.data.case_io import write_case
    from crownsmith_train.data.dentition import ALL_FDI

    fdis = list(ALL_FDI) if fdis is None else fdis
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    if version not in HELDOUT_VERSIONS:
        raise ValueError(f"held-out set version {version}: expected one of {HELDOUT_VERSIONS}")
    upper, lower = heldout_dentition(ssm_dir, keep_cap=version == 1)
    rows: list[dict[str, Any]] = []
    skipped: list[dict[str, Any]] = []
    t0 = time.time()
    for i, fdi in enumerate(fdis):
        cid = f"real-ref{HELDOUT_SOURCE}-{fdi}"
        caps = "cervical caps kept" if version == 1 else "cervical caps removed"
        prov = (f"crownsmith real held-out set v{version}: real crown meshes of teeth-ssm reference dentition "
                f"{HELDOUT_SOURCE} (CHEN Yizhou 2023, MIT; {caps}) in their own arches, tooth {fdi}; "
                f"constructed bite, synthetic gingiva and preparation (seed {seed})")
        try:
            case = heldout_case(upper, lower, fdi, seed=seed, crop_mm=crop_mm, version=version)
        except ValueError as exc:  # a real crown the synthetic preparation cannot handle: reported, not hidden
            skipped.append({"tooth_fdi": fdi, "reason": str(exc)})
            print(f"[{i + 1}/{len(fdis)}] {cid}: skipped ({exc})", file=sys.stderr, flush=True)
            continue
        case = replace(case, case_id=cid, provenance=prov)
        write_case(case, out / cid)
        rows.append({"case_id": cid, "tooth_fdi": fdi, "source": f"real-ref{HELDOUT_SOURCE}", "seed": seed,
                     "group": fdi_group(fdi), "augment": None})
        if not quiet:
            print(f"[{i + 1}/{len(fdis)}] {cid}  ({time.time() - t0:.0f} s)", flush=True)
    (out / "index.json").write_text(json.dumps({"source": f"real-ref{HELDOUT_SOURCE}", "split": "heldout",
                                                "version": version, "cases": rows, "skipped": skipped},
                                               indent=1) + "\n")
    return rows


def _group_table(per_case: list[dict[str, Any]], who: tuple[str, ...]) -> dict[str, dict[str, dict[str, float]]]:
    from crownsmith_train.evaluate import aggregate

    out: dict[str, dict[str, dict[str, float]]] = {}
    for g in GROUPS + ("all",):
        sel = [r for r in per_case if g == "all" or fdi_group(int(r["fdi"])) == g]
        if sel:
            out[g] = {w: aggregate([r[w] for r in sel]) for w in who}
    return out


def evaluate_heldout(data: str | Path, model: str | Path | None = None) -> dict[str, Any]:
    """Per-group report of the SSM-mean template baseline (and ``model`` when given) on ``data``."""
    from crownsmith_train.baseline import SSM_DIR, TemplateLibrary
    from crownsmith_train.evaluate import crown_metrics, evaluate_dir

    library = TemplateLibrary.from_ssm(SSM_DIR)
    if model is not None:
        rep = evaluate_dir(model, data, library=library, also_ssm=False)
        per_case = rep["per_case"]
        who: tuple[str, ...] = ("model", "baseline")
    else:
        from crownsmith_train.dataset import CrownDataset, DataSettings

        ds = CrownDataset(data, DataSettings(), "all")
        per_case = []
        for folder, it in zip(ds.folders, ds.items):
            bp, _, info = library.predict(it["margin"], int(it["fdi"]))
            per_case.append({"case": folder.name, "fdi": int(it["fdi"]), "baseline": crown_metrics(bp, it),
                             "gt": crown_metrics(it["gt_points"], it), "baseline_template_fdi": info["fdi"]})
        who = ("baseline",)
    return {"data": str(Path(data)), "model": None if model is None else str(model),
            "template_source": library.source, "groups": _group_table(per_case, who), "per_case": per_case}


def format_groups(report: dict[str, Any]) -> str:
    """Markdown table: one row per group and predictor."""
    lines = ["| group | n | predictor | " + " | ".join(TABLE_KEYS) + " |",
             "|---|---|---|" + "---|" * len(TABLE_KEYS)]
    for g, by in report["groups"].items():
        for who, agg in by.items():
            vals = " | ".join(f"{agg[k]:.3f}" if k in agg else "–" for k in TABLE_KEYS)
            lines.append(f"| {g} | {agg.get('n_cases', 0)} | {who} | {vals} |")
    return "\n".join(lines)


def main_data(argv: list[str]) -> int:
    from crownsmith_train.data.generate import parse_fdi
    from crownsmith_train.data.ssm import SsmMissing

    ap = argparse.ArgumentParser(prog="crownsmith-train heldout-data",
                                 description="Write the real held-out set (reference dentition 1) as case folders.",
                                 epilog="example: crownsmith-train heldout-data --out generated/heldout-real")
    ap.add_argument("--out", required=True, help="output folder (created; do not commit it)")
    ap.add_argument("--fdi", type=parse_fdi, default=None, help="'all' (default) or a list like 36,46")
    ap.add_argument("--ssm-dir", default=None, help="teeth-ssm folder (default: ../shared/data/teeth-ssm)")
    ap.add_argument("--crop-mm", type=float, default=0.0,
                    help="scan crop radius around the margin (default 0: whole arches, as the training data of model 2.1)")
    ap.add_argument("--seed", type=int, default=0, help="seed of the bite gap and preparation draws (default 0)")
    ap.add_argument("--version", type=int, choices=HELDOUT_VERSIONS, default=DEFAULT_HELDOUT_VERSION,
                    help="construction: 2 (default) removes the reference crowns' cervical caps, so the margin "
                         "lies on the crown's wall; 1 keeps them (the set models 2.0–2.3 were measured on)")
    ap.add_argument("--quiet", action="store_true")
    args = ap.parse_args(argv)
    try:
        t0 = time.time()
        rows = generate_heldout(args.out, args.fdi, args.ssm_dir, args.crop_mm, args.seed, args.quiet,
                                version=args.version)
    except SsmMissing as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 1
    print(f"wrote {len(rows)} real held-out cases to {args.out} in {time.time() - t0:.1f} s")
    return 0


def main_eval(argv: list[str]) -> int:
    ap = argparse.ArgumentParser(prog="crownsmith-train heldout-eval",
                                 description="Template baseline (and optionally a model) per FDI group on the real held-out set.",
                                 epilog="example: crownsmith-train heldout-eval --data generated/heldout-real --out eval.json")
    ap.add_argument("--data", type=Path, required=True, help="folder written by heldout-data")
    ap.add_argument("--model", type=Path, default=None, help="checkpoint (.pt), model.onnx or a model folder such as models/default (optional)")
    ap.add_argument("--out", type=Path, default=None, help="write the JSON report here")
    args = ap.parse_args(argv)
    if not (args.data / "index.json").is_file():
        print(f"error: {args.data}: no index.json; write the set first with `crownsmith-train heldout-data --out {args.data}`",
              file=sys.stderr)
        return 2
    try:
        report = evaluate_heldout(args.data, args.model)
    except (FileNotFoundError, ValueError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    print(format_groups(report))
    if args.out:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(json.dumps(report, indent=2) + "\n")
        print(f"wrote {args.out}")
    return 0


TARGETS = {
    "cd_l1_mm_max": 0.5,
    "cd_l1_vs_template_max": 0.7,
    "fscore_0.3mm_min": 0.5,
    "abs_d_width_height_mm_max": 0.5,
    "relief_ratio_min": 0.8,
}
"""Issue 7's targets on the real held-out set (mm; shares and ratios unitless)."""


def heldout_record(python_report: dict[str, Any], pipeline_report: dict[str, Any] | None) -> dict[str, Any]:
    """The manifest's ``heldout_real`` entry: per group the model's and the template's predicted points
    (``heldout-eval``, Python metrics), the finished crowns (``crownsmith eval --json``, metrics-v1) when
    given, and every target of issue 7 with its value and whether it is met (``None``: not measurable
    without the pipeline report)."""
    groups = python_report["groups"]
    keep = ("n_cases",) + TABLE_KEYS + ("cd_l2_mm2", "fscore_0.1mm", "abs_d_md_width_mm", "abs_d_bl_width_mm",
                                        "abs_d_occlusal_height_mm")
    points = {g: {who: {k: by[who][k] for k in keep if k in by[who]} for who in by} for g, by in groups.items()}
    out: dict[str, Any] = {"data": python_report.get("data"), "points": points}
    tpl = groups["all"]["baseline"]["cd_l1_mm"]
    worse = sorted(g for g, by in groups.items() if g != "all" and "model" in by
                   and by["model"]["cd_l1_mm"] > by["baseline"]["cd_l1_mm"])
    targets: dict[str, Any] = {
        "points_cd_l1_vs_template": {"value": groups["all"]["model"]["cd_l1_mm"] / tpl,
                                     "max": TARGETS["cd_l1_vs_template_max"]},
        "groups_worse_than_template": {"value": worse, "max": []},
    }
    if pipeline_report is not None:
        mean = pipeline_report["mean"]
        out["pipeline"] = {"spec": pipeline_report.get("spec"), "mean": mean}
        w = TARGETS["abs_d_width_height_mm_max"]
        targets.update({
            "cd_l1_mm": {"value": mean["cd_l1_mm"], "max": TARGETS["cd_l1_mm_max"]},
            "cd_l1_vs_template": {"value": mean["cd_l1_mm"] / tpl, "max": TARGETS["cd_l1_vs_template_max"]},
            "fscore_0.3mm": {"value": mean["f_score_0_3"], "min": TARGETS["fscore_0.3mm_min"]},
            "abs_d_md_mm": {"value": mean["abs_d_md_mm"], "max": w},
            "abs_d_bl_mm": {"value": mean["abs_d_bl_mm"], "max": w},
            "abs_d_height_mm": {"value": mean["abs_d_height_mm"], "max": w},
            "relief_ratio": {"value": mean["relief_ratio"], "min": TARGETS["relief_ratio_min"]},
        })
    for t in targets.values():
        v = t["value"]
        if isinstance(v, list):
            t["met"] = not v
        elif v is None:
            t["met"] = None
        else:
            t["met"] = bool(v <= t["max"]) if "max" in t else bool(v >= t["min"])
    out["targets"] = targets
    return out


def main_record(argv: list[str]) -> int:
    from crownsmith_train.manifest import validate_manifest, write_manifest

    ap = argparse.ArgumentParser(prog="crownsmith-train record-heldout",
                                 description="Record the real held-out results and issue 7's targets in a model manifest.",
                                 epilog="example: crownsmith-train record-heldout --manifest models/default/manifest.json "
                                        "--python-report export/runs/v2.1.0/eval_heldout_real.json --pipeline-report eval.json")
    ap.add_argument("--manifest", type=Path, required=True, help="manifest.json to update (next to its ONNX file)")
    ap.add_argument("--python-report", type=Path, required=True, help="JSON written by `heldout-eval --model ... --out`")
    ap.add_argument("--pipeline-report", type=Path, default=None,
                    help="JSON written by `crownsmith eval --cases <heldout-real> --json` (the finished crowns)")
    args = ap.parse_args(argv)
    try:
        manifest = json.loads(args.manifest.read_text())
        python_report = json.loads(args.python_report.read_text())
        pipeline = json.loads(args.pipeline_report.read_text()) if args.pipeline_report else None
        if "model" not in python_report["groups"].get("all", {}):
            raise ValueError(f"{args.python_report}: no model rows (run heldout-eval with --model)")
        record = heldout_record(python_report, pipeline)
    except (OSError, ValueError, KeyError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    manifest["heldout_real"] = record
    problems = validate_manifest(manifest, args.manifest.parent / manifest["onnx"]["file"])
    if problems:
        print("error: manifest invalid:\n  " + "\n  ".join(problems), file=sys.stderr)
        return 2
    write_manifest(manifest, args.manifest)
    for name, t in record["targets"].items():
        print(f"{name:<28} {t['value']!s:<24} {'met' if t['met'] else 'NOT met' if t['met'] is False else '-'}")
    print(f"wrote {args.manifest}")
    return 0

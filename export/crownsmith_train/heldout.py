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


def heldout_dentition(ssm_dir: str | None = None):
    """Upper (lifted 8 mm, as the generator) and lower jaw of dentition 1 as :class:`Tooth` lists."""
    from crownsmith_train.data.anatomical import HELDOUT_SOURCE, real_jaw

    upper = real_jaw(HELDOUT_SOURCE, True, ssm_dir, lift=8.0)
    lower = real_jaw(HELDOUT_SOURCE, False, ssm_dir)
    return upper, lower


def generate_heldout(out: str | Path, fdis: list[int] | None = None, ssm_dir: str | None = None,
                     crop_mm: float = 0.0, seed: int = 0, quiet: bool = False) -> list[dict[str, Any]]:
    """Write the held-out case folders to ``out``; returns the index rows (also in ``out/index.json``).

    A tooth whose preparation fails on 4 draws of the preparation parameters (a degenerate margin on
    an unusual real crown) is skipped and listed under ``skipped`` in ``index.json`` with the reason.
    """
    from crownsmith_train.data.anatomical import HELDOUT_SOURCE, PREP_GRID, TOOTH_GRID
    from crownsmith_train.data.case_io import write_case
    from crownsmith_train.data.dentition import ALL_FDI
    from crownsmith_train.data.synth import assemble_case

    fdis = list(ALL_FDI) if fdis is None else fdis
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    upper, lower = heldout_dentition(ssm_dir)
    rows: list[dict[str, Any]] = []
    skipped: list[dict[str, Any]] = []
    t0 = time.time()
    for i, fdi in enumerate(fdis):
        cid = f"real-ref{HELDOUT_SOURCE}-{fdi}"
        prov = (f"crownsmith real held-out set v1: real crown meshes of teeth-ssm reference dentition "
                f"{HELDOUT_SOURCE} (CHEN Yizhou 2023, MIT) in their own arches, tooth {fdi}; constructed "
                f"bite, synthetic gingiva and preparation (seed {seed})")
        last: ValueError | None = None
        for attempt in range(4):  # the preparation parameters are redrawn if a margin is degenerate
            rng = np.random.default_rng([seed, fdi, 3, attempt])
            try:
                case = assemble_case(upper, lower, fdi, rng, cid, prov, crop_mm=crop_mm, tooth_grid=TOOTH_GRID,
                                     prep_grid=PREP_GRID, close=False)
                break
            except ValueError as exc:
                last = exc
        else:  # a real crown the synthetic preparation cannot handle: reported, not hidden
            skipped.append({"tooth_fdi": fdi, "reason": str(last)})
            print(f"[{i + 1}/{len(fdis)}] {cid}: skipped ({last})", file=sys.stderr, flush=True)
            continue
        case.extra["generator"].update({"shape_source": "real", "real_source": f"ref{HELDOUT_SOURCE}",
                                        "split": "heldout"})
        write_case(case, out / cid)
        rows.append({"case_id": cid, "tooth_fdi": fdi, "source": f"real-ref{HELDOUT_SOURCE}", "seed": seed,
                     "group": fdi_group(fdi), "augment": None})
        if not quiet:
            print(f"[{i + 1}/{len(fdis)}] {cid}  ({time.time() - t0:.0f} s)", flush=True)
    (out / "index.json").write_text(json.dumps({"source": f"real-ref{HELDOUT_SOURCE}", "split": "heldout",
                                                "cases": rows, "skipped": skipped}, indent=1) + "\n")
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
    ap.add_argument("--quiet", action="store_true")
    args = ap.parse_args(argv)
    try:
        t0 = time.time()
        rows = generate_heldout(args.out, args.fdi, args.ssm_dir, args.crop_mm, args.seed, args.quiet)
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

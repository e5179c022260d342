"""Held-out evaluation of a model (checkpoint or ONNX) next to the template baseline.

CLI::

    crownsmith-train evaluate --model RUN/checkpoint.pt|models/NAME/model.onnx --data HELDOUT \
        --train-data TRAIN [--templates ssm|train] [--out report.json]

Metrics per case (millimetres; the model frame has ``spec.scale_per_mm`` units per mm — read from the
model's manifest, or the training spec — and distances are divided by it). The definitions are those of
``models-spec/metrics-v1.md``, computed by :mod:`crownsmith_train.metrics`:

* **CD-L1** ``½ (mean_p d(p, G) + mean_g d(g, P))``, **CD-L2** ``mean d² + mean d²`` (mm²),
  Euclidean nearest-neighbour distances between predicted points P and GT samples G.
* **F-score@0.1 / 0.3 mm**: ``2 PR / (P + R)`` with P = share of P within τ of G, R = share of G
  within τ of P.
* **Anatomy** (tooth frame = model frame with x toward mesial, FDI from the case): mesio-distal and
  bucco-lingual width, occlusal height above the mean margin height, cusp-scale occlusal relief (RMS
  and range of the occlusal height field about its quadratic fit), of the predicted points (which are
  outer surface by contract) and of the GT samples (``gt_*``), and the differences ``d_*``.
* **Margin fit** (max / min / mean / std / median): the predicted crown's *margin region* is the
  set of predicted points whose height above the margin is at most 0.5 mm — height measured as
  ``z_p − z_m`` with ``m`` the margin point nearest to ``p`` in the (x, y) projection (the margin
  is scalloped, so one flat plane would cut it badly); when fewer than 16 points qualify the 64
  predicted points nearest to the margin are used. The distances are the bidirectional nearest
  distances between that region and the given margin line (128 points), pooled.
* **Occlusal**: signed distance of every crown point to the antagonist surface. The dataset items hold
  the antagonist as oriented samples only, so this is the spec's point-set approximation (nearest dense
  antagonist sample, sign by its outward normal; points farther than 2 mm count as clear), not the
  spec's triangle-mesh signed distance that ``crownsmith eval`` prints.
  ``penetration`` = the crown has a point inside (signed distance < 0); the rate over cases is
  reported with the GT crown's own rate for reference; ``heavy_penetration`` uses < −0.02 mm.
  ``min_clearance_mm`` is the smallest signed distance; ``contact_area`` the share of crown
  points within 0.5 mm.

Aggregates are means over cases (rates for the penetration flags).
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path
from typing import Any, Callable

import numpy as np
from scipy.spatial import cKDTree

from . import metrics as M
from .baseline import SSM_DIR, TemplateLibrary
from .context import ContextSpec

__all__ = ["crown_metrics", "aggregate", "predictor_from_path", "evaluate_dir", "main"]

F_THRESHOLD_MM = 0.3
MARGIN_BAND_MM = 0.5


def margin_region(pred: np.ndarray, margin: np.ndarray, scale_per_mm: float,
                  band_mm: float = MARGIN_BAND_MM) -> np.ndarray:
    """Predicted points ``(N, 3)`` forming the crown's margin region (see the module docstring)."""
    _, j = cKDTree(margin[:, :2]).query(pred[:, :2])
    h = pred[:, 2] - margin[j, 2]
    sel = pred[h <= band_mm * scale_per_mm]
    if sel.shape[0] < 16:
        d, _ = cKDTree(margin).query(pred)
        sel = pred[np.argsort(d)[:64]]
    return sel


def signed_distance(points: np.ndarray, surf: np.ndarray, surf_n: np.ndarray, far: float) -> np.ndarray:
    """Signed distance (units of the inputs) of points to an oriented sample set; beyond ``far``: +far."""
    d, i = cKDTree(surf).query(points)
    sign = np.sign(((points - surf[i]) * surf_n[i]).sum(-1))
    sign[sign == 0] = 1.0
    out = d * sign
    out[d > far] = far
    return out


def crown_metrics(pred: np.ndarray, item: dict[str, np.ndarray], scale_per_mm: float) -> dict[str, float]:
    """All per-case metrics (mm) of predicted points ``(N, 3)`` (model frame, ``scale_per_mm`` units per
    mm) against a dataset item."""
    s = float(scale_per_mm)
    gt = np.asarray(item["gt_points"], np.float64) / s
    pred = np.asarray(pred, np.float64) / s
    margin = np.asarray(item["margin"], np.float64) / s
    cd1, cd2 = M.chamfer(pred, gt)
    reg = margin_region(pred, margin, 1.0)
    d1, _ = cKDTree(margin).query(reg)
    d2, _ = cKDTree(reg).query(margin)
    md = np.concatenate([d1, d2])
    out = {
        "cd_l1_mm": cd1,
        "cd_l2_mm2": cd2,
        "fscore_0.1mm": M.f_score(pred, gt, 0.1),
        "fscore_0.3mm": M.f_score(pred, gt, F_THRESHOLD_MM),
        "margin_max_mm": float(md.max()),
        "margin_min_mm": float(md.min()),
        "margin_mean_mm": float(md.mean()),
        "margin_std_mm": float(md.std()),
        "margin_median_mm": float(np.median(md)),
    }
    fdi = int(item.get("fdi", 0))
    if fdi:
        # model frame in mm → tooth frame: only the x axis flips for quadrants 2 and 4
        flip = np.array([M.mesial_sign(fdi), 1.0, 1.0])
        a_p = M.anatomy(pred * flip, margin * flip)
        a_g = M.anatomy(gt * flip, margin * flip)
        for k in ("md_width_mm", "bl_width_mm", "occlusal_height_mm", "relief_rms_mm", "relief_range_mm"):
            if a_p[k] is not None:
                out[k] = float(a_p[k])
            if a_g[k] is not None:
                out["gt_" + k] = float(a_g[k])
            if a_p[k] is not None and a_g[k] is not None:
                out["d_" + k] = float(a_p[k]) - float(a_g[k])
                out["abs_d_" + k] = abs(out["d_" + k])
    if "ant_points" in item and len(item["ant_points"]):
        sd = signed_distance(pred, np.asarray(item["ant_points"], np.float64) / s,
                             np.asarray(item["ant_normals"], np.float64), 2.0)
        out["min_clearance_mm"] = float(sd.min())
        out["penetration"] = float(sd.min() < 0.0)
        out["heavy_penetration"] = float(sd.min() < -0.02)
        out["contact_area"] = float((np.abs(sd) <= 0.5).mean())
    return out


def aggregate(rows: list[dict[str, float]]) -> dict[str, float]:
    """Mean over cases of every metric (penetration flags become rates)."""
    if not rows:
        return {}
    keys = list(dict.fromkeys(k for r in rows for k in r))  # union, first-seen order
    agg = {k: float(np.mean([r[k] for r in rows if k in r])) for k in keys}
    for k in ("penetration", "heavy_penetration"):
        if k in agg:
            agg[k.replace("penetration", "penetration_rate")] = agg.pop(k)
    agg["n_cases"] = len(rows)
    return agg


Predictor = Callable[..., tuple[np.ndarray, np.ndarray]]


def predictor_from_path(path: str | Path, threads: int = 2) -> tuple[Predictor, str]:
    """Batch predictor ``(context [B,2048,6], margin [B,128,3], fdi [B] | None) → (points, normals)``
    of a ``.onnx`` file (onnxruntime), a model folder (its ``manifest.json`` names the ONNX file, as
    ``models/default``) or a training checkpoint (torch). ``fdi`` (the case's FDI, 0 = unknown)
    reaches models of contract v2; v1 models ignore it.

    Raises:
        FileNotFoundError: ``path`` does not exist, or is a folder without a manifest naming an
            existing ONNX file.
    """
    path = Path(path)
    if path.is_dir():
        manifest = path / "manifest.json"
        if not manifest.is_file():
            raise FileNotFoundError(f"model {path}: a folder without manifest.json; pass a model folder "
                                    "(models/default), its .onnx file or a training checkpoint (.pt)")
        onnx_file = json.loads(manifest.read_text()).get("onnx", {}).get("file")
        if not onnx_file or not (path / str(onnx_file)).is_file():
            raise FileNotFoundError(f"model {path}: manifest.json names the ONNX file {onnx_file!r}, which is "
                                    "not in the folder")
        path = path / str(onnx_file)
    elif not path.exists():
        raise FileNotFoundError(f"model {path}: no such file or folder")
    if path.suffix == ".onnx":
        from .export import onnx_session

        sess = onnx_session(path, threads)
        wants_fdi = any(i.name == "fdi" for i in sess.get_inputs())

        def run(ctx: np.ndarray, mg: np.ndarray, fdi: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
            feed = {"context": ctx.astype(np.float32), "margin": mg.astype(np.float32)}
            if wants_fdi:
                feed["fdi"] = np.zeros(ctx.shape[0], np.int64) if fdi is None else np.asarray(fdi, np.int64)
            p, n = sess.run(["points", "normals"], feed)
            return p, n

        return run, f"onnx:{path}"
    import torch

    from .export import load_checkpoint

    torch.set_num_threads(threads)
    model, _ = load_checkpoint(path)
    return torch_predictor(model), f"checkpoint:{path}"


def torch_predictor(model: Any) -> Predictor:
    import torch

    model.eval()

    from .models import takes_fdi

    def run(ctx: np.ndarray, mg: np.ndarray, fdi: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
        slot = None
        if fdi is not None and takes_fdi(model):
            slot = model.fdi_slot(torch.from_numpy(np.asarray(fdi, np.int64)))
        with torch.no_grad():
            out = model(torch.from_numpy(np.asarray(ctx, np.float32)), torch.from_numpy(np.asarray(mg, np.float32)), slot)
        return out["points"].numpy(), out["normals"].numpy()

    return run


def spec_for_model(model: Any) -> ContextSpec | None:
    """The context spec a model was trained with: from ``manifest.json`` beside a ``.onnx`` file or in a
    model folder, or the ``context_spec`` a checkpoint records (older checkpoints: the legacy
    ``master_all`` frame); ``None`` for anything else (the caller must say)."""
    if isinstance(model, (str, Path)):
        path = Path(model)
        if path.is_dir() or path.suffix == ".onnx":
            man = path / "manifest.json" if path.is_dir() else path.with_name("manifest.json")
            if man.is_file():
                return ContextSpec.from_manifest(json.loads(man.read_text()))
            return None
        import torch

        ck = torch.load(path, map_location="cpu", weights_only=False)
        cs = ck.get("context_spec")
        return ContextSpec.from_manifest(cs) if cs else ContextSpec(lingual_reference="master_all")
    return None


def build_library(templates: str, train_items: list[dict[str, np.ndarray]] | None,
                  scale_per_mm: float = ContextSpec().scale_per_mm) -> TemplateLibrary:
    """``"train"``: training-set means (needs ``train_items``); ``"ssm"``: the SSM means;
    ``"auto"``: training set when given, else the SSM."""
    if templates == "ssm" or (templates == "auto" and not train_items):
        return TemplateLibrary.from_ssm(SSM_DIR, scale_per_mm=scale_per_mm)
    if not train_items:
        raise ValueError("template source 'train' needs --train-data")
    return TemplateLibrary.from_training(train_items)


def evaluate_dir(
    model: Any,
    data: str | Path,
    train_data: str | Path | None = None,
    templates: str = "auto",
    library: TemplateLibrary | None = None,
    batch_size: int = 8,
    also_ssm: bool = True,
    spec: ContextSpec | None = None,
) -> dict[str, Any]:
    """Evaluate a model (torch module, path, or predictor) and the template baseline on ``data``.

    The baseline uses ``library`` (default: built from ``templates``); with ``also_ssm`` the SSM-mean
    library is evaluated too (``baseline_ssm``) when the main library is not already the SSM one.
    ``spec`` is the model's context spec (frame, scale); default: :func:`spec_for_model`, else the
    current default. Returns ``{"model": aggregate, "baseline": aggregate, "baseline_ssm": …,
    "gt_reference": …, "per_case": […]}``.
    """
    from .dataset import CrownDataset, DataSettings

    if isinstance(model, (str, Path)):
        predict, desc = predictor_from_path(model)
    elif callable(model) and not hasattr(model, "state_dict"):
        predict, desc = model, "callable"
    else:
        predict, desc = torch_predictor(model), "torch module"
    if spec is None:
        spec = spec_for_model(model) or ContextSpec()
    settings = DataSettings(spec=spec)
    scale = spec.scale_per_mm
    ds = CrownDataset(data, settings, "all")
    if library is None:
        train_items = CrownDataset(train_data, settings, "all").items if train_data else None
        library = build_library(templates, train_items, scale)
    ssm_lib = None
    if also_ssm and "SSM" not in library.source and (SSM_DIR / "ssm" / "eigValVec").exists():
        ssm_lib = TemplateLibrary.from_ssm(SSM_DIR, scale_per_mm=scale)
    rows_m, rows_b, rows_g, rows_s, per_case = [], [], [], [], []
    t_model = 0.0
    for i in range(0, len(ds), batch_size):
        items = ds.items[i : i + batch_size]
        ctx = np.stack([it["context"] for it in items])
        mg = np.stack([it["margin"] for it in items])
        t0 = time.perf_counter()
        pts, _ = predict(ctx, mg, np.stack([np.asarray(it["fdi"], np.int64) for it in items]))
        t_model += time.perf_counter() - t0
        for k, it in enumerate(items):
            m = crown_metrics(pts[k], it, scale)
            bp, _, info = library.predict(it["margin"], int(it["fdi"]))
            b = crown_metrics(bp, it, scale)
            g = crown_metrics(it["gt_points"], it, scale)
            rows_m.append(m)
            rows_b.append(b)
            rows_g.append(g)
            if ssm_lib is not None:
                sp, _, _ = ssm_lib.predict(it["margin"], int(it["fdi"]))
                rows_s.append(crown_metrics(sp, it, scale))
            per_case.append({"case": ds.folders[i + k].name, "fdi": int(it["fdi"]), "model": m, "baseline": b,
                             "baseline_template_fdi": info["fdi"]})
    gt_ref = aggregate(rows_g)
    report = {
        "data": str(Path(data).resolve()),
        "model_source": desc,
        "template_source": library.source,
        "context_spec": spec.to_manifest(),
        "model": aggregate(rows_m),
        "baseline": aggregate(rows_b),
        "gt_reference": {k: gt_ref[k] for k in gt_ref if "penetration" in k or "clearance" in k or "contact" in k},
        "baseline_ssm": aggregate(rows_s) if rows_s else None,
        "model_seconds_per_case": t_model / max(len(ds), 1),
        "per_case": per_case,
    }
    return report


def format_table(report: dict[str, Any]) -> str:
    keys = ["cd_l1_mm", "cd_l2_mm2", "fscore_0.1mm", "fscore_0.3mm", "abs_d_md_width_mm", "abs_d_bl_width_mm",
            "abs_d_occlusal_height_mm", "relief_rms_mm", "gt_relief_rms_mm", "margin_mean_mm", "margin_max_mm", "margin_median_mm",
            "margin_std_mm", "margin_min_mm", "penetration_rate", "heavy_penetration_rate", "min_clearance_mm",
            "contact_area"]
    ssm = report.get("baseline_ssm") or {}
    lines = [f"{'metric':<24}{'model':>12}{'baseline':>12}{'base(SSM)':>12}{'GT':>10}"]
    for k in keys:
        if k in report["model"]:
            g = report["gt_reference"].get(k)
            sv = ssm.get(k)
            bv = report["baseline"].get(k, float("nan"))
            lines.append(f"{k:<24}{report['model'][k]:>12.4f}{bv:>12.4f}"
                         f"{'' if sv is None else f'{sv:.4f}':>12}{'' if g is None else f'{g:.4f}':>10}")
    lines.append(f"n_cases {report['model'].get('n_cases')}; templates: {report['template_source']}")
    return "\n".join(lines)


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="crownsmith-train evaluate", description=__doc__.split("\n\n")[0])
    p.add_argument("--model", type=Path, required=True, help="checkpoint (.pt) or model.onnx")
    p.add_argument("--data", type=Path, required=True, help="held-out case folders")
    p.add_argument("--train-data", type=Path, default=None, help="training cases (for the 'train' template library)")
    p.add_argument("--templates", choices=["auto", "train", "ssm"], default="auto",
                   help="template library of the baseline (auto: training set when --train-data, else SSM)")
    p.add_argument("--out", type=Path, default=None, help="write the JSON report here")
    return p


def main(argv: list[str] | None = None) -> int:
    args = _parser().parse_args(argv)
    try:
        report = evaluate_dir(args.model, args.data, args.train_data, args.templates)
    except (FileNotFoundError, ValueError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    print(format_table(report))
    if args.out:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(json.dumps(report, indent=2) + "\n")
        print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

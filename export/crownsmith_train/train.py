"""Train the crown-completion model.

CLI::

    crownsmith-train train --config configs/default.yaml --data DIR --out RUN_DIR [--resume]

``--config`` is layered over ``configs/default.yaml``. Seeded (``seed``), CPU by default, resumable
(``RUN_DIR/checkpoint.pt`` every ``train.ckpt_every`` steps and at the end; ``best.pt`` by
validation CD-L1), progress lines on stdout, ``RUN_DIR/history.json`` and
``RUN_DIR/loss_curves.png``. Stops at ``train.max_steps`` or ``train.max_minutes`` (wall clock,
summed over resumes), whichever comes first.
"""

from __future__ import annotations

import argparse
import copy
import json
import math
import random
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np
import torch
import yaml

CONFIG_DIR = Path(__file__).resolve().parent / "configs"
DEFAULT_CONFIG = CONFIG_DIR / "default.yaml"

__all__ = ["deep_merge", "load_config", "compute_losses", "train", "main"]


def _portable(path: Path) -> str:
    """A path for provenance records: relative to the working directory when below it, so that
    manifests carry no machine-specific prefix."""
    resolved = Path(path).resolve()
    try:
        return str(resolved.relative_to(Path.cwd().resolve()))
    except ValueError:
        return str(path)

def deep_merge(base: dict[str, Any], over: dict[str, Any]) -> dict[str, Any]:
    """``over`` layered on ``base``: nested dicts merge, everything else replaces."""
    out = copy.deepcopy(base)
    for k, v in (over or {}).items():
        if isinstance(v, dict) and isinstance(out.get(k), dict):
            out[k] = deep_merge(out[k], v)
        else:
            out[k] = copy.deepcopy(v)
    return out


def load_config(path: str | Path | None = None) -> dict[str, Any]:
    """``configs/default.yaml`` with the YAML at ``path`` layered over it.

    A bare name such as ``tiny.yaml`` is also looked up in the package's ``configs/``. A config with
    ``extends: OTHER.yaml`` is layered over that config (looked up the same way, relative to its own
    folder first) instead of over the default; chains are followed, cycles are an error.
    """
    base = yaml.safe_load(DEFAULT_CONFIG.read_text())
    if path is None:
        return base
    chain: list[dict[str, Any]] = []
    seen: set[Path] = set()
    p: Path | None = Path(path)
    while p is not None:
        if not p.exists() and (CONFIG_DIR / p.name).exists():
            p = CONFIG_DIR / p.name
        if not p.exists():
            raise FileNotFoundError(f"config {p}: no such file (nor in {CONFIG_DIR})")
        if p.resolve() == DEFAULT_CONFIG.resolve():
            break
        if p.resolve() in seen:
            raise ValueError(f"config {p}: 'extends' forms a cycle")
        seen.add(p.resolve())
        over = yaml.safe_load(p.read_text()) or {}
        parent = over.pop("extends", None)
        chain.append(over)
        p = None if parent is None else (p.parent / str(parent) if (p.parent / str(parent)).exists() else Path(str(parent)))
    for over in reversed(chain):
        base = deep_merge(base, over)
    return base


def seed_everything(seed: int) -> None:
    random.seed(seed)
    np.random.seed(seed)
    torch.manual_seed(seed)


def compute_losses(
    out: dict[str, torch.Tensor], batch: dict[str, Any], cfg: dict[str, Any], step: int
) -> dict[str, torch.Tensor]:
    """Weighted loss terms of one batch; ``"total"`` is their sum (weights from ``cfg["losses"]``).

    ``out``: model outputs (``points``, ``normals`` ``[B, N, 3]``, ``coarse`` ``[B, Q, 3]``);
    ``batch``: see :mod:`crownsmith_train.dataset`.
    """
    from . import losses as L
    from .dpsr import dpsr
    from .manifest import DpsrCube

    w = cfg["losses"]
    pred, pn = out["points"], out["normals"]
    gt, gn = batch["gt_points"], batch["gt_normals"]
    terms: dict[str, torch.Tensor] = {}
    if w.get("infocd", 0):
        terms["infocd"] = w["infocd"] * L.infocd(pred, gt, reduction="mean")
    if w.get("base_infocd", 0) and "base_points" in out:
        terms["base_infocd"] = w["base_infocd"] * L.infocd(out["base_points"], gt, reduction="mean")
    if (w.get("normal_consistency", 0) or w.get("tangent_plane", 0)) and pred.shape[1] > 8:
        cons, plane = L.local_smoothness(pred, pn, 8, int(w.get("smooth_anchors", 1024)))
        if w.get("normal_consistency", 0):
            terms["normal_consistency"] = w["normal_consistency"] * cons
        if w.get("tangent_plane", 0):
            terms["tangent_plane"] = w["tangent_plane"] * plane
    if w.get("coarse", 0):
        n_sub = min(gt.shape[1], 4 * out["coarse"].shape[1])
        terms["coarse"] = w["coarse"] * L.chamfer_l1(out["coarse"], gt[:, :n_sub])
    if w.get("margin", 0):
        terms["margin"] = w["margin"] * L.margin_line_loss(pred, batch["margin"], int(w.get("margin_k", 300)))
    if w.get("normal", 0):
        terms["normal"] = w["normal"] * L.normal_loss(pred, pn, gt, gn)
    if w.get("dpsr", 0):
        cube = DpsrCube()
        u = cube.to_unit(pred).clamp(0.0, 1.0 - 1e-6)
        psi = dpsr(u, pn, batch["gt_psi"].shape[-1], float(cfg["dpsr"]["sigma_pred"]))
        terms["dpsr"] = w["dpsr"] * L.dpsr_mse(psi, batch["gt_psi"])
    if w.get("penetration", 0) and "ant_dense" in batch:
        terms["penetration"] = w["penetration"] * L.penetration_loss(
            pred, batch["ant_dense"], batch["ant_dense_n"], float(w.get("penetration_clearance", 0.0)))
    if w.get("extent", 0):
        terms["extent"] = w["extent"] * L.extent_loss(pred, gt, float(w.get("extent_fraction", 0.01)))
    if w.get("antagonist", 0):
        terms["antagonist"] = w["antagonist"] * L.antagonist_loss(pred, gt, batch["antagonist"])
    start = float(w.get("intersection_start_fraction", 1.0)) * cfg["train"]["max_steps"]
    if w.get("intersection", 0) and step >= start and "psi_context" in batch:
        cube = DpsrCube()
        terms["intersection"] = w["intersection"] * L.intersection_loss(
            cube.to_unit(pred), pn, batch["psi_context"], batch["split_axis"], batch["split_origin"],
            batch["gt_measures"],
        )
    if w.get("classify", 0) and "logits" in out:
        from .models.pointr_lite import fdi_to_slot

        target = fdi_to_slot(batch["fdi"])
        if bool((target >= 0).any()):
            terms["classify"] = w["classify"] * torch.nn.functional.cross_entropy(out["logits"], target, ignore_index=-1)
    terms["total"] = sum(terms.values())
    return terms


def model_forward(model: torch.nn.Module, batch: dict[str, Any], teacher_forcing: bool = True) -> dict[str, torch.Tensor]:
    """Training forward: with the template prior the GT template slot is given (teacher forcing)."""
    cfg = getattr(model, "cfg", None)
    if teacher_forcing and cfg is not None and getattr(cfg, "template_prior", False):
        from .models.pointr_lite import fdi_to_slot

        return model(batch["context"], batch["margin"], fdi_to_slot(batch["fdi"]))
    return model(batch["context"], batch["margin"])


def install_templates(model: torch.nn.Module, items: list[dict[str, np.ndarray]]) -> list[int]:
    """Fill a template-prior model's bank with the training set's mean GT crown per FDI."""
    from .baseline import TemplateLibrary

    lib = TemplateLibrary.from_training(items)
    return model.set_templates({f: (t.points, t.normals, t.ring) for f, t in lib.templates.items()})  # type: ignore[operator]


def _lr_lambda(cfg: dict[str, Any]):  # type: ignore[no-untyped-def]
    warm = max(1, int(cfg["train"]["warmup_steps"]))
    total = max(warm + 1, int(cfg["train"]["max_steps"]))
    floor = float(cfg["train"].get("min_lr_ratio", 0.05))

    def f(step: int) -> float:
        if step < warm:
            return (step + 1) / warm
        t = min(1.0, (step - warm) / (total - warm))
        return floor + (1 - floor) * 0.5 * (1 + math.cos(math.pi * t))

    return f


def _data_source(folders: list[Path]) -> str:
    srcs = set()
    for f in folders[:50]:
        try:
            meta = json.loads((f / "case.json").read_text())
        except OSError:
            continue
        prov = str(meta.get("provenance", "")).lower()
        cid = str(meta.get("case_id", "")).lower()
        srcs.add("ssm" if ("ssm" in prov or "ssm" in cid) else "procedural" if "procedural" in prov + cid else "other")
    return "+".join(sorted(srcs)) or "unknown"


@torch.no_grad()
def validate(model: torch.nn.Module, ds: Any, batch_size: int, scale_per_mm: float) -> dict[str, float]:
    """Mean CD-L1 / CD-L2 in mm and margin-loss of a dataset (model in eval mode); the model frame has
    ``scale_per_mm`` units per mm (the context spec's)."""
    from . import losses as L
    from .dataset import collate

    from .models import takes_fdi

    model.eval()
    s = scale_per_mm
    cd1, cd2, n, hit = 0.0, 0.0, 0, 0.0
    for i in range(0, len(ds), batch_size):
        b = collate([ds[j] for j in range(i, min(len(ds), i + batch_size))])
        # as served: a v2 model gets the case's FDI (its classifier still runs for the accuracy)
        out = model(b["context"], b["margin"], model.fdi_slot(b["fdi"]) if takes_fdi(model) else None)
        k = b["context"].shape[0]
        cd1 += L.chamfer_l1(out["points"], b["gt_points"]).item() / s * k
        cd2 += L.chamfer_l2(out["points"], b["gt_points"]).item() / s**2 * k
        if "logits" in out:
            from .models.pointr_lite import fdi_to_slot

            hit += float((out["logits"].argmax(-1) == fdi_to_slot(b["fdi"])).float().sum())
        n += k
    model.train()
    return {"cd_l1_mm": cd1 / max(n, 1), "cd_l2_mm2": cd2 / max(n, 1), "fdi_accuracy": hit / max(n, 1)}


def _plot(history: dict[str, list], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(11, 4))
    steps = history["step"]
    for k, v in history["train"].items():
        if len(v) == len(steps) and any(x > 0 for x in v):
            axes[0].plot(steps, v, label=k)
    axes[0].set_yscale("log")
    axes[0].set_xlabel("step")
    axes[0].set_title("training loss terms (weighted)")
    axes[0].legend(fontsize=7)
    if history["val"]["step"]:
        axes[1].plot(history["val"]["step"], history["val"]["cd_l1_mm"], "o-", label="val CD-L1 (mm)")
        axes[1].set_xlabel("step")
        axes[1].set_title("validation")
        axes[1].legend()
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)


def _save(path: Path, obj: dict[str, Any]) -> None:
    tmp = path.with_suffix(".tmp")
    torch.save(obj, tmp)
    tmp.replace(path)


def train(cfg: dict[str, Any], data: Path, out: Path, resume: bool = False, val_data: Path | None = None) -> Path:
    """Run training; returns the path of the final checkpoint."""
    from .context import ContextSpec
    from .dataset import LEGACY_SPEC, CrownDataset, DataSettings, collate
    from .models import build_model

    out.mkdir(parents=True, exist_ok=True)
    tc = cfg["train"]
    torch.set_num_threads(int(tc.get("threads", 2)))
    seed = int(cfg["seed"])
    seed_everything(seed)
    dc = cfg["data"]
    ckpt_path = out / "checkpoint.pt"
    spec = ContextSpec()  # new runs: the current contract default (frame.lingual_reference = crop_tangent)
    if resume and ckpt_path.exists():  # a resumed run keeps the frame it started with
        prev = torch.load(ckpt_path, map_location="cpu", weights_only=False).get("context_spec")
        spec = ContextSpec.from_manifest(prev) if prev else LEGACY_SPEC
    settings = DataSettings(gt_points=int(dc["gt_points"]), dense_gt_points=int(dc["dense_gt_points"]),
                            antagonist_points=int(dc["antagonist_points"]),
                            dpsr_resolution=int(cfg["dpsr"]["loss_resolution"]), seed=seed,
                            intersection=float(cfg["losses"].get("intersection", 0)) > 0, spec=spec)
    t_prep = time.time()
    print(f"preparing data from {data} …", flush=True)
    workers = int(dc.get("prepare_workers", 1))
    if workers > 1:
        from .dataset import list_cases, warm_cache

        n_new = warm_cache(list_cases(data), settings, int(dc.get("augment_copies", 0)), workers=workers)
        if val_data is not None:
            n_new += warm_cache(list_cases(val_data), settings, 0, workers=workers)
        print(f"  {n_new} case caches computed in {workers} processes, {time.time() - t_prep:.1f} s", flush=True)
    if val_data is None:
        train_ds = CrownDataset(data, settings, "train", float(dc["val_fraction"]), int(dc.get("augment_copies", 0)), log=True)
        val_ds = CrownDataset(data, settings, "val", float(dc["val_fraction"]), log=True)
    else:
        train_ds = CrownDataset(data, settings, "all", 0.0, int(dc.get("augment_copies", 0)), log=True)
        val_ds = CrownDataset(val_data, settings, "all", log=True)
    print(f"  {len(train_ds.folders)} train cases ({len(train_ds)} items), {len(val_ds)} val cases, "
          f"{time.time() - t_prep:.1f} s", flush=True)
    if len(train_ds) == 0:
        raise RuntimeError("empty training split; lower data.val_fraction or add cases")

    model = build_model(cfg["model"]["name"], cfg["model"].get("params", {}))
    if getattr(getattr(model, "cfg", None), "template_prior", False):
        filled = install_templates(model, train_ds.items[:: int(dc.get("augment_copies", 0)) + 1])
        print(f"template bank: {len(filled)} FDIs from the training set ({filled})", flush=True)
    n_params = sum(p.numel() for p in model.parameters())
    opt = torch.optim.AdamW(model.parameters(), lr=float(tc["lr"]), weight_decay=float(tc["weight_decay"]))
    sched = torch.optim.lr_scheduler.LambdaLR(opt, _lr_lambda(cfg))
    history: dict[str, Any] = {"step": [], "train": {}, "val": {"step": [], "cd_l1_mm": [], "cd_l2_mm2": []}}
    step, elapsed, best = 0, 0.0, float("inf")
    if resume and ckpt_path.exists():
        ck = torch.load(ckpt_path, map_location="cpu", weights_only=False)
        model.load_state_dict(ck["state_dict"])
        opt.load_state_dict(ck["optimizer"])
        sched.load_state_dict(ck["scheduler"])
        step, elapsed, history, best = ck["step"], ck["elapsed_s"], ck["history"], ck.get("best_val", best)
        torch.set_rng_state(ck["torch_rng"])
        np.random.set_state(ck["numpy_rng"])
        print(f"resumed from {ckpt_path} at step {step} ({elapsed / 60:.1f} min)", flush=True)
    (out / "config.yaml").write_text(yaml.safe_dump(cfg, sort_keys=False))
    provenance = {
        "data_dir": _portable(data),
        "data_source": _data_source(train_ds.folders),
        "n_train_cases": len(train_ds.folders),
        "n_train_items": len(train_ds),
        "n_val_cases": len(val_ds),
        "val_data_dir": _portable(val_data) if val_data else None,
        "device": "cpu",
        "torch": torch.__version__,
    }
    print(f"model {cfg['model']['name']}: {n_params / 1e6:.2f} M parameters; "
          f"{tc['max_steps']} steps max, {tc['max_minutes']} min max", flush=True)

    def checkpoint(path: Path) -> None:
        _save(path, {
            "model_name": cfg["model"]["name"], "model_params": cfg["model"].get("params", {}),
            "state_dict": model.state_dict(), "optimizer": opt.state_dict(), "scheduler": sched.state_dict(),
            "step": step, "elapsed_s": elapsed, "history": history, "best_val": best, "config": cfg,
            "provenance": provenance, "torch_rng": torch.get_rng_state(), "numpy_rng": np.random.get_state(),
            "context_spec": spec.to_manifest(),
        })

    bs = int(tc["batch_size"])
    gen = torch.Generator().manual_seed(seed + step)
    model.train()
    t0 = time.time() - elapsed
    run_sum: dict[str, float] = {}
    run_n = 0
    stop_reason = "max_steps"
    stop_at = min(int(tc["max_steps"]), int(tc.get("stop_step") or tc["max_steps"]))
    while step < stop_at:
        perm = torch.randperm(len(train_ds), generator=gen).tolist()
        for i in range(0, len(perm) - bs + 1 if len(perm) >= bs else 1, bs):
            if step >= stop_at:
                stop_reason = "max_steps" if stop_at == int(tc["max_steps"]) else "stop_step"
                break
            if (time.time() - t0) / 60 > float(tc["max_minutes"]):
                stop_reason = "max_minutes"
                break
            batch = collate([train_ds[j] for j in perm[i : i + bs]])
            tf = float(tc.get("teacher_forcing", 1.0))
            out_ = model_forward(model, batch, teacher_forcing=tf >= 1.0 or float(torch.rand(1, generator=gen)) < tf)
            terms = compute_losses(out_, batch, cfg, step)
            opt.zero_grad(set_to_none=True)
            terms["total"].backward()
            if tc.get("grad_clip"):
                torch.nn.utils.clip_grad_norm_(model.parameters(), float(tc["grad_clip"]))
            opt.step()
            sched.step()
            step += 1
            for k, v in terms.items():
                run_sum[k] = run_sum.get(k, 0.0) + float(v.detach())
            run_n += 1
            elapsed = time.time() - t0
            if step % int(tc["log_every"]) == 0 or step == 1:
                means = {k: v / run_n for k, v in run_sum.items()}
                history["step"].append(step)
                for k, v in means.items():
                    history["train"].setdefault(k, [0.0] * (len(history["step"]) - 1)).append(v)
                for k in history["train"]:
                    if len(history["train"][k]) < len(history["step"]):
                        history["train"][k].append(0.0)
                parts = " ".join(f"{k}={v:.4g}" for k, v in means.items() if k != "total")
                print(f"step {step:5d} | loss {means['total']:.4g} | {parts} | lr {sched.get_last_lr()[0]:.2e} "
                      f"| {elapsed / 60:.1f} min ({step / max(elapsed, 1e-9):.2f} steps/s)", flush=True)
                run_sum, run_n = {}, 0
            if step % int(tc["val_every"]) == 0 and len(val_ds):
                v = validate(model, val_ds, bs, spec.scale_per_mm)
                history["val"]["step"].append(step)
                history["val"]["cd_l1_mm"].append(v["cd_l1_mm"])
                history["val"]["cd_l2_mm2"].append(v["cd_l2_mm2"])
                print(f"  val @ {step}: CD-L1 {v['cd_l1_mm']:.4f} mm, CD-L2 {v['cd_l2_mm2']:.4f} mm², "
                      f"FDI acc {v['fdi_accuracy']:.2f}", flush=True)
                if v["cd_l1_mm"] < best:
                    best = v["cd_l1_mm"]
                    checkpoint(out / "best.pt")
            if step % int(tc["ckpt_every"]) == 0:
                checkpoint(ckpt_path)
                _plot(history, out / "loss_curves.png")
        else:
            continue
        break
    if len(val_ds) and (not history["val"]["step"] or history["val"]["step"][-1] != step):
        v = validate(model, val_ds, bs, spec.scale_per_mm)
        history["val"]["step"].append(step)
        history["val"]["cd_l1_mm"].append(v["cd_l1_mm"])
        history["val"]["cd_l2_mm2"].append(v["cd_l2_mm2"])
        print(f"  val @ {step}: CD-L1 {v['cd_l1_mm']:.4f} mm, CD-L2 {v['cd_l2_mm2']:.4f} mm², "
                      f"FDI acc {v['fdi_accuracy']:.2f}", flush=True)
        if v["cd_l1_mm"] < best:
            best = v["cd_l1_mm"]
            checkpoint(out / "best.pt")
    checkpoint(ckpt_path)
    _plot(history, out / "loss_curves.png")
    (out / "history.json").write_text(json.dumps(history))
    print(f"done: {step} steps in {elapsed / 60:.1f} min (stopped by {stop_reason}); "
          f"checkpoint {ckpt_path}, best val CD-L1 {best:.4f} mm", flush=True)
    return ckpt_path


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="crownsmith-train train", description=__doc__.split("\n\n")[0])
    p.add_argument("--config", type=Path, default=DEFAULT_CONFIG,
                   help="YAML layered over configs/default.yaml (e.g. configs/tiny.yaml)")
    p.add_argument("--data", type=Path, required=True, help="folder of case folders (training)")
    p.add_argument("--val-data", type=Path, default=None,
                   help="separate validation folder (default: a hash split of --data)")
    p.add_argument("--out", type=Path, required=True, help="run folder (checkpoints, curves)")
    p.add_argument("--resume", action="store_true", help="continue from RUN_DIR/checkpoint.pt")
    p.add_argument("--max-steps", type=int, default=None, help="override train.max_steps")
    p.add_argument("--max-minutes", type=float, default=None, help="override train.max_minutes")
    p.add_argument("--stop-step", type=int, default=None,
                   help="stop at this step without changing the LR schedule (set by max_steps); "
                        "makes a time-limited run reproducible by steps")
    p.add_argument("--seed", type=int, default=None, help="override seed")
    return p


def main(argv: list[str] | None = None) -> int:
    args = _parser().parse_args(argv)
    cfg = load_config(args.config)
    if args.max_steps is not None:
        cfg["train"]["max_steps"] = args.max_steps
    if args.max_minutes is not None:
        cfg["train"]["max_minutes"] = args.max_minutes
    if args.seed is not None:
        cfg["seed"] = args.seed
    if args.stop_step is not None:
        cfg["train"]["stop_step"] = args.stop_step
    try:
        train(cfg, args.data, args.out, args.resume, args.val_data)
    except FileNotFoundError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

"""Export a checkpoint to ONNX + manifest, with a torch ↔ onnxruntime parity check and latency.

CLI::

    crownsmith-train export --checkpoint RUN/checkpoint.pt --out models/NAME [--eval-data DIR]
    crownsmith-train export --random-init configs/default.yaml --out models/NAME   # untrained dev model

Writes ``model.onnx`` (opset ≥ 17, TorchScript exporter ``dynamo=False``, dynamic axis ``batch``)
and ``manifest.json`` (``models-spec/crown-completion-v1.md`` §5). A model with ``fdi_input``
exports the ``crown-completion-v2`` graph (extra input ``fdi [batch]`` int64,
``models-spec/crown-completion-v2.md``); parity is then checked with known and unknown (0) FDIs.
"""

from __future__ import annotations

import argparse
import json
import platform
import statistics
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import nn

from .context import ContextSpec
from .manifest import DpsrCube, build_manifest, validate_manifest, write_manifest
from .models import EvalGraph, build_model, takes_fdi

__all__ = [
    "load_checkpoint",
    "example_inputs",
    "example_fdi",
    "export_onnx",
    "onnx_session",
    "parity_check",
    "measure_latency",
    "export_model",
    "main",
]

DEFAULT_OPSET = 17
PARITY_TOL = 1e-4



def _repo_relative(path: Path) -> str:
    """``path`` relative to the working directory when inside it (no machine paths in manifests)."""
    p = Path(path).resolve()
    try:
        return str(p.relative_to(Path.cwd().resolve()))
    except ValueError:
        return str(path)

def load_checkpoint(path: str | Path) -> tuple[nn.Module, dict[str, Any]]:
    """Load a training checkpoint (see ``train.py``) → ``(model in eval mode, checkpoint dict)``."""
    ckpt = torch.load(str(path), map_location="cpu", weights_only=False)
    model = build_model(ckpt["model_name"], ckpt["model_params"])
    model.load_state_dict(ckpt["state_dict"])
    model.eval()
    return model, ckpt


def example_inputs(batch: int = 1, seed: int = 0, spec: ContextSpec = ContextSpec()) -> tuple[torch.Tensor, torch.Tensor]:
    """Plausible synthetic model inputs (model frame) for parity and latency.

    A ring-shaped margin of radius ≈ 0.4 (4 mm) at z ≈ 0, master points around it, die points
    inside, antagonist points above. Returns ``context [B, 2048, 6]`` and ``margin [B, 128, 3]``.
    """
    g = torch.Generator().manual_seed(seed)
    counts = (spec.master_points, spec.die_points, spec.antagonist_points)
    blocks = []
    for t, n in enumerate(counts):
        if t == 0:
            xyz = torch.randn(batch, n, 3, generator=g) * torch.tensor([0.9, 0.5, 0.25])
        elif t == 1:
            xyz = torch.randn(batch, n, 3, generator=g) * torch.tensor([0.3, 0.3, 0.2]) + torch.tensor([0.0, 0.0, 0.15])
        else:
            xyz = torch.randn(batch, n, 3, generator=g) * torch.tensor([0.8, 0.5, 0.15]) + torch.tensor([0.0, 0.0, 0.9])
        onehot = torch.zeros(batch, n, 3)
        onehot[..., t] = 1.0
        blocks.append(torch.cat([xyz, onehot], dim=-1))
    context = torch.cat(blocks, dim=1)
    ang = torch.linspace(0, 2 * np.pi, spec.margin_points + 1)[:-1]
    r = 0.4 + 0.03 * torch.randn(batch, spec.margin_points, generator=g)
    margin = torch.stack([r * torch.cos(ang), 0.8 * r * torch.sin(ang), 0.02 * torch.randn(batch, spec.margin_points, generator=g)], -1)
    return context.float(), margin.float()


def example_fdi(batch: int, seed: int = 0) -> torch.Tensor:
    """``[B]`` int64 FDI numbers for the v2 graph: a mix of known teeth, 0 (unknown) and third
    molars (no template slot → the classifier decides)."""
    pool = torch.tensor([36, 0, 11, 47, 23, 0, 15, 38, 44, 0, 21, 26])
    return pool[(torch.arange(batch) + seed) % pool.numel()].long()


def _graph_inputs(model: nn.Module, item: tuple[torch.Tensor, ...], seed: int = 0) -> tuple[torch.Tensor, ...]:
    """``(context, margin[, fdi])`` for the model's graph (an FDI is made up when missing)."""
    if takes_fdi(model):
        return item if len(item) == 3 else (item[0], item[1], example_fdi(item[0].shape[0], seed))
    return item[:2]


def _feed(inputs: tuple[torch.Tensor, ...]) -> dict[str, np.ndarray]:
    names = ("context", "margin", "fdi")
    return {n: t.numpy() for n, t in zip(names, inputs)}


def export_onnx(model: nn.Module, path: str | Path, opset: int = DEFAULT_OPSET) -> Path:
    """Export the eval graph ``(context, margin[, fdi]) → (points, normals)`` with a dynamic
    batch axis (``fdi`` for a ``fdi_input`` model, contract v2)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    graph = EvalGraph(model).eval()
    ctx, mg = example_inputs(2)
    args = _graph_inputs(model, (ctx, mg))
    in_names = ["context", "margin", "fdi"][: len(args)]
    with torch.no_grad():
        torch.onnx.export(
            graph,
            args,
            str(path),
            input_names=in_names,
            output_names=["points", "normals"],
            dynamic_axes={n: {0: "batch"} for n in (*in_names, "points", "normals")},
            opset_version=opset,
            do_constant_folding=True,
            dynamo=False,
        )
    import onnx

    # the tracer leaves the output dims symbolic ("Reshapepoints_dim_1"); state the contract's
    # static shapes so that the Rust loader can check them against the manifest
    proto = onnx.load(str(path))
    n_out = int(getattr(getattr(model, "cfg", None), "output_points", 2048))
    for value in list(proto.graph.output) + list(proto.graph.input):
        dims = value.type.tensor_type.shape.dim
        static = {"points": [n_out, 3], "normals": [n_out, 3], "context": [ctx.shape[1], 6], "margin": [mg.shape[1], 3],
                  "fdi": []}[value.name]
        dims[0].ClearField("dim_value")
        dims[0].dim_param = "batch"
        for d, v in zip(list(dims)[1:], static):
            d.ClearField("dim_param")
            d.dim_value = v
    onnx.checker.check_model(proto, full_check=True)
    onnx.save(proto, str(path))
    return path


def onnx_session(path: str | Path, threads: int = 2) -> Any:
    """An onnxruntime CPU session with ``threads`` intra-op threads (1 inter-op, sequential)."""
    import onnxruntime as ort

    so = ort.SessionOptions()
    so.intra_op_num_threads = threads
    so.inter_op_num_threads = 1
    so.execution_mode = ort.ExecutionMode.ORT_SEQUENTIAL
    so.graph_optimization_level = ort.GraphOptimizationLevel.ORT_ENABLE_ALL
    return ort.InferenceSession(str(path), so, providers=["CPUExecutionProvider"])


def parity_check(model: nn.Module, onnx_path: str | Path, inputs: list[tuple[torch.Tensor, ...]]) -> dict[str, float]:
    """Max abs difference torch vs onnxruntime over ``inputs`` (each ``(context, margin)`` or
    ``(context, margin, fdi)``; a v2 model without ``fdi`` gets :func:`example_fdi`)."""
    sess = onnx_session(onnx_path)
    graph = EvalGraph(model).eval()
    worst = {"points": 0.0, "normals": 0.0}
    for i, item in enumerate(inputs):
        args = _graph_inputs(model, item, seed=i)
        with torch.no_grad():
            tp, tn = graph(*args)
        op, on = sess.run(["points", "normals"], _feed(args))
        worst["points"] = max(worst["points"], float(np.abs(op - tp.numpy()).max()))
        worst["normals"] = max(worst["normals"], float(np.abs(on - tn.numpy()).max()))
    worst["max_abs_error"] = max(worst["points"], worst["normals"])
    return worst


def measure_latency(onnx_path: str | Path, threads: int = 2, runs: int = 20, warmup: int = 3) -> dict[str, Any]:
    """Batch-1 onnxruntime latency: median / min / p90 of ``runs`` runs after ``warmup``, ms."""
    import onnxruntime as ort

    sess = onnx_session(onnx_path, threads)
    ctx, mg = example_inputs(1, seed=1)
    feed = {"context": ctx.numpy(), "margin": mg.numpy()}
    if any(i.name == "fdi" for i in sess.get_inputs()):
        feed["fdi"] = np.array([36], dtype=np.int64)
    for _ in range(warmup):
        sess.run(None, feed)
    times = []
    for _ in range(runs):
        t0 = time.perf_counter()
        sess.run(None, feed)
        times.append((time.perf_counter() - t0) * 1e3)
    times.sort()
    return {
        "median_ms": round(statistics.median(times), 2),
        "min_ms": round(times[0], 2),
        "p90_ms": round(times[int(0.9 * (len(times) - 1))], 2),
        "runs": runs,
        "batch": 1,
        "intra_op_threads": threads,
        "onnxruntime": ort.__version__,
        "machine": f"{platform.machine()} {platform.processor() or ''} ({torch.get_num_threads()} torch threads visible)".strip(),
        "note": "measured at export time on a shared machine; see benches/ for controlled runs",
    }


def export_model(
    model: nn.Module,
    out_dir: str | Path,
    *,
    name: str,
    version: str,
    training: dict[str, Any],
    metrics: dict[str, Any] | None = None,
    baseline_metrics: dict[str, Any] | None = None,
    model_info: dict[str, Any] | None = None,
    trained: bool = True,
    notes: str = "",
    opset: int = DEFAULT_OPSET,
    parity_inputs: list[tuple[torch.Tensor, ...]] | None = None,
    cube: DpsrCube = DpsrCube(),
    spec: ContextSpec = ContextSpec(),
) -> dict[str, Any]:
    """Export ``model`` to ``out_dir/model.onnx`` + ``manifest.json``; return the manifest.

    Raises ``RuntimeError`` when the parity error exceeds 1e−4 or the manifest is invalid.
    """
    out_dir = Path(out_dir)
    model = model.eval()
    onnx_path = export_onnx(model, out_dir / "model.onnx", opset)
    inputs = parity_inputs or [example_inputs(1, seed=s) for s in range(3)] + [example_inputs(3, seed=7)]
    parity = parity_check(model, onnx_path, inputs)
    if parity["max_abs_error"] > PARITY_TOL:
        raise RuntimeError(f"parity check failed: max abs error {parity['max_abs_error']:.3e} > {PARITY_TOL}")
    latency = measure_latency(onnx_path)
    n_params = sum(p.numel() for p in model.parameters())
    info = dict(model_info or {})
    info.setdefault("parameters", n_params)
    out_points = getattr(getattr(model, "cfg", None), "output_points", 2048)
    manifest = build_manifest(
        name=name,
        version=version,
        onnx_path=onnx_path,
        opset=opset,
        spec=spec,
        cube=cube,
        training=training,
        metrics=metrics or {},
        baseline_metrics=baseline_metrics or {},
        model=info,
        export_checks={"parity": {**parity, "tolerance": PARITY_TOL, "cases": len(inputs)}, "latency": latency},
        output_points=out_points,
        fdi_input=takes_fdi(model),
        trained=trained,
        notes=notes,
    )
    problems = validate_manifest(manifest, onnx_path)
    if problems:
        raise RuntimeError("manifest invalid:\n  " + "\n  ".join(problems))
    write_manifest(manifest, out_dir / "manifest.json")
    return manifest


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="crownsmith-train export", description=__doc__.split("\n\n")[0])
    src = p.add_mutually_exclusive_group(required=True)
    src.add_argument("--checkpoint", type=Path, help="training checkpoint (RUN_DIR/checkpoint.pt)")
    src.add_argument("--random-init", type=Path, metavar="CONFIG",
                     help="export an UNTRAINED model built from a config (development only)")
    p.add_argument("--out", type=Path, required=True, help="output model folder, e.g. models/default")
    p.add_argument("--eval-data", type=Path, help="held-out case folders: fill metrics + baseline_metrics")
    p.add_argument("--train-data", type=Path, default=None,
                   help="training cases for the baseline's template library (default: the checkpoint's data_dir)")
    p.add_argument("--templates", choices=["auto", "train", "ssm"], default="auto", help="baseline template library")
    p.add_argument("--name", default=None, help="model name (default: the folder name)")
    p.add_argument("--version", default="0.1.0", help="model version (semver)")
    p.add_argument("--opset", type=int, default=DEFAULT_OPSET, help="ONNX opset (≥ 17)")
    p.add_argument("--seed", type=int, default=0, help="seed of a --random-init model")
    p.add_argument("--notes", default="", help="free text recorded in the manifest's notes")
    return p


def main(argv: list[str] | None = None) -> int:
    args = _parser().parse_args(argv)
    if args.opset < 17:
        print("error: --opset must be ≥ 17", file=sys.stderr)
        return 2
    name = args.name or args.out.resolve().name
    if args.checkpoint is not None:
        model, ckpt = load_checkpoint(args.checkpoint)
        training = dict(ckpt.get("provenance", {}))
        training.update({"steps": ckpt.get("step", 0), "seed": ckpt["config"].get("seed"), "config": ckpt["config"]})
        trained, notes = True, args.notes
        model_info = {"architecture": ckpt["model_name"], "params": ckpt["model_params"]}
        # the frame the model was trained in: recorded by the checkpoint; older ones used the legacy frame
        cs = ckpt.get("context_spec")
        spec = ContextSpec.from_manifest(cs) if cs else ContextSpec(lingual_reference="master_all")
    else:
        from .train import load_config

        cfg = load_config(args.random_init)
        torch.manual_seed(args.seed)
        model = build_model(cfg["model"]["name"], cfg["model"].get("params", {}))
        training = {"data_source": "none", "n_train_cases": 0, "steps": 0, "seed": args.seed, "config": cfg}
        trained = False
        notes = "UNTRAINED: random weights, for developing against the contract only; outputs are meaningless."
        model_info = {"architecture": cfg["model"]["name"], "params": cfg["model"].get("params", {})}
        spec = ContextSpec()
    metrics: dict[str, Any] = {}
    baseline: dict[str, Any] = {}
    if args.eval_data is not None:
        from .evaluate import evaluate_dir

        train_dir = args.train_data or (Path(training["data_dir"]) if training.get("data_dir") else None)
        report = evaluate_dir(model, args.eval_data, train_data=train_dir, templates=args.templates, spec=spec)
        metrics = {**report["model"], "data": _repo_relative(args.eval_data), "template_source": report["template_source"],
                   "gt_reference": report["gt_reference"]}
        baseline = {**report["baseline"], "method": "template: " + report["template_source"] +
                    ", similarity ICP of the cervical ring to the margin"}
    manifest = export_model(model, args.out, name=name, version=args.version, training=training,
                            metrics=metrics, baseline_metrics=baseline, model_info=model_info,
                            trained=trained, notes=notes, opset=args.opset, spec=spec,
                            cube=DpsrCube(scale_per_mm=spec.scale_per_mm))
    chk = manifest["export_checks"]
    print(f"wrote {args.out / 'model.onnx'} ({manifest['onnx']['size_bytes'] / 1e6:.2f} MB, sha256 {manifest['onnx']['sha256'][:12]}…)")
    print(f"parity max abs error {chk['parity']['max_abs_error']:.2e}; latency median {chk['latency']['median_ms']} ms (batch 1, 2 threads)")
    if metrics:
        print(json.dumps({"model": metrics, "baseline": baseline}, indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

"""The model manifest (``models-spec/crown-completion-v1.md`` §5): build, validate, write.

A manifest is a plain JSON dict. :func:`build_manifest` fills every required field from the
exported ONNX file and the training / evaluation records; :func:`validate_manifest` checks it
against ``models-spec/manifest.schema.json`` when that file exists and always runs our own
consistency checks (hash, I/O names and shapes against the ONNX graph).
"""

from __future__ import annotations

import datetime as _dt
import hashlib
import json
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from .context import ContextSpec

SCHEMA_ID = "crownsmith-model-manifest/1"
CONTRACT = "crown-completion-v1"
CONTRACT_V2 = "crown-completion-v2"  # v1 + the `fdi [batch]` int64 input
CONTRACTS = (CONTRACT, CONTRACT_V2)
REPO_ROOT = Path(__file__).resolve().parents[2]
SCHEMA_PATH = REPO_ROOT / "models-spec" / "manifest.schema.json"

__all__ = [
    "SCHEMA_ID",
    "CONTRACT",
    "CONTRACT_V2",
    "SCHEMA_PATH",
    "DpsrCube",
    "io_spec",
    "sha256_file",
    "build_manifest",
    "validate_manifest",
    "write_manifest",
    "read_manifest",
]


@dataclass(frozen=True)
class DpsrCube:
    """The DPSR cube of the contract (§4): side ``side_mm`` centred at ``center_model``.

    ``u = (q − centre) / (side_mm · scale_per_mm) + 0.5`` maps model coordinates ``q`` to the unit
    cube of :func:`crownsmith_train.dpsr.dpsr`.
    """

    cube_side_mm: float = 22.0
    cube_center_model: tuple[float, float, float] = (0.0, 0.0, 0.3)
    resolution: int = 128
    sigma: float = 2.0
    scale_per_mm: float = ContextSpec().scale_per_mm  # a copy of frame.scale_per_mm, not a second source

    @classmethod
    def from_manifest(cls, manifest: dict[str, Any]) -> "DpsrCube":
        """The ``dpsr`` object of a manifest, at its ``frame.scale_per_mm``."""
        d = manifest["dpsr"]
        return cls(cube_side_mm=float(d["cube_side_mm"]), cube_center_model=tuple(float(v) for v in d["cube_center_model"]),
                   resolution=int(d["resolution"]), sigma=float(d["sigma"]),
                   scale_per_mm=float(manifest["frame"]["scale_per_mm"]))

    @property
    def side_model(self) -> float:
        return self.cube_side_mm * self.scale_per_mm

    def to_unit(self, q: Any) -> Any:
        """Model frame ``[..., 3]`` (numpy or torch) → unit cube ``[..., 3]``."""
        c = np.asarray(self.cube_center_model, dtype=np.float32)
        if hasattr(q, "new_tensor"):
            c = q.new_tensor(c)
        return (q - c) / self.side_model + 0.5

    def from_unit(self, u: Any) -> Any:
        """Unit cube ``[..., 3]`` → model frame ``[..., 3]``."""
        c = np.asarray(self.cube_center_model, dtype=np.float32)
        if hasattr(u, "new_tensor"):
            c = u.new_tensor(c)
        return (u - 0.5) * self.side_model + c

    def to_manifest(self) -> dict[str, Any]:
        d = asdict(self)
        d.pop("scale_per_mm")
        d["cube_center_model"] = list(self.cube_center_model)
        d["grid_layout"] = "psi[i, j, k] at node (i, j, k) / resolution of the unit cube; axis 0 = x"
        d["inside"] = "negative"
        return d


def io_spec(
    context_points: int = 2048, margin_points: int = 128, output_points: int = 2048, fdi_input: bool = False
) -> dict[str, list]:
    """Input/output descriptions of the contract (a dynamic dimension is the string ``"batch"``);
    ``fdi_input`` adds v2's ``fdi`` input (int64 ``[batch]``)."""
    inputs: list[dict[str, Any]] = [
        {"name": "context", "dtype": "float32", "shape": ["batch", context_points, 6]},
        {"name": "margin", "dtype": "float32", "shape": ["batch", margin_points, 3]},
    ]
    if fdi_input:
        inputs.append({"name": "fdi", "dtype": "int64", "shape": ["batch"]})
    return {
        "inputs": inputs,
        "outputs": [
            {"name": "points", "dtype": "float32", "shape": ["batch", output_points, 3]},
            {"name": "normals", "dtype": "float32", "shape": ["batch", output_points, 3]},
        ],
    }


def sha256_file(path: str | Path) -> str:
    """Hex sha256 of a file."""
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def _jsonable(x: Any) -> Any:
    if isinstance(x, dict):
        return {str(k): _jsonable(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_jsonable(v) for v in x]
    if isinstance(x, (np.floating, np.integer)):
        return x.item()
    if isinstance(x, np.ndarray):
        return x.tolist()
    if isinstance(x, Path):
        return str(x)
    return x


def build_manifest(
    *,
    name: str,
    version: str,
    onnx_path: str | Path,
    opset: int,
    spec: ContextSpec,
    cube: DpsrCube,
    training: dict[str, Any],
    metrics: dict[str, Any],
    baseline_metrics: dict[str, Any],
    model: dict[str, Any] | None = None,
    export_checks: dict[str, Any] | None = None,
    output_points: int = 2048,
    fdi_input: bool = False,
    trained: bool = True,
    notes: str = "",
    created: str | None = None,
) -> dict[str, Any]:
    """Assemble a manifest dict (all required fields of §5, plus ``model``, ``export_checks``).

    Args:
        onnx_path: the exported file; its sha256 and file name are recorded.
        training: provenance (``data_source``, ``n_train_cases``, ``steps``, ``seed``, ``config``…).
        metrics / baseline_metrics: held-out evaluation of the model and the template baseline.
        export_checks: parity (max abs error) and latency measurements.
        fdi_input: the graph takes ``fdi`` (contract ``crown-completion-v2``).
        trained: ``False`` for a random-weight development model (also stated in ``notes``).
    """
    onnx_path = Path(onnx_path)
    if cube.scale_per_mm != spec.scale_per_mm:
        raise ValueError(f"DPSR cube scale {cube.scale_per_mm} ≠ frame.scale_per_mm {spec.scale_per_mm}: "
                         "build the cube from the context spec (DpsrCube(scale_per_mm=spec.scale_per_mm))")
    frame_ctx = spec.to_manifest()
    man: dict[str, Any] = {
        "schema": SCHEMA_ID,
        "contract": CONTRACT_V2 if fdi_input else CONTRACT,
        "name": name,
        "version": version,
        "created": created or _dt.datetime.now(_dt.timezone.utc).replace(microsecond=0).isoformat(),
        "trained": trained,
        "notes": notes,
        "onnx": {"file": onnx_path.name, "sha256": sha256_file(onnx_path), "opset": int(opset),
                 "size_bytes": onnx_path.stat().st_size},
        **io_spec(spec.context_points, spec.margin_points, output_points, fdi_input),
        "frame": frame_ctx["frame"],
        "context": frame_ctx["context"],
        "dpsr": cube.to_manifest(),
        "training": training,
        "metrics": metrics,
        "baseline_metrics": baseline_metrics,
    }
    if model is not None:
        man["model"] = model
    if export_checks is not None:
        man["export_checks"] = export_checks
    return _jsonable(man)


def validate_manifest(
    manifest: dict[str, Any], onnx_path: str | Path | None = None, schema_path: str | Path | None = None
) -> list[str]:
    """Problems of a manifest (empty list = valid).

    Checks the JSON schema (``models-spec/manifest.schema.json`` when present), the required fields,
    and — with ``onnx_path`` — the sha256 and the graph's input/output names, dtypes and ranks.
    """
    problems: list[str] = []
    schema_file = Path(schema_path) if schema_path else SCHEMA_PATH
    if schema_file.exists():
        import jsonschema

        schema = json.loads(schema_file.read_text())
        validator = jsonschema.Draft202012Validator(schema)
        for err in validator.iter_errors(manifest):
            loc = "/".join(str(p) for p in err.absolute_path) or "<root>"
            problems.append(f"schema: {loc}: {err.message}")
    for key in ("schema", "contract", "name", "version", "created", "onnx", "inputs", "outputs",
                "frame", "context", "dpsr", "training", "metrics", "baseline_metrics"):
        if key not in manifest:
            problems.append(f"missing required field {key!r}")
    if manifest.get("schema") != SCHEMA_ID:
        problems.append(f"schema must be {SCHEMA_ID!r}")
    if manifest.get("contract") not in CONTRACTS:
        problems.append(f"contract must be one of {list(CONTRACTS)}")
    if onnx_path is not None:
        onnx_path = Path(onnx_path)
        if manifest.get("onnx", {}).get("sha256") != sha256_file(onnx_path):
            problems.append(f"onnx.sha256 does not match {onnx_path}")
        import onnx

        graph = onnx.load(str(onnx_path), load_external_data=False).graph
        for kind, values in (("inputs", graph.input), ("outputs", graph.output)):
            want = manifest.get(kind, [])
            got = []
            for v in values:
                dims = [d.dim_param if d.dim_param else d.dim_value for d in v.type.tensor_type.shape.dim]
                import onnx.helper

                dtype = onnx.helper.tensor_dtype_to_np_dtype(v.type.tensor_type.elem_type).name
                got.append({"name": v.name, "shape": dims, "dtype": dtype})
            if [w["name"] for w in want] != [g["name"] for g in got]:
                problems.append(f"{kind}: names {[w['name'] for w in want]} != graph {[g['name'] for g in got]}")
                continue
            for w, g in zip(want, got):
                if list(w["shape"]) != list(g["shape"]):
                    problems.append(f"{kind} {w['name']}: shape {w['shape']} != graph {g['shape']}")
                if w.get("dtype") != g["dtype"]:
                    problems.append(f"{kind} {w['name']}: dtype {w.get('dtype')} != graph {g['dtype']}")
    return problems


def write_manifest(manifest: dict[str, Any], path: str | Path) -> None:
    """Write pretty JSON (sorted by insertion order, trailing newline)."""
    Path(path).write_text(json.dumps(manifest, indent=2) + "\n")


def read_manifest(path: str | Path) -> dict[str, Any]:
    return json.loads(Path(path).read_text())


@dataclass
class LatencyRecord:
    """Latency of one ONNX file: median / p90 of ``runs`` batch-1 runs, ms."""

    median_ms: float
    p90_ms: float
    runs: int
    intra_op_threads: int
    onnxruntime: str
    machine: str = field(default="")

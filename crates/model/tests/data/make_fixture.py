"""Writes the tiny test model `sphere.onnx` (+ `manifest.json`) for crownsmith-model tests.

The graph has the I/O of models-spec/crown-completion-v1 (`context` [B,2048,6] + `margin`
[B,128,3] -> `points`, `normals` [B,2048,3], float32) and no weights: each context point is
projected radially onto a sphere of radius 0.4 model units (4 mm) centred at (0, 0, 0.3), so the
pipeline sees a closed, oriented "crown" above the margin. `margin` is used (times 0) so that the
input is live in the graph. Run: `.venv/bin/python crates/model/tests/data/make_fixture.py`.
"""

import hashlib
import json
import pathlib

import numpy as np
import onnx
from onnx import TensorProto, helper, numpy_helper

HERE = pathlib.Path(__file__).parent


def build(margin_points: int = 128) -> onnx.ModelProto:
    ctx = helper.make_tensor_value_info("context", TensorProto.FLOAT, ["batch", 2048, 6])
    mar = helper.make_tensor_value_info("margin", TensorProto.FLOAT, ["batch", margin_points, 3])
    pts = helper.make_tensor_value_info("points", TensorProto.FLOAT, ["batch", 2048, 3])
    nrm = helper.make_tensor_value_info("normals", TensorProto.FLOAT, ["batch", 2048, 3])
    inits = [
        numpy_helper.from_array(np.array([0], np.int64), "s0"),
        numpy_helper.from_array(np.array([3], np.int64), "s3"),
        numpy_helper.from_array(np.array([2], np.int64), "ax2"),
        numpy_helper.from_array(np.array([1], np.int64), "ax1"),
        numpy_helper.from_array(np.array([0.0, 0.0, 0.3], np.float32), "centre"),
        numpy_helper.from_array(np.array(0.4, np.float32), "radius"),
        numpy_helper.from_array(np.array(1e-6, np.float32), "eps"),
        numpy_helper.from_array(np.array(0.0, np.float32), "zero"),
    ]
    nodes = [
        helper.make_node("Slice", ["context", "s0", "s3", "ax2"], ["xyz"]),
        helper.make_node("Sub", ["xyz", "centre"], ["d"]),
        helper.make_node("Mul", ["d", "d"], ["d2"]),
        helper.make_node("ReduceSum", ["d2", "ax2"], ["n2"], keepdims=1),
        helper.make_node("Sqrt", ["n2"], ["n"]),
        helper.make_node("Add", ["n", "eps"], ["ne"]),
        helper.make_node("Div", ["d", "ne"], ["normals"]),
        helper.make_node("ReduceSum", ["margin", "ax1"], ["mm"], keepdims=1),
        helper.make_node("Mul", ["mm", "zero"], ["m0"]),
        helper.make_node("Mul", ["normals", "radius"], ["r"]),
        helper.make_node("Add", ["r", "centre"], ["rc"]),
        helper.make_node("Add", ["rc", "m0"], ["points"]),
    ]
    graph = helper.make_graph(nodes, "sphere_fixture", [ctx, mar], [pts, nrm], inits)
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", 17)])
    model.ir_version = 8
    onnx.checker.check_model(model)
    return model


def main() -> None:
    path = HERE / "sphere.onnx"
    onnx.save(build(), path)
    sha = hashlib.sha256(path.read_bytes()).hexdigest()
    manifest = json.loads((HERE / "manifest.template.json").read_text())
    manifest["onnx"]["sha256"] = sha
    (HERE / "manifest.json").write_text(json.dumps(manifest, indent=2) + "\n")
    print(path, path.stat().st_size, "bytes", sha)
    # A graph whose `margin` is [batch, 64, 3]: the manifest (128) does not describe it.
    onnx.save(build(margin_points=64), HERE / "sphere_m64.onnx")


if __name__ == "__main__":
    main()

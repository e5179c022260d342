"""Writes the tiny test model `sphere.onnx` (+ `manifest.json`) for crownsmith-model tests.

Also writes `v2/sphere_v2.onnx` + `v2/manifest.json` (crown-completion-v2: plus `fdi`).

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


def build_v2() -> onnx.ModelProto:
    """The crown-completion-v2 fixture: v1's sphere graph plus the `fdi` input ([batch] int64);
    the sphere radius is 0.4 + 0.001·fdi model units, so a test sees which FDI reached the graph."""
    v1 = build()
    g = v1.graph
    g.input.append(helper.make_tensor_value_info("fdi", TensorProto.INT64, ["batch"]))
    g.initializer.extend([
        numpy_helper.from_array(np.array([1, 2], np.int64), "ax12"),
        numpy_helper.from_array(np.array(0.001, np.float32), "per_fdi"),
    ])
    for node in g.node:  # `r = normals · radius` becomes `r = normals · radius_b`
        if node.op_type == "Mul" and list(node.input) == ["normals", "radius"]:
            node.input[1] = "radius_b"
    g.node.extend([
        helper.make_node("Cast", ["fdi"], ["fdi_f"], to=TensorProto.FLOAT),
        helper.make_node("Unsqueeze", ["fdi_f", "ax12"], ["fdi_b"]),
        helper.make_node("Mul", ["fdi_b", "per_fdi"], ["dr"]),
        helper.make_node("Add", ["dr", "radius"], ["radius_b"]),
    ])
    # keep the node list topologically sorted: move the radius nodes before their first use
    nodes = list(g.node)
    tail = nodes[-4:]
    head = [n for n in nodes[:-4]]
    at = next(i for i, n in enumerate(head) if "radius_b" in n.input)
    del g.node[:]
    g.node.extend(head[:at] + tail + head[at:])
    g.name = "sphere_fixture_v2"
    onnx.checker.check_model(v1)
    return v1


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
    # crown-completion-v2: the same sphere with the `fdi` input, in v2/.
    v2 = HERE / "v2"
    v2.mkdir(exist_ok=True)
    path2 = v2 / "sphere_v2.onnx"
    onnx.save(build_v2(), path2)
    man2 = json.loads((HERE / "manifest.template.json").read_text())
    man2.update({"contract": "crown-completion-v2", "name": "sphere-fixture-v2"})
    man2["onnx"].update({"file": path2.name, "sha256": hashlib.sha256(path2.read_bytes()).hexdigest()})
    man2["inputs"].append({"name": "fdi", "dtype": "int64", "shape": ["batch"]})
    man2["training"]["data_source"] = "none: hand-built test graph (sphere of radius 0.4 + 0.001·fdi)"
    (v2 / "manifest.json").write_text(json.dumps(man2, indent=2) + "\n")
    print(path2, path2.stat().st_size, "bytes")


if __name__ == "__main__":
    main()

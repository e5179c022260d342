"""Tests of crownsmith_train.context (contract crown-completion-v1 §1–2) on procedural cases."""

import json
from pathlib import Path

import numpy as np
import pytest

from crownsmith_train.context import ContextError, ContextSpec, Frame, build_context, compute_frame
from crownsmith_train.data.case_io import Case, Mesh, read_case
from crownsmith_train.data.procedural import generate_case
from crownsmith_train.data.synth import crop_mesh
from crownsmith_train.geometry import resample_closed_polyline, rotation_matrix, signed_area_xy


@pytest.fixture(scope="module")
def case() -> Case:
    return generate_case(36, seed=11)


@pytest.fixture(scope="module")
def upper_case() -> Case:
    return generate_case(14, seed=12)


def test_shapes_counts_and_one_hot(case: Case):
    spec = ContextSpec()
    mi = build_context(case, spec)
    assert mi.context.shape == (2048, 6) and mi.context.dtype == np.float32
    assert mi.margin.shape == (128, 3) and mi.margin.dtype == np.float32
    onehot = mi.context[:, 3:]
    assert np.all(onehot.sum(axis=1) == 1.0)
    assert np.all(onehot[:1280, 0] == 1) and np.all(onehot[1280:1536, 1] == 1) and np.all(onehot[1536:, 2] == 1)
    for name, count in (("master", 1280), ("die", 256), ("antagonist", 512)):
        assert mi.indices[name].shape == (count,)
        assert len(np.unique(mi.indices[name])) == count  # enough vertices: no repeats
    # every context point is within the crop radius of the origin (model units: 1.4)
    assert np.linalg.norm(mi.context[:, :3], axis=1).max() <= 1.4 + 1e-6
    # the chosen vertices, mapped, are the context rows
    q = mi.frame.to_model(case.master.vertices[mi.indices["master"]])
    np.testing.assert_allclose(mi.context[:1280, :3], q, atol=1e-6)


@pytest.mark.parametrize("which", ["case", "upper_case"])
def test_frame_orthonormal_right_handed_z_to_antagonist(which, request):
    c: Case = request.getfixturevalue(which)
    mi = build_context(c)
    r = mi.frame.rotation
    np.testing.assert_allclose(r @ r.T, np.eye(3), atol=1e-12)
    assert np.linalg.det(r) == pytest.approx(1.0, abs=1e-12)
    np.testing.assert_allclose(np.cross(r[0], r[1]), r[2], atol=1e-12)
    antag = mi.context[1536:, :3]
    assert np.mean(antag[:, 2]) > 0.2  # antagonist lies above the margin (> 2 mm)
    # y points lingually: toward the centroid of the arch
    g = mi.frame.to_model(c.master.vertices.mean(axis=0)[None])[0]
    assert g[1] > 0 and abs(g[2]) < 3.0
    # origin is the margin centroid, margin is counter-clockwise from +z and starts at the first point
    assert np.linalg.norm(mi.margin.mean(axis=0)) < 1e-6
    assert signed_area_xy(mi.margin.astype(np.float64)) > 0
    np.testing.assert_allclose(mi.margin_mm[0], c.margin[0], atol=1e-12)


def test_margin_resampled_on_the_closed_curve(case: Case):
    mi = build_context(case)
    ref = resample_closed_polyline(case.margin, 128)
    # same point set (the order may be reversed after point 0)
    assert np.allclose(np.sort(ref, axis=0), np.sort(mi.margin_mm, axis=0))


def test_rigid_motion_leaves_model_input_unchanged(case: Case):
    mi = build_context(case)
    rot = rotation_matrix([0.4, -1.1, 2.3])
    moved = case.transformed(rot, np.array([31.0, -7.5, 120.0]))
    mj = build_context(moved)
    np.testing.assert_allclose(mj.context, mi.context, atol=1e-5)
    np.testing.assert_allclose(mj.margin, mi.margin, atol=1e-5)
    for name in mi.indices:
        assert np.array_equal(mi.indices[name], mj.indices[name])
    np.testing.assert_allclose(mj.frame.rotation, mi.frame.rotation @ rot.T, atol=1e-9)


def test_reversed_margin_gives_same_frame_and_ccw_margin(case: Case):
    rev = Case(**{**case.__dict__, "margin": np.concatenate([case.margin[:1], case.margin[1:][::-1]])})
    a, b = build_context(case), build_context(rev)
    np.testing.assert_allclose(a.frame.rotation, b.frame.rotation, atol=1e-9)
    np.testing.assert_allclose(a.margin, b.margin, atol=1e-5)


def test_fallback_lingual_axis_on_symmetric_crop(case: Case):
    c = case.margin.mean(axis=0)
    cropped = Case(**{**case.__dict__, "master": crop_mesh(case.master, c, 6.0)})
    fr, _ = compute_frame(cropped)
    g = cropped.master.vertices.mean(axis=0)
    h = (g - fr.origin) - np.dot(g - fr.origin, fr.rotation[2]) * fr.rotation[2]
    if np.linalg.norm(h) >= 1.0:
        pytest.skip("crop not symmetric enough to exercise the fallback")
    r = fr.rotation
    np.testing.assert_allclose(r @ r.T, np.eye(3), atol=1e-12)
    assert np.linalg.det(r) == pytest.approx(1.0)
    mi = build_context(cropped)
    rot = rotation_matrix([0.1, 0.2, -0.3])
    mj = build_context(cropped.transformed(rot, np.array([1.0, 2.0, 3.0])))
    # the fallback x sign depends on scanner components, so only |x| agrees in general; here the
    # rotation is small enough to keep the sign
    np.testing.assert_allclose(mj.context, mi.context, atol=1e-5)


def test_empty_crop_is_an_error(case: Case):
    far = Mesh(case.antagonist.vertices + np.array([0.0, 500.0, 0.0]), case.antagonist.faces)
    bad = Case(**{**case.__dict__, "antagonist": far})
    with pytest.raises(ContextError, match="antagonist: no vertex within 14 mm"):
        build_context(bad)
    bad_die = Case(**{**case.__dict__, "die": Mesh(case.die.vertices + 100.0, case.die.faces)})
    with pytest.raises(ContextError, match="die"):
        build_context(bad_die)


def test_few_vertices_repeat_cyclically(case: Case):
    tiny_die = Mesh(case.die.vertices[::60].copy(), None)
    mi = build_context(Case(**{**case.__dict__, "die": tiny_die}))
    idx = mi.indices["die"]
    n = len(np.unique(idx))
    assert n < 256
    assert np.array_equal(idx, idx[np.arange(256) % n])


def test_frame_round_trip():
    fr = Frame(origin=np.array([1.0, 2.0, 3.0]), rotation=rotation_matrix([0.3, 0.1, -0.7]), scale=0.1)
    p = np.random.default_rng(0).normal(size=(10, 3)) * 10
    np.testing.assert_allclose(fr.to_mm(fr.to_model(p)), p, atol=1e-12)
    d = p / np.linalg.norm(p, axis=1, keepdims=True)
    np.testing.assert_allclose(np.linalg.norm(fr.dirs_to_model(d), axis=1), 1.0)
    np.testing.assert_allclose(fr.dirs_to_mm(fr.dirs_to_model(d)), d, atol=1e-12)
    assert np.linalg.norm(fr.to_model(p[:1] + 0) - fr.to_model(p[1:2])) == pytest.approx(
        0.1 * np.linalg.norm(p[0] - p[1]))


def test_spec_from_manifest_round_trip():
    spec = ContextSpec(crop_radius_mm=12.0, master_points=1000)
    again = ContextSpec.from_manifest(spec.to_manifest())
    assert again == spec and again.context_points == 1000 + 256 + 512


FIXTURE = Path(__file__).resolve().parents[2] / "tests" / "data" / "context_fixture"


@pytest.mark.skipif(not (FIXTURE / "expected.json").is_file(), reason="tests/data/context_fixture is absent")
def test_cross_language_fixture_is_reproduced():
    exp = json.loads((FIXTURE / "expected.json").read_text())
    case = read_case(FIXTURE)
    spec = ContextSpec.from_manifest(exp["spec"])
    mi = build_context(case, spec)
    for name in ("master", "die", "antagonist"):
        assert mi.indices[name].tolist() == exp["indices"][name]
    np.testing.assert_allclose(mi.frame.origin, exp["frame"]["origin_mm"], atol=1e-9)
    np.testing.assert_allclose(mi.frame.rotation, exp["frame"]["rotation_rows_xyz"], atol=1e-9)
    np.testing.assert_allclose(mi.context, np.array(exp["context"], dtype=np.float32), atol=1e-6)
    np.testing.assert_allclose(mi.margin, np.array(exp["margin"], dtype=np.float32), atol=1e-6)
    # the JSON numbers are float32 values written exactly (float64 -> float32 -> float64 is lossless)
    ctx64 = np.array(exp["context"], dtype=np.float64)
    assert np.array_equal(ctx64.astype(np.float32).astype(np.float64), ctx64)
    assert exp["robustness"]["lingual_projection_mm"] > 1.5


SCHEMA = Path(__file__).resolve().parents[2] / "models-spec" / "manifest.schema.json"


def sample_manifest() -> dict:
    spec = ContextSpec()
    fc = spec.to_manifest()
    return {
        "schema": "crownsmith-model-manifest/1",
        "contract": "crown-completion-v1",
        "name": "default",
        "version": "1.0.0",
        "created": "2026-12-13T08:00:00Z",
        "onnx": {"file": "model.onnx", "sha256": "ab" * 32, "opset": 17},
        "inputs": [
            {"name": "context", "dtype": "float32", "shape": ["batch", 2048, 6]},
            {"name": "margin", "dtype": "float32", "shape": ["batch", 128, 3]},
        ],
        "outputs": [
            {"name": "points", "dtype": "float32", "shape": ["batch", 2048, 3]},
            {"name": "normals", "dtype": "float32", "shape": ["batch", 2048, 3]},
        ],
        "frame": fc["frame"],
        "context": fc["context"],
        "dpsr": {"cube_side_mm": 22.0, "cube_center_model": [0.0, 0.0, 0.3], "resolution": 128, "sigma": 2.0},
        "training": {"data_source": "ssm", "steps": 1000, "seed": 0, "config": {}},
        "metrics": {"cd_l1_mm": 0.3},
        "baseline_metrics": {"cd_l1_mm": 0.5},
    }


def _validator():
    import jsonschema

    schema = json.loads(SCHEMA.read_text())
    jsonschema.Draft202012Validator.check_schema(schema)
    return jsonschema.Draft202012Validator(schema, format_checker=jsonschema.FormatChecker())


def test_manifest_schema_accepts_a_valid_manifest():
    v = _validator()
    errors = list(v.iter_errors(sample_manifest()))
    assert errors == []
    assert ContextSpec.from_manifest(sample_manifest()) == ContextSpec()


def _broken(path: list, value) -> dict:
    m = sample_manifest()
    obj = m
    for key in path[:-1]:
        obj = obj[key]
    if value is KeyError:
        del obj[path[-1]]
    else:
        obj[path[-1]] = value
    return m


@pytest.mark.parametrize(
    "path,value",
    [
        (["frame", "scale_per_mm"], KeyError),  # a contract number missing
        (["context", "crop_mm"], 14.0),  # unknown field in a closed object
        (["inputs", 0, "name"], "ctx"),  # wrong tensor name
        (["inputs", 1, "shape"], ["batch", 128, 4]),  # wrong last dimension
        (["outputs", 0, "dtype"], "float16"),
        (["onnx", "sha256"], "XYZ"),
        (["created"], "yesterday"),
        (["contract"], "crown-completion-v2"),
        (["training"], {"steps": 3}),
        (["metrics"], KeyError),
    ],
)
def test_manifest_schema_rejects_a_wrong_manifest(path, value):
    assert list(_validator().iter_errors(_broken(path, value)))


def test_committed_default_manifest_is_valid_if_present():
    p = Path(__file__).resolve().parents[2] / "models" / "default" / "manifest.json"
    if not p.is_file():
        pytest.skip("models/default/manifest.json is absent")
    errors = [e.message for e in _validator().iter_errors(json.loads(p.read_text()))]
    assert errors == []


def test_fixture_generation_is_deterministic(tmp_path: Path):
    from crownsmith_train.data.fixture import write_fixture

    a = write_fixture(tmp_path / "a")
    b = write_fixture(tmp_path / "b")
    assert a == b
    assert (tmp_path / "a" / "master_arch.ply").read_bytes() == (tmp_path / "b" / "master_arch.ply").read_bytes()
    size = sum(p.stat().st_size for p in (tmp_path / "a").iterdir())
    assert size < 600_000


@pytest.mark.skipif(not (FIXTURE / "expected.json").is_file(), reason="tests/data/context_fixture is absent")
def test_fixture_variants_are_reproduced():
    """Both lingual references and the STL case (die welded on reading)."""
    exp = json.loads((FIXTURE / "expected.json").read_text())
    names = [v["name"] for v in exp["variants"]]
    assert names == ["crop_tangent", "stl_die_crop_tangent"]
    for v in exp["variants"]:
        case = read_case(FIXTURE / v["case"])
        spec = ContextSpec.from_manifest(v["spec"])
        assert spec.lingual_reference == "crop_tangent"
        mi = build_context(case, spec)
        for name in ("master", "die", "antagonist"):
            assert mi.indices[name].tolist() == v["indices"][name], (v["name"], name)
        np.testing.assert_allclose(mi.frame.rotation, v["frame"]["rotation_rows_xyz"], atol=1e-9)
        np.testing.assert_allclose(mi.margin, np.array(v["margin"], dtype=np.float32), atol=1e-6)
        assert v["robustness"]["lingual_projection_mm"] > 1.5
    # the two references give different frames on this cropped arch (the point of the field)
    r0 = np.array(exp["frame"]["rotation_rows_xyz"])
    r1 = np.array(exp["variants"][0]["frame"]["rotation_rows_xyz"])
    assert np.degrees(np.arccos(np.clip(r0[1] @ r1[1], -1, 1))) > 5.0
    stl = exp["variants"][1]
    assert stl["die_vertices_welded"] < stl["die_stl_corners"]


def test_manifest_without_lingual_reference_means_the_legacy_frame():
    m = sample_manifest()
    del m["frame"]["lingual_reference"]
    assert ContextSpec.from_manifest(m).lingual_reference == "master_all"
    assert list(_validator().iter_errors(m)) == []
    assert ContextSpec().lingual_reference == "crop_tangent"
    with pytest.raises(ValueError, match="lingual_reference"):
        ContextSpec(lingual_reference="master_within")


def test_stl_corners_are_welded_like_the_rust_reader(tmp_path: Path):
    """Two triangles sharing an edge: 6 STL corners → 4 vertices, first-occurrence order; −0.0 = +0.0."""
    from crownsmith_train.data.case_io import read_mesh
    from crownsmith_train.data.fixture import write_stl

    v = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [1, 1, 0]], float)
    write_stl(v, np.array([[0, 1, 2], [2, 1, 3]]), tmp_path / "two.stl")
    m = read_mesh(tmp_path / "two.stl")
    assert m.vertices.shape == (4, 3) and m.faces.tolist() == [[0, 1, 2], [2, 1, 3]]
    v2 = v.copy()
    v2[0] = [-0.0, 0.0, -0.0]
    write_stl(np.concatenate([v, v2[:1]]), np.array([[0, 1, 2], [4, 2, 1]]), tmp_path / "zero.stl")
    m2 = read_mesh(tmp_path / "zero.stl")
    assert m2.vertices.shape == (3, 3) and m2.faces.tolist() == [[0, 1, 2], [0, 2, 1]]

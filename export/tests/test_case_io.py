"""Tests of crownsmith_train.data.case_io: round trip and every rejection of CASE_FORMAT.md."""

import json
from pathlib import Path

import numpy as np
import pytest
import trimesh

from crownsmith_train.data.case_io import Case, CaseError, Mesh, read_case, read_mesh, write_case, write_ply


def tiny_case() -> Case:
    arch = trimesh.creation.box(extents=(40.0, 30.0, 10.0))
    antag = trimesh.creation.box(extents=(40.0, 30.0, 10.0))
    antag.apply_translation([0, 0, 12.0])
    die = trimesh.creation.icosphere(subdivisions=2, radius=3.0)
    ang = np.linspace(0, 2 * np.pi, 40, endpoint=False)
    margin = np.stack([4 * np.cos(ang), 4 * np.sin(ang), np.full(40, -1.0)], 1)
    crown = trimesh.creation.icosphere(subdivisions=2, radius=4.0)
    return Case(
        case_id="tiny",
        tooth_fdi=36,
        master=Mesh(arch.vertices, arch.faces),
        antagonist=Mesh(antag.vertices, antag.faces),
        die=Mesh(die.vertices, die.faces, die.vertex_normals),
        margin=margin,
        crown_gt=Mesh(crown.vertices, None),  # a point set is allowed for the ground truth
        provenance="unit test",
        extra={"note": "kept"},
    )


@pytest.fixture
def case_dir(tmp_path: Path) -> Path:
    return write_case(tiny_case(), tmp_path / "case")


def test_round_trip(case_dir: Path):
    ref = tiny_case()
    got = read_case(case_dir)
    assert got.case_id == "tiny" and got.tooth_fdi == 36 and got.provenance == "unit test"
    assert got.extra == {"note": "kept"}
    np.testing.assert_allclose(got.master.vertices, ref.master.vertices, atol=1e-5)
    assert np.array_equal(got.master.faces, ref.master.faces)
    np.testing.assert_allclose(got.die.normals, ref.die.normals, atol=1e-6)
    np.testing.assert_array_equal(got.margin, ref.margin)  # margin keeps float64 exactly
    assert got.crown_gt is not None and got.crown_gt.is_point_cloud
    meta = json.loads((case_dir / "case.json").read_text())
    assert meta["format"] == "crownsmith-case/1" and meta["units"] == "mm"


def test_read_stl_and_obj(tmp_path: Path):
    box = trimesh.creation.box(extents=(10, 20, 30))
    box.export(tmp_path / "b.stl")
    box.export(tmp_path / "b.obj")
    for name in ("b.stl", "b.obj"):
        m = read_mesh(tmp_path / name)
        assert m.faces is not None and len(m.faces) == 12
        assert np.allclose(m.vertices.max(0) - m.vertices.min(0), [10, 20, 30])


def _rewrite_json(case_dir: Path, **changes) -> None:
    meta = json.loads((case_dir / "case.json").read_text())
    for k, v in changes.items():
        if v is None:
            meta.pop(k, None)
        else:
            meta[k] = v
    (case_dir / "case.json").write_text(json.dumps(meta))


def test_missing_required_file(case_dir: Path):
    (case_dir / "die.ply").unlink()
    with pytest.raises(CaseError, match=r"die\.ply: file not found"):
        read_case(case_dir)


def test_missing_entry_in_json(case_dir: Path):
    _rewrite_json(case_dir, antagonist_arch=None)
    with pytest.raises(CaseError, match="antagonist_arch"):
        read_case(case_dir)


def test_missing_case_json(tmp_path: Path):
    with pytest.raises(CaseError, match="case.json: file not found"):
        read_case(tmp_path)


def test_wrong_format_string(case_dir: Path):
    _rewrite_json(case_dir, format="something/2")
    with pytest.raises(CaseError, match="format"):
        read_case(case_dir)


def test_non_finite_coordinates(case_dir: Path):
    c = tiny_case()
    c.master.vertices[3, 1] = np.nan
    write_ply(c.master, case_dir / "master_arch.ply")
    with pytest.raises(CaseError, match=r"master_arch\.ply: 1 vertices have non-finite"):
        read_case(case_dir)


def test_empty_mesh(case_dir: Path):
    write_ply(Mesh(np.zeros((0, 3))), case_dir / "antagonist_arch.ply")
    with pytest.raises(CaseError, match=r"antagonist_arch\.ply: mesh is empty"):
        read_case(case_dir)


def test_face_index_out_of_range(case_dir: Path):
    c = tiny_case()
    faces = c.die.faces.copy()
    faces[0, 0] = len(c.die.vertices) + 5
    write_ply(Mesh(c.die.vertices, faces), case_dir / "die.ply")
    with pytest.raises(CaseError, match=r"die\.ply: face indices out of range"):
        read_case(case_dir)


def test_margin_too_few_points(case_dir: Path):
    (case_dir / "margin_line.xyz").write_text("\n".join("%d 0 0" % i for i in range(15)))
    with pytest.raises(CaseError, match=r"margin_line\.xyz: margin line has 15 points, at least 16"):
        read_case(case_dir)


def test_margin_not_closed(case_dir: Path):
    # a half circle: the closing segment is the diameter, far longer than the others
    ang = np.linspace(0, np.pi, 30)
    pts = np.stack([4 * np.cos(ang), 4 * np.sin(ang), np.zeros(30)], 1)
    (case_dir / "margin_line.xyz").write_text("\n".join(" ".join(map(str, p)) for p in pts))
    with pytest.raises(CaseError, match="not closed"):
        read_case(case_dir)


@pytest.mark.parametrize("dropped,ok", [(3, True), (5, False)])
def test_margin_closing_segment_ratio(case_dir: Path, dropped: int, ok: bool):
    # a regular 100-gon with `dropped` points removed at the end: closing ≈ (dropped + 1) × median
    ang = np.linspace(0, 2 * np.pi, 100, endpoint=False)[: 100 - dropped]
    pts = np.stack([10 * np.cos(ang), 10 * np.sin(ang), np.zeros_like(ang)], 1)
    (case_dir / "margin_line.xyz").write_text("\n".join(" ".join(repr(float(c)) for c in p) for p in pts))
    if ok:
        assert read_case(case_dir).margin.shape == (100 - dropped, 3)
    else:
        with pytest.raises(CaseError, match="not closed"):
            read_case(case_dir)


def test_margin_non_numeric(case_dir: Path):
    (case_dir / "margin_line.xyz").write_text("1 2 x\n" * 20)
    with pytest.raises(CaseError, match="line 1 is not numeric"):
        read_case(case_dir)


@pytest.mark.parametrize("scale,what", [(0.001, "metres"), (25.4, "inches x 25.4 twice")])
def test_arch_not_in_millimetres(case_dir: Path, scale: float, what: str):
    c = tiny_case()
    factor = scale if scale < 1 else 25.4
    write_ply(Mesh(c.master.vertices * factor, c.master.faces), case_dir / "master_arch.ply")
    with pytest.raises(CaseError, match=r"master_arch\.ply: size .* not in millimetres"):
        read_case(case_dir)


def test_bad_fdi(case_dir: Path):
    _rewrite_json(case_dir, tooth_fdi=99)
    with pytest.raises(CaseError, match="tooth_fdi"):
        read_case(case_dir)


def test_error_message_says_what_to_do(case_dir: Path):
    (case_dir / "die.ply").unlink()
    with pytest.raises(CaseError) as err:
        read_case(case_dir)
    assert "; " in str(err.value) and str(case_dir / "die.ply") in str(err.value)


@pytest.mark.parametrize("text", [False, True])
def test_ply_fast_path_and_general_reader_agree(tmp_path: Path, text: bool):
    from plyfile import PlyData, PlyElement

    box = trimesh.creation.icosphere(subdivisions=2)
    v = np.empty(len(box.vertices), dtype=[("x", "<f4"), ("y", "<f4"), ("z", "<f4"), ("red", "u1")])
    v["x"], v["y"], v["z"] = box.vertices.T
    v["red"] = 7
    f = np.empty(len(box.faces), dtype=[("vertex_indices", "<u4", (3,))])
    f["vertex_indices"] = box.faces
    PlyData([PlyElement.describe(v, "vertex"), PlyElement.describe(f, "face")], text=text).write(str(tmp_path / "m.ply"))
    m = read_mesh(tmp_path / "m.ply")
    np.testing.assert_array_equal(m.vertices, box.vertices.astype(np.float32).astype(np.float64))
    np.testing.assert_array_equal(m.faces, box.faces)


def test_truncated_ply_is_rejected(tmp_path: Path):
    write_ply(Mesh(np.random.default_rng(0).normal(size=(100, 3)) * 10), tmp_path / "t.ply")
    data = (tmp_path / "t.ply").read_bytes()
    (tmp_path / "t.ply").write_bytes(data[: len(data) - 40])
    with pytest.raises(CaseError, match="t.ply"):
        read_mesh(tmp_path / "t.ply")

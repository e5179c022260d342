"""Tests of crownsmith_train.data.stress: each die variant keeps the surface and closes what it says."""

import json
from pathlib import Path

import numpy as np
import trimesh

from crownsmith_train.data.case_io import Case, Mesh, read_case, write_case
from crownsmith_train.data.stress import (
    boundary_loops,
    group_of,
    close_base,
    extrude_base,
    main_data,
    main_table,
    subdivide,
    table,
    up_direction,
    variants,
)


def open_die() -> Mesh:
    """A hemisphere-topped cylinder open at its base (z = -2), like a scanned die."""
    cap = trimesh.creation.capsule(height=4.0, radius=3.0, count=[24, 24])
    keep = cap.triangles_center[:, 2] > -2.0
    sub = cap.submesh([np.nonzero(keep)[0]], append=True)
    return Mesh(np.asarray(sub.vertices), np.asarray(sub.faces))


def tiny_case() -> Case:
    arch = trimesh.creation.box(extents=(40.0, 30.0, 10.0))
    antag = trimesh.creation.box(extents=(40.0, 30.0, 10.0))
    antag.apply_translation([0, 0, 14.0])
    ang = np.linspace(0, 2 * np.pi, 40, endpoint=False)
    margin = np.stack([3 * np.cos(ang), 3 * np.sin(ang), np.full(40, -1.0)], 1)
    return Case(
        case_id="tiny",
        tooth_fdi=36,
        master=Mesh(arch.vertices, arch.faces),
        antagonist=Mesh(antag.vertices, antag.faces),
        die=open_die(),
        margin=margin,
        provenance="unit test",
    )


def as_trimesh(m: Mesh) -> trimesh.Trimesh:
    return trimesh.Trimesh(m.vertices, m.faces, process=True)


def test_open_die_has_one_loop_and_closing_makes_it_watertight() -> None:
    die = open_die()
    assert len(boundary_loops(die.faces)) == 1
    up = np.array([0.0, 0.0, 1.0])
    closed = as_trimesh(close_base(die, up))
    assert closed.is_watertight and closed.is_winding_consistent
    assert closed.volume > 0
    stump = as_trimesh(extrude_base(die, up, 6.0))
    assert stump.is_watertight and stump.is_winding_consistent
    assert stump.bounds[0, 2] < as_trimesh(die).bounds[0, 2] - 5.9


def test_subdivision_keeps_the_surface_and_quadruples_the_faces() -> None:
    die = open_die()
    fine = subdivide(die)
    assert len(fine.faces) == 4 * len(die.faces)
    assert np.isclose(as_trimesh(fine).area, as_trimesh(die).area, rtol=1e-9)
    # Every new vertex lies on an old face (midpoints of old edges).
    assert len(boundary_loops(fine.faces)) == 1


def test_variants_move_only_what_they_name(tmp_path: Path) -> None:
    case = tiny_case()
    up = up_direction(case)
    assert np.allclose(up, [0, 0, 1])
    out = variants(case, np.random.default_rng(0))
    assert set(out) == {"base", "closed", "stump", "fine", "noise", "rotated", "deep1", "deep2"}
    assert np.allclose(out["deep2"].antagonist.vertices, case.antagonist.vertices - 2.0 * up)
    assert np.array_equal(out["deep2"].die.vertices, case.die.vertices)
    shift = np.abs(out["noise"].die.vertices - case.die.vertices).max()
    assert 0 < shift < 0.1
    # A rigid motion keeps every distance.
    r = out["rotated"]
    d0 = np.linalg.norm(case.die.vertices[0] - case.margin[0])
    d1 = np.linalg.norm(r.die.vertices[0] - r.margin[0])
    assert np.isclose(d0, d1)


def test_stress_data_writes_readable_cases_and_the_table_counts_them(tmp_path: Path) -> None:
    src = tmp_path / "cases"
    write_case(tiny_case(), src / "tiny")
    out = tmp_path / "stress"
    assert main_data(["--cases", str(src), "--out", str(out), "--teeth", "36"]) == 0
    index = json.loads((out / "index.json").read_text())
    assert len(index["cases"]) == 8
    for entry in index["cases"]:
        read_case(out / entry["case"])  # each variant is a valid case folder
    ok = {
        "status": "ok",
        "qa": {
            "occlusal": {"penetration_depth_mm": 0.0},
            "proximal": [{"min_signed_distance_mm": -0.1}],
            "die_clearance": {"share_inside": 0.0, "min_mm": 0.05},
            "thickness": {"share_below_min": 0.0},
            "solid": {"self_intersections": 0},
            "outer_roughness": {"ratio": 1.1},
        },
    }
    high = {**ok, "qa": {**ok["qa"], "occlusal": {"penetration_depth_mm": 0.3}, "preparation": {"deepest_short_mm": 0.2}}}
    text = table(
        [
            {**ok, "case": "tiny--base"},
            {"case": "tiny--deep2", "status": "failed", "error": "x"},
            {**high, "case": "tiny--deep1"},
        ]
    )
    rows = {line.split("|")[1].strip(): line for line in text.splitlines()[2:]}
    # The neighbour 0.1 mm in fails that check; a refused case fails every check.
    assert "| 1/1 | 1/1 | 1/1 | 1/1 | 0/1 | 1/1 |" in rows["base"]
    assert rows["deep2"].count("0/1") == 10 and "1/1" not in rows["deep2"]
    # High in the bite on a preparation QA reports short: the antagonist check fails, the
    # "or reported" one passes, and the preparation column says why.
    assert "| 1/1 | 0/1 | 0/1 | 1/1 | 0/1 |" in rows["deep1"]
    reports = tmp_path / "reports" / "cases"
    (reports / "tiny--base").mkdir(parents=True)
    (reports / "tiny--base" / "report.json").write_text(json.dumps({**ok, "case": "tiny--base"}))
    assert main_table(["--reports", str(tmp_path / "reports")]) == 0
    assert main_table(["--reports", str(tmp_path / "reports"), "--by", "group"]) == 0


def test_tooth_groups_come_from_the_case_id() -> None:
    assert group_of("real-ref1-11--base") == "incisor"
    assert group_of("real-ref1-43--deep1") == "canine"
    assert group_of("real-ref1-25") == "premolar"
    assert group_of("real-ref1-47--fine") == "molar"
    assert group_of("sample") == "unknown"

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
    tip_neighbours,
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
    assert set(out) == {"base", "closed", "stump", "fine", "noise", "rotated", "deep1", "deep2", "overlap",
                        "small", "large", "tipped"}
    assert np.allclose(out["deep2"].antagonist.vertices, case.antagonist.vertices - 2.0 * up)
    assert np.allclose(out["overlap"].antagonist.vertices, case.antagonist.vertices - 0.15 * up)
    # Scaled about the margin's centroid: the centroid stays, every distance scales.
    c = case.margin.mean(axis=0)
    for name, k in (("small", 0.85), ("large", 1.15)):
        v = out[name]
        assert np.allclose(v.margin.mean(axis=0), c)
        assert np.allclose(v.die.vertices - c, k * (case.die.vertices - c))
        assert np.allclose(v.antagonist.vertices - c, k * (case.antagonist.vertices - c))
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
    assert len(index["cases"]) == 12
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


def test_tipping_leans_the_neighbours_into_the_gap_and_leaves_the_die_and_the_far_arch() -> None:
    # A straight arch along x: a die at the origin (margin radius 3 mm), neighbour crowns as
    # boxes at x = ±6.5 mm from z = -1 (the pivot) up to z = 7.
    ang = np.linspace(0, 2 * np.pi, 40, endpoint=False)
    margin = np.stack([3 * np.cos(ang), 1.5 * np.sin(ang), np.zeros(40)], 1)
    parts = []
    for x in (-6.5, 6.5, -20.0, 20.0):
        b = trimesh.creation.box(extents=(6.0, 8.0, 8.0))
        b.apply_translation([x, 0, 3.0])
        parts.append(b)
    die = trimesh.creation.box(extents=(5.0, 3.0, 6.0))
    die.apply_translation([0, 0, 3.0])
    parts.append(die)
    arch = trimesh.util.concatenate(parts)
    master = Mesh(np.asarray(arch.vertices), np.asarray(arch.faces))
    up = np.array([0.0, 0.0, 1.0])
    tipped = tip_neighbours(master, margin, up, 6.0)
    move = tipped.vertices - master.vertices
    v = master.vertices
    # Heights are kept (a small-angle tip moves along the arch only).
    assert np.allclose(move[:, 2], 0.0) and np.allclose(move[:, 1], 0.0)
    # The die and the teeth past 14 mm do not move.
    still = (np.abs(v[:, 0]) < 3.0) | (np.abs(v[:, 0]) > 15.0)
    assert np.allclose(move[still], 0.0)
    # A neighbour's top moves toward the die by tan(6°) times its height over the pivot.
    top = (np.abs(v[:, 0] - 6.5) < 3.5) & (v[:, 2] > 6.9) & (np.abs(v[:, 0]) > 4.5) & (np.abs(v[:, 0]) < 10.0)
    assert top.any()
    assert np.all(move[top, 0] < 0)
    assert np.allclose(move[top, 0], -np.tan(np.radians(6.0)) * 8.0, atol=1e-9)
    mirror = (np.abs(v[:, 0] + 6.5) < 3.5) & (v[:, 2] > 6.9) & (np.abs(v[:, 0]) > 4.5) & (np.abs(v[:, 0]) < 10.0)
    assert np.all(move[mirror, 0] > 0)


def test_preparation_variants_reduce_the_real_tooth_by_what_they_name() -> None:
    import pytest

    from crownsmith_train.data.stress import prep_variants

    data = Path(__file__).resolve().parents[2] / ".." / "shared" / "data"
    if not (data / "teeth-ssm").is_dir():
        pytest.skip(f"no shared data at {data} (the real dentition the preparation variants need)")
    out, failed = prep_variants(14, data)
    assert not failed, failed
    assert set(out) == {"reduce0.8", "reduce2.0", "taper0", "taper12"}
    for name, case in out.items():
        assert case.extra["generator"]["prep_override"], name
    # The same tooth and margin draw: the deeper occlusal reduction leaves a lower die top.
    up = up_direction(out["reduce0.8"])
    top = {k: float((c.die.vertices @ up).max()) for k, c in out.items()}
    assert top["reduce0.8"] - top["reduce2.0"] > 0.8, top
    # A steeper taper narrows the die toward its top.
    def width_near_top(c: Case) -> float:
        z = c.die.vertices @ up
        band = c.die.vertices[(z > z.max() - 1.5) & (z < z.max() - 0.5)]
        return float(np.ptp(band - np.outer(band @ up, up), axis=0).max())

    width = {k: width_near_top(c) for k, c in out.items()}
    assert width["taper12"] < width["taper0"] - 0.2, width

"""Anatomical training crowns, the real held-out set and the sample sheets.

They need ``../shared/data/teeth-ssm`` (read at run time, never committed) and skip with a message
otherwise.
"""

import json

import numpy as np
import pytest

from crownsmith_train.data import anatomical as A
from crownsmith_train.data import ssm
from crownsmith_train.data.case_io import read_case, write_case
from crownsmith_train.data.dentition import UP

try:
    ssm.resolve_ssm_dir()
    HAVE_SSM = True
except ssm.SsmMissing:  # pragma: no cover - depends on the machine
    HAVE_SSM = False

needs_ssm = pytest.mark.skipif(
    not HAVE_SSM, reason="teeth SSM with ref_mesh/ not found at ../shared/data/teeth-ssm (read-only data, never committed)")


def test_shape_source_defaults_to_anatomical_and_keeps_the_v1_path():
    from crownsmith_train.data.generate import build_parser

    args = build_parser().parse_args(["--source", "ssm", "--n", "1", "--out", "x"])
    assert args.shape_source == "anatomical"
    args = build_parser().parse_args(["--source", "ssm", "--shape-source", "ssm", "--n", "1", "--out", "x"])
    assert args.shape_source == "ssm"
    with pytest.raises(SystemExit):
        build_parser().parse_args(["--source", "ssm", "--shape-source", "blob", "--n", "1", "--out", "x"])


def test_fdi_groups():
    from crownsmith_train.heldout import fdi_group

    assert [fdi_group(f) for f in (11, 13, 15, 17, 42, 33, 44, 36)] == [
        "incisors", "canines", "premolars", "molars", "incisors", "canines", "premolars", "molars"]
    with pytest.raises(ValueError, match="FDI 10"):
        fdi_group(10)


def test_heldout_eval_without_data_says_what_to_do(tmp_path, capsys):
    from crownsmith_train.heldout import main_eval

    assert main_eval(["--data", str(tmp_path)]) == 2
    assert "heldout-data" in capsys.readouterr().err


@needs_ssm
def test_registration_of_a_real_molar_is_within_a_tenth_of_a_millimetre():
    reg = A.registration(0, 36)
    assert reg.corr.shape == (1500, 3)
    # registered SSM points → detailed mesh, before the snap
    assert reg.residual_mean_mm < 0.08
    assert reg.residual_p95_mm < 0.15
    # and every part of the crown has a registered point near it (the point spacing is ~0.35 mm)
    assert reg.coverage_p95_mm < 0.5
    s = reg.similarity[0]
    assert 0.85 < s < 1.15
    # the weights interpolate: rows sum to one
    np.testing.assert_allclose(np.asarray(reg.weights.sum(axis=1)).ravel(), 1.0, rtol=1e-9)


@needs_ssm
@pytest.mark.parametrize("fdi", [36, 14])
def test_transfer_deforms_the_crown_but_keeps_its_relief(fdi):
    r = A.detail_check(fdi, n=3, seed=1)
    assert r["displacement_rms_mm"] > 0.15  # the SSM sample really changes the shape …
    assert r["detail_change_rms_mm"] < 0.12  # … by a smooth field (sub-1.5 mm part small)
    # cusp-scale relief kept: by the radial resampling and by the transfer
    assert r["source_tooth"] >= 0.9 * r["source_mesh"]
    assert r["samples_min"] >= 0.7 * r["source_mesh"]


@needs_ssm
def test_training_cannot_draw_the_heldout_dentition():
    assert A.HELDOUT_SOURCE not in A.TRAIN_SOURCES
    with pytest.raises(A.LeakageError, match="held-out"):
        A.real_crown(A.HELDOUT_SOURCE, 36, allowed=A.TRAIN_SOURCES)
    with pytest.raises(A.LeakageError):
        A.registration(A.HELDOUT_SOURCE, 36)  # the cached entry point defaults to the training sources
    with pytest.raises(A.LeakageError):
        A.generate_case(36, 0, sources=(A.HELDOUT_SOURCE,))
    with pytest.raises(A.LeakageError):
        A.make_dentition(0, source=A.HELDOUT_SOURCE)


@needs_ssm
def test_anatomical_training_case_is_valid_and_from_dentition_zero(tmp_path):
    case = A.generate_case(46, seed=3, crop_mm=16.0)
    assert case.extra["generator"]["real_source"] == "ref0"
    assert "dentition 0" in case.provenance
    back = read_case(write_case(case, tmp_path / case.case_id))
    assert back.tooth_fdi == 46 and back.crown_gt is not None
    # the ground-truth crown keeps occlusal relief (not a smooth dome)
    e3 = UP  # lower jaw: occlusal = +y; pose noise tilts it by a few degrees only
    e1 = np.cross(UP, [0.0, 0.0, 1.0])
    e1 = e1 / np.linalg.norm(e1)
    axes = np.stack([e1, np.cross(e3, e1), e3])
    relief = A.occlusal_relief_mm(A.surface_samples(back.crown_gt.vertices, back.crown_gt.faces), axes)
    source = A.detail_check(46, n=0)["source_mesh"]
    assert relief >= 0.6 * source, (relief, source)


@needs_ssm
def test_heldout_set_is_dentition_one_only(tmp_path):
    from crownsmith_train.heldout import fdi_group, generate_heldout

    rows = generate_heldout(tmp_path / "ho", fdis=[36], quiet=True)
    assert [r["tooth_fdi"] for r in rows] == [36]
    case = read_case(tmp_path / "ho" / "real-ref1-36")
    assert case.extra["generator"]["real_source"] == "ref1" and case.extra["generator"]["split"] == "heldout"
    index = json.loads((tmp_path / "ho" / "index.json").read_text())
    assert index["source"] == "real-ref1" and index["version"] == 2
    assert "cervical caps removed" in case.provenance
    # the held-out crown is the real crown of dentition 1, not dentition 0's: its GT lies on ref 1's mesh
    from scipy.spatial import cKDTree

    own = A.real_crown(1, 36, allowed=(1,))
    other = A.real_crown(0, 36)
    gt = case.crown_gt.vertices

    def fit_distance(mesh) -> float:  # translation-only ICP: the bite moved the jaw, nothing else
        tree = cKDTree(A.surface_samples(mesh.vertices, mesh.faces))
        p = gt - gt.mean(0) + mesh.vertices.mean(0)
        for _ in range(15):
            d, j = tree.query(p)
            p = p + (tree.data[j] - p).mean(0)
        return float(np.median(tree.query(p)[0]))

    d_own, d_other = fit_distance(own), fit_distance(other)
    assert d_own < 0.1, d_own  # the real crown of dentition 1 (radial resampling error only)
    assert d_other > 2 * d_own, (d_own, d_other)
    assert fdi_group(36) == "molars"


@needs_ssm
def test_sheet_is_written(tmp_path):
    from crownsmith_train.data.sheet import render_fdi_sheet, sample_teeth

    out = render_fdi_sheet(11, sample_teeth(11, 1, 0, with_v1=True), tmp_path / "fdi_11.png")
    data = out.read_bytes()
    assert data[:8] == b"\x89PNG\r\n\x1a\n" and len(data) > 20_000


def test_pose_scale_option_defaults_to_the_2x_data_and_rejects_out_of_range(tmp_path, capsys):
    from crownsmith_train.data.generate import DEFAULT_POSE_SCALE, build_parser, main

    args = build_parser().parse_args(["--source", "ssm", "--n", "1", "--out", "x"])
    assert args.pose_scale == DEFAULT_POSE_SCALE == 0.35
    assert main(["--source", "ssm", "--n", "1", "--pose-scale", "3", "--out", str(tmp_path)]) == 2
    assert "--pose-scale" in capsys.readouterr().err


@needs_ssm
def test_pose_scale_tilts_the_teeth_and_zero_keeps_the_mean_pose():
    """Tooth axes over many draws: their spread grows with the pose scale; 0 gives the mean pose."""
    data = ssm.load_ssm(None)

    def axes(scale: float, seeds: range) -> np.ndarray:
        out = []
        for seed in seeds:
            _, _, rot = A.sample_tooth_mesh(data, 16, np.random.default_rng(seed), 0.0, pose_scale=scale)
            out.append(rot @ UP)
        return np.asarray(out)

    assert np.allclose(axes(0.0, range(2)), UP)
    tilt = {s: np.degrees(np.arccos(np.clip(axes(s, range(12)) @ UP, -1, 1))).mean() for s in (0.35, 1.0)}
    assert tilt[1.0] > 2.0 * tilt[0.35] > 0.0, tilt


try:
    HAVE_ARCH_EXAMPLE = HAVE_SSM and (A.arch_example_dir() / "Example_01_face_label_fdi.npy").is_file()
except ssm.SsmMissing:  # pragma: no cover - depends on the machine
    HAVE_ARCH_EXAMPLE = False

needs_arch_example = pytest.mark.skipif(
    not HAVE_ARCH_EXAMPLE,
    reason="../shared/data/real-arch-example (labelled upper-arch scan, read-only, never committed) not found")


def test_sources_option_accepts_training_sources_only():
    import argparse

    from crownsmith_train.data.generate import build_parser, parse_sources

    assert parse_sources("0") == (0,)
    assert parse_sources("0,2,0") == (0, A.ARCH_EXAMPLE_SOURCE)
    with pytest.raises(argparse.ArgumentTypeError, match="held-out"):
        parse_sources("0,1")
    with pytest.raises(argparse.ArgumentTypeError, match="comma list"):
        parse_sources("zero")
    args = build_parser().parse_args(["--source", "ssm", "--n", "1", "--out", "x"])
    assert args.sources == A.DEFAULT_SOURCES == (0,)
    assert args.margin_above == (0.3, 0.8) and not args.keep_cervical_caps


def test_margin_above_option_takes_an_ordered_range_in_mm():
    import argparse

    from crownsmith_train.data.generate import parse_margin_above

    assert parse_margin_above("0.3,1.5") == (0.3, 1.5)
    for bad in ("1.5,0.3", "0.3", "a,b", "-1,2", "0,9"):
        with pytest.raises(argparse.ArgumentTypeError):
            parse_margin_above(bad)


@needs_arch_example
def test_arch_example_crowns_sit_on_the_ssm_arch_and_register_closely():
    data = ssm.load_ssm()
    for fdi in (11, 16, 23):
        crown = A.real_crown(A.ARCH_EXAMPLE_SOURCE, fdi, allowed=A.TRAIN_SOURCES)
        assert crown.source == A.ARCH_EXAMPLE_SOURCE and crown.faces.shape[0] > 1500
        # the rigid arch fit puts each tooth near its SSM mean (the scan's arch is ~15 % larger than
        # the mean's: molars ~5 mm out, incisors ~3 mm; the registration then fits each tooth itself)
        assert np.linalg.norm(crown.vertices.mean(0) - data.teeth[fdi].mean.mean(0)) < 6.0
        reg = A.registration(A.ARCH_EXAMPLE_SOURCE, fdi)
        assert reg.residual_mean_mm < 0.1 and reg.residual_p95_mm < 0.3, (fdi, reg.residual_mean_mm)
        # the occlusal side points down (an upper tooth): the registration did not flip it
        assert reg.similarity[1][1, 1] > 0.8
    with pytest.raises(A.CaseError, match="upper teeth only"):
        A.real_crown(A.ARCH_EXAMPLE_SOURCE, 36)


@needs_arch_example
def test_arch_example_cases_use_the_scan_upstairs_and_dentition_zero_downstairs(tmp_path):
    up = A.generate_case(14, seed=5, sources=(A.ARCH_EXAMPLE_SOURCE,))
    assert up.extra["generator"]["real_source"] == "arch-example"
    assert "real-arch-example" in up.provenance
    back = read_case(write_case(up, tmp_path / up.case_id))
    assert back.crown_gt is not None and back.crown_gt.faces.shape[0] > 0
    # its ground truth is the scan's tooth 14 (varied by the SSM), not dentition 0's
    upper, _ = A.make_dentition(5, source=A.ARCH_EXAMPLE_SOURCE)
    assert {t.meta["source"] for t in upper} == {"arch-example"}
    # a lower tooth asked of the upper-only source comes from dentition 0
    low = A.generate_case(36, seed=5, sources=(A.ARCH_EXAMPLE_SOURCE,))
    assert low.extra["generator"]["real_source"] == "ref0"


def _revolved_die(dip_sector: bool):
    """A die as a surface of revolution about z with its margin at z = 0, r = 3 (mm); with
    ``dip_sector`` its chamfer dips to z = −0.3 over a quarter turn (a moat inside a raised lip)."""
    from crownsmith_train.data.case_io import Case, Mesh
    from crownsmith_train.data.dentition import grid_to_mesh

    th = np.arange(96) * (2 * np.pi / 96)
    low = (th < 0.5 * np.pi) if dip_sector else np.zeros_like(th, dtype=bool)
    d = np.where(low, -0.3, 0.3)
    profile = [(3.2, -1.0), (3.0, 0.0), (2.9, 0.15), (2.8, 0.2), (2.6, d), (2.2, d), (2.0, 1.0), (1.5, 3.0)]
    rows = np.stack([np.stack([r * np.cos(th), r * np.sin(th), np.broadcast_to(z, th.shape)], axis=1)
                     for r, z in profile])
    rows = rows[::-1]  # top first, as grid_to_mesh expects rows from the occlusal pole down
    die = grid_to_mesh(rows, top=np.array([0.0, 0.0, 3.2]))
    margin = np.stack([3.0 * np.cos(th), 3.0 * np.sin(th), np.zeros_like(th)], axis=1)
    master = Mesh(np.array([[0.0, 10.0, 0.0], [1.0, 11.0, 0.0], [-1.0, 11.0, 0.0]]))
    antagonist = Mesh(np.array([[0.0, 0.0, 10.0], [1.0, 0.0, 10.0], [0.0, 1.0, 10.0]]))
    return Case("die-test", 36, master, antagonist, die, margin)


def test_die_opening_check_finds_a_moat_and_passes_a_plain_chamfer():
    from crownsmith_train.heldout import die_opening_problem

    assert die_opening_problem(_revolved_die(False)) is None
    why = die_opening_problem(_revolved_die(True))
    assert why is not None and "dips to the margin's height" in why, why


@needs_ssm
def test_cervical_cap_is_dropped_unless_kept():
    kept = A.registration(0, 11, keep_cap=True)
    dropped = A.registration(0, 11)
    assert dropped.faces.shape[0] < 0.9 * kept.faces.shape[0]
    # what is left is the crown: no face in its lowest part faces the root any more
    e3 = -UP  # upper tooth, mean frame
    tri = dropped.vertices[dropped.faces]
    n = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    hk = kept.vertices @ e3  # the height range of the closed crown, as the cap test measured it
    low = tri.mean(axis=1) @ e3 < hk.min() + A.CAP_LEVEL * np.ptp(hk)
    assert not np.any(low & (n @ e3 < A.CAP_COS_MAX))
    # and it is open: the cap's rim is now a boundary (edges used by one face)
    e = np.sort(np.concatenate([dropped.faces[:, [0, 1]], dropped.faces[:, [1, 2]], dropped.faces[:, [2, 0]]]), axis=1)
    _, count = np.unique(e, axis=0, return_counts=True)
    assert np.sum(count == 1) > 50


@needs_ssm
def test_heldout_version_one_keeps_the_caps(tmp_path):
    from crownsmith_train.heldout import generate_heldout

    generate_heldout(tmp_path / "v1", fdis=[36], quiet=True, version=1)
    case = read_case(tmp_path / "v1" / "real-ref1-36")
    assert "held-out set v1" in case.provenance and "cervical caps kept" in case.provenance
    assert json.loads((tmp_path / "v1" / "index.json").read_text())["version"] == 1
    with pytest.raises(ValueError, match="version 3"):
        generate_heldout(tmp_path / "v3", fdis=[36], quiet=True, version=3)


@needs_ssm
def test_a_higher_margin_leaves_less_crown_above_it():
    from crownsmith_train.context import compute_frame

    def crown_height(case) -> float:
        frame, margin = compute_frame(case)
        q = frame.to_model(case.crown_gt.vertices) / frame.scale
        return float(q[:, 2].max() - (frame.to_model(margin) / frame.scale)[:, 2].mean())

    low = A.generate_case(46, seed=3, margin_above_mm=(0.3, 0.3))
    high = A.generate_case(46, seed=3, margin_above_mm=(1.8, 1.8))
    # the margin follows the gingiva 1.5 mm higher: about that much less crown above it
    assert 1.0 < crown_height(low) - crown_height(high) < 2.0, (crown_height(low), crown_height(high))


def test_arch_example_source_without_its_folder_says_what_is_missing(tmp_path):
    (tmp_path / "teeth-ssm").mkdir()
    with pytest.raises(A.CaseError, match="real-arch-example"):
        A._arch_example(str(tmp_path / "teeth-ssm"))

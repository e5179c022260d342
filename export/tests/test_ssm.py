"""Tests of the SSM generator; they need ../shared/data/teeth-ssm and skip with a message otherwise."""

import numpy as np
import pytest
from scipy.spatial import cKDTree

from crownsmith_train.context import build_context
from crownsmith_train.data import ssm
from crownsmith_train.data.dentition import ALL_FDI
from crownsmith_train.geometry import polyline_segment_lengths, triangle_areas

try:
    ssm.resolve_ssm_dir()
    HAVE_SSM = True
except ssm.SsmMissing as exc:  # pragma: no cover - depends on the machine
    HAVE_SSM = False
    WHY = str(exc)

pytestmark = pytest.mark.skipif(not HAVE_SSM, reason="teeth SSM not found at ../shared/data/teeth-ssm (read-only data, never committed)")


def boundary_vertices(faces: np.ndarray) -> np.ndarray:
    e = np.sort(np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]]), axis=1)
    uniq, count = np.unique(e, axis=0, return_counts=True)
    return np.unique(uniq[count == 1])


def test_load_all_teeth():
    data = ssm.load_ssm()
    assert sorted(data.teeth) == ALL_FDI
    for f, m in data.teeth.items():
        assert m.mean.shape == (1500, 3) and m.modes.shape == (4500, 20)
        assert np.all(m.std > 0) and np.all(np.diff(m.std) <= 1e-9)  # variances sorted
        assert m.faces.max() < 1500 and len(m.faces) > 2000
        assert np.all(triangle_areas(m.mean, m.faces) > 0)
    assert data.scale_cov.shape == (28, 28)


def test_sampled_shape_is_within_three_sigma_and_seeded():
    m = ssm.load_ssm().teeth[36]
    a = ssm.sample_shape(m, np.random.default_rng(0))
    b = ssm.sample_shape(m, np.random.default_rng(0))
    assert np.array_equal(a, b)
    coef = (m.modes.T @ (a - m.mean).ravel()) / m.std
    assert np.all(np.abs(coef) <= 3.0 + 1e-6)
    assert 0.01 < np.abs(a - m.mean).max() < 5.0  # varies, but stays a tooth


def test_radial_function_reproduces_the_crown_surface():
    m = ssm.load_ssm().teeth[46]
    pts = m.mean
    o = pts.mean(axis=0)
    axes = np.eye(3)[[0, 2, 1]] * np.array([[1], [-1], [1]])  # e1 = x, e2 = -z, e3 = y (right-handed)
    assert np.isclose(np.linalg.det(axes), 1.0)
    radius, z_rim = ssm.radial_function(pts, m.faces, o, axes, seed=0)
    local = (pts - o) @ axes.T
    r = np.linalg.norm(local, axis=1)
    phi = np.arccos(local[:, 2] / r)
    theta = np.mod(np.arctan2(local[:, 1], local[:, 0]), 2 * np.pi)
    err = radius(theta, phi) - r
    assert np.median(np.abs(err)) < 0.1  # the SSM points lie on the radial surface
    assert np.percentile(err, 5) > -0.35  # at most a few points (fissures) inside
    assert np.all(z_rim < 0)  # the cervical rim is below the centre


@pytest.mark.parametrize("fdi", ALL_FDI)
def test_every_tooth_generates_a_valid_case(fdi):
    c = ssm.generate_case(fdi, seed=100 + fdi)
    assert c.tooth_fdi == fdi and "teeth-ssm" in c.provenance
    seg = polyline_segment_lengths(c.margin)
    assert c.margin.shape[0] >= 16 and 0.2 <= seg.min() and seg.max() <= 0.5
    b = boundary_vertices(c.crown_gt.faces)
    assert len(b) == 128
    d, _ = cKDTree(c.margin).query(c.crown_gt.vertices[b])
    assert d.max() < 0.35
    mi = build_context(c)
    assert np.all(np.isfinite(mi.context))
    gt = mi.frame.to_model(c.crown_gt.vertices) / 0.1
    die = mi.frame.to_model(c.die.vertices) / 0.1
    assert 3.0 < np.ptp(gt[:, 2]) < 12.0  # crown height above the margin, mm
    assert 1.0 < gt[:, 2].max() - die[:, 2].max() < 3.5  # occlusal reduction
    ant = mi.frame.to_model(c.antagonist.vertices) / 0.1
    near = np.linalg.norm(ant[:, :2], axis=1) < 6.0
    assert np.median(ant[near, 2]) > gt[:, 2].max() - 3.0  # the antagonist is on the occlusal side
    da, _ = cKDTree(c.antagonist.vertices).query(c.crown_gt.vertices)
    assert da.min() > 0.0


def test_missing_ssm_dir_message(tmp_path):
    with pytest.raises(ssm.SsmMissing, match="--ssm-dir"):
        ssm.resolve_ssm_dir(tmp_path)

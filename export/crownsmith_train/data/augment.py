"""The thesis augmentation (ch. 7; ``shared/design/ANCHORS.md``) as a function on :class:`Case`.

One draw: translation uniform in ±0.2 mm per axis, isotropic scale uniform in 0.8–1.2, rotation by the
Euler angles ``(rx, ry, rz)`` each uniform in ±0.35 rad (``R = Rz @ Ry @ Rx``, scanner axes). The whole
setup (master, antagonist, die, margin, ground truth) is mapped by ``p' = s R (p - c) + c + t`` about the
margin centroid ``c``, so a rotation does not swing the tooth far away. Normals are rotated.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from crownsmith_train.data.case_io import Case

TRANSLATION_MM = 0.2
SCALE_RANGE = (0.8, 1.2)
ROTATION_RAD = 0.35


def euler_rotation(rx: float, ry: float, rz: float) -> NDArray[np.float64]:
    """``Rz @ Ry @ Rx`` (3, 3) for angles in radians about the scanner x, y, z axes."""
    cx, sx, cy, sy, cz, sz = np.cos(rx), np.sin(rx), np.cos(ry), np.sin(ry), np.cos(rz), np.sin(rz)
    rxm = np.array([[1, 0, 0], [0, cx, -sx], [0, sx, cx]])
    rym = np.array([[cy, 0, sy], [0, 1, 0], [-sy, 0, cy]])
    rzm = np.array([[cz, -sz, 0], [sz, cz, 0], [0, 0, 1]])
    return rzm @ rym @ rxm


def augment_case(case: Case, seed: int, translation_mm: float = TRANSLATION_MM,
                 scale_range: tuple[float, float] = SCALE_RANGE, rotation_rad: float = ROTATION_RAD) -> Case:
    """A randomly moved, scaled and rotated copy of ``case`` (deterministic in ``seed``).

    The parameters are recorded in ``extra["augmentation"]`` of the returned case.
    """
    rng = np.random.default_rng(seed)
    t = rng.uniform(-translation_mm, translation_mm, 3)
    s = float(rng.uniform(*scale_range))
    angles = rng.uniform(-rotation_rad, rotation_rad, 3)
    rot = euler_rotation(*angles)
    c = np.asarray(case.margin, dtype=np.float64).mean(axis=0)
    # p' = s R (p - c) + c + t  =  s R p + (c + t - s R c)
    out = case.transformed(rot, c + t - s * (rot @ c), s)
    out.extra["augmentation"] = {"translation_mm": t.tolist(), "scale": s, "euler_xyz_rad": angles.tolist(),
                                 "about": "margin centroid"}
    return out

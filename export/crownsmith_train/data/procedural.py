"""Procedural dentitions without external data (fast; used by tests and the CLI).

Each tooth is a deformed superellipsoid in its tooth frame (see ``dentition.py``): half widths from a
table of typical crown sizes per tooth type, a narrowing neck and root stump, cusps as radial bumps
(molars 4–5, premolars 2, canines 1), a central fissure on posterior teeth and a thin incisal blade
on incisors. Teeth sit along a parabolic arch (upper arch slightly larger), every size and cusp
randomised by ``seed``; :func:`generate_case` then bites, gingiva, prepares and assembles the case.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from crownsmith_train.data.case_io import Case
from crownsmith_train.data.dentition import UP, Tooth, arch_order, is_upper
from crownsmith_train.data.synth import assemble_case

F64 = NDArray[np.float64]

#: (mesio-distal width, bucco-lingual width, crown height) in mm per tooth position 1..7
SIZES_UPPER = {1: (8.5, 7.0, 10.0), 2: (6.6, 6.0, 8.8), 3: (7.6, 8.0, 9.8), 4: (7.0, 9.0, 8.2),
               5: (6.6, 9.0, 7.6), 6: (10.2, 11.0, 7.2), 7: (9.2, 10.8, 6.8)}
SIZES_LOWER = {1: (5.2, 6.0, 8.8), 2: (5.8, 6.2, 9.0), 3: (6.9, 7.6, 10.0), 4: (7.0, 7.6, 8.0),
               5: (7.1, 8.0, 7.6), 6: (11.0, 10.4, 7.4), 7: (10.4, 10.0, 7.0)}


def _kind(position: int) -> str:
    return {1: "incisor", 2: "incisor", 3: "canine", 4: "premolar", 5: "premolar"}.get(position, "molar")


def make_radius(position: int, upper: bool, rng: np.random.Generator) -> tuple:
    """Radial function ``r(theta, phi)`` of one procedural tooth and its (a, b, c_up, c_down) in mm."""
    w, bl, h = (SIZES_UPPER if upper else SIZES_LOWER)[position]
    jitter = rng.normal(1.0, 0.05, size=3)
    a, b = 0.5 * w * jitter[0], 0.5 * bl * jitter[1]
    c_up = 0.55 * h * jitter[2]
    c_dn = 0.45 * h * jitter[2] + 3.0
    kind = _kind(position)
    n_xy = {"incisor": 2.4, "canine": 2.2, "premolar": 2.6, "molar": 3.0}[kind]
    m_z = {"incisor": 3.2, "canine": 2.2, "premolar": 2.6, "molar": 2.8}[kind]
    cusps: list[tuple[float, float, float, float]] = []  # (x/a, y/b, height mm, width)
    if kind == "molar":
        hs = rng.uniform(0.9, 1.5, size=5)
        cusps = [(0.5, 0.5, hs[0], 0.28), (-0.5, 0.5, hs[1], 0.28), (0.5, -0.5, hs[2], 0.28), (-0.5, -0.5, hs[3], 0.28)]
        if not upper and position == 6:
            cusps.append((0.0, 0.6, 0.6 * hs[4], 0.22))
    elif kind == "premolar":
        hs = rng.uniform(0.8, 1.4, size=2)
        cusps = [(0.0, 0.5, hs[0], 0.32), (0.0, -0.5, 0.8 * hs[1], 0.3)]
    elif kind == "canine":
        cusps = [(0.0, 0.0, rng.uniform(1.0, 1.6), 0.4)]
    cusp_dirs = []
    for cx, cy, ch, cw in cusps:
        d = np.array([cx * a, cy * b, 0.8 * c_up])
        cusp_dirs.append((d / np.linalg.norm(d), ch, cw))
    fissure = rng.uniform(0.5, 0.9) if kind in ("molar", "premolar") else 0.0

    def radius(theta: F64, phi: F64) -> F64:
        theta = np.asarray(theta, float)
        phi = np.asarray(phi, float)
        dx, dy, dz = np.sin(phi) * np.cos(theta), np.sin(phi) * np.sin(theta), np.cos(phi)
        neck = 1.0 - 0.28 * np.clip(-dz, 0, 1) ** 1.3
        aa = a * neck
        bb = b * neck
        if kind == "incisor":
            bb = bb * (1.0 - 0.55 * np.clip(dz, 0, 1) ** 1.2)
        c = np.where(dz >= 0, c_up, c_dn)
        lat = (np.abs(dx) / aa) ** n_xy + (np.abs(dy) / bb) ** n_xy
        r = (lat ** (m_z / n_xy) + (np.abs(dz) / c) ** m_z) ** (-1.0 / m_z)
        d = np.stack([dx, dy, dz], axis=-1)
        for cd, ch, cw in cusp_dirs:
            r = r + ch * np.exp(-np.sum((d - cd) ** 2, axis=-1) / (2 * cw * cw))
        if fissure > 0:
            ramp = np.clip((dz - 0.5) / 0.35, 0.0, 1.0)
            groove = np.exp(-(dy / 0.12) ** 2)
            if kind == "molar":
                groove = np.maximum(groove, 0.7 * np.exp(-(dx / 0.12) ** 2))
            r = r - fissure * ramp * groove
        return r

    return radius, (a, b, c_up, c_dn)


def _arch_positions(widths: list[float], depth_k: float, rng: np.random.Generator) -> tuple[F64, F64]:
    """Centres ``(N, 3)`` (y = 0) and unit tangents ``(N, 3)`` of teeth of the given mesio-distal widths
    placed side by side (0.05 mm apart) along ``z = -k x²`` from the patient's right to the left."""
    xs = np.linspace(-40, 40, 8001)
    zs = -depth_k * xs**2
    seg = np.hypot(np.diff(xs), np.diff(zs))
    s = np.concatenate([[0.0], np.cumsum(seg)])
    s -= np.interp(0.0, xs, s)  # arc length 0 at the midline
    w = np.asarray(widths)
    half = len(w) // 2
    edges_left = np.cumsum(w[half:] + 0.05)  # teeth 1..7 on the left side
    centres_left = edges_left - 0.5 * (w[half:] + 0.05)
    edges_right = np.cumsum(w[:half][::-1] + 0.05)
    centres_right = -(edges_right - 0.5 * (w[:half][::-1] + 0.05))
    sc = np.concatenate([centres_right[::-1], centres_left])
    x = np.interp(sc, s, xs)
    z = -depth_k * x**2
    t = np.stack([np.ones_like(x), np.zeros_like(x), -2 * depth_k * x], axis=1)
    t /= np.linalg.norm(t, axis=1, keepdims=True)
    return np.stack([x, np.zeros_like(x), z], axis=1), t


def make_jaw(upper: bool, rng: np.random.Generator, depth_k: float, lift: float = 3.0) -> list[Tooth]:
    """All 14 teeth of one procedural jaw (upper occlusal surfaces at y ≈ ``lift``, lower at y ≈ 0)."""
    order = arch_order(upper)
    made = [make_radius(f % 10, upper, rng) for f in order]
    widths = [2 * m[1][0] for m in made]
    centres, tangents = _arch_positions(widths, depth_k, rng)
    teeth = []
    sign = -1.0 if upper else 1.0
    for f, (radius, (a, b, c_up, c_dn)), c, t in zip(order, made, centres, tangents):
        e3 = sign * UP
        tilt = rng.normal(0.0, 0.04, size=2)
        e3 = e3 + tilt[0] * t + tilt[1] * np.cross(t, UP)
        e3 /= np.linalg.norm(e3)
        e1 = t - np.dot(t, e3) * e3
        e1 /= np.linalg.norm(e1)
        e2 = np.cross(e3, e1)
        origin = c.copy()
        origin[1] = lift + c_up if upper else -c_up
        origin[1] += sign * rng.normal(0.0, 0.15)
        h_origin = sign * origin[1]
        crown_h = c_up + c_dn - 3.0  # visible crown height
        cervical = h_origin + c_up - crown_h
        teeth.append(Tooth(f, origin, np.stack([e1, e2, e3]), radius, cervical_h=cervical + 1.2, half_bl=b,
                           meta={"a": a, "b": b, "c_up": c_up}))
    return teeth


def make_dentition(seed: int) -> tuple[list[Tooth], list[Tooth]]:
    """Upper and lower procedural jaws (not in occlusion yet)."""
    rng = np.random.default_rng(seed)
    k = float(rng.uniform(0.042, 0.052))
    lower = make_jaw(False, rng, k)
    upper = make_jaw(True, rng, k * 0.93)
    # the upper arch sits ~1.5 mm further anterior (overjet)
    upper = [t.translated(np.array([0.0, 0.0, 1.5])) for t in upper]
    return upper, lower


def generate_case(fdi: int, seed: int, case_id: str | None = None, crop_mm: float = 0.0,
                  tooth_grid: tuple[int, int] = (48, 32)) -> Case:
    """A complete procedural case with tooth ``fdi`` prepared (deterministic in ``seed``)."""
    cid = case_id or f"procedural-{fdi}-{seed}"
    last_error: ValueError | None = None
    for attempt in range(4):  # a rare degenerate draw is redrawn, deterministically
        upper, lower = make_dentition(seed if attempt == 0 else seed * 7919 + attempt)
        rng = np.random.default_rng([seed, fdi] if attempt == 0 else [seed, fdi, attempt])
        prov = f"crownsmith procedural generator v1 (seed {seed}, tooth {fdi}, attempt {attempt}); synthetic, no patient data"
        try:
            return assemble_case(upper, lower, fdi, rng, cid, prov, crop_mm=crop_mm, tooth_grid=tooth_grid)
        except ValueError as exc:
            last_error = exc
    assert last_error is not None
    raise last_error


__all__ = ["generate_case", "make_dentition", "make_jaw", "make_radius", "is_upper"]

"""The context builder of the model contract ``crown-completion-v1`` (``models-spec/`` §1–2).

``build_context(case, spec)`` turns a case (mm, scanner frame) into the model input: the model frame,
the ``(2048, 6)`` float32 context (model-frame xyz + one-hot source) and the ``(128, 3)`` float32
resampled margin. All intermediate computation is float64; rounding to float32 is the last step.
The Rust pipeline implements the same text; ``tests/data/context_fixture/`` checks that both agree.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Mapping

import numpy as np
from numpy.typing import ArrayLike, NDArray

from crownsmith_train.data.case_io import Case
from crownsmith_train.geometry import (
    apply_linear,
    as_points,
    farthest_point_sampling,
    resample_closed_polyline,
    signed_area_xy,
    squared_distances_to,
)

F64 = NDArray[np.float64]

BLOCKS = ("master", "die", "antagonist")
LINGUAL_REFERENCES = ("master_all", "crop_tangent")
"""Values of ``frame.lingual_reference`` (contract §1.4). ``master_all``: the lingual axis points at the
centroid of all master vertices (models up to 1.x, and the value when a manifest lacks the field); how
far the user cropped the arch turns the frame. ``crop_tangent`` (default of new exports): the arch
tangent is the major principal axis of the master crop and the lingual axis is perpendicular to it, on
the side of the whole-master centroid; only that binary side depends on the rest of the arch."""


class ContextError(ValueError):
    """The case cannot be turned into a model input (e.g. nothing of a scan lies near the margin)."""


@dataclass(frozen=True)
class ContextSpec:
    """The numbers of the contract (defaults = ``crown-completion-v1``); see the spec for each one."""

    margin_points: int = 128
    antagonist_nearest_k: int = 64
    min_lingual_projection_mm: float = 1.0
    scale_per_mm: float = 0.1
    lingual_reference: str = "crop_tangent"
    crop_radius_mm: float = 14.0
    master_points: int = 1280
    die_points: int = 256
    antagonist_points: int = 512

    def __post_init__(self) -> None:
        if self.lingual_reference not in LINGUAL_REFERENCES:
            raise ValueError(f"frame.lingual_reference {self.lingual_reference!r}: expected one of {LINGUAL_REFERENCES}")

    @property
    def context_points(self) -> int:
        return self.master_points + self.die_points + self.antagonist_points

    @classmethod
    def from_manifest(cls, manifest: Mapping[str, Any]) -> "ContextSpec":
        """Read the ``frame`` and ``context`` objects of a model manifest (dict); a manifest without
        ``frame.lingual_reference`` (models ≤ 1.x) means ``"master_all"``."""
        fr = manifest["frame"]
        cx = manifest["context"]
        return cls(
            margin_points=int(fr["margin_points"]),
            antagonist_nearest_k=int(fr["antagonist_nearest_k"]),
            min_lingual_projection_mm=float(fr["min_lingual_projection_mm"]),
            scale_per_mm=float(fr["scale_per_mm"]),
            lingual_reference=str(fr.get("lingual_reference", "master_all")),
            crop_radius_mm=float(cx["crop_radius_mm"]),
            master_points=int(cx["master_points"]),
            die_points=int(cx["die_points"]),
            antagonist_points=int(cx["antagonist_points"]),
        )

    def to_manifest(self) -> dict[str, dict[str, Any]]:
        """The ``frame`` and ``context`` objects of a manifest for this spec."""
        return {
            "frame": {
                "margin_points": self.margin_points,
                "antagonist_nearest_k": self.antagonist_nearest_k,
                "min_lingual_projection_mm": self.min_lingual_projection_mm,
                "scale_per_mm": self.scale_per_mm,
                "lingual_reference": self.lingual_reference,
            },
            "context": {
                "crop_radius_mm": self.crop_radius_mm,
                "master_points": self.master_points,
                "die_points": self.die_points,
                "antagonist_points": self.antagonist_points,
                "channels": ["x", "y", "z", "is_master", "is_die", "is_antagonist"],
                "block_order": list(BLOCKS),
            },
        }


@dataclass(frozen=True)
class Frame:
    """The model frame: ``q = scale * R (p - origin)``.

    Attributes:
        origin: ``(3,)`` float64 mm, scanner frame (the margin centroid).
        rotation: ``(3, 3)`` float64, rows are the model axes x, y, z in scanner coordinates.
        scale: model units per mm (0.1).
    """

    origin: F64
    rotation: F64
    scale: float

    def to_model(self, points_mm: ArrayLike) -> F64:
        """``(N, 3)`` mm scanner frame → ``(N, 3)`` float64 model frame."""
        p = as_points(points_mm)
        return self.scale * apply_linear(p - self.origin, self.rotation)

    def to_mm(self, points_model: ArrayLike) -> F64:
        """``(N, 3)`` model frame → ``(N, 3)`` float64 mm scanner frame."""
        q = as_points(points_model)
        return self.origin + apply_linear(q, self.rotation.T) / self.scale

    def dirs_to_model(self, dirs_mm: ArrayLike) -> F64:
        """Rotate ``(N, 3)`` directions / normals into the model frame (no scaling)."""
        return apply_linear(as_points(dirs_mm), self.rotation)

    def dirs_to_mm(self, dirs_model: ArrayLike) -> F64:
        """Rotate ``(N, 3)`` directions / normals from the model frame back to the scanner frame."""
        return apply_linear(as_points(dirs_model), self.rotation.T)


@dataclass
class ModelInput:
    """Model input of one case.

    Attributes:
        context: ``(P, 6)`` float32, P = 2048: model-frame xyz then one-hot (master, die, antagonist).
        margin: ``(M, 3)`` float32, M = 128, model frame, counter-clockwise seen from +z.
        frame: the model frame.
        indices: per block (``"master"``, ``"die"``, ``"antagonist"``) the ``(count,)`` int64 indices
            of the chosen vertices into the ORIGINAL vertex arrays of that mesh.
        margin_mm: ``(M, 3)`` float64 resampled margin in mm (scanner frame, same order as ``margin``).
    """

    context: NDArray[np.float32]
    margin: NDArray[np.float32]
    frame: Frame
    indices: dict[str, NDArray[np.int64]] = field(default_factory=dict)
    margin_mm: F64 | None = None


def _nearest_k_mean(points: F64, c: F64, k: int) -> F64:
    d2 = squared_distances_to(points, c)
    order = np.argsort(d2, kind="stable")  # ties by lower index
    return points[order[: min(k, len(order))]].mean(axis=0)


def _principal_axes(points: F64) -> tuple[F64, F64]:
    """Eigenvalues ascending ``(3,)`` and eigenvectors as columns ``(3, 3)`` of the covariance of ``points``."""
    centred = points - points.mean(axis=0)
    cov = centred.T @ centred / points.shape[0]
    return np.linalg.eigh(cov)


def _positive_first_component(v: F64, eps: float = 1e-6) -> F64:
    for comp in v:
        if abs(comp) > eps:
            return v if comp > 0 else -v
    return v


def crop_indices(points: F64, centre: F64, radius_mm: float) -> NDArray[np.int64]:
    """Indices (ascending, int64) of ``points`` (N, 3) mm with squared distance to ``centre`` ≤ radius²."""
    d2 = squared_distances_to(points, centre)
    return np.nonzero(d2 <= radius_mm * radius_mm)[0].astype(np.int64)


def _crop_major_axis(case: Case, c: F64, z: F64, spec: ContextSpec) -> F64:
    """Unit major principal axis of the master crop (§2.1 with centre ``c``) projected ⊥ ``z`` (sign as numpy gives it)."""
    idx = crop_indices(case.master.vertices, c, spec.crop_radius_mm)
    if idx.size == 0:
        raise ContextError(
            "master arch: no vertex within crop_radius_mm of the margin centroid; "
            "check that the master arch and the margin line are in the same frame"
        )
    _, mvecs = _principal_axes(case.master.vertices[idx])
    major = mvecs[:, 2]
    xp = major - float(np.dot(major, z)) * z
    return xp / np.linalg.norm(xp)


def compute_frame(case: Case, spec: ContextSpec = ContextSpec()) -> tuple[Frame, F64]:
    """Contract §1: the model frame and the resampled, oriented margin ``(M, 3)`` float64 mm.

    Raises:
        ContextError: when the master crop needed by the fallback lingual axis is empty.
    """
    margin = resample_closed_polyline(case.margin, spec.margin_points)
    c = margin.mean(axis=0)
    _, vecs = _principal_axes(margin)
    z = vecs[:, 0].copy()
    z /= np.linalg.norm(z)
    a = _nearest_k_mean(case.antagonist.vertices, c, spec.antagonist_nearest_k)
    if float(np.dot(z, a - c)) < 0.0:
        z = -z
    g = case.master.vertices.mean(axis=0)
    gc = g - c
    h = gc - float(np.dot(gc, z)) * z
    hn = float(np.linalg.norm(h))
    if spec.lingual_reference == "crop_tangent":
        xp = _crop_major_axis(case, c, z, spec)
        u = np.cross(z, xp)
        u /= np.linalg.norm(u)
        side = float(np.dot(gc, u))
        if abs(side) >= spec.min_lingual_projection_mm:
            y = u if side > 0.0 else -u
        else:  # the whole arch does not tell the side: the deterministic sign rule of the fallback
            y = np.cross(z, _positive_first_component(xp))
            y /= np.linalg.norm(y)
        x = np.cross(y, z)
    elif hn >= spec.min_lingual_projection_mm:
        y = h / hn
        x = np.cross(y, z)
    else:
        idx = crop_indices(case.master.vertices, c, spec.crop_radius_mm)
        if idx.size == 0:
            raise ContextError(
                "master arch: no vertex within crop_radius_mm of the margin centroid; "
                "check that the master arch and the margin line are in the same frame"
            )
        _, mvecs = _principal_axes(case.master.vertices[idx])
        major = mvecs[:, 2]
        xp = major - float(np.dot(major, z)) * z
        xp /= np.linalg.norm(xp)
        xp = _positive_first_component(xp)
        y = np.cross(z, xp)
        y /= np.linalg.norm(y)
        x = np.cross(y, z)
    x /= np.linalg.norm(x)
    rotation = np.stack([x, y, z])
    frame = Frame(origin=c, rotation=rotation, scale=spec.scale_per_mm)
    if signed_area_xy(frame.to_model(margin)) < 0.0:
        margin = np.concatenate([margin[:1], margin[1:][::-1]])
    return frame, margin


def build_context(case: Case, spec: ContextSpec = ContextSpec()) -> ModelInput:
    """Contract §1–2: the model input of ``case``.

    Raises:
        ContextError: when a cropped set (master, die or antagonist) is empty.
    """
    frame, margin_mm = compute_frame(case, spec)
    c = frame.origin
    counts = {"master": spec.master_points, "die": spec.die_points, "antagonist": spec.antagonist_points}
    meshes = {"master": case.master, "die": case.die, "antagonist": case.antagonist}
    blocks = []
    indices: dict[str, NDArray[np.int64]] = {}
    for b, name in enumerate(BLOCKS):
        verts = meshes[name].vertices
        crop = crop_indices(verts, c, spec.crop_radius_mm)
        if crop.size == 0:
            raise ContextError(
                f"{name}: no vertex within {spec.crop_radius_mm:g} mm of the margin centroid "
                f"({verts.shape[0]} vertices in total); check that it is in the same frame as the margin line"
            )
        chosen = crop[farthest_point_sampling(verts[crop], counts[name])]
        indices[name] = chosen
        block = np.zeros((counts[name], 6), dtype=np.float64)
        block[:, :3] = frame.to_model(verts[chosen])
        block[:, 3 + b] = 1.0
        blocks.append(block)
    context = np.concatenate(blocks).astype(np.float32)
    margin = frame.to_model(margin_mm).astype(np.float32)
    return ModelInput(context=context, margin=margin, frame=frame, indices=indices, margin_mm=margin_mm)

"""Read and write case folders in the ``crownsmith-case/1`` format (``shared/design/CASE_FORMAT.md``).

A case folder holds ``case.json``, the master arch, the antagonist arch, the die, the margin line
(``.xyz``) and optionally the ground-truth crown. Coordinates are millimetres in the scanner frame.
Meshes are read from PLY (binary little-endian triangle meshes / point clouds with a numpy fast path,
anything else via ``plyfile``), STL and OBJ (via ``trimesh``; OBJ vertex order kept, STL corners welded by
:func:`weld_stl` like the Rust reader) and written as binary
little-endian PLY (float32 coordinates and normals, int32 faces).

Every rejection raises :class:`CaseError` with a message that names the file, the problem and what to do.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from crownsmith_train.geometry import apply_linear, bounding_box_extent, polyline_segment_lengths

FORMAT = "crownsmith-case/1"
MIN_MARGIN_POINTS = 16
#: closing segment of the margin longer than this many times the median of the other segments = open line
MAX_CLOSING_SEGMENT_RATIO = 5.0
#: plausible size of an arch scan in mm (largest side of the bounding box); outside = wrong unit
ARCH_EXTENT_MM = (5.0, 300.0)
#: plausible size of a die / crown in mm (largest side of the bounding box)
TOOTH_EXTENT_MM = (1.0, 300.0)
MESH_SUFFIXES = (".ply", ".stl", ".obj")


class CaseError(ValueError):
    """A case folder or one of its files is invalid; the message says which file, why, and what to do."""


@dataclass
class Mesh:
    """A triangle mesh or a point cloud.

    Attributes:
        vertices: ``(V, 3)`` float64, mm, scanner frame.
        faces: ``(F, 3)`` int64 vertex indices (counter-clockwise = outward), or ``None`` for a point cloud.
        normals: optional ``(V, 3)`` float64 unit per-vertex normals.
    """

    vertices: NDArray[np.float64]
    faces: NDArray[np.int64] | None = None
    normals: NDArray[np.float64] | None = None

    def __post_init__(self) -> None:
        self.vertices = np.asarray(self.vertices, dtype=np.float64).reshape(-1, 3)
        if self.faces is not None:
            self.faces = np.asarray(self.faces, dtype=np.int64).reshape(-1, 3)
        if self.normals is not None:
            self.normals = np.asarray(self.normals, dtype=np.float64).reshape(-1, 3)

    @property
    def is_point_cloud(self) -> bool:
        return self.faces is None or len(self.faces) == 0

    def transformed(self, rotation: NDArray[np.float64], translation: NDArray[np.float64], scale: float = 1.0) -> "Mesh":
        """Return ``p' = scale * R p + t`` (normals rotated only); ``rotation`` (3, 3), ``translation`` (3,)."""
        v = scale * apply_linear(self.vertices, rotation) + translation
        n = None if self.normals is None else apply_linear(self.normals, rotation)
        return Mesh(v, None if self.faces is None else self.faces.copy(), n)


@dataclass
class Case:
    """One case: the inputs of crown generation and optionally the ground truth.

    Attributes:
        case_id: identifier (free text).
        tooth_fdi: FDI number 11–48 of the prepared tooth, 0 when unknown.
        master: scan of the prepared arch (contains the die region).
        antagonist: scan of the opposing arch, in occlusion.
        die: the prepared tooth.
        margin: ``(M, 3)`` float64 mm, ordered, implicitly closed, ``M >= 16``.
        crown_gt: ground-truth crown (open shell or point set) or ``None``.
        provenance: free text (where the case came from).
        extra: other keys of ``case.json`` (kept on write).
    """

    case_id: str
    tooth_fdi: int
    master: Mesh
    antagonist: Mesh
    die: Mesh
    margin: NDArray[np.float64]
    crown_gt: Mesh | None = None
    provenance: str = ""
    extra: dict = field(default_factory=dict)

    def transformed(self, rotation: NDArray[np.float64], translation: NDArray[np.float64], scale: float = 1.0) -> "Case":
        """The whole case mapped by ``p' = scale * R p + t`` (a similarity; R (3, 3) proper rotation)."""
        m = np.asarray(self.margin, dtype=np.float64)
        return replace(
            self,
            master=self.master.transformed(rotation, translation, scale),
            antagonist=self.antagonist.transformed(rotation, translation, scale),
            die=self.die.transformed(rotation, translation, scale),
            margin=scale * apply_linear(m, rotation) + translation,
            crown_gt=None if self.crown_gt is None else self.crown_gt.transformed(rotation, translation, scale),
            extra=dict(self.extra),
        )


# --------------------------------------------------------------------------------------------- reading


def _fail(path: Path, problem: str, todo: str) -> CaseError:
    return CaseError(f"{path}: {problem}; {todo}")


def read_mesh(path: str | Path) -> Mesh:
    """Read a PLY, STL or OBJ file as a :class:`Mesh` (vertex order as in the file; STL corners welded, see
    :func:`weld_stl`).

    Raises:
        CaseError: missing or unreadable file, unknown suffix, no vertices, non-finite coordinates,
            or face indices out of range.
    """
    path = Path(path)
    if not path.is_file():
        raise _fail(path, "file not found", "check the file name in case.json or add the file")
    suffix = path.suffix.lower()
    try:
        if suffix == ".ply":
            mesh = _read_ply(path)
        elif suffix in (".stl", ".obj"):
            mesh = _read_trimesh(path)
        else:
            raise _fail(path, f"unsupported mesh format {suffix!r}", "convert it to .ply, .stl or .obj")
    except CaseError:
        raise
    except Exception as exc:  # parser errors of plyfile / trimesh
        raise _fail(path, f"cannot parse mesh ({type(exc).__name__}: {exc})", "re-export the file as binary PLY or STL") from exc
    validate_mesh(mesh, path)
    return mesh


_PLY_TYPES = {"char": "i1", "int8": "i1", "uchar": "u1", "uint8": "u1", "short": "<i2", "int16": "<i2",
              "ushort": "<u2", "uint16": "<u2", "int": "<i4", "int32": "<i4", "uint": "<u4", "uint32": "<u4",
              "float": "<f4", "float32": "<f4", "double": "<f8", "float64": "<f8"}


def _read_ply_fast(path: Path) -> Mesh | None:
    """Binary little-endian PLY with scalar vertex properties and (optionally) triangle faces as the
    only face property: read with numpy in one go. ``None`` when the file needs the general reader."""
    with open(path, "rb") as f:
        data = f.read()
    end = data.find(b"end_header")
    if not data.startswith(b"ply") or end < 0:
        return None
    nl = data.find(b"\n", end)
    header = data[:end].decode("ascii", "replace").splitlines()
    body = memoryview(data)[nl + 1 :]
    if "format binary_little_endian 1.0" not in [h.strip() for h in header]:
        return None
    elements: list[tuple[str, int, list[list[str]]]] = []
    for line in header:
        tok = line.split()
        if not tok:
            continue
        if tok[0] == "element":
            elements.append((tok[1], int(tok[2]), []))
        elif tok[0] == "property":
            if not elements:
                return None
            elements[-1][2].append(tok[1:])
    if not elements or elements[0][0] != "vertex" or any(e[0] not in ("vertex", "face") for e in elements):
        return None
    _, nv, vprops = elements[0]
    if any(p[0] == "list" or p[0] not in _PLY_TYPES for p in vprops):
        return None
    vdtype = np.dtype([(p[1], _PLY_TYPES[p[0]]) for p in vprops])
    off = nv * vdtype.itemsize
    if len(body) < off:
        raise CaseError(f"{path}: PLY file is truncated (vertex data); re-export the mesh")
    vert = np.frombuffer(body[:off], dtype=vdtype)
    names = vdtype.names or ()
    if not all(k in names for k in ("x", "y", "z")):
        return None
    v = np.stack([vert[k].astype(np.float64) for k in ("x", "y", "z")], axis=1)
    normals = None
    if all(k in names for k in ("nx", "ny", "nz")):
        normals = np.stack([vert[k].astype(np.float64) for k in ("nx", "ny", "nz")], axis=1)
    faces = None
    if len(elements) > 1:
        if len(elements) > 2 or len(elements[1][2]) != 1:
            return None
        _, nf, fprops = elements[1]
        p = fprops[0]
        if p[0] != "list" or p[3] not in ("vertex_indices", "vertex_index") or p[1] not in _PLY_TYPES or p[2] not in _PLY_TYPES:
            return None
        fdtype = np.dtype([("n", _PLY_TYPES[p[1]]), ("i", _PLY_TYPES[p[2]], (3,))])
        need = nf * fdtype.itemsize
        if len(body) - off < need:
            return None  # not all triangles (or truncated): general reader
        rec = np.frombuffer(body[off : off + need], dtype=fdtype)
        if nf and not np.all(rec["n"] == 3):
            return None
        faces = rec["i"].astype(np.int64) if nf else None
    return Mesh(v, faces, normals)


def _read_ply(path: Path) -> Mesh:
    fast = _read_ply_fast(path)
    if fast is not None:
        return fast
    from plyfile import PlyData

    ply = PlyData.read(str(path))
    names = [e.name for e in ply.elements]
    if "vertex" not in names:
        raise _fail(path, "PLY has no 'vertex' element", "re-export the mesh with vertices")
    vert = ply["vertex"].data
    props = vert.dtype.names or ()
    for key in ("x", "y", "z"):
        if key not in props:
            raise _fail(path, f"PLY vertex element lacks property {key!r}", "re-export with x, y, z coordinates")
    v = np.stack([np.asarray(vert[k], dtype=np.float64) for k in ("x", "y", "z")], axis=1)
    normals = None
    if all(k in props for k in ("nx", "ny", "nz")):
        normals = np.stack([np.asarray(vert[k], dtype=np.float64) for k in ("nx", "ny", "nz")], axis=1)
    faces = None
    if "face" in names and len(ply["face"].data) > 0:
        fdata = ply["face"].data
        fprops = fdata.dtype.names or ()
        key = "vertex_indices" if "vertex_indices" in fprops else ("vertex_index" if "vertex_index" in fprops else None)
        if key is None:
            raise _fail(path, "PLY face element lacks 'vertex_indices'", "re-export the mesh with triangle faces")
        lists = fdata[key]
        lengths = np.fromiter((len(f) for f in lists), dtype=np.int64, count=len(lists))
        if np.any(lengths < 3):
            raise _fail(path, "PLY has faces with fewer than 3 vertices", "re-export as a triangle mesh")
        if np.all(lengths == 3):
            faces = np.asarray(np.stack(list(lists)), dtype=np.int64).reshape(-1, 3)
        else:  # fan-triangulate polygons
            tris = []
            for f in lists:
                f = np.asarray(f, dtype=np.int64)
                for j in range(1, len(f) - 1):
                    tris.append((f[0], f[j], f[j + 1]))
            faces = np.asarray(tris, dtype=np.int64).reshape(-1, 3)
    return Mesh(v, faces, normals)


def _read_trimesh(path: Path) -> Mesh:
    import trimesh

    loaded = trimesh.load(str(path), process=False, force="mesh", skip_materials=True)
    v = np.asarray(loaded.vertices, dtype=np.float64)
    f = np.asarray(getattr(loaded, "faces", np.zeros((0, 3))), dtype=np.int64)
    if path.suffix.lower() == ".stl" and len(f):
        v, f = weld_stl(v, f)
    return Mesh(v, f if len(f) else None, None)


def weld_stl(vertices: np.ndarray, faces: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Contract §1 STL rule: corners with bit-identical float32 positions (+0.0 and −0.0 equal) become one
    vertex, numbered in order of first occurrence over the facets' corners (facet order, corner order).

    ``vertices`` (3F, 3) are the STL corners as read (float32 values), ``faces`` (F, 3) index them.
    Returns the welded ``(V, 3)`` float64 vertices and ``(F, 3)`` int64 faces.
    """
    corners = np.asarray(vertices, dtype=np.float32)[np.asarray(faces, dtype=np.int64).ravel()]
    corners = corners + np.float32(0.0)  # −0.0 + 0.0 = +0.0: one key for both zeros
    keys = np.ascontiguousarray(corners).view(np.uint32).reshape(-1, 3)
    _, first, inverse = np.unique(keys, axis=0, return_index=True, return_inverse=True)
    order = np.argsort(first, kind="stable")  # unique groups by first occurrence
    rank = np.empty_like(order)
    rank[order] = np.arange(order.size)
    welded = corners[first[order]].astype(np.float64)
    return welded, rank[np.asarray(inverse).ravel()].reshape(-1, 3).astype(np.int64)


def validate_mesh(mesh: Mesh, path: Path | str, extent_mm: tuple[float, float] | None = None) -> None:
    """Raise :class:`CaseError` for an empty mesh, non-finite values, bad faces or an implausible size.

    ``extent_mm = (lo, hi)`` bounds the largest side of the bounding box (mm) when given.
    """
    path = Path(path)
    v = mesh.vertices
    if v.ndim != 2 or v.shape[1] != 3 or v.shape[0] == 0:
        raise _fail(path, "mesh is empty (no vertices)", "export the scan again; an empty file cannot be used")
    if not np.all(np.isfinite(v)):
        bad = int(np.count_nonzero(~np.all(np.isfinite(v), axis=1)))
        raise _fail(path, f"{bad} vertices have non-finite (NaN/inf) coordinates", "repair or re-export the mesh")
    if mesh.normals is not None and not np.all(np.isfinite(mesh.normals)):
        raise _fail(path, "vertex normals contain NaN/inf", "drop the normals or recompute them")
    if mesh.faces is not None and len(mesh.faces):
        f = mesh.faces
        if f.min() < 0 or f.max() >= v.shape[0]:
            raise _fail(
                path,
                f"face indices out of range [0, {v.shape[0] - 1}] (found {int(f.min())}..{int(f.max())})",
                "the file is corrupt; re-export the mesh",
            )
    if extent_mm is not None:
        ext = bounding_box_extent(v)
        lo, hi = extent_mm
        if not (lo <= ext <= hi):
            raise _fail(
                path,
                f"size {ext:.4g} across (largest bounding-box side) is outside {lo:g}–{hi:g} mm, so it is not in millimetres",
                "convert the scan to millimetres (e.g. scale metres or inches) and write it again",
            )


def read_margin(path: str | Path) -> NDArray[np.float64]:
    """Read a margin line ``.xyz`` file (one ``x y z`` per line; blank lines and ``#`` comments skipped).

    Returns ``(M, 3)`` float64 mm. Raises :class:`CaseError` (see :func:`validate_margin`).
    """
    path = Path(path)
    if not path.is_file():
        raise _fail(path, "file not found", "check the margin_line name in case.json or add the file")
    rows = []
    for lineno, line in enumerate(path.read_text().splitlines(), start=1):
        s = line.split("#", 1)[0].strip()
        if not s:
            continue
        parts = s.replace(",", " ").split()
        if len(parts) < 3:
            raise _fail(path, f"line {lineno} has {len(parts)} numbers, expected 'x y z'", "write one point per line")
        try:
            rows.append([float(parts[0]), float(parts[1]), float(parts[2])])
        except ValueError as exc:
            raise _fail(path, f"line {lineno} is not numeric ({exc})", "write one point 'x y z' per line") from exc
    margin = np.asarray(rows, dtype=np.float64).reshape(-1, 3)
    validate_margin(margin, path)
    return margin


def validate_margin(margin: NDArray[np.float64], path: str | Path) -> None:
    """Reject a margin line with < 16 points, non-finite values or an open end.

    "Open end": the closing segment (last point back to the first) is longer than
    ``MAX_CLOSING_SEGMENT_RATIO`` (5) times the median length of the other segments.
    """
    path = Path(path)
    m = np.asarray(margin, dtype=np.float64)
    if m.ndim != 2 or m.shape[1] != 3 or m.shape[0] < MIN_MARGIN_POINTS:
        raise _fail(
            path,
            f"margin line has {m.shape[0] if m.ndim == 2 else 0} points, at least {MIN_MARGIN_POINTS} are needed",
            "export the margin line with a denser sampling",
        )
    if not np.all(np.isfinite(m)):
        raise _fail(path, "margin line has non-finite (NaN/inf) coordinates", "repair or re-export the margin line")
    seg = polyline_segment_lengths(m, closed=True)
    median = float(np.median(seg[:-1]))
    closing = float(seg[-1])
    if closing > MAX_CLOSING_SEGMENT_RATIO * median:
        raise _fail(
            path,
            f"margin line is not closed: closing segment {closing:.3g} mm is more than "
            f"{MAX_CLOSING_SEGMENT_RATIO:g}× the median segment {median:.3g} mm",
            "export the complete margin loop (the last point must be next to the first)",
        )


def read_case(path: str | Path) -> Case:
    """Read and validate a ``crownsmith-case/1`` folder.

    Args:
        path: the case folder (or its ``case.json``).

    Raises:
        CaseError: any problem listed in CASE_FORMAT.md, naming the file.
    """
    folder = Path(path)
    if folder.is_file() and folder.name == "case.json":
        folder = folder.parent
    meta_path = folder / "case.json"
    if not meta_path.is_file():
        raise _fail(meta_path, "file not found", "point to a case folder that contains case.json")
    try:
        meta = json.loads(meta_path.read_text())
    except json.JSONDecodeError as exc:
        raise _fail(meta_path, f"invalid JSON ({exc})", "fix the syntax of case.json") from exc
    if not isinstance(meta, dict):
        raise _fail(meta_path, "top level is not a JSON object", "write case.json as an object")
    fmt = meta.get("format")
    if fmt != FORMAT:
        raise _fail(meta_path, f"format is {fmt!r}, expected {FORMAT!r}", f"set \"format\": \"{FORMAT}\"")
    units = meta.get("units", "mm")
    if units != "mm":
        raise _fail(meta_path, f"units is {units!r}, only 'mm' is supported", "convert the case to millimetres")
    fdi = meta.get("tooth_fdi", 0) or 0
    if not isinstance(fdi, int) or not (fdi == 0 or (11 <= fdi <= 48 and 1 <= fdi % 10 <= 8)):
        raise _fail(meta_path, f"tooth_fdi {fdi!r} is not an FDI number 11–48 (or 0)", "fix tooth_fdi")

    def mesh_entry(key: str, required: bool, extent: tuple[float, float]) -> Mesh | None:
        name = meta.get(key)
        if name is None:
            if required:
                raise _fail(meta_path, f"required entry {key!r} is missing", f"add \"{key}\": \"<file>\" to case.json")
            return None
        if not isinstance(name, str):
            raise _fail(meta_path, f"entry {key!r} must be a file name", "write the file name as a string")
        mpath = folder / name
        mesh = read_mesh(mpath)
        validate_mesh(mesh, mpath, extent)
        return mesh

    master = mesh_entry("master_arch", True, ARCH_EXTENT_MM)
    antagonist = mesh_entry("antagonist_arch", True, ARCH_EXTENT_MM)
    die = mesh_entry("die", True, TOOTH_EXTENT_MM)
    margin_name = meta.get("margin_line")
    if not isinstance(margin_name, str):
        raise _fail(meta_path, "required entry 'margin_line' is missing", "add \"margin_line\": \"margin_line.xyz\"")
    margin = read_margin(folder / margin_name)
    crown = mesh_entry("crown_gt", False, TOOTH_EXTENT_MM)
    known = {"format", "case_id", "tooth_fdi", "units", "master_arch", "antagonist_arch", "die", "margin_line", "crown_gt", "provenance"}
    assert master is not None and antagonist is not None and die is not None
    return Case(
        case_id=str(meta.get("case_id", folder.name)),
        tooth_fdi=int(fdi),
        master=master,
        antagonist=antagonist,
        die=die,
        margin=margin,
        crown_gt=crown,
        provenance=str(meta.get("provenance", "")),
        extra={k: v for k, v in meta.items() if k not in known},
    )


# --------------------------------------------------------------------------------------------- writing


def write_ply(mesh: Mesh, path: str | Path) -> None:
    """Write ``mesh`` as binary little-endian PLY: float32 x y z (+ nx ny nz), triangles as
    ``list uchar int vertex_indices`` (written with numpy in one block; readable by any PLY reader)."""
    v = mesh.vertices
    names = ["x", "y", "z"] + (["nx", "ny", "nz"] if mesh.normals is not None else [])
    vert = np.empty(v.shape[0], dtype=[(n, "<f4") for n in names])
    vert["x"], vert["y"], vert["z"] = v[:, 0], v[:, 1], v[:, 2]
    if mesh.normals is not None:
        n = mesh.normals
        vert["nx"], vert["ny"], vert["nz"] = n[:, 0], n[:, 1], n[:, 2]
    faces = mesh.faces if mesh.faces is not None and len(mesh.faces) else None
    header = ["ply", "format binary_little_endian 1.0", "comment crownsmith-train", f"element vertex {v.shape[0]}"]
    header += [f"property float {n}" for n in names]
    if faces is not None:
        header += [f"element face {faces.shape[0]}", "property list uchar int vertex_indices"]
    header.append("end_header")
    with open(path, "wb") as f:
        f.write(("\n".join(header) + "\n").encode("ascii"))
        f.write(vert.tobytes())
        if faces is not None:
            rec = np.empty(faces.shape[0], dtype=[("n", "u1"), ("i", "<i4", (3,))])
            rec["n"] = 3
            rec["i"] = faces
            f.write(rec.tobytes())


def write_margin(margin: NDArray[np.float64], path: str | Path) -> None:
    """Write ``(M, 3)`` margin points, one ``x y z`` per line (shortest round-trip float repr)."""
    lines = [" ".join(repr(float(c)) for c in p) for p in np.asarray(margin, dtype=np.float64)]
    Path(path).write_text("\n".join(lines) + "\n")


def write_case(case: Case, path: str | Path) -> Path:
    """Write ``case`` as a ``crownsmith-case/1`` folder (created if needed); returns the folder.

    Meshes go to ``master_arch.ply``, ``antagonist_arch.ply``, ``die.ply``, ``crown_gt.ply`` (binary PLY,
    float32), the margin to ``margin_line.xyz``. The written case reads back with :func:`read_case`
    (coordinates rounded to float32 except the margin, which keeps float64).
    """
    folder = Path(path)
    folder.mkdir(parents=True, exist_ok=True)
    meta: dict = {
        "format": FORMAT,
        "case_id": case.case_id,
        "tooth_fdi": int(case.tooth_fdi),
        "units": "mm",
        "master_arch": "master_arch.ply",
        "antagonist_arch": "antagonist_arch.ply",
        "die": "die.ply",
        "margin_line": "margin_line.xyz",
    }
    write_ply(case.master, folder / "master_arch.ply")
    write_ply(case.antagonist, folder / "antagonist_arch.ply")
    write_ply(case.die, folder / "die.ply")
    write_margin(case.margin, folder / "margin_line.xyz")
    if case.crown_gt is not None:
        write_ply(case.crown_gt, folder / "crown_gt.ply")
        meta["crown_gt"] = "crown_gt.ply"
    meta["provenance"] = case.provenance
    for k, v in case.extra.items():
        meta.setdefault(k, v)
    (folder / "case.json").write_text(json.dumps(meta, indent=2) + "\n")
    return folder

